"""The policy layer every grasp source plugs into (paper, Sec. V-B).

observation -> candidate points (FPS per instance) -> 6D pose per point (Darboux frame of
the cup-radius neighbourhood) -> safety margins (neighbouring instances, ground) -> score
(the one stage a policy supplies) -> ranking (best per object first, then the next-best
order, with non-maximum suppression by distance).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

from policy.observation import Observation
from policy.surface import GROUND_TOL, instance_ids
from sim.errors import ConfigError
from sim.grasp import Grasps
from sim.suction.cup import CupSpec
from sim.suction.sampling import darboux_frames, farthest_point_sampling

#: m: the safety margin counts a neighbour's points once per cube of this side
MARGIN_VOXEL = 0.004

# why a candidate was dropped before scoring
KEPT, ON_GROUND, NEAR_NEIGHBOUR = 0, 1, 2


@dataclass(frozen=True)
class LayerConfig:
    per_object: int = 48  #: FPS candidate points per instance
    spacing: float | None = None  #: m between candidates (default: half the cup radius)
    margin: float = 0.01  #: m of clearance from other instances around the cup and tool
    margin_points: int = 2  #: neighbour points inside the margin that drop a candidate
    #: m under the contact plane where a neighbour's point still counts (the lip's
    #: compression, the sensor's noise)
    margin_below: float = 0.003
    ground_tol: float = GROUND_TOL  #: m above the support plane still counted as ground
    nms_radius: float | None = None  #: m between kept grasps of one object (default: cup radius)
    min_score: float = 0.0  #: scores below are dropped
    seed: int = 0

    def __post_init__(self):
        # (field, CLI option where there is one, ok, rule)
        checks = (
            ("per_object", "--per-object", self.per_object >= 1, ">= 1"),
            ("spacing", None, self.spacing is None or self.spacing >= 0, ">= 0 m"),
            ("margin", None, self.margin >= 0, ">= 0 m"),
            ("margin_points", None, self.margin_points >= 1, ">= 1"),
            ("margin_below", None, self.margin_below >= 0, ">= 0 m"),
            ("ground_tol", None, self.ground_tol >= 0, ">= 0 m"),
            ("nms_radius", None, self.nms_radius is None or self.nms_radius >= 0, ">= 0 m"),
            ("min_score", "--min-score", 0.0 <= self.min_score <= 1.0, "in [0, 1]"),
        )
        for name, option, ok, rule in checks:
            value = getattr(self, name)
            # NaN fails every comparison above, so it is refused too
            if not ok:
                where = f"{name} ({option})" if option else name
                raise ConfigError(f"{where} must be {rule}, got {value}")


@dataclass
class Candidates:
    """Candidate points of an observation and their 6D suction poses."""

    index: np.ndarray  #: int64 (M,) into the observation's points
    grasps: Grasps
    #: int32 (N,) instance id of every observed point the candidates were made with, so a
    #: policy groups points by the same ids (None: the policy computes them)
    point_ids: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.index)

    def subset(self, sel) -> Candidates:
        return Candidates(self.index[sel], self.grasps.subset(sel), self.point_ids)


class Policy(Protocol):
    """A grasp source: scores candidates in [0, 1] (higher is better)."""

    name: str

    def score(self, obs: Observation, cand: Candidates, cup: CupSpec) -> np.ndarray: ...


@dataclass
class Prediction:
    """Ranked grasps: the first ``n_best`` are the best of each object (by score), the rest
    the next-best order to fall back on when a grasp cannot be planned."""

    grasps: Grasps
    scores: np.ndarray  #: float32 (K,), in rank order
    index: np.ndarray  #: int64 (K,) into the observation's points
    n_best: int
    policy: str
    timings: dict = field(default_factory=dict)  #: s per stage
    counts: dict = field(default_factory=dict)  #: candidates at each stage
    #: object id -> its candidates at each stage (candidates, on_ground, near_neighbour,
    #: below_min_score, ranked), so a caller can say why an object got no grasp
    per_object: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.scores)

    def why_empty(self) -> str | None:
        """Why no grasp was ranked (None when some were), from the stage counts."""
        if len(self):
            return None
        c = self.counts
        if c.get("objects", 1) == 0:
            return (
                f"no object in the observation: all {c['points']} points are ground or "
                "background (an empty table, or a cloud without masks whose points form no "
                "cluster above the support plane)"
            )
        if c["candidates"] == 0:
            return f"no candidate point on the {c['objects']} object(s)"
        return no_grasp_reason(c)

    def to_json(self, top: int | None = None) -> dict:
        k = len(self) if top is None else min(top, len(self))
        return dict(
            policy=self.policy,
            n_best=self.n_best,
            timings_s=self.timings,
            counts=self.counts,
            no_grasps_reason=self.why_empty(),
            grasps=[
                dict(
                    rank=i,
                    object_id=int(self.grasps.object_id[i]),
                    score=float(self.scores[i]),
                    position=self.grasps.position[i].tolist(),
                    approach=self.grasps.rotation[i, :, 0].tolist(),
                    rotation=self.grasps.rotation[i].tolist(),
                )
                for i in range(k)
            ],
        )


def no_grasp_reason(c: dict) -> str:
    """Why candidates with these stage counts (:attr:`Prediction.per_object`, or the
    totals) ranked none: the stage that dropped them."""
    if c["candidates"] == 0:
        return "no candidate point"
    margins = c["on_ground"] + c["near_neighbour"]
    if margins == c["candidates"]:
        return (
            f"all {c['candidates']} candidates were dropped by the safety margins "
            f"({c['on_ground']} on the ground, {c['near_neighbour']} too near a neighbour)"
        )
    return (
        f"all {c['candidates'] - margins} checked candidates scored below the minimum "
        f"score ({margins} more dropped by the safety margins)"
    )


def candidate_points(obs: Observation, cup: CupSpec, cfg: LayerConfig) -> np.ndarray:
    """Indices of FPS candidate points on every instance (never on the ground)."""
    ids = instance_ids(obs, cfg.ground_tol)
    spacing = cup.radius / 2 if cfg.spacing is None else cfg.spacing
    out = []
    for oid in np.unique(ids):
        if oid <= 0:
            continue
        sel = np.nonzero(ids == oid)[0]
        idx = farthest_point_sampling(
            obs.points[sel].astype(np.float64), cfg.per_object, spacing, seed=cfg.seed + int(oid)
        )
        out.append(sel[idx])
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def poses(
    obs: Observation, index: np.ndarray, radius: float, ground_tol: float = 0.005
) -> Candidates:
    """The 6D pose of each candidate point: Darboux frame of its instance's normals within
    ``radius``; the approach is the negative outward normal direction."""
    ids = instance_ids(obs, ground_tol)
    parts_i, parts_g = [], []
    for oid in np.unique(ids[index]):
        own = np.nonzero(ids == oid)[0]
        pick = index[ids[index] == oid]
        pts, nrm = obs.points[own].astype(np.float64), obs.normals[own].astype(np.float64)
        rot = darboux_frames(
            pts,
            nrm,
            obs.points[pick].astype(np.float64),
            obs.normals[pick].astype(np.float64),
            radius,
        )
        parts_i.append(pick)
        parts_g.append(Grasps(np.full(len(pick), oid), obs.points[pick], rot))
    if not parts_i:
        return Candidates(np.zeros(0, np.int64), Grasps.concat([]), ids)
    return Candidates(np.concatenate(parts_i), Grasps.concat(parts_g), ids)


def safety_margin(obs: Observation, cand: Candidates, cup: CupSpec, cfg: LayerConfig) -> np.ndarray:
    """int8 (M,) KEPT / ON_GROUND / NEAR_NEIGHBOUR.

    What the cup and the tool sweep: along the approach axis, from ``margin_below`` under
    the contact plane up to the cup's height a cylinder of the cup's radius + margin, then
    one of the tool's radius + margin over the tool's length. A candidate is dropped when
    ``margin_points`` or more points of another instance (one per :data:`MARGIN_VOXEL`
    cube) lie inside. Only the cup's side
    of the contact plane counts: a neighbour lower than the contact, however close
    sideways, is never reached (the previous rule, balls centred on the axis from the
    contact up, reached a ball's radius below the plane too, and dropped most candidates
    on the top of a tall object in a pile). Without instance masks the instances are
    Euclidean clusters, so touching objects are not told apart."""
    m = len(cand)
    out = np.zeros(m, np.int8)
    if m == 0:
        return out
    g = cand.grasps
    if obs.ground_z is not None:
        out[g.position[:, 2] < obs.ground_z + cfg.ground_tol] = ON_GROUND
    ids = instance_ids(obs, cfg.ground_tol)  # masks, or Euclidean clusters without them
    back = -g.approach  # from the contact out along the axis, where the cup and tool are
    r_cup, r_tool = cup.radius + cfg.margin, cup.tool_radius + cfg.margin
    h_cup, length = cup.height, cup.height + cup.tool_length
    objects = np.nonzero(ids > 0)[0]
    if len(objects) == 0:
        return out
    # obstacles: one point per instance and MARGIN_VOXEL cube (a bin frame's 90k points
    # become about a quarter, and the rule takes 0.4-0.9 s on 700-1200 candidates against
    # 0.25-0.5 s for the earlier ball counts, 2-4 s without the voxels)
    cell = np.floor(obs.points[objects] / MARGIN_VOXEL).astype(np.int64)
    cell -= cell.min(axis=0)
    code = (ids[objects].astype(np.int64) * (cell[:, 0].max() + 1) + cell[:, 0]) * (
        cell[:, 1].max() + 1
    ) + cell[:, 1]
    code = code * (cell[:, 2].max() + 1) + cell[:, 2]
    objects = objects[np.unique(code, return_index=True)[1]]
    # balls along the axis gather the points that may be inside (a superset: radius R of
    # the wider cylinder, spaced R / 2 apart, from margin_below under the plane up), then
    # each point is tested against the two cylinders exactly
    big = max(r_cup, r_tool)
    s = np.arange(-cfg.margin_below, length + big / 2, big / 2)
    reach = float(np.hypot(big, big / 4))  # covers the cylinder between two ball centres
    centres = g.position[:, None, :] + s[None, :, None] * back[:, None, :]
    ci_parts, pt_parts = [], []
    for oid in np.unique(g.object_id[out == KEPT]):
        # per object, a tree of the other objects' points: the balls then gather only what
        # may be in the way (a tree of all points returned each candidate's own surface, and
        # listing it cost 4x the whole rule on a 1200-candidate bin frame)
        others = objects[ids[objects] != oid]
        if len(others) == 0:
            continue
        mine = np.nonzero((g.object_id == oid) & (out == KEPT))[0]
        near = cKDTree(obs.points[others]).query_ball_point(
            centres[mine].reshape(-1, 3), reach, return_sorted=False
        )
        lengths = np.fromiter((len(x) for x in near), np.int64, len(near))
        if lengths.sum() == 0:
            continue
        pt_parts.append(others[np.concatenate([np.asarray(x, np.int64) for x in near if x])])
        ci_parts.append(np.repeat(np.repeat(mine, len(s)), lengths))
    if not ci_parts:
        return out
    ci, pt = np.concatenate(ci_parts), np.concatenate(pt_parts)
    d = obs.points[pt] - g.position[ci]
    t = np.einsum("ij,ij->i", d, back[ci])
    rho = np.linalg.norm(d - t[:, None] * back[ci], axis=1)
    inside = (t >= -cfg.margin_below) & (
        ((t <= h_cup) & (rho <= r_cup)) | ((t > h_cup) & (t <= length) & (rho <= r_tool))
    )
    # a point in two balls of one candidate is counted once
    key = np.unique(ci[inside] * len(obs.points) + pt[inside])
    counts = np.bincount(key // len(obs.points), minlength=m)
    out[(counts >= cfg.margin_points) & (out == KEPT)] = NEAR_NEIGHBOUR
    return out


def rank(grasps: Grasps, scores: np.ndarray, nms_radius: float) -> tuple[np.ndarray, int]:
    """(order, n_best): candidate indices, best per object first (by score), then the others
    by score; greedy non-maximum suppression drops a candidate within ``nms_radius`` of a
    better one on the same object. Ties go to the lower index, so the order is deterministic."""
    order = np.lexsort((np.arange(len(scores)), -np.asarray(scores, np.float64)))
    kept: list[int] = []
    by_obj: dict[int, list[int]] = {}
    for i in order:
        oid = int(grasps.object_id[i])
        mine = by_obj.setdefault(oid, [])
        if (
            mine
            and np.min(np.linalg.norm(grasps.position[mine] - grasps.position[i], axis=1))
            < nms_radius
        ):
            continue
        mine.append(int(i))
        kept.append(int(i))
    best = [v[0] for v in by_obj.values()]
    best.sort(key=lambda i: (-float(scores[i]), i))
    bset = set(best)
    rest = [i for i in kept if i not in bset]
    return np.array(best + rest, np.int64), len(best)


def predict(
    obs: Observation, policy: Policy, cup: CupSpec, cfg: LayerConfig = LayerConfig()
) -> Prediction:
    """Run the whole layer with ``policy`` as the score stage."""
    t0 = time.perf_counter()
    idx = candidate_points(obs, cup, cfg)
    cand = poses(obs, idx, cup.radius, cfg.ground_tol)
    t1 = time.perf_counter()
    why = safety_margin(obs, cand, cup, cfg)
    kept = cand.subset(why == KEPT)
    t2 = time.perf_counter()
    scores = (
        np.asarray(policy.score(obs, kept, cup), np.float32)
        if len(kept)
        else np.zeros(0, np.float32)
    )
    if scores.shape != (len(kept),):
        raise ValueError(
            f"policy {policy.name} returned {scores.shape} scores for {len(kept)} candidates"
        )
    t3 = time.perf_counter()
    good = scores >= cfg.min_score
    per_object = {}
    for oid in np.unique(cand.grasps.object_id):
        mine, kmine = cand.grasps.object_id == oid, kept.grasps.object_id == oid
        per_object[int(oid)] = dict(
            candidates=int(mine.sum()),
            on_ground=int((mine & (why == ON_GROUND)).sum()),
            near_neighbour=int((mine & (why == NEAR_NEIGHBOUR)).sum()),
            below_min_score=int((kmine & ~good).sum()),
            ranked=int((kmine & good).sum()),
        )
    kept, scores = kept.subset(good), scores[good]
    nms = cup.radius if cfg.nms_radius is None else cfg.nms_radius
    order, n_best = rank(kept.grasps, scores, nms)
    t4 = time.perf_counter()
    return Prediction(
        kept.grasps.subset(order),
        scores[order],
        kept.index[order],
        n_best,
        policy.name,
        timings=dict(
            sample_pose=t1 - t0, margin=t2 - t1, score=t3 - t2, rank=t4 - t3, total=t4 - t0
        ),
        counts=dict(
            points=len(obs),
            objects=int(np.unique(cand.point_ids[cand.point_ids > 0]).size),
            candidates=len(cand),
            on_ground=int((why == ON_GROUND).sum()),
            near_neighbour=int((why == NEAR_NEIGHBOUR).sum()),
            below_min_score=int((~good).sum()),
            ranked=len(order),
        ),
        per_object=per_object,
    )
