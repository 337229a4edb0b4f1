"""End to end: annotate a scene, generate a small dataset (pool and Ray), resume, stats."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from sim.annotate import AnnotateConfig, annotate, point_labels
from sim.dataset import DatasetConfig, generate_dataset, scene_done
from sim.errors import SimError
from sim.grasp import Grasps, frame_from_approach
from sim.scene_dir import read_scene, write_scene
from sim.stats import dataset_stats, format_stats
from sim.suction.cup import load_cup

TINY = dict(
    num_objects=(2, 3), level="1", views=2, save_views=1, annotate=AnnotateConfig(per_object=6)
)


def test_annotation_is_consistent_and_labels_follow_passing_candidates(small_scene, tmp_path):
    cup = load_cup()
    ann = annotate(small_scene, cup, AnnotateConfig(per_object=12))
    a = ann.arrays
    assert len(a["q"]) == len(ann.grasps) > 0
    # Q is the product, dynamics only ran where collision and seal passed
    expect = (a["q_collision"] == 1) & (a["q_seal"] == 1) & (a["q_dynamics"] == 1)
    np.testing.assert_array_equal(a["q"] == 1, expect)
    assert np.all((a["q_dynamics"] >= 0) == ((a["q_collision"] == 1) & (a["q_seal"] == 1)))
    assert set(np.unique(a["dexnet_seal"])) <= {0, 1}
    path = write_scene(small_scene, tmp_path, ann, cup)
    rec = read_scene(path)
    assert rec.meta["cup"]["radius"] == cup.radius
    labels = rec.labels()
    cloud = rec.cloud()
    assert labels.shape == (len(cloud),)
    pos = np.nonzero(labels == 1)[0]
    good = a["q"] == 1
    # the 8-object scene has passing candidates; without them nothing below is checked
    assert good.any() and len(pos) > 0
    d = np.linalg.norm(cloud.points[pos][:, None] - a["position"][good][None], axis=2)
    same = cloud.seg[pos][:, None] == a["object_id"][good][None]
    assert np.all(np.min(np.where(same, d, np.inf), axis=1) <= cup.radius + 1e-6)
    # and every point near a passing candidate on its object is labelled 1
    near = np.linalg.norm(cloud.points[:, None] - a["position"][good][None], axis=2)
    near_same = (near <= cup.radius - 1e-6) & (cloud.seg[:, None] == a["object_id"][good][None])
    assert np.all(labels[near_same.any(axis=1)] == 1)


def test_point_labels_ball_query_is_per_object():
    from sim.cloud import Cloud

    pts = np.array([[0, 0, 0], [0.01, 0, 0], [0.03, 0, 0], [0.005, 0, 0]], np.float32)
    seg = np.array([1, 1, 1, 2], np.int32)
    cloud = Cloud(pts, np.zeros_like(pts), seg, np.zeros((4, 3), np.uint8), np.zeros(4, np.int16))
    g = Grasps([1], [[0, 0, 0]], frame_from_approach(np.array([[0.0, 0, -1]])))
    lab = point_labels(cloud, g, np.array([True]), 0.015)
    assert list(lab) == [1, 1, 0, 0]  # point 3 is close but on another object


def test_nearest_verdict_labels_keep_a_failing_rim_at_zero():
    from sim.annotate import labels_near, labels_nearest, tested_near

    # a 1 mm row of points on one object: candidates pass at x = 0 and fail at the rim,
    # x = 10 mm; a second object's point at x = 1 mm is labelled by its own candidates only
    xs = np.arange(0.0, 0.0301, 0.001)
    pts = np.c_[xs, np.zeros_like(xs), np.zeros_like(xs)]
    pts = np.vstack([pts, [[0.001, 0.0, 0.0]]])
    seg = np.r_[np.ones(len(xs), np.int32), [2]]
    g = Grasps(
        [1, 1, 2],
        [[0.0, 0, 0], [0.010, 0, 0], [0.030, 0, 0]],
        frame_from_approach(np.tile([0.0, 0, -1], (3, 1))),
    )
    good = np.array([True, False, True])
    lab, tested = labels_nearest(pts, seg, g, good, 0.015)
    within = labels_near(pts, seg, g, good, 0.015)
    x = pts[:, 0]
    row = seg == 1
    # nearest: 1 up to the midpoint (5 mm) between the two candidates, 0 beyond it
    off_tie = row & (np.abs(x - 0.005) > 1e-4)
    np.testing.assert_array_equal(lab[off_tie], (x[off_tie] < 0.005).astype(np.float32))
    # within: the failing rim point at 10 mm is still 1 (its pass is 10 mm away)
    assert within[row][10] == 1.0 and lab[row][10] == 0.0
    # tested is the same set of points as tested_near: within 15 mm of x = 0 or x = 10 mm
    np.testing.assert_array_equal(tested, tested_near(pts, seg, g, 0.015))
    assert tested[row][24] and not tested[row][26]
    # the other object's point is 28 mm from its own candidate: untested, not 1
    assert not tested[-1] and lab[-1] == 0.0


def test_dataset_resumes_and_stats(tmp_path):
    cfg = DatasetConfig(scenes=2, **TINY)
    res = generate_dataset(cfg, tmp_path, workers=1, progress=False)
    assert res["generated"] == 2 and not res["failed"]
    assert all(scene_done(tmp_path / f"scene_{s:06d}") for s in (0, 1))
    before = (tmp_path / "scene_000000" / "grasps.npz").stat().st_mtime_ns
    res2 = generate_dataset(DatasetConfig(scenes=3, **TINY), tmp_path, workers=1, progress=False)
    assert res2["skipped"] == 2 and res2["generated"] == 1
    assert (tmp_path / "scene_000000" / "grasps.npz").stat().st_mtime_ns == before
    s = dataset_stats(tmp_path)
    assert s["scenes"] == 3 and s["candidates"] > 0
    assert 0 <= s["pass_rate"]["q_seal"] <= 1
    assert "collision" in format_stats(s)
    # failures are counted per reason, and they add up to the failed candidates
    n_seal_fail = round(s["candidates"] * (1 - s["pass_rate"]["q_seal"]))
    assert sum(s["failures"]["q_seal"].values()) == n_seal_fail
    assert "failures by reason" in format_stats(s)
    for p in s["plots"]:
        assert p.endswith(".png")
    json.dumps(s)
    from sim.show import show_scene

    pics = [p.name for p in show_scene(tmp_path / "scene_000000", tmp_path / "pics", max_views=1)]
    assert "score_map.png" in pics and "candidates.png" in pics


def test_same_seed_same_labels(tmp_path):
    cfg = DatasetConfig(scenes=1, **TINY)
    generate_dataset(cfg, tmp_path / "a", progress=False)
    generate_dataset(cfg, tmp_path / "b", progress=False)
    ga, gb = (
        read_scene(tmp_path / "a" / "scene_000000").grasps(),
        read_scene(tmp_path / "b" / "scene_000000").grasps(),
    )
    for k in ("position", "q", "q_seal", "dexnet_seal", "q_dynamics"):
        np.testing.assert_array_equal(ga[k], gb[k])


def _layout(root) -> dict[str, list[str]]:
    """Per scene directory, its files (relative paths)."""
    return {
        d.name: sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file())
        for d in sorted(root.glob("scene_*"))
    }


@pytest.mark.slow  # a Ray cluster start and two small datasets: about a minute on 2 cores
def test_ray_local_cluster_gives_the_same_layout(tmp_path):
    pytest.importorskip("ray")
    cfg = DatasetConfig(scenes=2, **TINY)
    res = generate_dataset(cfg, tmp_path / "ray", workers=2, ray_address="local", progress=False)
    assert res["generated"] == 2 and not res["failed"]
    generate_dataset(cfg, tmp_path / "pool", workers=1, progress=False)
    ray_layout, pool_layout = _layout(tmp_path / "ray"), _layout(tmp_path / "pool")
    assert list(ray_layout) == ["scene_000000", "scene_000001"]
    assert ray_layout == pool_layout
    assert {"scene.json", "cloud.npz", "grasps.npz", "labels.npz"} <= set(
        ray_layout["scene_000000"]
    )
    for name in ray_layout:  # the same task: the same labels, wherever it ran
        a, b = read_scene(tmp_path / "ray" / name), read_scene(tmp_path / "pool" / name)
        for k in ("position", "q", "q_seal", "q_dynamics"):
            np.testing.assert_array_equal(a.grasps()[k], b.grasps()[k])
        np.testing.assert_array_equal(a.labels(), b.labels())
    ray_meta = json.loads((tmp_path / "ray" / "dataset.json").read_text())
    assert ray_meta == json.loads((tmp_path / "pool" / "dataset.json").read_text())


def test_stats_on_an_empty_folder_is_a_clear_error(tmp_path):
    with pytest.raises(SimError, match="no annotated scene"):
        dataset_stats(tmp_path)


def test_cup_presets_and_bad_yaml(tmp_path):
    small, big = load_cup("bellows_15mm"), load_cup("bellows_25mm")
    assert (small.radius, small.force_limit, small.rings, small.vertices) == (0.015, 20.0, 15, 64)
    assert (big.radius, big.force_limit) == (0.025, 30.0)
    preset = {k: v for k, v in small.to_dict().items() if k != "name"}
    bad = tmp_path / "cup.yaml"
    bad.write_text(yaml.safe_dump({**preset, "radius": 1.5}))  # centimetres typed as metres
    with pytest.raises(SimError, match="metres"):
        load_cup(bad)
    bad.write_text(yaml.safe_dump({**preset, "radus": 0.01}))
    with pytest.raises(SimError, match="unknown keys"):
        load_cup(bad)
    bad.write_text("radius: 0.01\n")
    with pytest.raises(SimError, match="missing keys"):
        load_cup(bad)


def test_a_dataset_older_than_a_physics_setting_is_not_resumed_under_the_new_one():
    """A record without ``annotate.lift.solver_iterations`` was labelled with PhysX's 10 /
    1 iterations: resuming it with today's 40 / 8 would mix two physics in one dataset."""
    from sim.dataset import DatasetConfig, _record, settings_diff
    from sim.suction.cup import load_cup

    new = _record(DatasetConfig(), load_cup("bellows_15mm"))
    old = json.loads(json.dumps(new))
    assert settings_diff(old, new) == []  # the same settings, through JSON
    del old["annotate"]["lift"]["solver_iterations"]
    diff = settings_diff(old, new)
    assert len(diff) == 1 and diff[0].startswith("annotate.lift.solver_iterations [10, 1]")
    del old["physics"]  # and before the depenetration cap: unbounded
    diff = settings_diff(old, new)
    assert any(d.startswith("physics.max_depenetration_velocity None -> 0.5") for d in diff)
    assert any(d.startswith("physics.slerp_gains [1.0, 1.0] -> [4.0, 2.0]") for d in diff)
    del old["annotate"]["lift"]["press_stiffness"]  # and before the soft press: stiff
    diff = settings_diff(old, new)
    assert any(d.startswith("annotate.lift.press_stiffness None -> 250.0") for d in diff)
