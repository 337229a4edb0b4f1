"""The nudge (deploy.nudge): where no grasp of what the camera sees can be planned, the cup
pushes an object and the loop looks again; nudges are logged but never counted as
attempts."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from deploy.nudge import NudgeConfig, nudge_targets, pushes
from sim.errors import ConfigError

CROP = np.array([[-0.4, -0.4, -0.01], [0.4, 0.4, 0.6]])


def _slab(x0, x1, y0, y1, z0, z1, step=0.004):
    """Points on the top and the sides of a box (what a camera above would see, and more)."""
    xs, ys = np.arange(x0, x1 + 1e-9, step), np.arange(y0, y1 + 1e-9, step)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    top = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z1)], axis=1)
    zs = np.arange(z0, z1 + 1e-9, step)
    side = np.stack([np.full(len(zs), x0), np.full(len(zs), 0.5 * (y0 + y1)), zs], axis=1)
    return np.concatenate([top, side])


def test_a_plate_on_edge_is_pushed_across_its_thin_side_at_half_its_height():
    plate = _slab(-0.05, 0.05, -0.006, 0.006, 0.0, 0.08)
    out = pushes(plate, np.ones(len(plate), int), 1, 0.015, CROP)
    assert out, "a free plate must have pushes"
    first = out[0]
    # across the 12 mm side (along y), not along its 10 cm length
    assert abs(first.direction[1]) == pytest.approx(1.0, abs=1e-9)
    assert first.start[2] == pytest.approx(0.04, abs=0.003)  # half of its 8 cm
    assert first.start[2] == first.end[2]
    # the cup starts clear behind the plate and ends past its centre
    along = (first.start[:2] - [0.0, 0.0]) @ first.direction
    assert along <= -(0.006 + 0.015 + 0.01) + 1e-6
    assert (first.end[:2] @ first.direction) == pytest.approx(0.05, abs=1e-6)
    assert len(out) <= NudgeConfig().tries


def test_a_push_whose_descent_is_blocked_or_leaves_the_workspace_is_not_offered():
    plate = _slab(-0.05, 0.05, -0.006, 0.006, 0.0, 0.08)
    # a tall neighbour right behind the plate's -y side: the cup cannot go down there
    wall = _slab(-0.05, 0.05, -0.05, -0.03, 0.0, 0.10)
    pts = np.concatenate([plate, wall])
    inst = np.r_[np.ones(len(plate), int), np.full(len(wall), 2)]
    out = pushes(pts, inst, 1, 0.015, CROP, NudgeConfig(tries=8))
    dirs = [tuple(np.round(p.direction, 6)) for p in out]
    assert (0.0, 1.0) not in dirs  # starts at -y, where the neighbour stands
    assert (0.0, -1.0) in dirs  # starts at +y: free
    # near the workspace's edge, no stroke may leave it
    shifted = plate + [0.37, 0.0, 0.0]
    for p in pushes(shifted, np.ones(len(plate), int), 1, 0.015, CROP, NudgeConfig(tries=8)):
        for e in (p.start, p.end):
            assert np.all(e[:2] + 0.015 <= CROP[1, :2]) and np.all(e[:2] - 0.015 >= CROP[0, :2])
        assert p.direction[0] <= 0.5  # not further towards +x


def test_the_highest_object_is_nudged_first_and_never_twice():
    low = _slab(0.0, 0.04, 0.0, 0.04, 0.0, 0.02)
    high = _slab(0.10, 0.14, 0.0, 0.04, 0.0, 0.09)
    pts = np.concatenate([low, high])
    inst = np.r_[np.full(len(low), 3), np.full(len(high), 7)]
    assert nudge_targets(pts, inst, {3, 7}, []) == [7, 3]
    centre_high = high[:, :2].mean(axis=0)
    assert nudge_targets(pts, inst, {3, 7}, [np.r_[centre_high, 0.0]]) == [3]


def test_an_object_out_of_reach_is_pushed_toward_the_centre_and_again():
    """A box the arm cannot take where it lies (near the robot) is pushed toward the
    workspace's centre: only directions within the reach cone of it, the most direct
    first, the stroke reach_beyond past its centre; and it may be pushed again while it
    is still out of reach and away from the centre."""
    cfg = NudgeConfig(tries=8)
    box = _slab(-0.23, -0.17, 0.08, 0.12, 0.0, 0.05)  # near the robot, left of centre
    ids = np.ones(len(box), int)
    c = box[:, :2].mean(axis=0)
    to_centre = -c / np.linalg.norm(c)
    out = pushes(box, ids, 1, 0.015, CROP, cfg, toward=np.zeros(2))
    assert out
    cosines = [float(p.direction @ to_centre) for p in out]
    assert min(cosines) >= np.cos(np.radians(cfg.reach_cone_deg)) - 1e-9
    assert cosines[0] == pytest.approx(max(cosines))  # the most direct way first
    assert (out[0].end[:2] - c) @ out[0].direction == pytest.approx(cfg.reach_beyond)
    # without a reason to go to the centre: any way, the narrow side first, 5 cm past
    free = pushes(box, ids, 1, 0.015, CROP, cfg)
    assert min(float(p.direction @ to_centre) for p in free) < 0.0
    assert (free[0].end[:2] - c) @ free[0].direction == pytest.approx(cfg.beyond)
    # near the centre the stroke stops there (but goes at least ``beyond``)
    near = box - [c[0] - 0.07, c[1], 0.0]  # its centre 7 cm from the table's
    p0 = pushes(near, ids, 1, 0.015, CROP, cfg, toward=np.zeros(2))[0]
    assert np.linalg.norm(p0.end[:2]) < 0.02
    # pushed once already: again only while out of reach and away from the centre
    done = [np.r_[c, 0.0]]
    assert nudge_targets(box, ids, {1}, done) == []
    assert nudge_targets(box, ids, {1}, done, reach={1}, centre=np.zeros(2)) == [1]
    at_centre = box - [c[0], c[1], 0.0]
    assert nudge_targets(at_centre, ids, {1}, [np.zeros(3)], reach={1}, centre=np.zeros(2)) == []


def test_plan_failures_of_reach_are_told_from_those_of_the_pile():
    from deploy.nudge import out_of_reach

    assert out_of_reach("pre-grasp unreachable (no IK solution)")
    clash = "pre-grasp: each arm solution found collides"
    assert out_of_reach(f"{clash} (elbow_flex_link would hit the bin's wall)")
    assert out_of_reach(f"{clash} (wrist_flex_link would hit the table)")
    assert not out_of_reach(f"{clash} (forearm_roll_link would hit the scene)")
    assert out_of_reach("straight lift unreachable")
    assert out_of_reach(
        "transit: forearm_roll_link would hit the robot's torso_lift_link (self-collision)"
    )
    assert not out_of_reach("transit: wrist_roll_link would hit the scene")
    assert not out_of_reach("transit: gripper_link would hit the table")


def test_bad_nudge_settings_are_refused():
    with pytest.raises(ConfigError, match="--nudges"):
        NudgeConfig(in_a_row=-1)
    with pytest.raises(ConfigError, match="height"):
        NudgeConfig(height=0.0)
    with pytest.raises(ConfigError, match="reach_beyond"):
        NudgeConfig(reach_beyond=0.01)


def test_a_push_is_planned_straight_along_the_table(twin):
    from deploy.planning.planner import CollisionScene, PickPlan, Planner

    planner = Planner(twin.kinematics, twin.limits, workspace=twin.workspace)
    start, end = np.array([0.05, -0.06, 0.03]), np.array([0.05, 0.06, 0.03])
    plan = planner.plan_push(
        twin.joint_positions(), twin.home, start, end, CollisionScene(np.zeros((0, 3))), None
    )
    assert isinstance(plan, PickPlan), plan
    assert list(plan.segments) == ["transit", "approach", "push", "lift", "home"]
    tips = twin.kinematics.fk(plan.segments["push"].positions)
    assert np.allclose(tips[0, :3, 3], start, atol=0.002)
    assert np.allclose(tips[-1, :3, 3], end, atol=0.002)
    assert np.abs(tips[:, 2, 3] - 0.03).max() < planner.cfg.line_tol + 1e-3  # level
    assert np.abs(tips[:, 0, 3] - 0.05).max() < planner.cfg.line_tol + 1e-3  # on the line
    assert np.all(tips[:, :3, 0] @ [0.0, 0.0, -1.0] > 0.99)  # the approach axis points down


def test_a_plate_on_edge_is_toppled_then_picked_and_the_nudge_is_logged_apart(tmp_path):
    """The run-end rule with the recovery: the twin's plate standing on its 14 mm edge has no
    sealable spot a 15 mm cup can see, so the observation gives no grasp. Instead of ending
    the run, the loop pushes it over (real contact physics), looks again and picks it flat.
    The log holds the nudge and the pick; the report counts one attempt, one nudge."""
    from deploy.log.replay import replay_log
    from deploy.log.report import format_report, trial_report
    from deploy.log.trial_log import TrialLogger
    from deploy.pick import PickConfig, pick_all
    from deploy.robot.twin import CalibrationError, SimFetch, TwinConfig

    tw = SimFetch(TwinConfig(num_objects=0, depth_model="ideal", calibration=CalibrationError()))
    try:
        plate = trimesh.creation.box((0.10, 0.014, 0.08))
        plate.apply_translation([0.05, 0.0, 0.04])
        (pid,) = tw.add_parts([("plate", plate, True)])
        # without nudges the run ends at once: nothing to grasp
        res0 = pick_all(
            tw, tw.cup, PickConfig(max_attempts=3, nudge=NudgeConfig(in_a_row=0)), oracle=tw
        )
        assert not res0.attempts and res0.stopped == "no grasp" and res0.remaining == [pid]
        res = pick_all(tw, tw.cup, PickConfig(max_attempts=3), oracle=tw)
        assert len(res.nudges) == 1, res.stopped
        n = res.nudges[0]
        assert n.details["action"] == "nudge" and n.details["stuck"] == "no grasp"
        assert n.object_id == pid and n.success and n.chosen == -1
        assert res.cleared and len(res.attempts) == 1 and res.attempts[0].success
        assert (n.index, res.attempts[0].index) == (0, 1)
        log = tmp_path / "run.mcap"
        with TrialLogger(log, {"level": "1", "num_objects": 1, "policy": "analytic"}) as lg:
            for rec in sorted(res.nudges + res.attempts, key=lambda r: r.index):
                lg.write(rec)
    finally:
        tw.close()
    rep = trial_report(log)
    row = rep["all"]
    assert (row["attempts"], row["successes"], row["nudges"]) == (1, 1, 1)
    assert row["success_rate"] == 1.0 and row["objects_grasped"] == 1
    assert "| Nudges |" in format_report(rep).splitlines()[0]
    rep = replay_log(log)
    assert [r.get("action") for r in rep["rows"]] == ["nudge", None]
    assert (rep["attempts"], rep["nudges"]) == (1, 1)


def test_a_cone_out_of_the_arms_reach_is_pushed_toward_the_centre_then_picked():
    """The cone of the twin's level-1 scene 1001, lying 0.49 m from the robot's base where
    its grasps' straight lifts are out of reach, alone on the table: the loop pushes it
    toward the workspace's centre, 10 cm past its own (a push for the pile went 5 cm, and
    that left it out of reach in the scene), then picks it."""
    from deploy.nudge import out_of_reach
    from deploy.pick import PickConfig, pick_all
    from deploy.robot.twin import CalibrationError, SimFetch, TwinConfig
    from sim.transforms import pose_to_matrix

    tw = SimFetch(TwinConfig(num_objects=0, depth_model="ideal", calibration=CalibrationError()))
    try:
        cone = trimesh.creation.cone(radius=0.0379, height=0.0832, sections=48)
        cone.apply_translation(-cone.bounds.mean(axis=0))
        q = np.array([0.4729, -0.376, 0.7501, -0.2689])  # as it lay in that scene
        cone.apply_transform(
            pose_to_matrix(q / np.linalg.norm(q), np.array([-0.0894, 0.1041, 0.0175]))
        )
        (cid,) = tw.add_parts([("cone", cone, True)])
        res = pick_all(tw, tw.cup, PickConfig(max_attempts=2), oracle=tw)
        assert res.nudges, res.stopped
        push = res.nudges[0].details["push"]
        # out of reach as the planner says it (an IK target unreachable or, since the
        # phase-synchronised planning of 2026-12-25, the transit folding the arm into the
        # torso on the way there)
        assert push["out_of_reach"] and out_of_reach(res.nudges[0].details["stuck"]), res.nudges[
            0
        ].details
        d, c = np.array(push["direction"]), np.array(push["centre"][:2])
        assert d @ (-c / np.linalg.norm(c)) > np.cos(np.radians(NudgeConfig().reach_cone_deg))
        assert (np.array(push["end"][:2]) - c) @ d == pytest.approx(NudgeConfig().reach_beyond)
        assert res.cleared and res.attempts[-1].success and res.attempts[-1].object_id == cid
    finally:
        tw.close()


def test_the_support_is_nobodys_instance():
    """Fragments of a bin's wall or floor the segmenter leaves are not objects: in the bins
    wall fragments took failed attempts and nudges, and floor fragments merged into an
    object drew grasps onto the bare floor ("no seal"). An object leaning on the wall, one
    with a floor fragment merged into it, and a dish's inside bottom 6 mm above the floor
    stay targets; pixels without depth go with their instance."""
    from deploy.pick import off_support
    from deploy.robot.workspace import Workspace, WorkspaceError

    rng = np.random.default_rng(0)
    ws = Workspace(bin=(0.0, 0.0, 0.40, 0.40, 0.12, 0.01))
    floor = 0.01  # the bin's floor top: as thick as its walls
    wall = _slab(-0.205, -0.201, 0.05, 0.15, floor, 0.11, step=0.003)  # the near wall's face
    box = _slab(-0.19, -0.13, 0.05, 0.11, floor, 0.05)  # a box against that wall
    free = _slab(0.0, 0.05, 0.0, 0.05, floor, 0.04)
    patch = _slab(0.06, 0.12, -0.1, -0.06, floor, floor)  # a bare patch of floor
    patch[:, 2] += rng.normal(0.0, 0.0005, len(patch))  # the twin's floor noise
    merged = _slab(0.13, 0.17, -0.1, -0.06, floor, 0.05)  # a box the patch merged into
    dish = _slab(-0.1, -0.05, -0.1, -0.05, floor + 0.006, floor + 0.006)
    parts = [wall, box, free, patch, merged, patch, dish]
    pts = np.concatenate(parts)
    ids = np.concatenate(
        [np.full(len(q), i) for q, i in zip(parts, [1, 2, 3, 4, 5, 5, 6], strict=True)]
    )
    valid = np.ones(len(pts), bool)
    nw = len(wall)
    valid[:5] = valid[nw : nw + 5] = False  # five pixels of the wall and the box: no depth
    labels = off_support(ids[None], pts, valid, ws)[0]
    kept = set(np.unique(labels[valid])) - {0}
    assert kept == {2, 3, 5, 6}
    assert (labels[:5] == 0).all() and (labels[nw : nw + 5] == 2).all()  # as their instance
    n = len(wall) + len(box) + len(free) + len(patch)
    merged_labels = labels[n : n + len(merged) + len(patch)]
    assert (merged_labels[: len(merged)] == 5).mean() > 0.8  # the box's own points
    assert (merged_labels[len(merged) :] == 0).all()  # the floor merged into it
    # a bare patch of the table is the table; the same points 1 cm up are an object
    table = Workspace()
    on_table = patch - [0, 0, floor]
    seen = np.ones(len(patch), bool)
    assert (off_support(np.full((1, len(patch)), 7), on_table, seen, table) == 0).all()
    assert (off_support(np.full((1, len(patch)), 7), patch, seen, table) == 7).all()
    with pytest.raises(WorkspaceError, match="support_band"):
        Workspace(support_band=0.0)
    assert np.allclose(ws.inside[:, :2], [[-0.2, -0.2], [0.2, 0.2]])
    with pytest.raises(WorkspaceError, match="bin"):
        Workspace(bin=(0.0, 0.0, 0.4))
    with pytest.raises(WorkspaceError, match="bin"):
        Workspace.from_dict({"bin": [0, 0, 0.4, 0.4, 0.12]})
    assert Workspace.from_dict({"bin": []}).bin == ()
