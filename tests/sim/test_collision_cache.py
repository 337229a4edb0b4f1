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
