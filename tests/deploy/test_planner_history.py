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
