"""The bin's walls are known geometry: the planner keeps the arm off them where the cloud
shows nothing of them (the arm's shadow hides the bin's near right corner from the head
camera; a gripper came down onto that corner's rim at 500 N)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from deploy.planning.planner import PickPlan, PlanFailure, at_rest, bin_walls, make_planner
from deploy.robot.workspace import load_workspace
from sim.grasp import frame_from_approach
from sim.suction.cup import CupSpec

BIN = (0.0, 0.0, 0.40, 0.40, 0.12, 0.01)  # the twin's bins


def _plan(ws, p, a):
    planner = make_planner(ws, CupSpec())
    home, drop = np.array(ws.home), np.array(ws.drop_xyz)
    return planner.plan_pick(home, home, p, frame_from_approach(a[None])[0], None, None, drop)


def _tilted(deg, azimuth_deg):
    t, z = np.radians(deg), np.radians(azimuth_deg)
    return np.array([np.sin(t) * np.cos(z), np.sin(t) * np.sin(z), -np.cos(t)])


def test_bin_walls_are_the_four_boxes_around_the_inside():
    w = bin_walls(BIN)
    assert w.shape == (4, 2, 3) and len(bin_walls(())) == 0
    inside = np.array([[0.19, 0.19, 0.05], [-0.19, -0.19, 0.11], [0.0, 0.0, 0.01]])
    rim = np.array([[-0.205, 0.0, 0.115], [0.0, 0.205, 0.05], [0.205, -0.205, 0.1]])

    def within(p):
        return np.any(
            np.all((p[:, None] >= w[None, :, 0]) & (p[:, None] <= w[None, :, 1]), axis=2), axis=1
        )

    assert not within(inside).any() and within(rim).all()
    assert not within(np.array([[0.0, -0.205, 0.13]])).any()  # above the rim


def test_the_tool_is_kept_off_a_wall_the_cloud_does_not_show():
    ws = load_workspace()
    with_bin = replace(ws, bin=BIN)
    # an object against the right wall, the approach tilted 40 degrees in from over that
    # wall: the tool behind the cup passes over the rim, 12 cm back along the approach
    p, a = np.array([-0.05, -0.175, 0.03]), _tilted(40.0, 90.0)
    assert isinstance(_plan(ws, p, a), PickPlan)  # no bin: nothing in the way
    fail = _plan(with_bin, p, a)
    assert isinstance(fail, PlanFailure) and "bin's wall" in fail.reason, fail
    # the same spot straight down: the tool (2 cm radius) stays 2.5 cm inside the wall
    assert isinstance(_plan(with_bin, p, _tilted(0.0, 0.0)), PickPlan)
    # tight against the wall, straight down, the tool would scrape it
    fail = _plan(with_bin, np.array([-0.05, -0.185, 0.03]), _tilted(0.0, 0.0))
    assert isinstance(fail, PlanFailure) and "bin's wall" in fail.reason, fail


def test_a_pre_grasp_whose_first_solution_puts_the_elbow_at_the_wall_is_solved_clear_of_it():
    """Three of six level-2 bins ended on "transit: wrist_flex_link would hit the bin's
    wall": the pre-grasp's first IK solution held the arm at the wall where other branches
    of the arm reach the same pre-grasp."""
    ws = replace(load_workspace(), bin=BIN)
    planner = make_planner(ws, CupSpec())
    home = np.array(ws.home)
    p, a = np.array([0.038, -0.164, 0.154]), _tilted(46.8, 294.0)
    first = planner.kin.ik(p, a, planner.seeds(home, home))
    assert first.q is not None
    one = planner.kin.fk(first.q)
    assert np.allclose(one[:3, 3], p, atol=2e-3)
    # the nearest solution: the elbow at the wall
    assert "elbow_flex_link would hit the bin's wall" in (
        planner.collides(at_rest(first.q, planner.limits.names), None) or ""
    )
    planner.fresh()
    q = planner.solve(p, a, home, home, free=True)
    assert q is not None and planner.config_free(q)
    tip = planner.kin.fk(q)
    assert np.allclose(tip[:3, 3], p, atol=2e-3) and tip[:3, 0] @ a > np.cos(np.radians(2))
