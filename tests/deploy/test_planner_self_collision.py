"""The planner refuses motions through which the arm hits itself (issue 17: mplib checks
self-collision, our sphere model checked only the cloud and the table)."""

from __future__ import annotations

import numpy as np

from deploy.planning.planner import make_planner, self_collision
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
