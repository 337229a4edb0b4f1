from __future__ import annotations

import numpy as np
import pytest
import trimesh

from sim.errors import MeshError, NoValidObjectsError
from sim.objects import procedural
from sim.objects.library import folder_library, procedural_library, validate_mesh


def test_procedural_library_has_all_levels_and_valid_meshes():
    lib = procedural_library(seed=3, per_category=2)
    assert {s.level for s in lib} == {1, 2, 3}
    for s in lib:
        assert s.mesh.is_watertight, s.source
        assert s.volume > 0
        ext = np.max(s.mesh.extents)
        assert 0.005 <= ext <= 0.3, (s.source, ext)
        assert s.name == f"{s.color} {s.category}"
        assert s.color in procedural.COLOURS
        assert np.allclose(s.mesh.bounds.mean(axis=0), 0, atol=1e-9)


def test_procedural_library_is_deterministic_and_seed_dependent():
    a = procedural_library(seed=1, per_category=1, levels=(2,))
    b = procedural_library(seed=1, per_category=1, levels=(2,))
    c = procedural_library(seed=2, per_category=1, levels=(2,))
    assert [s.key for s in a] == [s.key for s in b]
    assert [s.key for s in a] != [s.key for s in c]


def _write(path, text):
    path.write_text(text)
    return path


def test_bad_meshes_are_skipped_with_a_warning_naming_the_file(tmp_path):
    trimesh.creation.box(extents=[2, 1, 1]).export(tmp_path / "red_brick.obj")  # unitless, rescaled
    _write(tmp_path / "empty.obj", "# nothing\n")
    _write(
        tmp_path / "nan.obj",
        "v nan 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n",
    )
    _write(tmp_path / "flat.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n")
    (tmp_path / "garbage.stl").write_bytes(b"\x00\x01 not a mesh at all" * 10)
    with pytest.warns(UserWarning) as rec:
        lib = folder_library(tmp_path, size_range=(0.08, 0.08))
    assert [s.name for s in lib] == ["red brick"]
    assert lib[0].color == "red" and lib[0].category == "brick"
    assert np.isclose(np.max(lib[0].mesh.extents), 0.08)
    text = " ".join(str(w.message) for w in rec)
    for name in ("empty.obj", "nan.obj", "flat.obj", "garbage.stl"):
        assert name in text


def test_folder_with_nothing_valid_is_refused(tmp_path):
    _write(tmp_path / "empty.obj", "# nothing\n")
    with pytest.warns(UserWarning), pytest.raises(NoValidObjectsError, match="no valid mesh"):
        folder_library(tmp_path)
    with pytest.raises(NoValidObjectsError, match="not a directory"):
        folder_library(tmp_path / "missing")


def test_validate_mesh_messages():
    with pytest.raises(MeshError, match="zero volume"):
        validate_mesh(
            trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]]),
            "x",
        )
    big = trimesh.creation.box(extents=[1e6, 1e6, 1e6])
    with pytest.raises(MeshError, match="absurd size"):
        validate_mesh(big, "x")


def test_pybullet_objects_load():
    from sim.objects.library import pybullet_library

    lib = pybullet_library(limit=5)
    assert len(lib) == 5
    for s in lib:
        assert 0.005 < np.max(s.mesh.extents) < 0.3
        assert s.source.startswith("pybullet:")
        assert s.level in (1, 2, 3)


def test_pybullet_objects_split_by_number():
    """pybullet:A-B draws only random_urdfs A..B, so that a network trained on one range
    is evaluated on objects it never saw; a bad range is a clear error."""
    from sim.errors import NoValidObjectsError
    from sim.objects.library import check_objects_source, load_library, pybullet_ids

    assert pybullet_ids("pybullet") == range(1000)
    assert pybullet_ids("pybullet:800-999") == range(800, 1000)
    assert pybullet_ids("procedural") is None and pybullet_ids("/data/meshes") is None
    held_out = load_library("pybullet:995-999")
    numbers = sorted(int(s.source.rsplit("/", 1)[1]) for s in held_out)
    assert numbers and numbers[0] >= 995 and numbers[-1] <= 999
    check_objects_source("pybullet:0-799")
    for bad in ("pybullet:800-", "pybullet:900-800", "pybullet:0-1000", "pybullet:a-b"):
        with pytest.raises(NoValidObjectsError, match="pybullet:A-B"):
            load_library(bad)
