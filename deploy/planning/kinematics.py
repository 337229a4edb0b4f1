"""Forward and inverse kinematics of the suction Fetch (torso + 7-DoF arm).

The serial chain ``base_link`` -> ``suction_tip_link`` is read from the patched URDF. FK and
the geometric Jacobian are evaluated in batched numpy, written here because
pytorch-kinematics spends ~3 ms of per-call overhead on one Jacobian on this CPU (measured,
for any batch size), which alone would eat the 50 ms planning budget in a dozen IK
iterations; pytorch-kinematics stays the reference the tests check this FK against.

IK solves for the tip position and approach axis only: a suction cup is symmetric about its
axis, so the roll about the approach stays free (a 5-D task), which reaches more grasps than
fixing a roll. Damped least squares, batched over many seeds, with the joint limits enforced
at every step.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from deploy.robot.fetch_model import ARM_JOINTS, TIP_LINK, FetchModel


@dataclass
class IKResult:
    q: np.ndarray | None  #: (8,) joint positions, None if no seed converged
    pos_err: float  #: m
    axis_err: float  #: rad
    iterations: int


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


@dataclass
class _Joint:
    name: str
    child: str
    origin: np.ndarray  #: (4,4) parent link -> joint frame
    axis: np.ndarray  #: (3,) in the joint frame
    kind: str  #: revolute | continuous | prismatic | fixed


def _chain(urdf_text: str, root: str, tip: str) -> list[_Joint]:
    robot = ET.fromstring(urdf_text)
    by_child = {}
    for j in robot.iter("joint"):
        o = j.find("origin")
        t = np.eye(4)
        if o is not None:
            t[:3, :3] = _rpy_matrix([float(v) for v in o.get("rpy", "0 0 0").split()])
            t[:3, 3] = [float(v) for v in o.get("xyz", "0 0 0").split()]
        ax = j.find("axis")
        axis = (
            np.array([float(v) for v in ax.get("xyz").split()])
            if ax is not None
            else np.array([1.0, 0, 0])
        )
        child = j.find("child").get("link")
        by_child[child] = (
            j.find("parent").get("link"),
            _Joint(j.get("name"), child, t, axis, j.get("type")),
        )
    out, link = [], tip
    while link != root:
        if link not in by_child:
            raise RuntimeError(f"no joint chain from {root} to {tip} in the URDF")
        link, joint = by_child[link]
        out.append(joint)
    return out[::-1]


class FetchKinematics:
    """Kinematics of ``base_link`` -> ``suction_tip_link``; world poses via ``base_pose``."""

    def __init__(self, model: FetchModel, base_pose: np.ndarray, limits: np.ndarray):
        self.joints = _chain(model.urdf.read_text(), "base_link", TIP_LINK)
        moving = [j.name for j in self.joints if j.kind != "fixed"]
        if moving != ARM_JOINTS:
            raise RuntimeError(f"unexpected Fetch chain joints {moving}; expected {ARM_JOINTS}")
        self.base = np.asarray(base_pose, float)
        self.base_inv = np.linalg.inv(self.base)
        self.limits = np.asarray(limits, float)  #: (8,2) lower, upper

    def _frames(self, q: np.ndarray):
        """Per joint: (B,4,4) world pose of its frame after its motion, plus the axis data."""
        b = len(q)
        t = np.broadcast_to(self.base, (b, 4, 4)).copy()
        out, k = [], 0
        for j in self.joints:
            t = t @ j.origin
            axis_w = t[:, :3, :3] @ j.axis
            origin_w = t[:, :3, 3].copy()
            if j.kind in ("revolute", "continuous"):
                th = q[:, k]
                a = j.axis / np.linalg.norm(j.axis)
                kx = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
                r = (
                    np.eye(3)
                    + np.sin(th)[:, None, None] * kx
                    + (1 - np.cos(th))[:, None, None] * (kx @ kx)
                )
                m = np.tile(np.eye(4), (b, 1, 1))
                m[:, :3, :3] = r
                t = t @ m
                out.append((j, k, axis_w, origin_w))
                k += 1
            elif j.kind == "prismatic":
                m = np.tile(np.eye(4), (b, 1, 1))
                m[:, :3, 3] = q[:, k, None] * j.axis
                t = t @ m
                out.append((j, k, axis_w, origin_w))
                k += 1
            out_pose = t.copy()
            out.append((j, None, None, out_pose))
        return t, out

    def fk(self, q: np.ndarray) -> np.ndarray:
        """(..., 4, 4) tip poses in the world frame for joint positions (..., 8)."""
        q = np.asarray(q, float)
        tip, _ = self._frames(q.reshape(-1, 8))
        return tip.reshape(*q.shape[:-1], 4, 4)

    def link_poses(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """World poses (N,4,4) of every link of the chain for joint positions (N,8)."""
        _, frames = self._frames(np.atleast_2d(np.asarray(q, float)))
        return {j.child: pose for j, k, _, pose in frames if k is None}

    def jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B,6,8) geometric Jacobian of the tip in the world frame (linear; angular), and the
        (B,4,4) tip poses."""
        q = np.atleast_2d(np.asarray(q, float))
        tip, frames = self._frames(q)
        jac = np.zeros((len(q), 6, 8))
        p_tip = tip[:, :3, 3]
        for j, k, axis_w, origin_w in frames:
            if k is None:
                continue
            if j.kind == "prismatic":
                jac[:, :3, k] = axis_w
            else:
                jac[:, :3, k] = np.cross(axis_w, p_tip - origin_w)
                jac[:, 3:, k] = axis_w
        return jac, tip

    def ik(
        self,
        position: np.ndarray,
        approach: np.ndarray,
        seeds: np.ndarray,
        pos_tol: float = 1e-3,
        axis_tol: float = 0.01,
        max_iter: int = 150,
        damping: float = 0.05,
        max_step: float = 0.3,
    ) -> IKResult:
        """Joint positions putting the tip at ``position`` (world, m) with its +x axis along
        ``approach``; among the converged seeds, the solution closest to the first seed."""
        p = np.asarray(position, float)
        a = np.asarray(approach, float) / np.linalg.norm(approach)
        q = np.clip(
            np.atleast_2d(np.asarray(seeds, float)).copy(), self.limits[:, 0], self.limits[:, 1]
        )
        lam2 = damping**2 * np.eye(6)
        it, done = 0, np.zeros(len(q), bool)
        while it < max_iter:
            it += 1
            jac, tip = self.jacobian(q)
            e_p = p - tip[:, :3, 3]
            x = tip[:, :3, 0]
            e_r = np.cross(x, a)  # no component along the axis: the roll stays free
            pos_err = np.linalg.norm(e_p, axis=1)
            ang = np.arccos(np.clip(x @ a, -1.0, 1.0))
            done = (pos_err < pos_tol) & (ang < axis_tol)
            if done.any():
                break
            err = np.concatenate([e_p, e_r], axis=1)
            jt = np.transpose(jac, (0, 2, 1))
            dq = (jt @ np.linalg.solve(jac @ jt + lam2, err[:, :, None]))[:, :, 0]
            scale = np.minimum(1.0, max_step / np.maximum(np.abs(dq).max(axis=1), 1e-12))
            q = np.clip(q + dq * scale[:, None], self.limits[:, 0], self.limits[:, 1])
        if not done.any():
            i = int(np.argmin(pos_err + 0.1 * ang))
            return IKResult(None, float(pos_err[i]), float(ang[i]), it)
        ok = np.nonzero(done)[0]
        ref = np.atleast_2d(seeds)[0]
        i = int(ok[np.argmin(np.abs(q[ok] - ref).sum(axis=1))])
        return IKResult(q[i].copy(), float(pos_err[i]), float(ang[i]), it)
