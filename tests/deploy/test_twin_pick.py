"""The twin and the pick loop: next-best on unreachable grasps, limits before motion, stop,
a seal broken mid-lift, and `deploy pick-all` -> MCAP -> `deploy report` end to end."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
import sapien
import trimesh
from typer.testing import CliRunner

from deploy.cli import app
from deploy.log.trial_log import read_trials
from deploy.pick import PickConfig, pick_all, plan_first
from deploy.planning.planner import CollisionScene, PickPlan, PlanFailure, Planner
from sim.errors import ConfigError
from sim.grasp import Grasps, frame_from_approach

runner = CliRunner()


def test_unreachable_grasp_is_refused_and_the_next_best_is_planned(twin):
    planner = Planner(twin.kinematics, twin.limits)
    top = frame_from_approach(np.array([[0.0, 0.0, -1.0]] * 2))
    oid = next(iter(twin.objects))
    p_obj = twin.object_positions()[oid]
    g = Grasps([oid, oid], [[1.6, 0.0, 0.05], [p_obj[0], p_obj[1], 0.04]], top)
    plan, i, why = plan_first(
        planner,
        twin.joint_positions(),
        twin.home,
        g,
        CollisionScene(np.zeros((0, 3))),
        np.array(twin.cfg.drop_xyz),
        5,
    )
    assert i == 1 and plan is not None
    assert "unreachable" in why[0]
    assert set(plan.segments) == {"transit", "approach", "retreat", "lift", "place", "home"}
    # every segment is within the limits and starts where the previous one ended
    segs = list(plan.segments.values())
    for a, b in zip(segs[:-1], segs[1:], strict=True):
        assert np.allclose(a.positions[-1], b.positions[0], atol=1e-6)
    tip = twin.kinematics.fk(plan.key_q["contact"])
    assert np.linalg.norm(tip[:3, 3] - (g.position[1] + 0.004 * np.array([0, 0, -1]))) < 2e-3


def test_limit_breaking_trajectory_is_refused_before_anything_moves(twin):
    from deploy.types import JointTrajectory

    q0 = twin.joint_positions()
    t = np.linspace(0, 0.5, 31)
    q = q0 + np.outer(t / 0.5, [0, 2.0, 0, 0, 0, 0, 0, 0])  # 4 rad/s on the shoulder pan
    v = np.gradient(q, t, axis=0)
    res = twin.execute(JointTrajectory(twin.joint_names, t, q, v, np.zeros_like(q)))
    assert not res.completed and "velocity" in res.reason and len(res.executed) == 0
    assert np.allclose(twin.joint_positions(), q0, atol=1e-3)


def test_stop_halts_the_twin_at_once(twin):
    planner = Planner(twin.kinematics, twin.limits)
    q0 = twin.joint_positions()
    goal = q0.copy()
    goal[1] += 1.0  # shoulder pan, away from its lower limit
    traj = planner.segment(q0, goal)
    t_stop = twin.sim_time + 0.4 * traj.duration

    def monitor(robot):  # e.g. a safety monitor on another thread or in the loop
        if robot.sim_time >= t_stop:
            robot.stop()

    twin.step_callbacks.append(monitor)
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("r", twin.execute(traj)))
    th.start()
    th.join(timeout=60)
    twin.step_callbacks.remove(monitor)
    r = out["r"]
    assert not r.completed and r.reason == "stopped"
    assert r.executed.duration < 0.5 * traj.duration
    held = twin.joint_positions()
    twin.wait(0.5)
    assert np.abs(twin.joint_positions() - held).max() < 0.02  # it holds where it stopped
    back = planner.segment(twin.joint_positions(), twin.home)
    assert twin.execute(back).completed


def test_seal_broken_mid_lift_is_detected_and_logged(tmp_path):
    from deploy.log.trial_log import TrialLogger
    from deploy.robot.twin import SimFetch, TwinConfig

    robot = SimFetch(TwinConfig(seed=1, num_objects=3, level="1"))
    for o in robot.objects.values():  # far beyond what 20 N lift: every seal must break
        body = o.entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        body.set_mass(6.0)
    log_path = tmp_path / "heavy.mcap"
    with TrialLogger(
        log_path, dict(level="1", num_objects=len(robot.objects), policy="analytic")
    ) as lg:
        # without slip detection: the seal breaks and the object falls back
        cfg = PickConfig(max_attempts=3, give_up_after=1, slip_strain=None)
        verdicts = []  # the twin's word on each attempt's seal, read as it is logged

        def on_attempt(rec):
            lg.write(rec)
            verdicts.append((rec.reason, rec.object_id, robot.seal_verdict()))

        res = pick_all(robot, robot.cup, cfg, on_attempt=on_attempt, oracle=robot)
    assert res.attempts and not any(a.success for a in res.attempts)
    broke = [(o, v) for r, o, v in verdicts if r == "seal broke during the lift"]
    assert broke and all(v.startswith(f"object {o}: sealed, then the seal broke") for o, v in broke)
    # give_up_after=1: an object that failed once is left, never tried again
    ids = [a.object_id for a in res.attempts]
    assert len(set(ids)) == len(ids) and set(res.given_up) == set(ids)
    # the run-end rule: every object left has its logged reason
    assert set(res.left) == set(res.remaining) and set(ids) <= set(res.left)
    assert all(res.left[o] == "given up after 1 failed attempts" for o in ids), res.left
    sealed_then_broke = [
        a for a in res.attempts if a.reason in ("seal broke during the lift", "object did not rise")
    ]
    assert sealed_then_broke, [a.reason for a in res.attempts]
    a = sealed_then_broke[0]
    # what the seal carried (the twin's truth) and how far it strained, in the record
    assert a.details["truth"]["mass"] == pytest.approx(6.0)
    assert 0 <= a.details["truth"]["lever"] < 0.1
    assert a.details["lift"]["peak_strain"] > 0.95
    # level-1 objects lie apart on the table: no spot is down in a pile
    assert all(x.details["pile"] == {"buried": False} for x in res.attempts if x.chosen >= 0)
    # every object left is checked on its exact mesh: level-1 solids lying free seal
    assert set(res.left_sealable) == set(res.remaining)
    assert all(n > 0 for n in res.left_sealable.values()), res.left_sealable
    assert set(res.left_seen) <= set(res.remaining)
    flags = [e.sealed for e in a.vacuum]
    assert True in flags and flags.index(True) < len(flags) - 1 and not flags[-1]
    back = read_trials(log_path)
    assert back.intact and [x.reason for x in back.attempts] == [x.reason for x in res.attempts]


@pytest.mark.parametrize("substeps", [1, 2])
def test_a_slipping_seal_sets_the_object_down(substeps):
    """The same heavy objects with slip detection (the default): the lift stops once the
    seal's strain passes 0.95, the object goes back down and is let go where it was, and
    the vacuum is switched off with the seal still on (it never broke). With two physics
    steps per control step the seal is judged after each of them, and the monitor still
    catches it in time."""
    from deploy.robot.twin import SimFetch, TwinConfig

    robot = SimFetch(TwinConfig(seed=1, num_objects=3, level="1", substeps=substeps))
    for o in robot.objects.values():
        body = o.entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        body.set_mass(6.0)
    z0 = {oid: robot.object_z(oid) for oid in robot.objects}
    res = pick_all(robot, robot.cup, PickConfig(max_attempts=2, give_up_after=1), oracle=robot)
    set_down = [a for a in res.attempts if a.reason == "seal slipping: set down"]
    assert set_down, [a.reason for a in res.attempts]
    for a in set_down:
        assert abs(robot.object_z(a.object_id) - z0[a.object_id]) < 0.01
        # sealed, and the next event is the vacuum switched off: let go, never broken
        ev = [(e.on, e.sealed) for e in a.vacuum]
        k = ev.index((True, True))
        assert ev[k + 1][0] is False, ev


def test_a_lift_held_back_on_the_way_up_sets_the_object_down():
    """A sealed lift the controller stops part way (the arm struck something: here the
    twin's lift cut short and reported as a path-tolerance stop) is not carried on to
    the box from where it stopped (that move starts at the lift's top and was refused
    there, the object let go mid-air): the object goes back down to where it was
    grasped, is let go there, and the cup backs out the way it came."""
    from dataclasses import replace

    from deploy.robot.twin import SimFetch, TwinConfig

    robot = SimFetch(TwinConfig(seed=2, num_objects=3, level="1"))
    z0 = {oid: robot.object_z(oid) for oid in robot.objects}
    motions = [0]
    execute = robot.execute

    def struck_on_the_lift(traj, until=None):
        motions[0] += 1
        if motions[0] != 4:  # transit, approach, retreat, then the lift
            return execute(traj, until)
        steps = [0]

        def after_a_while():
            steps[0] += 1
            return steps[0] > 20 or (until is not None and until())

        ex = execute(traj, after_a_while)
        return replace(ex, reason="path tolerance violated: struck in the test")

    robot.execute = struck_on_the_lift
    res = pick_all(robot, robot.cup, PickConfig(max_attempts=1), oracle=robot)
    (a,) = res.attempts
    assert a.reason == "lift: path tolerance violated: struck in the test; set down", a.reason
    assert robot.object_z(a.object_id) - z0[a.object_id] < 0.01  # back where it lay
    assert robot.joint is None and not robot.vacuum_sealed()
    ev = [(e.on, e.sealed) for e in a.vacuum]
    k = ev.index((True, True))
    assert ev[k + 1][0] is False, ev  # let go with the seal still on: never dropped
    # backed out along the approach and the transit: the arm where the attempt began
    rest = np.array(robot.workspace.home)
    assert np.abs(robot.joint_positions() - rest).max() < 0.05


def test_substeps_integrate_the_same_scene_more_finely():
    """``TwinConfig.substeps``: the same clutter (made at the control step), PhysX stepped
    at timestep / substeps, the clock and the monitors still per control step."""
    from deploy.robot.twin import SimFetch, TwinConfig

    with pytest.raises(ConfigError, match="substeps 0"):
        SimFetch(TwinConfig(seed=1, num_objects=3, level="1", substeps=0))
    one = SimFetch(TwinConfig(seed=1, num_objects=3, level="1", depth_model="ideal"))
    two = SimFetch(TwinConfig(seed=1, num_objects=3, level="1", depth_model="ideal", substeps=2))
    try:
        assert two.sapien_scene.get_timestep() == pytest.approx(two.cfg.timestep / 2)
        assert one.sapien_scene.get_timestep() == pytest.approx(one.cfg.timestep)
        p1, p2 = one.object_positions(), two.object_positions()
        assert p1.keys() == p2.keys()
        assert max(float(np.linalg.norm(p1[o] - p2[o])) for o in p1) < 1e-3
        t0, seen = two.sim_time, []
        two.step_callbacks.append(lambda tw: seen.append(tw.sim_time))
        two._step()
        assert two.sim_time - t0 == pytest.approx(two.cfg.timestep) and len(seen) == 1
    finally:
        one.close()
        two.close()


def test_pick_all_clears_a_small_scene_logs_mcap_and_reports(tmp_path):
    log_path = tmp_path / "run.mcap"
    res = runner.invoke(
        app, ["pick-all", "--scene", "1", "--num-objects", "3", "--log", str(log_path), "--json"]
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["cleared"] and out["objects_picked"] == out["scene"]["objects"] >= 2
    assert out["successes"] >= out["scene"]["objects"]
    tf = read_trials(log_path)
    assert tf.intact and len(tf.attempts) == out["attempts"]
    for topic in (
        "/head_camera/rgb/image_raw",
        "/head_camera/depth/image_raw",
        "/head_camera/rgb/camera_info",
        "/cloud",
        "/grasp/candidates",
        "/grasp/chosen",
        "/plan/trajectory",
        "/executed/trajectory",
        "/vacuum/state",
        "/tf",
        "/attempt/outcome",
    ):
        assert topic in tf.topics, topic
    assert tf.metadata["policy"] == "analytic" and tf.metadata["cup"]["radius"] == 0.015
    # the masks came from the geometric segmenter (the default), logged as mono16 ids
    assert (
        tf.metadata["run"]["segmenter"]["name"] == "geometric" and out["segmenter"] == "geometric"
    )
    assert "/head_camera/instances/image_raw" in tf.topics
    a = tf.attempts[0]
    assert a.segmenter == "geometric" and a.instances.shape == a.observation.depth.shape
    assert set(np.unique(a.candidate_objects)) <= set(np.unique(a.instances)) - {0}
    # each success is credited to a true object, each object once: nothing picked twice
    picked = [x.object_id for x in tf.attempts if x.success]
    assert len(set(picked)) == len(picked) and min(picked) >= 1
    assert a.planned is not None and a.executed is not None and len(a.executed) > 10
    # the executed trajectory follows the plan: same end state within a few mrad
    assert np.abs(a.executed.positions[-1] - a.planned.positions[-1]).max() < 0.05
    rep = runner.invoke(app, ["report", str(log_path), "--out", str(tmp_path / "rep")])
    assert rep.exit_code == 0, rep.output
    # the "all" row carries the run's own numbers (every attempt counted)
    rate = f"{100 * out['successes'] / out['attempts']:.2f}%"
    failed = out["attempts"] - out["successes"]
    assert rep.stdout.startswith("| Level |")
    assert f"| all | {out['attempts']} | {failed} | {rate} |" in rep.stdout, rep.stdout
    assert (tmp_path / "rep" / "report.csv").is_file()
    rp = runner.invoke(app, ["replay", str(log_path), "--json", "--execute"])
    assert rp.exit_code == 0, rp.output
    r = json.loads(rp.stdout)
    assert r["same_ranking"] == r["attempts"]
    # the logged plans, executed on a twin rebuilt from the metadata, pick as they did
    assert [x["replayed_success"] for x in r["rows"]] == [x["logged_success"] for x in r["rows"]]


def test_failed_spots_are_not_tried_again():
    from deploy.pick import order_for_picking

    rot = np.tile(np.eye(3), (4, 1, 1))
    g = Grasps([1, 1, 2, 2], [[0, 0, 0], [0.05, 0, 0], [0.2, 0, 0], [0.3, 0, 0]], rot)
    s = np.array([0.9, 0.8, 0.7, 0.6])
    g2, s2 = order_for_picking(g, s, [(1, np.array([0.001, 0, 0]))], radius=0.015)
    # the failed spot on object 1 is gone; object 1 failed once: behind object 2
    assert list(s2) == [0.7, 0.6, 0.8]
    g3, s3 = order_for_picking(g, s, [(2, np.array([0.9, 0, 0]))], radius=0.015)
    assert list(g3.object_id) == [1, 1, 2, 2] and list(s3) == [0.9, 0.8, 0.7, 0.6]
    # fewest failures first, then free before loaded, ranking kept within a group
    fails = [(1, np.array([0.9, 0, 0]))] * 2 + [(2, np.array([0.9, 0, 0]))]
    assert list(order_for_picking(g, s, fails, radius=0.015)[0].object_id) == [2, 2, 1, 1]
    g5, s5 = order_for_picking(g, s, [], load={1: 50, 2: 0}, radius=0.015)
    assert list(g5.object_id) == [2, 2, 1, 1] and list(s5) == [0.7, 0.6, 0.9, 0.8]
    ordered = order_for_picking(g, s, [], load={1: 3, 2: 0}, radius=0.015)[0]
    assert list(ordered.object_id) == [1, 1, 2, 2]


def test_grasps_down_in_the_pile_are_tried_after_those_on_top():
    from deploy.pick import PickConfig, buried, order_for_picking
    from sim.errors import ConfigError

    # a low slab (object 1, top at 2 cm) beside a tall block (object 2, top at 10 cm, its
    # side 5 cm from the slab's first spot) and far from it a lone cube (object 3, 3 cm)
    rng = np.random.default_rng(0)
    slab = np.c_[rng.uniform(-0.06, 0.0, (400, 2)), np.full(400, 0.02)]
    tall = np.c_[
        rng.uniform(0.05, 0.09, (400, 1)),
        rng.uniform(-0.03, 0.03, (400, 1)),
        rng.uniform(0.0, 0.10, (400, 1)),
    ]
    cube = np.c_[rng.uniform(0.5, 0.53, (200, 2)), np.full(200, 0.03)]
    pts = np.concatenate([slab, tall, cube])
    inst = np.repeat([1, 2, 3], [400, 400, 200])
    rot = np.tile(np.eye(3), (4, 1, 1))
    g = Grasps(
        [1, 1, 2, 3],
        [[0.0, 0.0, 0.02], [-0.06, -0.06, 0.02], [0.07, 0.0, 0.10], [0.51, 0.51, 0.03]],
        rot,
    )
    deep = buried(g, pts, inst, radius=0.08, depth=0.05)
    # the slab's spot 5 cm from the block is down (8 cm below its top); the slab's far
    # corner (11 cm from the block) is not, nor the block's own top (its own points do
    # not count) nor the lone cube
    assert list(deep) == [True, False, False, False]
    assert list(buried(g, pts, inst, radius=0.08, depth=0.09)) == [False] * 4
    assert (
        list(buried(g, pts, np.where(inst == 2, 0, inst), radius=0.08, depth=0.05)) == [False] * 4
    )  # unlabelled points (the table, the bin) are not neighbours
    s = np.array([0.9, 0.8, 0.7, 0.6])
    _, s_order = order_for_picking(g, s, [], radius=0.015, deep=deep)
    assert list(s_order) == [0.8, 0.7, 0.6, 0.9]  # the buried spot last
    # loads and failures still come first: a buried spot on a free object goes before
    # any spot of a loaded one
    _, s_load = order_for_picking(g, s, [], load={2: 50}, radius=0.015, deep=deep)
    assert list(s_load) == [0.8, 0.6, 0.9, 0.7]
    with pytest.raises(ConfigError, match="buried_radius"):
        PickConfig(buried_radius=0.0)
    with pytest.raises(ConfigError, match="buried_depth"):
        PickConfig(buried_depth=-0.01)


def test_heavy_objects_are_tried_near_their_centre_first():
    from deploy.pick import PickConfig, order_for_picking, weight_moments
    from sim.errors import ConfigError
    from sim.objects.mass import YCB_LAW
    from sim.suction.cup import load_cup

    # a 40 x 10 x 10 cm box (seen: its top and its bottom edge) and a 4 cm cube
    top = _box_points(-0.2, 0.2, -0.05, 0.05, 0.1)
    plank = np.r_[top, [[-0.2, -0.05, 0.0], [0.2, 0.05, 0.0]]]
    cube = _box_points(0.4, 0.44, 0.0, 0.04, 0.04)
    cube = np.r_[cube, [[0.4, 0.0, 0.0]]]
    rot = np.tile(np.eye(3), (3, 1, 1))
    # ranked: the plank's end, the cube, the plank's middle
    g = Grasps([1, 2, 1], [[0.18, 0.0, 0.1], [0.42, 0.02, 0.04], [0.01, 0.0, 0.1]], rot)
    s = np.array([0.9, 0.8, 0.7])
    m = weight_moments(g, {1: plank, 2: cube})
    # the YCB law's median mass of the plank's box, times g, times the lever
    mass = np.exp(YCB_LAW.log_k + YCB_LAW.exponent * np.log(0.4 * 0.1 * 0.1))
    assert 0.3 < mass < 1.0
    np.testing.assert_allclose(m[[0, 2]], mass * 9.81 * np.array([0.18, 0.01]), rtol=1e-3)
    assert m[1] < 0.01  # a light cube gripped near its middle
    limit = PickConfig().moment_fraction * load_cup("bellows_15mm").torque_limit
    assert m[0] > limit > m[2]
    ordered, sc = order_for_picking(g, s, [], radius=0.015, moments=m, moment_limit=limit)
    # the end grasp, whose weight moment would break the seal, goes last
    assert list(sc) == [0.8, 0.7, 0.9]
    # two over the limit: the smaller moment first, both after the safe one
    g2 = Grasps([1, 1, 2], [[0.18, 0.0, 0.1], [0.12, 0.0, 0.1], [0.42, 0.02, 0.04]], rot)
    m2 = weight_moments(g2, {1: plank, 2: cube})
    sc2 = order_for_picking(g2, s, [], radius=0.015, moments=m2, moment_limit=limit)[1]
    assert list(sc2) == [0.7, 0.8, 0.9]
    # none over the limit (a high one): the policy's order stands
    high = order_for_picking(g, s, [], radius=0.015, moments=m, moment_limit=10.0)[1]
    assert list(high) == [0.9, 0.8, 0.7]
    # without a limit the policy's order stands
    assert list(order_for_picking(g, s, [], radius=0.015, moments=m)[1]) == [0.9, 0.8, 0.7]
    with pytest.raises(ConfigError, match="moment_fraction"):
        PickConfig(moment_fraction=0.0)


def _box_points(x0, x1, y0, y1, z, step=0.004):
    xs, ys = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    return np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1)


def test_loads_finds_the_object_under_another():
    from deploy.pick import loads

    # a plank (1) with a box (2) lying across its middle, hiding the part beneath; a tall
    # can (3) standing beside the plank, not on it
    plank = _box_points(0.0, 0.20, 0.0, 0.06, 0.02)
    plank = plank[(plank[:, 0] < 0.08) | (plank[:, 0] > 0.12)]  # occluded under the box
    box = _box_points(0.08, 0.12, -0.02, 0.08, 0.06)
    can = _box_points(0.0, 0.04, 0.09, 0.13, 0.15)
    pts = np.concatenate([plank, box, can])
    inst = np.concatenate([np.full(len(plank), 1), np.full(len(box), 2), np.full(len(can), 3)])
    ld = loads(pts, inst)
    assert ld[1] >= 10  # the box lies on the plank
    assert ld[2] == 0 and ld[3] == 0  # nothing on the box (the plank is under it); the can
    # only stands beside
    # a bowl (4): rim at 6 cm, inner wall down to 3 cm, a small part (5) lying inside it
    # below the rim; the bowl carries the part
    t = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    rim = np.stack([0.5 + 0.05 * np.cos(t), 0.05 * np.sin(t), np.full_like(t, 0.06)], 1)
    wall = np.stack([0.5 + 0.035 * np.cos(t), 0.035 * np.sin(t), np.full_like(t, 0.03)], 1)
    part = _box_points(0.49, 0.51, -0.01, 0.01, 0.045, step=0.002)
    pts = np.concatenate([rim, wall, part])
    inst = np.r_[np.full(len(rim) + len(wall), 4), np.full(len(part), 5)]
    ld = loads(pts, inst)
    assert ld[4] >= 10 and ld[5] == 0


def test_left_objects_say_why():
    from deploy.pick import left_reasons

    why = left_reasons(
        [1, 2, 3, 4],
        [],
        given_up=set(),
        unplannable={2: "pre-grasp unreachable"},
        stopped="plan failed (pre-grasp unreachable; 5 grasps on 1 visible objects tried)",
    )
    assert why[2] == "unplannable: pre-grasp unreachable"
    assert why[1] == why[3] == why[4] == "never a target (hidden under others, or not segmented)"
    assert left_reasons([5], [], set(), {}, "attempt budget of 3 used up")[5] == (
        "attempt budget used up"
    )


def test_plan_first_caps_the_tries_per_object(twin):
    planner = Planner(twin.kinematics, twin.limits)
    top = frame_from_approach(np.array([[0.0, 0.0, -1.0]] * 4))
    oid = next(iter(twin.objects))
    p_obj = twin.object_positions()[oid]
    far = [[1.6, 0.0, 0.05], [1.6, 0.1, 0.05], [1.6, 0.2, 0.05]]  # out of reach, one object
    g = Grasps([99] * 3 + [oid], [*far, [p_obj[0], p_obj[1], 0.04]], top)
    args = (twin.joint_positions(), twin.home, g, CollisionScene(np.zeros((0, 3))))
    drop = np.array(twin.cfg.drop_xyz)
    plan, i, why = plan_first(planner, *args, drop, 10, per_object=1)
    assert i == 3 and plan is not None and len(why) == 1  # one try on the far object only
    plan, i, why = plan_first(planner, *args, drop, 2, per_object=None)
    assert plan is None and len(why) == 2  # top_k counts the failed tries


def test_an_observation_is_given_up_only_after_every_object_was_tried(twin):
    """Nine objects out of reach rank above the one in reach. The loop's default has no
    cap on the grasps tried (``top_k`` None), so it reaches that one; a cap (the earlier
    40 tries at 5 per object ended an observation after eight objects) stops before it.
    One grasp per object here, to keep the failing IK searches few."""
    assert PickConfig().top_k is None
    planner = Planner(twin.kinematics, twin.limits)
    oid = next(iter(twin.objects))
    p_obj = twin.object_positions()[oid]
    far = [[1.6 + 0.02 * j, 0.1 * (j % 5 - 2), 0.05] for j in range(9)]
    ids = [100 + j for j in range(9)] + [oid]
    top = frame_from_approach(np.array([[0.0, 0.0, -1.0]] * len(ids)))
    g = Grasps(ids, [*far, [p_obj[0], p_obj[1], 0.04]], top)
    args = (twin.joint_positions(), twin.home, g, CollisionScene(np.zeros((0, 3))))
    drop = np.array(twin.cfg.drop_xyz)
    plan, i, why = plan_first(planner, *args, drop, None, 1)
    assert plan is not None and i == len(ids) - 1 and len(why) == 9
    reasons: dict[int, str] = {}
    plan, i, why = plan_first(planner, *args, drop, 8, 1, reasons=reasons)
    assert plan is None and len(why) == 8
    assert sorted(reasons) == list(range(100, 108)) and all(reasons.values())  # first reasons


def test_video_of_the_twin(twin, tmp_path):
    import cv2

    planner = Planner(twin.kinematics, twin.limits)
    path = tmp_path / "run.mp4"
    twin.start_video(path, fps=10, width=160, height=120)
    q = twin.joint_positions()
    goal = q.copy()
    goal[0] -= 0.05
    twin.execute(planner.segment(q, goal))
    n = twin.stop_video()
    assert n >= 3 and path.stat().st_size > 0
    cap = cv2.VideoCapture(str(path))
    ok, frame = cap.read()
    assert ok and frame.shape == (120, 160, 3) and frame.std() > 5


def test_the_sim_segmenter_matches_the_catalogue_and_reads_renderer_masks():
    from policy.segmentation import SegmenterConfig, get_segmenter

    cat = {
        1: dict(name="red mug", color="red", category="mug"),
        2: dict(name="blue mug", color="blue", category="mug"),
        3: dict(name="red bottle", color="red", category="bottle"),
    }
    truth = np.zeros((40, 60), np.int32)
    truth[5:20, 5:20], truth[5:20, 30:45], truth[25:38, 10:50] = 1, 2, 3
    seg = get_segmenter(SegmenterConfig("sim", min_pixels=10), truth=lambda: truth, catalogue=cat)
    rgb, depth, K = np.zeros((40, 60, 3), np.uint8), np.full((40, 60), 0.8, np.float32), np.eye(3)
    got = {i.attributes["object_id"] for i in seg.segment(rgb, depth, K, "all objects")}
    assert got == {1, 2, 3}
    inst = seg.segment(rgb, depth, K, "the red mug")
    assert [i.attributes["object_id"] for i in inst] == [1]
    assert np.array_equal(inst[0].mask, truth == 1)
    assert {i.attributes["object_id"] for i in seg.segment(rgb, depth, K, "red")} == {1, 3}
    assert seg.segment(rgb, depth, K, "green cone") == []


def test_carried_object_is_raised_clear_of_the_table(twin):
    from deploy.planning.planner import PlanConfig

    top = frame_from_approach(np.array([[0.0, 0.0, -1.0]]))
    oid = next(iter(twin.objects))
    p_obj = twin.object_positions()[oid]
    grasp = np.array([p_obj[0], p_obj[1], 0.04])
    # a tall object held at its top: its points reach 25 cm below the contact, so carried
    # from the 15 cm lift it would sweep the table; raised 15 cm more it clears
    held = grasp + np.outer(np.linspace(0.0, 0.25, 30), [0.0, 0.0, -1.0])
    args = (twin.joint_positions(), twin.home, grasp, top[0], None, oid)
    drop = np.array(twin.cfg.drop_xyz)
    plan = Planner(twin.kinematics, twin.limits).plan_pick(*args, drop, held)
    assert isinstance(plan, PickPlan), plan
    lift_top = twin.kinematics.fk(plan.key_q["lift"])[2, 3]
    place_z = twin.kinematics.fk(plan.segments["place"].positions)[:, 2, 3]
    assert place_z.max() > lift_top + 0.14
    no_raise = Planner(twin.kinematics, twin.limits, PlanConfig(carry_raise=(0.0,)))
    fail = no_raise.plan_pick(*args, drop, held)
    assert isinstance(fail, PlanFailure) and "carried object would hit the table" in fail.reason
    assert isinstance(no_raise.plan_pick(*args, drop, None), PickPlan)  # nothing held: fine


def test_the_carry_clears_the_held_objects_unseen_underside(twin):
    """An object seen only over its top (neighbours hide its sides) still reaches down to
    what it rests on. Its carry must take that unseen lower part clear of the pile: a
    check of the box of its seen heights sweeps it through a neighbour's top."""
    from deploy.planning.planner import held_volume

    top = frame_from_approach(np.array([[0.0, 0.0, -1.0]]))[0]
    oid = next(iter(twin.objects))
    p_obj = twin.object_positions()[oid]
    height = 0.12  # the object: a 5 cm square box 12 cm tall on the table, seen at its top
    grasp = np.array([p_obj[0], p_obj[1], height])
    u = np.linspace(-0.025, 0.025, 6)
    seen = np.array([[grasp[0] + x, grasp[1] + y, height] for x in u for y in u])
    assert held_volume(seen)[:, 2].min() <= 0.0 < held_volume(seen, floor=None)[:, 2].min() - 0.1
    g = np.array([[x, y, z] for x in u for y in u for z in np.linspace(0.0, height, 13)])
    body = (g - grasp) @ top  # the whole object in the tip frame at the contact
    planner = Planner(twin.kinematics, twin.limits)
    args = (twin.joint_positions(), twin.home, grasp, top)
    drop = np.array(twin.cfg.drop_xyz)

    def swept(plan):  # the whole object's points along the carry
        tips = twin.kinematics.fk(plan.segments["place"].positions)
        return (body @ np.transpose(tips[:, :3, :3], (0, 2, 1)) + tips[:, None, :3, 3]).reshape(
            -1, 3
        )

    free = planner.plan_pick(*args, None, oid, drop, seen)
    assert isinstance(free, PickPlan), free
    # a neighbour's top under the carry, 10 cm on from the lift: 5 cm above where the
    # object's bottom passes, 6 cm below the box of its seen heights
    tips = twin.kinematics.fk(free.segments["place"].positions)[:, :3, 3]
    k = int(np.argmax(np.linalg.norm(tips[:, :2] - grasp[:2], axis=1) > 0.10))
    col_top = tips[k, 2] - height + 0.05
    v = np.linspace(-0.03, 0.03, 7)
    column = np.array(
        [
            [tips[k, 0] + x, tips[k, 1] + y, z]
            for x in v
            for y in v
            for z in np.linspace(0.0, col_top, 12)
        ]
    )
    d_free = min(
        np.linalg.norm(s[:, None] - column[None], axis=2).min()
        for s in np.array_split(swept(free), 20)
    )
    assert d_free < 0.005  # the carry planned without the neighbour sweeps through it
    inst = np.r_[np.full(len(column), 7), np.full(len(seen), oid)]
    scene = CollisionScene(np.r_[column, seen], inst)
    plan = planner.plan_pick(*args, scene, oid, drop, seen)
    assert isinstance(plan, PickPlan), plan
    d = min(
        np.linalg.norm(s[:, None] - column[None], axis=2).min()
        for s in np.array_split(swept(plan), 20)
    )
    assert d > 0.005  # raised or routed round: the whole object clears it


@pytest.mark.parametrize(
    "xy, azimuth, bound",
    [
        # the drop pose keeps the lift's axis: the carry keeps it too
        ((0.1, 0.15), 60, "carry_tilt"),
        # the lift's axis is out of reach at the drop, which then points the cup down:
        # the carry turns it no further than that (30 degrees)
        ((-0.1, 0.15), 120, "down"),
    ],
)
def test_the_carry_keeps_the_cup_as_the_lift_held_it(twin, xy, azimuth, bound):
    """A joint-space carry between two poses of the same cup axis swung the axis 95-119
    degrees on the way for these 30-degree grasps: a heavy object's weight then acts on a
    lever the lift never tested."""
    from deploy.planning.planner import PlanConfig

    tilt, az = np.radians(30.0), np.radians(azimuth)
    a = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
    args = (twin.joint_positions(), twin.home, np.array([*xy, 0.04]))
    rest = (frame_from_approach(a[None])[0], None, None, np.array(twin.cfg.drop_xyz), None)
    turns = {}
    for name, cfg in (("bounded", PlanConfig()), ("free", PlanConfig(carry_tilt=None))):
        planner = Planner(twin.kinematics, twin.limits, cfg)
        plan = planner.plan_pick(*args, *rest)
        assert isinstance(plan, PickPlan), plan
        turns[name] = np.degrees(planner.axis_turn(plan.segments["place"], a))
        segs = list(plan.segments.values())
        for s0, s1 in zip(segs[:-1], segs[1:], strict=True):  # home starts where it ended
            assert np.allclose(s0.positions[-1], s1.positions[0], atol=1e-6)
    limit = np.degrees(PlanConfig().carry_tilt) if bound == "carry_tilt" else 30.0 + 1.0
    assert turns["bounded"] <= limit, turns
    assert turns["free"] > 60.0, turns  # what the bound is for


def test_a_prompt_naming_nothing_seen_is_refused_at_the_first_look(twin):
    from deploy.pick import NoMatchError, first_look
    from policy.segmentation import SegmenterConfig, get_segmenter
    from sim.objects.procedural import COLOURS

    seg = get_segmenter(SegmenterConfig("geometric"))
    present = np.array([COLOURS[o.color][:3] for o in twin.objects.values()])
    # the palette colour farthest from every object's colour
    absent = max(
        (c for c in COLOURS if c not in ("white", "grey", "black")),
        key=lambda c: np.linalg.norm(present - np.array(COLOURS[c][:3]), axis=1).min(),
    )
    with pytest.raises(NoMatchError, match="nothing the camera sees matches"):
        first_look(twin, twin.cup, seg, f"the {absent} thing", search=False)
    assert first_look(twin, twin.cup, seg, f"the {absent} thing", search=True) == []
    # "all objects": every object on the table is one instance (IoU > 0.5 with its truth)
    found = first_look(twin, twin.cup, seg, "all objects", search=False)
    truth = twin.last_truth
    for oid in twin.on_table():
        m = truth == oid
        best = max((i.mask & m).sum() / (i.mask | m).sum() for i in found)
        assert best > 0.5, (oid, twin.objects[oid].name, best)


def test_objects_seen_without_a_grasp_say_which_stage_dropped_them(twin):
    """The run-end rule: a run that stops with objects in view and none of their
    candidates ranked names, per object, the stage that dropped them (here the policy's
    score: a seal on noisy depth never scores a perfect 1), not "never a target"."""
    from deploy.nudge import NudgeConfig
    from policy.layer import LayerConfig

    cfg = PickConfig(
        layer=LayerConfig(min_score=1.0),
        fallback_layer=None,
        max_attempts=2,
        nudge=NudgeConfig(in_a_row=0),  # the stop itself, not the recovery
    )
    res = pick_all(twin, twin.cup, cfg, oracle=twin)
    assert not res.attempts and res.stopped == "no grasp"
    assert set(res.left) == set(res.remaining) and res.remaining
    seen = [o for o, why in res.left.items() if why.startswith("seen, no grasp")]
    assert seen and set(seen) <= set(res.left_seen)
    assert all("below the minimum score" in res.left[o] for o in seen), res.left


def _a_box_planned(approach: np.ndarray, cfg):
    """A free 8 x 8 x 4 cm box alone on the twin's table and a pick of its top's centre
    along ``approach`` (1, 3) planned with ``cfg``: (twin, box id, planner, plan)."""
    from deploy.planning.planner import make_planner
    from deploy.robot.twin import CalibrationError, SimFetch, TwinConfig

    tw = SimFetch(TwinConfig(num_objects=0, depth_model="ideal", calibration=CalibrationError()))
    box = trimesh.creation.box((0.08, 0.08, 0.04))
    box.apply_translation([0.05, 0.0, 0.02])
    (bid,) = tw.add_parts([("box", box, True)])
    g = Grasps([bid], [[0.05, 0.0, 0.04]], frame_from_approach(approach))
    planner = make_planner(tw.workspace, tw.cup, cfg, tw.description)
    plan, _, why = plan_first(
        planner,
        tw.joint_positions(),
        tw.home,
        g,
        CollisionScene(np.zeros((0, 3))),
        np.array(tw.cfg.drop_xyz),
        5,
    )
    assert plan is not None, why
    return tw, bid, planner, plan


def test_a_tilted_grasp_backs_out_along_its_approach_before_it_rises():
    """The lift starts with a retreat along the approach (``PlanConfig.retreat``): rising
    straight up from a tilted, pressed cup shears the bellows by the rise times the
    tilt's sine before the object moves. The same 15-degree grasp on a free box, planned
    both ways: the retreat runs back along the approach line. With bellows as
    stiff pressed as pulled the retreat also lowered the seal's peak strain (0.19 against
    0.22); since they give way when pressed (``LiftConfig.press_stiffness``) a free box
    strains little either way (0.13), and the retreat must not make it worse."""
    from deploy.pick import execute_pick
    from deploy.planning.planner import PlanConfig

    peak = {}
    a = np.array([[np.sin(np.radians(15)), 0.0, -np.cos(np.radians(15))]])
    for retreat in (0.0, 0.008):
        tw, bid, planner, plan = _a_box_planned(a, PlanConfig(retreat=retreat))
        if retreat:
            backed = np.concatenate(
                [plan.segments["retreat"].positions, plan.segments["lift"].positions]
            )
            tips = [tw.kinematics.fk(q)[:3, 3] for q in backed]
            contact = tw.kinematics.fk(plan.key_q["contact"])[:3, 3]
            early = np.array([t - contact for t in tips if np.linalg.norm(t - contact) < 0.007])
            # back along -a: offsets parallel to the approach (0.3 mm here; straight up: 2.3 mm)
            lateral = early - np.outer(early @ -a[0], -a[0])
            assert len(early) > 1 and np.linalg.norm(lateral, axis=1).max() < 0.001
        out = execute_pick(tw, plan.segments, planner, 0.05, tw, bid, None)
        assert out.success, out.reason
        peak[retreat] = out.peak_strain
        tw.close()
    assert max(peak.values()) < 0.2 and peak[0.008] <= peak[0.0] + 0.01, peak


@pytest.mark.parametrize("seal_stop", [True, False])
def test_the_approach_stops_where_the_vacuum_seals(seal_stop):
    """``seal_stop``: the approach stops where the vacuum seals, short of the planned
    contact ``press`` m into the surface, and the retreat backs out from there; pressing
    on (``seal_stop`` off) ends the approach at the planned contact. Both pick the box."""
    from deploy.pick import execute_pick
    from deploy.planning.planner import PlanConfig

    cfg = PlanConfig(press=0.006)
    tw, bid, planner, plan = _a_box_planned(np.array([[0.0, 0.0, -1.0]]), cfg)
    tip_z, execute = [], tw.execute

    def after_each(traj, until=None):
        ex = execute(traj, until)
        tip_z.append(tw.tip_pose()[2, 3])
        return ex

    tw.execute = after_each
    out = execute_pick(tw, plan.segments, planner, 0.05, tw, bid, None, seal_stop)
    assert out.success, out.reason
    _, approached, backed = tip_z[:3]  # after the transit, the approach, the retreat
    if seal_stop:  # the lip stopped within the 4 mm the twin seals from, above the press
        assert 0.04 - 0.001 < approached < 0.04 + 0.005, approached
    else:  # pressed in (the arm's drives give a little against the bellows)
        assert approached < 0.04 - 0.003, approached
    # the retreat ends where the lift starts either way (the lift is refused otherwise):
    # retreat m back from the planned contact, the lip off the surface (where the twin's
    # seal formed the full 4 mm before the surface, that is about where it stopped)
    assert 0.04 < backed < 0.04 - cfg.press + cfg.retreat + 0.001, (approached, backed)
    tw.close()


def test_an_arm_that_strikes_something_stops_at_the_path_tolerance():
    """The twin's controller stops a motion whose joints fall behind their trajectory by
    more than ``TwinConfig.path_tolerance`` (as a joint trajectory controller's path
    constraint does), instead of sweeping on through what it hit; without the tolerance
    the same move "completes" with the arm jammed. Free motion beside the block completes."""
    from deploy.planning.planner import make_planner
    from deploy.robot.twin import CalibrationError, SimFetch, TwinConfig

    out = {}
    for tol in (0.05, None):
        tw = SimFetch(
            TwinConfig(
                num_objects=0,
                depth_model="ideal",
                calibration=CalibrationError(),
                path_tolerance=tol,
            )
        )
        try:
            block = trimesh.creation.box((0.12, 0.12, 0.30))
            block.apply_translation([0.05, 0.0, 0.15])
            tw.add_parts([("block", block, False)])  # taped down: it does not give way
            planner = make_planner(tw.workspace, tw.cup, description=tw.description)
            down = np.array([0.0, 0.0, -1.0])
            q0 = tw.joint_positions()
            free = planner.solve(np.array([0.05, 0.25, 0.10]), down, q0)
            inside = planner.solve(np.array([0.05, 0.0, 0.10]), down, q0)
            assert free is not None and inside is not None
            ok = tw.execute(planner.segment(q0, free))
            assert ok.completed, ok.reason
            into = planner.segment(tw.joint_positions(), inside)
            hit = tw.execute(into)
            out[tol] = (hit, into, np.abs(tw.joint_positions() - inside).max())
        finally:
            tw.close()
    hit, into, _ = out[0.05]
    assert not hit.completed and "path tolerance violated" in hit.reason, hit.reason
    assert hit.executed.times[-1] < into.duration
    jammed, _, off = out[None]
    assert jammed.completed and off > 0.05  # "done", yet far from where it was sent


def test_an_approach_stopped_in_the_pile_backs_out_the_way_it_came():
    """An approach held back (here by a 1 cm bar taped 3 cm above the grasped box: the cup
    meets it, cannot seal on it, and the path tolerance stops the arm) backs out up the approach line and
    retraces the planned transit to where the arm began, instead of a direct, unchecked
    move home from inside the pile."""
    from deploy.pick import execute_pick
    from deploy.planning.planner import make_planner
    from deploy.robot.twin import CalibrationError, SimFetch, TwinConfig

    tw = SimFetch(TwinConfig(num_objects=0, depth_model="ideal", calibration=CalibrationError()))
    try:
        box = trimesh.creation.box((0.06, 0.06, 0.04))
        box.apply_translation([0.05, 0.0, 0.02])
        bar = trimesh.creation.box((0.12, 0.01, 0.03))
        bar.apply_translation([0.05, 0.0, 0.085])
        bid, _ = tw.add_parts([("box", box, True), ("bar", bar, False)])
        g = Grasps([bid], [[0.05, 0.0, 0.04]], frame_from_approach(np.array([[0.0, 0.0, -1.0]])))
        planner = make_planner(tw.workspace, tw.cup, description=tw.description)
        plan, _, why = plan_first(
            planner,
            tw.joint_positions(),
            tw.home,
            g,
            CollisionScene(np.zeros((0, 3))),  # the bar unseen: planned through it
            np.array(tw.cfg.drop_xyz),
            5,
        )
        assert plan is not None, why
        start = plan.segments["transit"].positions[0]
        out = execute_pick(tw, plan.segments, planner, 0.05, tw, bid, None)
        assert not out.success and out.reason.startswith("approach: path tolerance"), out.reason
        assert np.abs(tw.joint_positions() - start).max() < 0.05
        assert len(out.executed) == 4  # transit, approach, back up, transit retraced
        tips = tw.kinematics.fk(out.executed[2].positions)[:, :3, 3]  # back up the line
        assert np.abs(tips[:, :2] - [0.05, 0.0]).max() < 0.01
        assert tips[-1, 2] > 0.13
    finally:
        tw.close()


def test_a_woken_bin_does_not_fling_its_objects():
    """The settled level-2 pile of scene 1000 holds slightly interpenetrating sleeping
    bodies; a pick wakes them and raises the sealed object's solver iterations. PhysX's
    default depenetration velocity (1e32) then resolved the overlaps explosively: woken at
    40 / 8 iterations for 2 s, 14 objects moved over 10 cm and 11 left the table (one 4.3 m
    away). The cap (``sim.world.MAX_DEPENETRATION_VELOCITY``) separates them gently."""
    from deploy.robot.twin import SimFetch, TwinConfig
    from sim.world import MAX_DEPENETRATION_VELOCITY

    tw = SimFetch(TwinConfig(seed=1000, num_objects=40, level="2", depth_model="ideal"))
    try:
        bodies = [
            o.entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
            for o in tw.objects.values()
        ]
        assert all(
            b.get_max_depenetration_velocity() == pytest.approx(MAX_DEPENETRATION_VELOCITY)
            for b in bodies
        )
        p0 = tw.object_positions()
        for b in bodies:
            b.wake_up()
            b.set_solver_position_iterations(40)
            b.set_solver_velocity_iterations(8)
        for _ in range(480):
            tw._step()
        p1 = tw.object_positions()
        moved = max(float(np.linalg.norm(p1[o] - p0[o])) for o in p0)
        assert moved < 0.02, moved
        assert len(tw.on_table()) == len(p0)
    finally:
        tw.close()


def test_a_failed_seal_says_what_the_lip_met():
    """The twin's verdict on a "no seal" attempt (``truth.no_seal`` in the record, for the
    why table): the vacuum switched on in the air met nothing; a cup whose lip the twin
    makes three times wider than the one the policy planned for reaches past the object's
    top, and the record says its rays met something else (the table below)."""
    from dataclasses import replace

    from deploy.robot.twin import NEVER_NEAR, SimFetch, TwinConfig

    robot = SimFetch(TwinConfig(seed=2, num_objects=3, level="1"))
    robot.set_vacuum(True)
    assert robot.seal_verdict() == NEVER_NEAR and not robot.vacuum_sealed()
    robot.set_vacuum(False)
    planned_cup = robot.cup
    robot.cup = replace(planned_cup, radius=3 * planned_cup.radius)
    res = pick_all(robot, planned_cup, PickConfig(max_attempts=1), oracle=robot)
    (a,) = res.attempts
    assert a.reason == "no seal", a.reason
    why = a.details["truth"]["no_seal"]
    assert why.startswith(f"object {a.object_id}: hit another object"), a.details
    assert a.details["lift"] == dict(peak_strain=None, late_seal=False)


def test_a_seal_formed_as_the_cup_backs_out_is_watched_and_kept():
    """A seal that forms only after the dwell, as the cup backs out of its press (the twin
    held back from sealing until the lift begins): the lift runs watched, the object is
    carried to the box, and the record says the seal came late. Before, the lift ran
    unwatched as "no seal" and dropped the object from its top."""
    from deploy.robot.twin import SimFetch, TwinConfig

    robot = SimFetch(TwinConfig(seed=2, num_objects=3, level="1"))
    motions = [0]
    execute, update = robot.execute, robot._update_vacuum

    def counted(traj, until=None):
        motions[0] += 1
        return execute(traj, until)

    def held_back():  # no seal before the third motion (transit, approach, lift)
        if motions[0] >= 3 or robot.joint is not None:
            update()

    robot.execute, robot._update_vacuum = counted, held_back
    res = pick_all(robot, robot.cup, PickConfig(max_attempts=1), oracle=robot)
    (a,) = res.attempts
    assert a.success, a.reason
    assert a.details["lift"]["late_seal"] and a.details["lift"]["peak_strain"] is not None
