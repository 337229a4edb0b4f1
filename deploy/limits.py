"""Joint, velocity, acceleration and jerk limits, and the check that refuses trajectories
breaking them before anything moves."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from deploy.types import JointTrajectory
from sim.errors import SimError

DEFAULT_LIMITS = Path(__file__).parent / "assets" / "fetch_limits.yaml"


class LimitError(SimError):
    """A trajectory breaks a joint, velocity, acceleration or jerk limit."""


#: rad a continuous joint may be beyond +-pi in a checked trajectory (tracking overshoot)
CONTINUOUS_SLACK = 0.25


@dataclass(frozen=True)
class RobotLimits:
    names: tuple[str, ...]
    lower: np.ndarray  #: (n,) rad / m
    upper: np.ndarray
    velocity: np.ndarray  #: (n,) planning limits (URDF limits x velocity_scale)
    acceleration: np.ndarray
    jerk: np.ndarray
    hard_velocity: np.ndarray  #: (n,) URDF limits, what the check enforces
    #: (n,) bool: continuous joints. They have no position limit; planning keeps them in
    #: [-pi, pi] (``bounds``) while the check allows CONTINUOUS_SLACK beyond, so a joint that
    #: tracked a little past pi is not locked out of every later trajectory
    continuous: np.ndarray | None = None

    @property
    def bounds(self) -> np.ndarray:
        """(n, 2) position bounds for planning (IK and seeds)."""
        b = np.stack([self.lower, self.upper], axis=1)
        if self.continuous is not None:
            b[self.continuous] = [-np.pi, np.pi]
        return b


def load_limits(urdf: Path, names: list[str], yaml_path: Path | None = None) -> RobotLimits:
    """Limits of joints ``names`` from the URDF and the YAML (acceleration, jerk, scaling)."""
    cfg = yaml.safe_load(Path(yaml_path or DEFAULT_LIMITS).read_text())
    joints = {j.get("name"): j for j in ET.parse(urdf).getroot().iter("joint")}
    lo, hi, vel, acc, jerk, cont = [], [], [], [], [], []
    for n in names:
        if n not in joints:
            raise LimitError(f"joint {n} is not in {urdf}")
        j = joints[n]
        lim = j.find("limit")
        cont.append(j.get("type") == "continuous" or lim is None or lim.get("lower") is None)
        if cont[-1]:
            lo.append(-np.pi - CONTINUOUS_SLACK)
            hi.append(np.pi + CONTINUOUS_SLACK)
        else:
            lo.append(float(lim.get("lower")))
            hi.append(float(lim.get("upper")))
        if n in (cfg.get("position") or {}):
            lo[-1], hi[-1] = (float(v) for v in cfg["position"][n])
        vel.append(float(lim.get("velocity")) if lim is not None else 1.0)
        try:
            acc.append(float(cfg["acceleration"][n]))
            jerk.append(float(cfg["jerk"][n]))
        except KeyError as e:
            raise LimitError(
                f"{yaml_path or DEFAULT_LIMITS}: no acceleration/jerk limit for {e}"
            ) from e
    vel = np.array(vel)
    return RobotLimits(
        tuple(names),
        np.array(lo),
        np.array(hi),
        vel * float(cfg.get("velocity_scale", 1.0)),
        np.array(acc),
        np.array(jerk),
        vel,
        np.array(cont, bool),
    )


def check_trajectory(traj: JointTrajectory, limits: RobotLimits, tol: float = 1e-3) -> None:
    """Raise :class:`LimitError` naming the first joint, sample and limit a trajectory breaks."""
    if list(traj.joint_names) != list(limits.names):
        raise LimitError(f"trajectory joints {traj.joint_names} are not {list(limits.names)}")
    p, v, a = traj.positions, traj.velocities, traj.accelerations
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a))):
        raise LimitError("trajectory has non-finite values")
    checks = [
        ("position below the lower limit", p < limits.lower - tol, p, limits.lower),
        ("position above the upper limit", p > limits.upper + tol, p, limits.upper),
        (
            "velocity over the limit",
            np.abs(v) > limits.hard_velocity * (1 + tol) + tol,
            v,
            limits.hard_velocity,
        ),
        (
            "acceleration over the limit",
            np.abs(a) > limits.acceleration * (1 + 0.05) + tol,
            a,
            limits.acceleration,
        ),
    ]
    if len(traj) > 2:
        dt = np.diff(traj.times)[:, None]
        j = np.diff(a, axis=0) / np.maximum(dt, 1e-9)
        checks.append(("jerk over the limit", np.abs(j) > limits.jerk * 1.1 + tol, j, limits.jerk))
    for what, bad, val, lim in checks:
        if bad.any():
            k, i = np.argwhere(bad)[0]
            raise LimitError(
                f"refused: {limits.names[i]} {what} at t = {traj.times[min(k, len(traj) - 1)]:.3f} s "
                f"({val[k, i]:.4f} vs {lim[i]:.4f}); nothing was moved"
            )
