"""The policies: three that need no training, analytic (the dataset pipeline as a
model-based strategy), the paper's normal-variance baseline and Dex-Net 3.0's seal + wrench
model, and the learned one, Sim-Suction-PointNet (torch is imported only when it runs).

Each supplies only the score stage of :mod:`policy.layer`."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from policy.layer import Candidates
from policy.observation import Observation
from policy.surface import instance_ids, observed_geometry, resolution_at
from policy.wrench import WrenchConfig, robust_wrench_resistance
from sim.errors import ConfigError
from sim.suction import seal
from sim.suction.collision_check import collision_check
from sim.suction.cup import CupSpec


def _ids(obs: Observation, cand: Candidates) -> np.ndarray:
    """(N,) instance ids of the observed points, those the candidates were made with."""
    return instance_ids(obs) if cand.point_ids is None else cand.point_ids


def _centroids(obs: Observation, cand: Candidates) -> np.ndarray:
    """(M,3) centre-of-mass estimate of each candidate's instance: the centre of the bounding
    box of its observed points. Less biased by a partial view than their mean, which leans
    towards the densely seen surfaces facing the camera."""
    ids = _ids(obs, cand)
    out = np.zeros((len(cand), 3))
    for oid in np.unique(cand.grasps.object_id):
        p = obs.points[ids == oid]
        out[cand.grasps.object_id == oid] = 0.5 * (p.min(axis=0) + p.max(axis=0))
    return out


#: m from the crop's sides, px from the image's edge within which an object's points mean
#: that it continues beyond what was observed
CUT_OFF_M, CUT_OFF_PX = 0.003, 2


def _cut_off(obs: Observation, cand: Candidates) -> np.ndarray:
    """bool (M,): the candidate's object is cut off by the crop's sides or the image's
    edge, so it is seen only in part and its centre of mass may lie anywhere beyond."""
    ids = _ids(obs, cand)
    near = np.zeros(len(obs), bool)
    if obs.crop is not None:
        lo, hi = np.asarray(obs.crop, float)
        xy = obs.points[:, :2]
        near |= np.any((xy < lo[:2] + CUT_OFF_M) | (xy > hi[:2] - CUT_OFF_M), axis=1)
    v = obs.view
    if v is not None and getattr(v, "depth", None) is not None:
        c2w, K = np.asarray(v.cam_to_world, float), np.asarray(v.K, float)
        pc = (obs.points - c2w[:3, 3]) @ c2w[:3, :3]
        z = np.maximum(pc[:, 2], 1e-6)
        u, vv = K[0, 0] * pc[:, 0] / z + K[0, 2], K[1, 1] * pc[:, 1] / z + K[1, 2]
        h, w = np.shape(v.depth)
        e = CUT_OFF_PX
        near |= (u < e) | (u > w - 1 - e) | (vv < e) | (vv > h - 1 - e)
    cut = np.unique(ids[near & (ids > 0)])
    return np.isin(cand.grasps.object_id, cut)


#: how many standard deviations of what the sensor resolves (:func:`resolution_at`) a seal
#: edge or spring may change by before it counts as strain (both seal policies)
STRAIN_SIGMAS = 3.0


def slope_tolerance(
    obs: Observation, cand: Candidates, sigmas: float = STRAIN_SIGMAS
) -> np.ndarray | None:
    """(M,) of surface slope the sensor cannot resolve at each candidate: ``sigmas`` times
    the standard deviation of the estimated surface's slope there (the Sim-Suction ring
    edges span a millimetre or less: their length change is a local slope); None for
    exact depth, so that the seal model runs exactly as on the meshes."""
    res = resolution_at(obs, cand.grasps.position)
    return sigmas * res.slope if np.any(res.slope > 0) else None


def length_tolerance(
    obs: Observation, cand: Candidates, sigmas: float = STRAIN_SIGMAS
) -> np.ndarray | None:
    """(M,) m of spring length change the sensor cannot resolve at each candidate:
    ``sigmas`` times the standard deviation of the difference of two independent depth
    estimates there (the DexNet springs span centimetres, beyond the estimate's window);
    None for exact depth."""
    res = resolution_at(obs, cand.grasps.position)
    return sigmas * np.sqrt(2.0) * res.depth if np.any(res.depth > 0) else None


#: how many standard deviations of the estimated surface's depth the hits under the lip may
#: depart from their quadric before the surface counts as not smooth there (a crease or a
#: step the estimate rounds off; :data:`sim.suction.seal.ROUGH`). Measured on the first
#: looks of ten level-2 bins (Carmine, calibrated; ``benchmarks/seal_truth.py``): on
#: smooth surfaces the residual is 0.78 sigma (median; 99th percentile 1.18), on the 27
#: ranked grasps that fail on the true meshes, all but one within the lip's radius of a
#: bottle's shoulder or rim, 1.09 (median; 1.5-2.2 within 10 mm of the edge). 1.2 caught
#: 19 of the 27 and lost 2 of 343 sealing grasps
ROUGH_SIGMAS = 1.2
#: m past the lip over which the surface must be as smooth (the roughness test run on a ring
#: this much wider): the estimate spreads a crease into a bend that a quadric over the lip
#: alone can fit. Off (0) by default: 3 mm cut the ranked grasps failing the true seal on
#: level-2 first looks (calibrated Carmine, seeds 1000-1009, where it was chosen) from 8 of
#: 287 to 3, but held out and at level 1 it changed 2 of 600 to 2, and six level-2 bins
#: picked no more (docs/policies.md, "And 3 mm past it")
ROUGH_MARGIN = 0.0


def roughness_tolerance(
    obs: Observation, cand: Candidates, sigmas: float = ROUGH_SIGMAS
) -> np.ndarray | None:
    """(M,) m of the hits' RMS departure from a smooth surface that the estimate's noise
    explains at each candidate: ``sigmas`` times the standard deviation of its depth
    there; None for exact depth (the seal model judges every edge in full there)."""
    res = resolution_at(obs, cand.grasps.position)
    return sigmas * res.depth if np.any(res.depth > 0) else None


def _lever(cand: Candidates, com: np.ndarray) -> np.ndarray:
    """(M,) horizontal distance (m) from the contact to the centre of mass: the lever arm of
    the object's weight about the cup, whatever the approach direction."""
    return np.linalg.norm((com - cand.grasps.position)[:, :2], axis=1)


@dataclass
class AnalyticPolicy:
    """Object-aware candidates, Q_collision and the 960-ray Sim-Suction seal model on the
    observed surface. A candidate that fails either check scores 0; one that passes scores
    in [0.5, 1]: higher for a smaller seal strain and a shorter lever arm of the object's
    weight (the observed centroid's horizontal distance from the contact; the dynamics the
    dataset checks in simulation cannot be run on a cloud without masses). An object cut
    off by the crop or the image's edge has an unknown centroid: its lever term is the
    worst (0), so that a grasp on the sliver seen does not win by it. On a surface
    estimated from noisy depth, strain is judged against what the sensor resolves there
    (:data:`STRAIN_SIGMAS`, :func:`policy.surface.resolution_at`), and a lip whose hits
    depart from a smooth surface by more than the noise explains fails (a crease the
    estimate rounds off, :data:`ROUGH_SIGMAS`)."""

    name: str = "analytic"
    strain_weight: float = 0.25
    lever_weight: float = 0.25
    lever_scale: float = 0.03  #: m of lever arm that halves the lever term
    mesh_step: int = 1  #: pixel step of the range-image mesh
    strain_sigmas: float = STRAIN_SIGMAS  #: sensor sigmas a ring edge may change unjudged
    #: depth sigmas the lip's hits may depart from a smooth surface (:data:`ROUGH_SIGMAS`)
    rough_sigmas: float = ROUGH_SIGMAS
    #: m past the lip radius over which the surface must be smooth too (:data:`ROUGH_MARGIN`)
    rough_margin: float = ROUGH_MARGIN

    def score(self, obs: Observation, cand: Candidates, cup: CupSpec) -> np.ndarray:
        geom = observed_geometry(obs, self.mesh_step, _ids(obs, cand))
        g = cand.grasps
        ok = collision_check(geom, g, cup).ok
        rough = roughness_tolerance(obs, cand, self.rough_sigmas)
        ss = seal.simsuction_seal(
            geom,
            g,
            cup,
            slope_tolerance=slope_tolerance(obs, cand, self.strain_sigmas),
            roughness_tolerance=rough,
        )
        ok &= ss.ok
        if self.rough_margin > 0 and rough is not None and ok.any():  # off by default
            wide = replace(cup, radius=cup.radius + self.rough_margin)
            k = np.flatnonzero(ok)
            ok[k[seal.lip_roughness(geom, g.subset(k), wide) > rough[k]]] = False
        quality = np.clip(1.0 - ss.max_strain / cup.deformation_threshold, 0.0, 1.0)
        lever = 1.0 / (1.0 + _lever(cand, _centroids(obs, cand)) / self.lever_scale)
        lever = np.where(_cut_off(obs, cand), 0.0, lever)
        base = 1.0 - self.strain_weight - self.lever_weight
        return np.where(ok, base + self.strain_weight * quality + self.lever_weight * lever, 0.0)


@dataclass
class BaselinePolicy:
    """The paper's normal-variance baseline: the variance of the normals within a 1.5 cm ball
    (ground points removed with the instance masks); flat is good. Score = 1 - variance,
    variance = 1 - |mean normal|^2 in [0, 1]. Noise-free simulated normals make every flat
    patch score exactly 1, so ties go to the ball holding more points (the interior of a
    face rather than a sliver at its silhouette): a 1e-3 tie-break, not a new criterion."""

    name: str = "baseline"
    radius: float = 0.015

    def score(self, obs: Observation, cand: Candidates, cup: CupSpec) -> np.ndarray:
        keep = _ids(obs, cand) > 0
        pts, nrm = obs.points[keep], obs.normals[keep]
        tree = cKDTree(pts)
        nb = tree.query_ball_point(cand.grasps.position, self.radius)
        out = np.zeros(len(cand))
        support = np.array([len(idx) for idx in nb], float)
        for i, idx in enumerate(nb):
            if idx:
                mean = nrm[idx].mean(axis=0)
                out[i] = float(mean @ mean)  # 1 - variance
        tie = 1e-3 * (1.0 - support / max(support.max(), 1.0))
        return np.clip(out - tie, 0.0, 1.0)


@dataclass
class DexNetPolicy:
    """Dex-Net 3.0: the 8-vertex spring seal model (target only, perimeter only by default)
    and robust wrench resistance of the object's weight (closed-form QP, see
    :mod:`policy.wrench`), with the observed centroid as centre of mass. A sealing
    candidate scores 0.5 + 0.4 * P(resist) + 0.1 * (1 - strain / threshold): the robust
    wrench term decides, the spring strain breaks its ties; a non-sealing one scores 0.
    On noisy depth a spring may change length by :data:`STRAIN_SIGMAS` sigmas of what the
    sensor resolves before the seal counts as broken."""

    name: str = "dexnet"
    check_interior: bool = False
    wrench: WrenchConfig = field(default_factory=WrenchConfig)
    mesh_step: int = 1
    strain_sigmas: float = STRAIN_SIGMAS  #: sensor sigmas a spring may change unjudged

    def score(self, obs: Observation, cand: Candidates, cup: CupSpec) -> np.ndarray:
        geom = observed_geometry(obs, self.mesh_step, _ids(obs, cand))
        g = cand.grasps
        dn = seal.dexnet_seal(geom, g, cup, check_interior=self.check_interior)
        tol = length_tolerance(obs, cand, self.strain_sigmas)
        # the verdict allows for what the sensor cannot resolve; the tie-breaking quality
        # keeps the strain as measured, whose noise part (a few % on centimetre springs)
        # is alike for all candidates, so that flatter surfaces still rank first
        ok = dn.ok
        if tol is not None:
            tolerant = seal.dexnet_seal(
                geom, g, cup, check_interior=self.check_interior, tolerance=tol
            )
            ok = tolerant.ok
        p = robust_wrench_resistance(g, _centroids(obs, cand), cup.radius, self.wrench)
        quality = np.clip(1.0 - dn.max_strain / cup.deformation_threshold, 0.0, 1.0)
        return np.where(ok, 0.5 + 0.4 * p + 0.1 * quality, 0.0)


@dataclass
class PointNetPolicy:
    """Sim-Suction-PointNet: the learned point-wise affordance. Each candidate scores the
    network's output at its point, run on the observed cloud in the crops it was trained
    on (:mod:`policy.pointnet.infer`); the layer's poses, margins and ranking are shared
    with the other policies. ``checkpoint`` None is the shipped one
    (:data:`policy.pointnet.infer.SHIPPED_CHECKPOINT`). The checkpoint is loaded on first
    use and must be trained for the cup the layer runs with.

    With ``lip_support`` (the default) a candidate whose cup lip does not lie on its own
    object's observed surface scores 0: a Sim-Suction ray of its ring runs off that surface
    or onto another object's (the seal model's MISS and OTHER_OBJECT on the observed
    surface; its deformation is left to the network). This is the object-boundary part of
    the paper's safety margins (Sec. V: "the minimum distance the suction cup should
    maintain from the object's boundary"), which the neighbour margin of the layer does not
    cover. Why: in the twin's level-1 runs (code 76939cb, scenes 1000-1003) all 59 "no
    seal" attempts of the bare network but 2 were on such spots."""

    name: str = "pointnet"
    checkpoint: str | None = None
    device: str = "auto"  #: ``auto``, ``cpu`` or ``cuda``
    batch: int = 4  #: crops per forward pass
    lip_support: bool = True  #: score 0 where the lip runs off the object's observed surface
    _scorer: object | None = field(default=None, init=False, repr=False, compare=False)

    def scorer(self, cup: CupSpec | None = None):
        """The loaded network (:class:`policy.pointnet.infer.PointNetScorer`), checked
        against ``cup`` when given."""
        from policy.pointnet.infer import SHIPPED_CHECKPOINT, InferenceConfig, PointNetScorer

        if self._scorer is None or (cup is not None and self._scorer.checkpoint.cup != cup):
            path = SHIPPED_CHECKPOINT if self.checkpoint is None else self.checkpoint
            if self.checkpoint is None and not SHIPPED_CHECKPOINT.is_file():
                from policy.pointnet.checkpoint import CheckpointNotFoundError

                raise CheckpointNotFoundError(
                    f"pointnet: the shipped checkpoint {SHIPPED_CHECKPOINT} is missing from "
                    "this installation; train one with `policy train` and pass it with "
                    "--checkpoint FILE"
                )
            cfg = InferenceConfig(batch=self.batch, device=self.device)
            self._scorer = PointNetScorer(path, cup=cup, cfg=cfg)
        return self._scorer

    def affordance(self, obs: Observation, cup: CupSpec | None = None) -> np.ndarray:
        """(N,) score of every observed point: the affordance map."""
        return self.scorer(cup).score_points(obs.points, obs.normals)

    def score(self, obs: Observation, cand: Candidates, cup: CupSpec) -> np.ndarray:
        net = self.scorer(cup).score_points(obs.points, obs.normals, cand.index)
        if not self.lip_support or len(cand) == 0:
            return net
        geom = observed_geometry(obs, 1, _ids(obs, cand))
        why = seal.simsuction_seal(geom, cand.grasps, cup).reason
        return np.where(np.isin(why, (seal.MISS, seal.OTHER_OBJECT)), 0.0, net)


POLICIES = {
    "analytic": AnalyticPolicy,
    "baseline": BaselinePolicy,
    "dexnet": DexNetPolicy,
    "pointnet": PointNetPolicy,
}


class UnknownPolicyError(ConfigError, KeyError):
    """A policy name that is not in :data:`POLICIES` (a ``KeyError`` too, as it was)."""

    __str__ = Exception.__str__  # KeyError's would quote the message


def get_policy(name: str, checkpoint: str | None = None, **kw):
    """A policy by name (``analytic``, ``baseline``, ``dexnet``, ``pointnet``).
    ``checkpoint`` is the network of ``pointnet`` (None: the shipped one); the other
    policies have no weights and refuse one."""
    if name not in POLICIES:
        raise UnknownPolicyError(f"unknown policy '{name}': choose one of {', '.join(POLICIES)}")
    if checkpoint is not None:
        if name != "pointnet":
            raise ConfigError(
                f"--checkpoint {checkpoint}: policy {name!r} has no network; a checkpoint is "
                "for --policy pointnet"
            )
        kw["checkpoint"] = str(checkpoint)
    return POLICIES[name](**kw)


def check_policy_names(names: Iterable[str], option: str = "policies") -> tuple[str, ...]:
    """``names`` stripped, checked to be at least one and all known (``option`` names the
    setting in the error), before any work is done."""
    out = tuple(n.strip() for n in names if n.strip())
    known = ", ".join(POLICIES)
    if not out:
        raise ConfigError(f"{option} names no policy: give one or more of {known}")
    unknown = [n for n in out if n not in POLICIES]
    if unknown:
        raise UnknownPolicyError(
            f"{option}: unknown policy {', '.join(repr(n) for n in unknown)}; choose from {known}"
        )
    return out
