"""More than one look at the pile: head views fused in the table frame.

The policies score one organised depth image at a time (the seal models cast their rays on
the range image's surface, and the sensor's noise is known per pixel), so each view is
scored on its own. What the views share is geometry, fused in the table frame with each
frame's own camera pose (TF at the frame's head joint state, and the calibration where one
is loaded):

- instances are matched across views by their points (an instance of a later view whose
  points lie on a fused instance is that object; the segmenter's ids hold for one frame);
- the planner's collision cloud, the loads (what rests on what), the carried volume and
  the weight estimate of each object use all the views' points;
- the candidates of all views are ranked together, best of each object first.

The head is the Fetch's pan-tilt unit; the torso already holds the camera near its top
(0.386 of 0.4 m at the rest pose), so the views here are head poses. A pan moves the
camera ~6 cm sideways (it sits off the pan axis) and the arm at rest hides a different
part of the table from each.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.errors import ConfigError

#: the view modes of :class:`ViewConfig`
VIEW_MODES = ("single", "fallback", "always")


@dataclass(frozen=True)
class ViewConfig:
    """Which views an attempt takes (``deploy pick-all --views``)."""

    #: "single": the head's one view per attempt; "fallback": the extra views too when the
    #: first shows no target or none of its grasps can be planned (so a run ends only once
    #: every view agrees); "always": every view on every attempt
    mode: str = "fallback"
    #: one extra view per (pan, tilt) offset (rad) from the head pose of the first view;
    #: the head goes back to that pose afterwards
    offsets: tuple[tuple[float, float], ...] = ((0.35, 0.08), (-0.35, 0.08))
    #: in "fallback", when no view from the rest pose shows anything plannable either, the
    #: arm moves to the workspace's ``aside`` pose (out of the projector's light), the
    #: views are taken again from there, and the arm goes back (a workspace without one:
    #: never)
    aside: bool = True
    #: m: two views' points this close are the same surface (the calibration error moves a
    #: view by a few mm, the depth noise by a few more at 1 m)
    match_radius: float = 0.008
    #: share of an instance's points on one fused instance that makes them the same object
    min_overlap: float = 0.3
    #: every k-th pixel of an instance is matched (speed; ~2 mm apart at 1 m with k = 4)
    match_stride: int = 4

    def __post_init__(self):
        if self.mode not in VIEW_MODES:
            raise ConfigError(
                f"--views {self.mode!r}: choose one of {', '.join(VIEW_MODES)} "
                "(single: one view; fallback: more views when one shows nothing plannable; "
                "always: every view each attempt)"
            )
        for off in self.offsets:
            if len(off) != 2 or not all(np.isfinite(off)) or max(map(abs, off)) > 1.2:
                raise ConfigError(
                    f"view offset {off}: (pan, tilt) rad from the first view, each within +-1.2 rad"
                )
        if not self.match_radius > 0 or not 0 < self.min_overlap <= 1 or self.match_stride < 1:
            raise ConfigError(
                f"view matching: match_radius {self.match_radius} m must be > 0, min_overlap "
                f"{self.min_overlap} in (0, 1], match_stride {self.match_stride} >= 1"
            )

    @property
    def extra(self) -> bool:
        """Whether this configuration ever takes more than one view."""
        return self.mode != "single" and bool(self.offsets)


def instance_points(
    labels: np.ndarray, pts: np.ndarray, valid: np.ndarray, stride: int = 1
) -> dict[int, np.ndarray]:
    """id -> the world points (M,3) of instance ``id`` of a label image (H,W), from the
    frame's back-projection ``pts`` (H*W,3) / ``valid`` (H*W,); every ``stride``-th pixel."""
    lab = np.asarray(labels).reshape(-1)
    keep = valid & (lab > 0)
    if stride > 1:
        keep &= (np.arange(len(lab)) % stride) == 0
    idx = np.nonzero(keep)[0]
    out: dict[int, np.ndarray] = {}
    order = np.argsort(lab[idx], kind="stable")
    ids, starts = np.unique(lab[idx][order], return_index=True)
    for k, oid in enumerate(ids):
        end = starts[k + 1] if k + 1 < len(ids) else len(order)
        out[int(oid)] = pts[idx[order[starts[k] : end]]]
    return out


class InstanceFusion:
    """Instances of several views under one set of ids.

    The first view's ids are kept. An instance of a later view takes the id of the fused
    instance most of its points lie on (within ``match_radius`` m, at least ``min_overlap``
    of its points); otherwise it is new (the next free id): an object the first view did
    not see. Two instances of one view on one fused instance both take its id (a view that
    split an object)."""

    def __init__(self, match_radius: float = 0.008, min_overlap: float = 0.3):
        self.match_radius, self.min_overlap = match_radius, min_overlap
        self.points = np.zeros((0, 3))
        self.ids = np.zeros(0, np.int32)

    def add(self, parts: dict[int, np.ndarray]) -> dict[int, int]:
        """Fuse one view's instances (id -> world points); its id -> the fused id."""
        from scipy.spatial import cKDTree

        mapping: dict[int, int] = {}
        if not len(self.points):
            mapping = {i: i for i in parts}
        else:
            tree = cKDTree(self.points)
            nxt = int(self.ids.max()) + 1
            for i, p in sorted(parts.items()):
                d, j = tree.query(p, distance_upper_bound=self.match_radius)
                hit = self.ids[j[np.isfinite(d)]]
                best, share = -1, 0.0
                if len(hit):
                    u, c = np.unique(hit, return_counts=True)
                    best, share = int(u[np.argmax(c)]), float(c.max()) / len(p)
                if share >= self.min_overlap:
                    mapping[i] = best
                else:
                    mapping[i], nxt = nxt, nxt + 1
        for i, p in parts.items():
            self.points = np.concatenate([self.points, p])
            self.ids = np.concatenate([self.ids, np.full(len(p), mapping[i], np.int32)])
        return mapping


def relabel(labels: np.ndarray, mapping: dict[int, int]) -> np.ndarray:
    """A label image with its ids replaced by ``mapping`` (ids not in it become 0)."""
    lab = np.asarray(labels)
    lut = np.zeros(int(max([lab.max(initial=0), *mapping])) + 1, np.int32)
    for a, b in mapping.items():
        lut[a] = b
    return lut[np.maximum(lab, 0)]


def merge_ranked(parts: list[tuple[object, np.ndarray]]):
    """Ranked grasps of several views (each (Grasps, scores) in its policy's order) as one
    list in the layer's order (:class:`policy.layer.Prediction`): the best grasp of each
    object first, by score, then the rest by score. Returns (Grasps, scores, view of each)."""
    from sim.grasp import Grasps

    grasps = Grasps.concat([g for g, _ in parts])
    scores = np.concatenate([np.asarray(s, float) for _, s in parts]) if parts else np.zeros(0)
    view = np.concatenate([np.full(len(s), k) for k, (_, s) in enumerate(parts)]).astype(int)
    if not len(grasps):
        return grasps, scores, view
    by_score = np.argsort(-scores, kind="stable")
    first = np.zeros(len(scores), bool)
    _, best = np.unique(grasps.object_id[by_score], return_index=True)
    first[by_score[best]] = True
    order = np.lexsort((-scores, ~first))
    return grasps.subset(order), scores[order], view[order]


def head_motion(q0: np.ndarray, q1: np.ndarray, limits, dt: float = 1.0 / 60.0):
    """A jerk-limited rest-to-rest head trajectory q0 -> q1 (pan, tilt; ruckig) within
    ``limits`` (:class:`deploy.planning.limits.RobotLimits` of the head joints)."""
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    from deploy.types import JointTrajectory

    n = len(q0)
    inp = InputParameter(n)
    inp.current_position = list(map(float, q0))
    inp.target_position = list(map(float, q1))
    inp.current_velocity = inp.current_acceleration = [0.0] * n
    inp.target_velocity = inp.target_acceleration = [0.0] * n
    inp.max_velocity = list(map(float, limits.velocity))
    inp.max_acceleration = list(map(float, limits.acceleration))
    inp.max_jerk = list(map(float, limits.jerk))
    traj = Trajectory(n)
    if Ruckig(n).calculate(inp, traj) not in (Result.Working, Result.Finished):
        raise RuntimeError(f"ruckig could not plan the head motion {q0} -> {q1}")
    m = max(2, int(np.ceil(traj.duration / dt)) + 1)
    ts = np.linspace(0.0, max(traj.duration, dt), m)
    p, v, a = (np.zeros((m, n)) for _ in range(3))
    for i, t in enumerate(ts):
        p[i], v[i], a[i] = traj.at_time(float(t))
    return JointTrajectory(list(limits.names), ts, p, v, a)
