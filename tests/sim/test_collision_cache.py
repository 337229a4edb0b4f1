from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from sim.objects import collision
from sim.objects.library import procedural_library


def test_decomposition_is_cached_by_content_hash(tmp_path, monkeypatch):
    monkeypatch.setenv("SIMSUCTION_CACHE", str(tmp_path))
    mug = next(
        s
        for s in procedural_library(seed=0, per_category=1, levels=(2,))
        if s.category == "l-bracket"
    )
    parts = collision.convex_parts(mug.mesh, mug.key)
    assert len(parts) >= 2  # an L is not convex
    assert list((tmp_path / "coacd").glob(f"{mug.key}*.npz"))
    hull_vol = sum(ConvexHull(p).volume for p in parts)
    assert 0.9 * mug.volume < hull_vol < 1.5 * mug.volume
    lo, hi = mug.mesh.bounds
    for p in parts:
        assert np.all(p >= lo - 2e-3) and np.all(p <= hi + 2e-3)

    def boom(*a, **k):
        raise AssertionError("CoACD ran although the cache holds the entry")

    monkeypatch.setattr(collision, "_run_coacd", boom)
    again = collision.convex_parts(mug.mesh, mug.key)
    assert all(np.array_equal(a, b) for a, b in zip(parts, again, strict=True))


def test_convex_mesh_skips_decomposition(tmp_path, monkeypatch):
    monkeypatch.setenv("SIMSUCTION_CACHE", str(tmp_path))
    box = procedural_library(seed=0, per_category=1, levels=(1,))[0]
    monkeypatch.setattr(
        collision, "_run_coacd", lambda *a: (_ for _ in ()).throw(AssertionError("ran"))
    )
    parts = collision.convex_parts(box.mesh, box.key)
    assert len(parts) == 1


def test_pybullet_objects_collide_as_the_convex_pieces_they_are_made_of(tmp_path, monkeypatch):
    """pybullet's random objects are unions of named convex pieces: those are the collision
    shapes (CoACD never runs: it timed out at 10 minutes on some of them), aligned with the
    centred mesh, and cached under the model's key so that a rebuilt scene gets them too."""
    from sim.objects.library import pybullet_library

    monkeypatch.setenv("SIMSUCTION_CACHE", str(tmp_path))

    def boom(*a, **k):
        raise AssertionError("CoACD ran on a model made of convex pieces")

    monkeypatch.setattr(collision, "_run_coacd", boom)
    for spec in pybullet_library(limit=3):
        assert spec.parts is not None and len(spec.parts) >= 1
        used = np.concatenate(spec.parts)
        np.testing.assert_allclose(used.min(axis=0), spec.mesh.bounds[0], atol=1e-5)
        np.testing.assert_allclose(used.max(axis=0), spec.mesh.bounds[1], atol=1e-5)
        # each piece is convex and its corners are on the mesh's surface
        for p in spec.parts:
            assert ConvexHull(p).volume > 0
        _, dist, _ = spec.mesh.nearest.on_surface(used[::7])
        assert dist.max() < 1e-5
        # the pieces fill the mesh: their volumes add up to at least its own
        assert sum(ConvexHull(p).volume for p in spec.parts) >= 0.99 * spec.volume
        parts = collision.convex_parts(spec.mesh, spec.key, spec.parts)
        assert len(parts) == len(spec.parts)
        cached = collision.convex_parts(spec.mesh, spec.key)  # a rebuilt scene's lookup
        assert all(np.array_equal(a, b) for a, b in zip(parts, cached, strict=True))
