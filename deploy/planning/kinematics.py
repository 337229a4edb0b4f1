"""Forward and inverse kinematics of the suction Fetch (torso + 7-DoF arm).

The serial chain ``base_link`` -> ``suction_tip_link`` is read from the patched URDF. FK and
the geometric Jacobian are evaluated in batched numpy, written here because
pytorch-kinematics spends ~3 ms of per-call overhead on one Jacobian on this CPU (measured,
for any batch size), which alone would eat the 50 ms planning budget in a dozen IK
iterations; pytorch-kinematics stays the reference the tests check this FK against.

IK solves for the tip position and approach axis only: a suction cup is symmetric about its
axis, so the roll about the approach stays free (a 5-D task), which reaches more grasps than
fixing a roll. Damped least squares, batched over many seeds, with the joint limits enforced
at every step, compiled (:mod:`deploy.planning.ik_kernel`).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

from deploy.planning.ik_kernel import FIXED, PRISMATIC, REVOLUTE, dls_ik
from deploy.robot.fetch_model import ARM_JOINTS, TIP_LINK, FetchModel


@dataclass
class IKResult:
    q: np.ndarray | None  #: (8,) joint positions, None if no seed converged
    pos_err: float  #: m
    axis_err: float  #: rad
    iterations: int
    #: indices of the seeds that converged (the solve stops at the first iteration any
    #: does); () when none did
    converged: tuple[int, ...] = ()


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

    #: K and K @ K of the unit axis (Rodrigues: R = I + sin K + (1 - cos) K^2)
    skew: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False)

    def __post_init__(self):
        n = np.linalg.norm(self.axis)
        a = self.axis / n if n > 0 else np.zeros(3)  # a fixed joint's axis may be unset
        kx = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        self.skew = (kx, kx @ kx)


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (B,3) arrays (np.cross's axis handling costs 10x the
    arithmetic at B ~ 50)."""
    return np.stack(
        [
            u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1],
            u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
            u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0],
        ],
        axis=1,
    )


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
        self.urdf = model.urdf  #: the URDF file the chain was read from
        self.joints = _chain(model.urdf.read_text(), "base_link", TIP_LINK)
        moving = [j.name for j in self.joints if j.kind != "fixed"]
        if moving != ARM_JOINTS:
            raise RuntimeError(f"unexpected Fetch chain joints {moving}; expected {ARM_JOINTS}")
        self.base = np.asarray(base_pose, float)
        self.base_inv = np.linalg.inv(self.base)
        self.limits = np.asarray(limits, float)  #: (8,2) lower, upper
        self._make_steps()
        self._compiled = self._kernel_chain()

    def _frames(self, q: np.ndarray, links: bool = False):
        """Tip poses (B,4,4); per moving joint (its index in q, its kind, its world axis
        (B,3), its world origin (B,3)); and, with ``links``, the world pose (B,4,4) of every
        link of the chain. Rotations and translations are carried apart (no 4x4 products),
        fixed joints are folded into the next moving joint's origin unless the links are
        asked for, and the cross products are written out: np.cross and np.tile cost more
        than the arithmetic at these sizes, and IK evaluates this 10-150 times a solve."""
        b = len(q)
        rot = np.broadcast_to(self.base[:3, :3], (b, 3, 3))
        pos = np.broadcast_to(self.base[:3, 3], (b, 3))
        moving, poses = [], {}
        steps = self._steps_links if links else self._steps
        for k, kind, o_rot, o_pos, axis, (kx, kx2), child in steps:
            pos = pos + rot @ o_pos
            rot = rot @ o_rot
            if k is not None:
                axis_w = rot @ axis
                moving.append((k, kind, axis_w, pos))
                if kind == "prismatic":
                    pos = pos + q[:, k, None] * axis_w
                else:
                    th = q[:, k]
                    r = (
                        np.eye(3)
                        + np.sin(th)[:, None, None] * kx
                        + (1.0 - np.cos(th))[:, None, None] * kx2
                    )
                    rot = rot @ r
            if links:
                m = np.zeros((b, 4, 4))
                m[:, :3, :3], m[:, :3, 3], m[:, 3, 3] = rot, pos, 1.0
                poses[child] = m
        tip = np.zeros((b, 4, 4))
        tip[:, :3, :3], tip[:, :3, 3], tip[:, 3, 3] = rot, pos, 1.0
        return tip, moving, poses

    def _make_steps(self):
        """The chain as steps (q index or None, kind, origin rotation, origin translation,
        axis, skew, child link): every joint (for the link poses), and with the fixed joints
        folded into the following step's origin (for FK and the Jacobian)."""
        self._steps_links, self._steps = [], []
        acc = np.eye(4)
        k = 0
        for j in self.joints:
            moves = j.kind != "fixed"
            step = (k if moves else None, j.kind, j.origin[:3, :3], j.origin[:3, 3])
            self._steps_links.append((*step, j.axis, j.skew, j.child))
            acc = acc @ j.origin
            if moves:
                self._steps.append((k, j.kind, acc[:3, :3], acc[:3, 3], j.axis, j.skew, j.child))
                acc = np.eye(4)
                k += 1
        if not np.allclose(acc, np.eye(4)):  # fixed joints after the last moving one
            self._steps.append((None, "fixed", acc[:3, :3], acc[:3, 3], None, (None, None), ""))

    def _kernel_chain(self) -> tuple:
        """The folded chain as the arrays :func:`deploy.planning.ik_kernel.dls_ik` takes:
        base rotation and translation, then per step kind, origin rotation, origin
        translation, axis and joint index."""
        kinds, o_rot, o_pos, axes, qidx = [], [], [], [], []
        for k, kind, r, t, axis, _, _ in self._steps:
            kinds.append(FIXED if k is None else PRISMATIC if kind == "prismatic" else REVOLUTE)
            o_rot.append(r)
            o_pos.append(t)
            unit = np.zeros(3) if axis is None else np.asarray(axis, float)
            axes.append(unit / np.linalg.norm(unit) if unit.any() else unit)
            qidx.append(-1 if k is None else k)
        c = np.ascontiguousarray
        return (
            c(self.base[:3, :3]),
            c(self.base[:3, 3]),
            np.array(kinds, np.int64),
            c(np.array(o_rot, float)),
            c(np.array(o_pos, float)),
            c(np.array(axes, float)),
            np.array(qidx, np.int64),
        )

    def fk(self, q: np.ndarray) -> np.ndarray:
        """(..., 4, 4) tip poses in the world frame for joint positions (..., 8)."""
        q = np.asarray(q, float)
        tip, _, _ = self._frames(q.reshape(-1, 8))
        return tip.reshape(*q.shape[:-1], 4, 4)

    def link_poses(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """World poses (N,4,4) of every link of the chain for joint positions (N,8)."""
        _, _, poses = self._frames(np.atleast_2d(np.asarray(q, float)), links=True)
        return poses

    def jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B,6,8) geometric Jacobian of the tip in the world frame (linear; angular), and the
        (B,4,4) tip poses."""
        q = np.atleast_2d(np.asarray(q, float))
        tip, moving, _ = self._frames(q)
        jac = np.zeros((len(q), 6, 8))
        p_tip = tip[:, :3, 3]
        for k, kind, axis_w, origin_w in moving:
            if kind == "prismatic":
                jac[:, :3, k] = axis_w
            else:
                jac[:, :3, k] = _cross(axis_w, p_tip - origin_w)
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
        stall_window: int = 20,
        stall_gain: float = 0.9,
        fixed: dict[int, float] | None = None,
    ) -> IKResult:
        """Joint positions putting the tip at ``position`` (world, m) with its +x axis along
        ``approach``; among the converged seeds, the solution closest to the first seed.
        ``fixed``: joint index -> position those joints keep (their limits pinched there).

        A solve that has stalled is given up before ``max_iter``: when the best seed's
        error (position m + 0.1 x axis rad) is no lower than ``stall_gain`` times what it
        was ``stall_window`` iterations before (seeds pinned at joint limits, a target out
        of reach). Converging solves shrink it geometrically; the stalled ones used to
        run all 150 iterations and took most of the planning time."""
        p = np.asarray(position, float)
        a = np.asarray(approach, float) / np.linalg.norm(approach)
        seeds = np.ascontiguousarray(np.atleast_2d(np.asarray(seeds, float)))
        lo, hi = self.limits[:, 0].copy(), self.limits[:, 1].copy()
        for k, v in (fixed or {}).items():  # a joint held where it is: its limits pinched
            lo[k] = hi[k] = min(max(float(v), self.limits[k, 0]), self.limits[k, 1])
        q, done, pos_err, ang, it = dls_ik(
            seeds,
            lo,
            hi,
            p,
            a,
            *self._compiled,
            pos_tol,
            axis_tol,
            max_iter,
            damping,
            max_step,
            stall_window,
            stall_gain,
        )
        if not done.any():
            i = int(np.argmin(pos_err + 0.1 * ang))
            return IKResult(None, float(pos_err[i]), float(ang[i]), it)
        ok = np.nonzero(done)[0]
        ref = seeds[0]
        i = int(ok[np.argmin(np.abs(q[ok] - ref).sum(axis=1))])
        return IKResult(q[i].copy(), float(pos_err[i]), float(ang[i]), it, tuple(map(int, ok)))
