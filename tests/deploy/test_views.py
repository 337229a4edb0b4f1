"""More than one head view (issue 17): views fused in the table frame land a known box
where it is, instances match across views, and a run does not end while another view
still shows a target."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh

from deploy.pick import PickConfig, extra_looks, pick_all, take_look
from deploy.planning.planner import make_planner
from deploy.views import InstanceFusion, ViewConfig, merge_ranked, relabel
from policy.segmentation import SegmenterConfig, get_segmenter
from sim.grasp import Grasps, frame_from_approach

#: the box on the table: centre x, y (m), yaw (rad), size (m)
BOX_XY, BOX_YAW, BOX_SIZE = (0.05, 0.08), 0.3, (0.08, 0.06, 0.04)


def _box_mesh():
    m = trimesh.creation.box(BOX_SIZE)
    T = trimesh.transformations.rotation_matrix(BOX_YAW, [0, 0, 1])
    T[:3, 3] = [*BOX_XY, BOX_SIZE[2] / 2]
    m.apply_transform(T)
    return m


def _twin(cls=None, **kw):
    from deploy.robot.twin import CalibrationError, SimFetch, TwinConfig

    warnings.filterwarnings("ignore")
    cfg = TwinConfig(num_objects=0, depth_model="carmine", calibration=CalibrationError(), **kw)
    t = (cls or SimFetch)(cfg)
    (t.box_id,) = t.add_parts([("box", _box_mesh(), True)])
    return t


@pytest.fixture(scope="module")
def box_twin():
    t = _twin()
    yield t
    t.close()


def test_the_head_turns_within_its_range_and_refuses_beyond(box_twin):
    q0 = box_twin.head_positions()
    res = box_twin.point_head(q0 + [0.3, 0.05])
    assert res.completed and np.allclose(box_twin.head_positions(), q0 + [0.3, 0.05], atol=0.01)
    # measured on the way: the pan moved monotonically from the start to the target
    pan = res.executed.positions[:, 0]
    assert pan[0] < q0[0] + 0.05 and np.all(np.diff(pan) > -1e-3)
    refused = box_twin.point_head(q0 + [3.0, 0.0])
    assert not refused.completed and "range" in refused.reason
    assert np.allclose(box_twin.head_positions(), q0 + [0.3, 0.05], atol=0.01)  # unmoved
    assert box_twin.point_head(q0).completed


def test_views_fused_in_the_table_frame_land_the_box_within_the_calibration_error(box_twin):
    """Each frame is placed with its own (believed) camera pose: placed with the first
    frame's pose instead, a view panned 0.35 rad lands the box ~0.3 m off."""
    t = box_twin
    planner = make_planner(t.workspace, t.cup)
    views = ViewConfig(mode="always")
    fusion = InstanceFusion(views.match_radius, views.min_overlap)
    seg = get_segmenter(SegmenterConfig("geometric"))
    timings: dict = {}

    def take():
        return take_look(t, planner, seg, t.workspace.crop, "all objects", fusion, views, timings)

    first = take()
    looks = [first, *extra_looks(t, take, views, timings)]
    assert len(looks) == 3
    heads = np.array([lk.head for lk in looks])
    assert np.ptp(heads[:, 0]) > 0.6  # three different pans
    assert np.allclose(t.head_positions(), first.head, atol=0.01)  # back where it was
    # one box, one fused id, in every view
    ids = [set(np.unique(lk.inst[lk.inst > 0]).tolist()) for lk in looks]
    assert all(len(i) == 1 for i in ids) and ids[0] == ids[1] == ids[2]
    # every view's top face where the box is: the calibration error (4 mm, 0.3 deg at
    # ~1.1 m: <= 10 mm) plus the sensor's noise
    tops = []
    for lk in looks:
        p = lk.pobs.points[lk.inst > 0]
        top = p[p[:, 2] > BOX_SIZE[2] - 0.01]
        assert len(top) > 200
        tops.append(top)
        assert abs(np.median(top[:, 2]) - BOX_SIZE[2]) < 0.008
        assert np.linalg.norm(np.median(top[:, :2], axis=0) - BOX_XY) < 0.012
    # the views agree with each other more closely than with a mis-placed frame
    c = np.array([np.median(p, axis=0) for p in tops])
    assert np.max(np.linalg.norm(c - c[0], axis=1)) < 0.012
    # placed with the first frame's camera pose, the panned frame's box is far off
    from sim.cloud import backproject

    lk = looks[1]
    pts, valid = backproject(lk.obs.depth, lk.obs.K, first.obs.cam_to_world)
    wrong = pts[valid & (lk.labels.reshape(-1) > 0)]
    assert np.linalg.norm(np.median(wrong[:, :2], axis=0) - BOX_XY) > 0.1


def test_instances_match_across_views_by_their_points():
    rng = np.random.default_rng(0)
    a = rng.uniform([0, 0, 0], [0.1, 0.1, 0.05], (400, 3))
    b = rng.uniform([0.2, 0, 0], [0.3, 0.1, 0.05], (400, 3))
    f = InstanceFusion(match_radius=0.008, min_overlap=0.3)
    assert f.add({1: a, 2: b}) == {1: 1, 2: 2}
    # the next view: a seen 4 mm off (calibration), split in two by its segmenter; b
    # unseen; a new object c
    c = rng.uniform([0, 0.3, 0], [0.1, 0.4, 0.05], (300, 3))
    shifted = a + [0.004, 0.0, 0.0]
    m = f.add({5: shifted[:200], 6: shifted[200:], 7: c})
    assert m[5] == m[6] == 1 and m[7] == 3
    # an instance only grazing a fused one (10 % of its points) is a new object
    d = np.concatenate([a[:30], rng.uniform([0.5, 0.5, 0], [0.6, 0.6, 0.05], (270, 3))])
    assert f.add({1: d})[1] == 4
    lab = np.array([[0, 5], [6, 7]])
    assert relabel(lab, m).tolist() == [[0, 1], [1, 3]]


def test_candidates_of_all_views_rank_best_of_each_object_first():
    def g(ids):
        n = len(ids)
        return Grasps(ids, np.zeros((n, 3)), frame_from_approach(np.tile([0, 0, -1.0], (n, 1))))

    parts = [(g([1, 1, 2]), np.array([0.9, 0.8, 0.5])), (g([2, 3, 1]), np.array([0.7, 0.6, 0.95]))]
    grasps, scores, view = merge_ranked(parts)
    # best of each object (1: 0.95, 2: 0.7, 3: 0.6) by score, then the rest by score
    assert scores.tolist() == [0.95, 0.7, 0.6, 0.9, 0.8, 0.5]
    assert grasps.object_id.tolist() == [1, 2, 3, 1, 1, 2]
    assert view.tolist() == [1, 1, 1, 0, 0, 0]


def test_bad_view_settings_are_refused():
    from sim.errors import ConfigError

    for kw in (dict(mode="many"), dict(offsets=((2.0, 0.0),)), dict(match_radius=0.0)):
        with pytest.raises(ConfigError):
            ViewConfig(**kw)


def test_a_run_ends_only_when_no_view_shows_a_target(tmp_path):
    """The first view is blind to the box (its pixels read no return, as behind the arm
    or in a glare); with one view the run is refused (nothing seen), with the fallback
    views the box is found and picked, and the run ends once no view shows it."""
    from deploy.robot.twin import SimFetch

    class BlindAtFirst(SimFetch):
        def observe(self):
            obs = super().observe()
            if np.allclose(self.head_positions(), self.first_head, atol=0.02):
                obs.depth = np.where(obs.seg == self.box_id, 0, obs.depth).astype(obs.depth.dtype)
            return obs

    from deploy.log.replay import replay_log
    from deploy.log.trial_log import TrialLogger, read_trials
    from deploy.pick import NoMatchError, RunConfig

    for mode in ("single", "fallback"):
        t = _twin(BlindAtFirst)
        t.first_head = t.head_positions()
        cfg = PickConfig(max_attempts=2, views=ViewConfig(mode=mode))
        if mode == "single":  # it sees nothing at all: refused, nothing moves
            with pytest.raises(NoMatchError, match="sees 0 object"):
                pick_all(t, t.cup, cfg, oracle=t)
        else:
            log = tmp_path / "views.mcap"
            run = RunConfig("sim", "test", cfg, SegmenterConfig("geometric"), "bellows_15mm", t.cfg)
            meta = dict(run=run.to_dict(), sensing=dict(depth_model="carmine"))
            meta.update(workspace=t.workspace.to_dict(), cup=t.cup.to_dict())
            with TrialLogger(log, meta) as logger:
                res = pick_all(t, t.cup, cfg, on_attempt=logger.write, oracle=t)
            assert res.attempts and res.attempts[0].object_id == t.box_id
            assert len(res.attempts[0].details["views"]) == 3
            assert res.cleared and res.successes == 1
            # every view is in the log, and replay ranks the same from them
            rec = read_trials(log).attempts[0]
            assert len(rec.views) == 2
            for got, want in zip(rec.views, res.attempts[0].views, strict=True):
                assert np.array_equal(got.instances, want.instances)
                assert np.allclose(got.observation.cam_to_world, want.observation.cam_to_world)
                assert np.allclose(got.observation.depth, want.observation.depth, atol=1e-3)
            row = replay_log(log)["rows"][0]
            assert row["views"] == 3 and row["same_ranking"], row
        t.close()


def test_the_arm_steps_aside_to_see_what_its_projector_shadow_hides():
    """A box at the table's near right corner: in the first view it lies in the projector
    shadow of the arm at rest (no depth on it), the other two views do not see it. Without
    the aside look the run finds nothing; with it (the default) the arm moves to the
    workspace's ``aside`` pose, the views from there find the box, the loop picks it, and
    the arm is back at rest for the next attempt."""
    from deploy.pick import NoMatchError
    from deploy.robot.twin import CalibrationError, SimFetch, TwinConfig

    def twin():
        cfg = TwinConfig(num_objects=0, depth_model="carmine", calibration=CalibrationError())
        t = SimFetch(cfg)
        box = trimesh.creation.box((0.05, 0.05, 0.04))
        box.apply_translation([-0.13, -0.24, 0.02])
        (t.box_id,) = t.add_parts([("box", box, True)])
        return t

    t = twin()
    try:
        obs = t.observe()
        box = obs.seg == t.box_id
        assert box.sum() > 1000 and not (obs.depth[box] > 0).any()  # seen, but in shadow
        assert t.workspace.aside
        cfg = PickConfig(max_attempts=2, views=ViewConfig(aside=False))
        with pytest.raises(NoMatchError, match="sees 0 object"):
            pick_all(t, t.cup, cfg, oracle=t)
    finally:
        t.close()
    t = twin()
    try:
        res = pick_all(t, t.cup, PickConfig(max_attempts=2), oracle=t)
        assert res.attempts and res.attempts[0].object_id == t.box_id
        assert res.successes == 1 and res.cleared
        assert len(res.attempts[0].details["views"]) == 6  # three from rest, three aside
        assert np.abs(t.joint_positions() - np.array(t.workspace.home)).max() < 0.05
    finally:
        t.close()
