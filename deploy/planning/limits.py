"""Joint, velocity, acceleration and jerk limits, and the one check that refuses
trajectories breaking them before anything moves: every robot's ``execute`` (the twin's
and the ROS 2 adapter's) calls :func:`check_trajectory`, so a real robot refuses exactly
what the twin refuses. The limits come from the robot description
(:meth:`deploy.robot.description.RobotDescription.limits`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deploy.types import JointTrajectory
from sim.errors import SimError


class LimitError(SimError):
    """A trajectory breaks a joint, velocity, acceleration or jerk limit."""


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
    #: [-pi, pi] (``bounds``) while the check allows the description's ``continuous_slack`` beyond, so a joint that
    #: tracked a little past pi is not locked out of every later trajectory
    continuous: np.ndarray | None = None
    start_tolerance: float = 0.05  #: a trajectory's first point may be this far from the state

    @property
    def bounds(self) -> np.ndarray:
        """(n, 2) position bounds for planning (IK and seeds)."""
        b = np.stack([self.lower, self.upper], axis=1)
        if self.continuous is not None:
            b[self.continuous] = [-np.pi, np.pi]
        return b


def check_trajectory(
    traj: JointTrajectory,
    limits: RobotLimits,
    start: np.ndarray | None = None,
    tol: float = 1e-3,
) -> None:
    """Raise :class:`LimitError` naming the first joint, sample and limit a trajectory
    breaks: its joints, finite values, strictly increasing times, position, velocity,
    acceleration and jerk limits, and (with ``start``, the current joint positions in the
    same order) a first point within ``limits.start_tolerance`` of the current state."""
    if list(traj.joint_names) != list(limits.names):
        raise LimitError(f"trajectory joints {traj.joint_names} are not {list(limits.names)}")
    if len(traj) == 0:
        raise LimitError("refused: the trajectory has no points")
    p, v, a = traj.positions, traj.velocities, traj.accelerations
    if not all(np.all(np.isfinite(x)) for x in (traj.times, p, v, a)):
        raise LimitError("refused: the trajectory has non-finite values")
    if traj.times[0] < 0 or np.any(np.diff(traj.times) <= 0):
        raise LimitError("refused: trajectory times must start at >= 0 s and strictly increase")
    if start is not None:
        gap = np.abs(p[0] - np.asarray(start, float))
        if gap.max() > limits.start_tolerance:
            i = int(gap.argmax())
            raise LimitError(
                f"refused: the trajectory starts {gap[i]:.4f} from the current "
                f"{limits.names[i]} (tolerance {limits.start_tolerance}): plan from the "
                "current joint state; nothing was moved"
            )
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
