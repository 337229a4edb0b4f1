from __future__ import annotations

import json

import numpy as np
import pytest

from sim import scene_dir as sd
from sim.errors import SceneDirError


def test_scene_directory_layout_and_round_trip(small_scene, written_scene):
    rec = sd.read_scene(written_scene)
    meta = rec.meta
    assert meta["seed"] == 7 and meta["version"] == sd.FORMAT_VERSION
    assert len(rec.objects) == len(small_scene.clutter.objects)
    for o, placed in zip(rec.objects, small_scene.clutter.objects, strict=True):
        assert o["id"] == placed.id
        q = np.array(o["pose_wxyz_xyz"][:4])
        assert np.isclose(np.linalg.norm(q), 1)
        mesh = rec.mesh(o)
        assert np.allclose(mesh.vertices, placed.spec.mesh.vertices, atol=1e-6)
        assert len(o["obb"]["extents"]) == 3
    v = rec.view(0)
    assert v.rgb.dtype == np.uint8 and v.depth.dtype == np.float32 and v.seg.dtype == np.int32
    assert v.K.shape == (3, 3) and v.cam_to_world.shape == (4, 4)
    with np.load(rec.view_paths()[0]) as z:
        boxes = z["boxes"]
    ids = set(np.unique(v.seg)) - {0}
    assert set(boxes[:, 0]) == ids
    c = rec.cloud()
    assert len(c) == len(small_scene.cloud) and c.points.dtype == np.float32


def test_interrupted_write_leaves_no_scene_and_keeps_the_old_one(
    small_scene, tmp_path, monkeypatch
):
    final = sd.write_scene(small_scene, tmp_path)
    before = (final / "scene.json").read_text()
    calls = {"n": 0}
    real = np.savez_compressed

    def dies_midway(*a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt("killed")
        return real(*a, **k)

    monkeypatch.setattr(sd.np, "savez_compressed", dies_midway)
    with pytest.raises(KeyboardInterrupt):
        sd.write_scene(small_scene, tmp_path)
    monkeypatch.undo()
    assert (final / "scene.json").read_text() == before
    assert sd.read_scene(final).meta["seed"] == 7
    assert [p.name for p in tmp_path.iterdir() if not p.name.startswith(".")] == [final.name]


def test_read_scene_errors(tmp_path):
    with pytest.raises(SceneDirError, match="no scene.json"):
        sd.read_scene(tmp_path)
    (tmp_path / "scene.json").write_text(json.dumps({"version": 999}))
    with pytest.raises(SceneDirError, match="version"):
        sd.read_scene(tmp_path)
