"""Planning is history-free: a grasp plans to the same motion whatever was planned before
with the same planner (issue 17: 37/43 targets with a shared planner, 39/43 fresh)."""

from __future__ import annotations

import numpy as np
import pytest

from deploy.planning.planner import PlanFailure, make_planner
from deploy.robot.workspace import Workspace
from sim.grasp import frame_from_approach
from sim.suction.cup import load_cup

WS = Workspace()


def _targets():
    rng = np.random.default_rng(4)
    out = []
    for _ in range(6):
        xy = rng.uniform(-0.18, 0.18, 2)
        tilt = rng.uniform(0.0, 0.5)
        phi = rng.uniform(0, 2 * np.pi)
        a = np.array([np.sin(tilt) * np.cos(phi), np.sin(tilt) * np.sin(phi), -np.cos(tilt)])
        out.append((np.array([xy[0], xy[1], 0.05]), frame_from_approach(a[None])[0]))
    return out


@pytest.fixture(scope="module")
def home():
    """The twin's rest pose, from the twin's own rule (IK of its home point, seeded with
    the workspace file's rest pose)."""
    from deploy.robot.twin import TwinConfig
    from deploy.robot.workspace import load_workspace

    planner = make_planner(WS, load_cup())
    seed = np.array(load_workspace().home)[None]
    q = planner.kin.ik(np.array(TwinConfig().home_xyz), np.array([0.0, 0.0, -1.0]), seed).q
    assert q is not None
    return q


def _plan(planner, target, home):
    return planner.plan_pick(home, home, target[0], target[1], None, None, np.array(WS.drop_xyz))


def _key(res):
    if isinstance(res, PlanFailure):
        return res.reason
    return {k: np.round(v, 9).tolist() for k, v in res.key_q.items()}


@pytest.fixture(scope="module")
def targets():
    return _targets()


def test_a_grasp_plans_the_same_after_any_history(targets, home):
    cup = load_cup()
    fresh = [_key(_plan(make_planner(WS, cup), t, home)) for t in targets]
    assert sum(isinstance(k, dict) for k in fresh) >= 3  # most of them plan
    shared = make_planner(WS, cup)
    forward = [_key(_plan(shared, t, home)) for t in targets]
    backward = [_key(_plan(shared, t, home)) for t in reversed(targets)][::-1]
    assert forward == fresh
    assert backward == fresh


def test_straight_segments_hold_the_slow_torso_and_vias_keep_the_branch(targets, home):
    """``PlanConfig.hold_torso``: the approach and the lift keep the torso where the
    pre-grasp put it (the arm alone holds the line), which makes them several times
    shorter than when the IK moves the 0.1 m/s torso; and the via above the pre-grasp is on
    the pre-grasp's branch (no joint turns more than 1 rad between them)."""
    from deploy.planning.planner import PickPlan, PlanConfig

    cup = load_cup()
    held = moved = 0.0
    n = branch = 0
    planner = make_planner(WS, cup)
    for t in targets:
        a = _plan(make_planner(WS, cup), t, home)
        b = _plan(make_planner(WS, cup, PlanConfig(hold_torso=False)), t, home)
        if not (isinstance(a, PickPlan) and isinstance(b, PickPlan)):
            continue
        n += 1
        straight = ("approach", "retreat", "lift")
        for name in straight:
            torso = a.segments[name].positions[:, 0]
            assert np.ptp(torso) < 1e-6, (name, np.ptp(torso))
        held += sum(a.segments[name].duration for name in straight)
        moved += sum(b.segments[name].duration for name in straight)
        # the transit's last leg, via -> pre-grasp (chained at rest), stays on one branch
        tr = a.segments["transit"]
        rest = np.nonzero(np.linalg.norm(tr.velocities, axis=1) < 1e-9)[0]
        inner = rest[(rest > 0) & (rest < len(tr) - 1)]
        assert len(inner), "a transit runs through its via point"
        via = tr.positions[inner[-1]]
        q_pre = a.key_q["pre"]
        p_pre = planner.kin.fk(q_pre)[:3, 3]
        up = planner.solve(p_pre + [0, 0, 0.15], t[1][:, 0], q_pre, local=True, free=True)
        if up is not None:  # a via on the pre-grasp's branch exists: the transit uses it
            branch += 1
            assert np.abs(via - q_pre).max() < 1.0
    assert n >= 3 and branch >= 3
    assert held < 0.6 * moved, (held, moved)
