"""The lift of a pick where straight up is out of the arm's reach."""

from __future__ import annotations

import numpy as np
import pytest

from deploy.planning.planner import PickPlan, PlanConfig, PlanFailure, Planner, make_planner
from deploy.robot.workspace import load_workspace
from sim.grasp import frame_from_approach
from sim.suction.cup import CupSpec


def _grasp():
    """A 20-degree grasp at the table's near edge, leaning towards the robot's right: its
    vertical lift line leaves the arm's reach (found on a grid of the empty table)."""
    t, az = np.radians(20.0), np.radians(240.0)
    a = np.array([np.sin(t) * np.cos(az), np.sin(t) * np.sin(az), -np.cos(t)])
    return np.array([-0.25, -0.1, 0.015]), frame_from_approach(a[None])[0], a


def test_a_lift_out_of_reach_straight_up_backs_out_along_the_approach(monkeypatch):
    ws = load_workspace()
    cfg = PlanConfig()
    planner = make_planner(ws, CupSpec(), cfg)
    home, drop = np.array(ws.home), np.array(ws.drop_xyz)
    p, rot, a = _grasp()
    plan = planner.plan_pick(home, home, p, rot, None, None, drop)
    assert isinstance(plan, PickPlan), plan
    lift = np.concatenate([plan.segments["retreat"].positions, plan.segments["lift"].positions])
    start, end = (planner.kin.fk(q)[:3, 3] for q in (lift[0], lift[-1]))
    d = end - start
    # on the approach's own line (the retreat and the lift both back out along it) ...
    assert np.linalg.norm(d - (d @ a) * a) < 0.005 and d @ a < 0
    # ... as far as a rise of lift_low (after the retreat's own small rise) needs
    assert d[2] == pytest.approx(cfg.lift_low + cfg.retreat * -a[2], abs=0.005)
    # the cup keeps its axis all the way up
    for q in lift:
        assert planner.kin.fk(q)[:3, 0] @ a > np.cos(np.radians(2.0))
    # without this fallback the grasp was not plannable at all
    monkeypatch.setattr(Planner, "_lift_along_approach", lambda self, *args: (None, None))
    failed = planner.plan_pick(home, home, p, rot, None, None, drop)
    assert isinstance(failed, PlanFailure) and failed.reason == "straight lift unreachable"
