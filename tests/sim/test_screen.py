"""The object screen (sim.objects.screen): physics drops alone on a table, then the exact
seal test of where each came to rest."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

import sim.paths
from sim.errors import ConfigError
from sim.objects import screen
from sim.objects.library import ObjectSpec
from sim.objects.screen import ScreenConfig, drop_poses, pickable_share, screen_library
from sim.suction.cup import load_cup

CUP = load_cup("bellows_15mm")
FAST = ScreenConfig(drops=3, settle_s=2.0)


def _spec(mesh: trimesh.Trimesh, category: str) -> ObjectSpec:
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    return ObjectSpec(category, category, 2, "red", (1, 0, 0, 1), mesh, f"test:{category}")


def box() -> ObjectSpec:
    return _spec(trimesh.creation.box(extents=[0.08, 0.06, 0.04]), "box")


def ring() -> ObjectSpec:
    # a 1.2 cm tube: no patch of it is flat enough for a 1.5 cm cup in any pose
    return _spec(trimesh.creation.torus(0.04, 0.012, major_sections=48, minor_sections=16), "ring")


def test_drops_come_to_rest_on_the_table():
    spec = box()
    poses = drop_poses(spec, FAST)
    assert len(poses) == FAST.drops
    for t in poses:
        z = spec.mesh.vertices @ t[:3, :3].T + t[:3, 3]
        assert abs(z[:, 2].min()) < 2e-3  # lying on the table top (z = 0), not mid-air
        # at rest on a face: one of the box's axes points straight up
        assert np.max(np.abs(t[2, :3])) > 0.99


def test_a_box_is_pickable_a_ring_is_not():
    assert pickable_share(box(), CUP, FAST) == 1.0
    assert pickable_share(ring(), CUP, FAST) == 0.0
    res = screen_library([ring(), box()], CUP, FAST, cache=False)
    assert [s.category for s in res.passed] == ["box"]
    assert res.shares == {"test:ring": 0.0, "test:box": 1.0}
    assert res.record()["passed"] == 1 and res.record()["models"] == 2


def test_a_larger_cup_loses_the_narrow_bar_a_small_one_seals():
    # a 4.5 cm wide bar: room for the 1.5 cm cup (3 cm across), none for the 2.5 cm one
    bar = _spec(trimesh.creation.box(extents=[0.12, 0.045, 0.045]), "bar")
    assert pickable_share(bar, CUP, FAST) == 1.0
    assert pickable_share(bar, load_cup("bellows_25mm"), FAST) == 0.0


def test_shares_are_cached_per_mesh_cup_and_settings(tmp_path, monkeypatch):
    real = sim.paths.cache_dir
    monkeypatch.setattr(
        sim.paths, "cache_dir", lambda sub="": tmp_path if sub == "screen" else real(sub)
    )
    first = screen.pickable_shares([box()], CUP, FAST)
    files = list(tmp_path.glob("*.json"))
    assert len(files) == 1 and json.loads(files[0].read_text()) == {box().key: 1.0}

    def no_drops(*a, **k):
        raise AssertionError("screened again although cached")

    monkeypatch.setattr(screen, "pickable_share", no_drops)
    assert screen.pickable_shares([box()], CUP, FAST) == first
    # min_share is applied after the cache, other settings are not
    assert screen.pickable_shares([box()], CUP, ScreenConfig(drops=3, settle_s=2.0, min_share=0.9))
    with pytest.raises(AssertionError, match="screened again"):
        screen.pickable_shares([box()], CUP, ScreenConfig(drops=4, settle_s=2.0))
    # a damaged cache file is screened again, not an error
    files[0].write_text("{not json")
    monkeypatch.setattr(screen, "pickable_share", lambda *a, **k: 0.5)
    assert screen.pickable_shares([box()], CUP, FAST) == {box().key: 0.5}


@pytest.mark.parametrize(
    "kw, match", [(dict(min_share=0.0), "min_share 0.0"), (dict(drops=0), "drops 0")]
)
def test_bad_settings_are_refused(kw, match):
    with pytest.raises(ConfigError, match=match):
        ScreenConfig(**kw)
