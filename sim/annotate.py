"""Annotate a generated scene with physics: sampling -> Q_collision -> Q_seal (both models)
-> Q_dynamics, then point labels. Q = Q_collision x Q_seal x Q_dynamics, where Q_seal is
the Sim-Suction model; the DexNet verdict is stored beside it for comparison."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from sim.cloud import Cloud
from sim.grasp import Grasps
from sim.scene_dir import GeneratedScene
from sim.suction import seal
from sim.suction.collision_check import collision_check
from sim.suction.cup import CupSpec
from sim.suction.dynamics import DynamicsTester, LiftConfig
from sim.suction.geometry import SceneGeometry
from sim.suction.sampling import sample_candidates


@dataclass
class AnnotateConfig:
    """How candidates are sampled and checked."""

    per_object: int = 32  #: FPS candidates per object
    spacing: float | None = None  #: m between candidates (default: half the cup radius)
    dexnet_interior: bool = False  #: add Dex-Net's "no hole inside the ring" condition
    dynamics: bool = True  #: run the lift trials (the slowest check)
    lift: LiftConfig = field(default_factory=LiftConfig)


@dataclass
class Annotation:
    grasps: Grasps
    arrays: dict[str, np.ndarray]  #: per-candidate verdicts, written to grasps.npz
    labels: np.ndarray  #: float32 (N,) per cloud point
    timings: dict[str, float]


def _tri(mask_evaluated: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """int8: 1 pass, 0 fail, -1 not evaluated."""
    out = np.full(len(ok), -1, np.int8)
    out[mask_evaluated] = ok[mask_evaluated].astype(np.int8)
    return out


def point_labels(cloud, grasps: Grasps, good: np.ndarray, radius: float) -> np.ndarray:
    """1 for every cloud point within ``radius`` of a passing candidate on the same object."""
    return labels_near(cloud.points, cloud.seg, grasps, good, radius)


def tested_near(points: np.ndarray, seg: np.ndarray, grasps: Grasps, radius: float) -> np.ndarray:
    """bool (N,): True for each point (object id ``seg``) within ``radius`` of any checked
    candidate on the same object, passing or not: the points a label was measured for.
    The rest are 0 in :func:`labels_near` only because no candidate was sampled there
    (32 per object: 13-22 % of a carmine scene's cloud is tested), so a loss must not count
    them as failures."""
    tested = np.zeros(len(points), bool)
    for oid in np.unique(grasps.object_id):
        sel = np.nonzero(seg == oid)[0]
        if len(sel) == 0:
            continue
        d, _ = cKDTree(grasps.position[grasps.object_id == oid]).query(
            points[sel], k=1, distance_upper_bound=radius
        )
        tested[sel[np.isfinite(d)]] = True
    return tested


def labels_near(
    points: np.ndarray, seg: np.ndarray, grasps: Grasps, good: np.ndarray, radius: float
) -> np.ndarray:
    """float32 (N,): 1 for each point (with object id ``seg``) within ``radius`` of a
    passing (``good``) candidate on the same object, else 0."""
    labels = np.zeros(len(points), np.float32)
    for oid in np.unique(grasps.object_id[good]):
        sel = np.nonzero(seg == oid)[0]
        centres = grasps.position[good & (grasps.object_id == oid)]
        if len(sel) == 0 or len(centres) == 0:
            continue
        d, _ = cKDTree(centres).query(points[sel], k=1, distance_upper_bound=radius)
        labels[sel[np.isfinite(d)]] = 1.0
    return labels


def labels_nearest(
    points: np.ndarray, seg: np.ndarray, grasps: Grasps, good: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """(labels float32 (N,), tested bool (N,)): each point (object id ``seg``) takes the
    verdict (``good``: 1, else 0) of the nearest checked candidate on its object, when one
    lies within ``radius``; ``tested`` marks those points (the same points as
    :func:`tested_near`).

    :func:`labels_near` labels a point 1 when *any* passing candidate lies within the cup
    radius, the dataset's rule for sparse candidates. With candidates every few mm it
    dilates the passing region by the cup radius: a box's rim, whose own candidates fail,
    is labelled 1 because one 1 cm inward passed, and a network taught that ranks rims as
    high as the middle of the top. The nearest verdict keeps the boundary where the
    physics put it."""
    labels = np.zeros(len(points), np.float32)
    tested = np.zeros(len(points), bool)
    good = np.asarray(good, bool)
    for oid in np.unique(grasps.object_id):
        sel = np.nonzero(seg == oid)[0]
        mine = np.nonzero(grasps.object_id == oid)[0]
        if len(sel) == 0:
            continue
        d, j = cKDTree(grasps.position[mine]).query(points[sel], k=1, distance_upper_bound=radius)
        hit = np.isfinite(d)
        tested[sel[hit]] = True
        labels[sel[hit]] = good[mine[j[hit]]].astype(np.float32)
    return labels, tested


def annotate(
    gen: GeneratedScene, cup: CupSpec, cfg: AnnotateConfig = AnnotateConfig(), seed: int = 0
) -> Annotation:
    t0 = time.perf_counter()
    geom = SceneGeometry.from_clutter(gen.clutter)
    grasps = sample_candidates(gen.cloud, cup.radius, cfg.per_object, cfg.spacing, seed=seed)
    t1 = time.perf_counter()
    col = collision_check(geom, grasps, cup)
    qc = col.ok
    t2 = time.perf_counter()
    ss = seal.simsuction_seal(geom, grasps, cup)
    t3 = time.perf_counter()
    dn = seal.dexnet_seal(geom, grasps, cup, check_interior=cfg.dexnet_interior)
    t4 = time.perf_counter()
    m = len(grasps)
    everything = np.ones(m, bool)
    run_dyn = qc & ss.ok
    if cfg.dynamics:
        bodies = {o.id: o.entity for o in gen.clutter.objects}
        dyn = DynamicsTester(gen.clutter.scene, bodies, cup, cfg.lift).run(grasps, run_dyn)
        qd = _tri(run_dyn, dyn.ok)
        dyn_reason, rise = dyn.reason, dyn.rise
    else:
        qd = np.full(m, -1, np.int8)
        dyn_reason, rise = np.full(m, -1, np.int8), np.full(m, np.nan, np.float32)
    t5 = time.perf_counter()
    q = (qc & ss.ok & (qd == 1)).astype(np.int8)
    labels = point_labels(gen.cloud, grasps, q == 1, cup.radius)
    arrays = dict(
        object_id=grasps.object_id,
        position=grasps.position.astype(np.float32),
        rotation=grasps.rotation.astype(np.float32),
        q_collision=_tri(everything, qc),
        q_seal=_tri(everything, ss.ok),
        q_dynamics=qd,
        q=q,
        collision_reason=col.reason,
        seal_reason=ss.reason,
        seal_strain=ss.max_strain,
        dexnet_seal=_tri(everything, dn.ok),
        dexnet_reason=dn.reason,
        dexnet_strain=dn.max_strain,
        dynamics_reason=dyn_reason,
        rise=rise,
    )
    timings = dict(
        sample=t1 - t0,
        collision=t2 - t1,
        seal=t3 - t2,
        dexnet=t4 - t3,
        dynamics=t5 - t4,
        trials=int(run_dyn.sum()),
    )
    return Annotation(grasps, arrays, labels, timings)


def sealable_spots(
    geom: SceneGeometry,
    cup: CupSpec,
    object_ids,
    max_tilt_deg: float = 60.0,
    samples: int = 4000,
    seed: int = 0,
) -> dict[int, int]:
    """Per object of ``object_ids``: how many spots of its exact surface (``geom``, the
    scene's true meshes at their poses) a cup approaching within ``max_tilt_deg`` of
    straight down could seal and reach without collision, as the object lies: candidates
    every half cup radius on ``samples`` surface samples whose outward normal is that
    close to up, the Sim-Suction seal (rays onto another object or off this one fail) and
    Q_collision. 0: nothing of it can be sealed where it lies (too narrow, too curved,
    covered), whatever a camera sees; the lift is not run, so this is a static bound.
    The twin's oracle uses it for why a run left an object."""
    rng = np.random.default_rng(seed)
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    pts, nrm, seg = [], [], []
    for oid in object_ids:
        mesh = geom.meshes[int(oid)]
        p, face = trimesh.sample.sample_surface(mesh, samples, seed=int(rng.integers(1 << 31)))
        n = np.asarray(mesh.face_normals)[face]
        up = n[:, 2] >= cos_tilt
        pts.append(p[up])
        nrm.append(n[up])
        seg.append(np.full(int(up.sum()), int(oid)))
    out = {int(o): 0 for o in object_ids}
    if not pts or not sum(len(p) for p in pts):
        return out
    p, n, s = (np.concatenate(a) for a in (pts, nrm, seg))
    cloud = Cloud(
        p.astype(np.float32),
        n.astype(np.float32),
        s.astype(np.int32),
        np.zeros((len(p), 3), np.uint8),
        np.zeros(len(p), np.int16),
    )
    grasps = sample_candidates(cloud, cup.radius, per_object=samples, seed=seed)
    if len(grasps) == 0:
        return out
    ok = collision_check(geom, grasps, cup).ok & seal.simsuction_seal(geom, grasps, cup).ok
    for oid in out:
        out[oid] = int(ok[grasps.object_id == oid].sum())
    return out
