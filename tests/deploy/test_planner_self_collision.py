"""The planner refuses motions through which the arm hits itself (issue 17: mplib checks
self-collision, our sphere model checked only the cloud and the table)."""

from __future__ import annotations

import numpy as np

from deploy.planning.planner import body_collision, make_planner, self_collision
from deploy.robot.fetch_model import FETCH
from deploy.robot.workspace import load_workspace
from sim.suction.cup import load_cup


def test_the_arm_folded_onto_itself_is_refused_and_the_rest_poses_are_free():
    ws = load_workspace()
    planner = make_planner(ws, load_cup())
    tuck, home = np.array(FETCH.tuck, float), np.array(ws.home, float)
    # shoulder level, elbow and wrist folded all the way: the cup comes back onto the
    # shoulder
    folded = tuck.copy()
    folded[[2, 3, 4, 5, 6]] = [0.0, 0.0, 2.25, 0.0, 2.16]
    why = planner.collides(planner.segment(tuck, folded), None)
    assert why is not None and "self-collision" in why and "gripper_link" in why
    # the arm folded beside the body and the rest pose are free of it
    for q in (tuck, home):
        assert self_collision(*planner.sphere_centres(q[None])) is None


def test_the_arm_must_clear_the_robot_s_head_torso_and_base():
    ws = load_workspace()
    planner = make_planner(ws, load_cup())
    kin = planner.kin

    def hits(q):
        q = np.atleast_2d(q)
        return body_collision(kin, q, *planner.sphere_centres(q))

    tuck, home = np.array(FETCH.tuck, float), np.array(ws.home, float)
    assert hits(tuck) is None and hits(home) is None
    # the earlier rest pose raised the upper arm against the head (1-3 mm from its
    # collision mesh in the twin): refused now
    old_home = np.array([0.3629, -0.4444, -1.221, 1.9844, -1.5632, -2.823, 1.4413, 1.0884])
    why = hits(old_home)
    assert why is not None and "head_" in why and "self-collision" in why
    # the cup pressed down onto the top of the base, 30 cm in front of its centre
    down = kin.ik(kin.base[:3, 3] + [0.30, 0.0, 0.30], np.array([0.0, 0.0, -1.0]), planner.seeds())
    assert down.q is not None
    assert "base_link" in (hits(down.q) or "")
    # 15 cm higher, above the base, it is free
    up = kin.ik(kin.base[:3, 3] + [0.30, 0.0, 0.45], np.array([0.0, 0.0, -1.0]), down.q[None])
    assert up.q is not None and "base_link" not in (hits(up.q) or "")
    # and a segment through a body collision is refused by the planner's check
    why = planner.collides(planner.segment(tuck, old_home), None)
    assert why is not None and "self-collision" in why


def test_a_pre_grasp_whose_nearest_solution_hits_the_head_is_solved_clear_of_it():
    """From the rest pose beside the head, the IK solution nearest it can keep the upper arm
    in the head; ``free`` solves drop those seeds and solve again (9 of 48 benchmark targets
    failed on it)."""
    ws = load_workspace()
    planner = make_planner(ws, load_cup())
    home = np.array(ws.home, float)
    p, a = np.array([-0.21, -0.06, 0.11]), np.array([0.0, -0.1, -1.0])
    a /= np.linalg.norm(a)
    q_near = planner.solve(p, a, home, home)
    assert q_near is not None and not planner.config_free(q_near)
    planner.fresh()
    q = planner.solve(p, a, home, home, free=True)
    assert q is not None and planner.config_free(q)
    tip = planner.kin.fk(q)
    assert np.linalg.norm(tip[:3, 3] - p) < 2e-3 and tip[:3, 0] @ a > 0.999
    # the whole pick from the rest pose plans, and no segment of it touches the body
    plan = planner.plan_pick(home, home, p, _frame(a), None, None, np.array(ws.drop_xyz))
    assert not hasattr(plan, "reason"), plan.reason
    for name, seg in plan.segments.items():
        assert planner.collides(seg, None) is None, name


def test_the_hubs_are_clear_of_the_body_and_the_same_for_every_planner():
    ws = load_workspace()
    a, b = make_planner(ws, load_cup()), make_planner(ws, load_cup())
    b.plan_pick(  # b has planned before: its hubs must not depend on it
        np.array(ws.home),
        np.array(ws.home),
        np.array([0.0, 0.0, 0.05]),
        _frame([0, 0, -1.0]),
        None,
        None,
        np.array(ws.drop_xyz),
    )
    ha, hb = a.hub_configs(), b.hub_configs()
    assert len(ha) >= 2 and len(ha) == len(hb)
    for x, y in zip(ha, hb, strict=True):
        assert np.allclose(x, y) and a.config_free(x)
        assert a.kin.fk(x)[:3, 0] @ np.array([0, 0, -1.0]) > 0.99  # the cup points down


def _frame(approach):
    from sim.grasp import frame_from_approach

    return frame_from_approach(np.asarray(approach, float)[None])[0]
