"""The straight segments of a pick follow their line as executed, and the cup meets the
surface moving along its own axis."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from deploy.planning.planner import PickPlan, PlanConfig, make_planner
from deploy.robot.workspace import load_workspace
from sim.grasp import frame_from_approach
from sim.suction.cup import CupSpec


def _grasps():
    """Grasps over the table, straight down and tilted 20-40 degrees in several directions."""
    out = []
    for x, y in ((0.0, 0.0), (0.1, -0.1), (-0.1, 0.12), (0.15, 0.15)):
        for tilt, az in ((0.0, 0.0), (20.0, 0.0), (30.0, 90.0), (40.0, 200.0)):
            t, z = np.radians(tilt), np.radians(az)
            a = np.array([np.sin(t) * np.cos(z), np.sin(t) * np.sin(z), -np.cos(t)])
            out.append((np.array([x, y, 0.03]), frame_from_approach(a[None])[0], a))
    return out


def _path(planner, traj):
    """(T,3) tip positions and (3,) cup axis of a planned segment, as sampled for execution."""
    T = planner.kin.fk(traj.positions)
    return T[:, :3, 3], T[0, :3, 0]


def _off_line(p):
    d = p[-1] - p[0]
    u = np.clip(((p - p[0]) @ d) / (d @ d), 0, 1)
    return float(np.linalg.norm(p - (p[0] + u[:, None] * d), axis=1).max())


def _last_mm_angle(p, a, mm=6.0):
    """deg between the cup's axis and how the tip moved over the approach's last ``mm``."""
    far = np.flatnonzero(np.linalg.norm(p - p[-1], axis=1) > mm / 1e3)[-1]
    m = p[-1] - p[far]
    return float(np.degrees(np.arccos(np.clip(m @ a / np.linalg.norm(m), -1.0, 1.0))))


def _plans(cfg):
    ws = load_workspace()
    planner = make_planner(ws, CupSpec(), cfg)
    home, drop = np.array(ws.home), np.array(ws.drop_xyz)
    for p, rot, a in _grasps():
        plan = planner.plan_pick(home, home, p, rot, None, None, drop)
        if isinstance(plan, PickPlan):
            yield planner, plan, a


def test_the_cup_meets_the_surface_moving_along_its_axis():
    """Over every plannable grasp of a grid: each straight segment, sampled as the arm will
    follow it, stays within the line tolerance, and over the approach's last 6 mm (the lip
    meets the surface and presses) the cup moves along its axis: within 1 degree for most
    grasps, 3 at worst (a wrist near its singularity: 0.3 mm sideways over the 6 mm).
    With the old planning (time-synchronised joints, the approach one piece) the same
    grasps left their lines by up to 6.8 mm against the 4 mm checked and came in 5-41
    degrees off the axis, shearing the seal they had just made."""
    cfg = PlanConfig()
    angles, n = [], 0
    for planner, plan, a in _plans(cfg):
        n += 1
        for name in ("approach", "retreat"):
            p, axis = _path(planner, plan.segments[name])
            assert axis @ a > np.cos(np.radians(1.0)), name
            assert _off_line(p) <= cfg.line_tol + 1e-4, (name, _off_line(p))
        p, _ = _path(planner, plan.segments["approach"])
        angles.append(_last_mm_angle(p, a))
    assert n >= 8, f"only {n} grasps of the grid plannable"
    assert np.median(angles) < 1.0 and max(angles) < 4.0, angles
    old = replace(cfg, touch=0.0, phase_sync=False)
    old_angles = [
        _last_mm_angle(_path(pl, plan.segments["approach"])[0], a) for pl, plan, a in _plans(old)
    ]
    assert np.median(old_angles) > 10.0, old_angles  # the defect this guards against
