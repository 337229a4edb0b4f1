"""Seal models, side by side.

Sim-Suction (paper, Sec. IV-C): ``rings`` concentric rings of ``vertices`` vertices in the
plane orthogonal to the approach, ``standoff`` behind the contact point; one ray per vertex
along the approach onto the exact meshes. The seal fails if a ray misses, if a ray hits
anything but the target, or if an edge between consecutive hits of a ring changes length by
more than the threshold relative to the ring's undeformed edge 2 r_k sin(pi / vertices).

DexNet 3.0 (Mahler et al., 2018): a right pyramid whose base is a regular octagon of the cup
radius and whose apex sits ``dexnet_cone_height`` behind the contact ring; perimeter
(v_i v_i+1), flexion (v_i v_i+2) and cone (v_i apex) springs must each strain <= the
threshold, and the cone faces must not cut the target. It sees only the target object and,
by default, only its perimeter vertices (as the Sim-Suction paper characterises it);
``check_interior=True`` adds Dex-Net's "no hole inside the contact ring" condition.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from sim.grasp import Grasps
from sim.suction.cup import CupSpec
from sim.suction.geometry import SceneGeometry

# failure reasons (int8 codes stored with every candidate)
OK, MISS, OTHER_OBJECT, DEFORMED, CONE_COLLISION, HOLE, ROUGH = 0, 1, 2, 3, 4, 5, 6
REASONS = {
    OK: "ok",
    MISS: "ray missed",
    OTHER_OBJECT: "hit another object",
    DEFORMED: "deformation over threshold",
    CONE_COLLISION: "cone face collides",
    HOLE: "hole inside the ring",
    ROUGH: "not smooth under the lip",
}


@dataclass
class SealResult:
    ok: np.ndarray  #: bool (M,)
    reason: np.ndarray  #: int8 (M,), one of the codes above
    max_strain: np.ndarray  #: float32 (M,), the largest relative edge / spring change


def ring_offsets(cup: CupSpec) -> tuple[np.ndarray, np.ndarray]:
    """(rings*vertices, 2) in-plane offsets (major, minor) in m, and each vertex's ring radius."""
    radii = cup.radius * np.arange(1, cup.rings + 1) / cup.rings
    phi = 2 * np.pi * np.arange(cup.vertices) / cup.vertices
    r = np.repeat(radii, cup.vertices)
    ph = np.tile(phi, cup.rings)
    return np.stack([r * np.cos(ph), r * np.sin(ph)], axis=1), r


def ring_points(
    grasps: Grasps, offsets: np.ndarray, back: float, position: np.ndarray | None = None
) -> np.ndarray:
    """(M, V, 3) points at in-plane ``offsets`` (the cup frame's major and minor axes),
    ``back`` m behind each contact point (or each of ``position``, (M, 3))."""
    a, maj, mnr = grasps.rotation[:, :, 0], grasps.rotation[:, :, 1], grasps.rotation[:, :, 2]
    centre = (grasps.position if position is None else position) - back * a
    return (
        centre[:, None, :]
        + offsets[None, :, 0, None] * maj[:, None, :]
        + offsets[None, :, 1, None] * mnr[:, None, :]
    )


def seal_rays(grasps: Grasps, cup: CupSpec) -> np.ndarray:
    """(M * rings * vertices, 6) float32 rays of the Sim-Suction model, built in place."""
    m = len(grasps)
    offsets, _ = ring_offsets(cup)
    nv = len(offsets)
    rot = grasps.rotation.astype(np.float32)
    centre = (grasps.position - cup.standoff * grasps.rotation[:, :, 0]).astype(np.float32)
    rays = np.empty((m, nv, 6), np.float32)
    # origin = centre + off_major * major + off_minor * minor, written straight into the ray
    # buffer with elementwise ops. Not a BLAS product: OpenBLAS threads keep spinning after a
    # call and steal the cores from the Embree cast that follows (measured: +20 ms per cast).
    ox, oy = (np.ascontiguousarray(c, np.float32)[None, :] for c in offsets.T)
    tmp = np.empty((m, nv), np.float32)
    for k in range(3):  # per coordinate on contiguous (M, V) planes
        np.multiply(rot[:, k, 1, None], ox, out=tmp)
        tmp += rot[:, k, 2, None] * oy
        tmp += centre[:, k, None]
        rays[:, :, k] = tmp
        rays[:, :, 3 + k] = rot[:, k, 0, None]
    return rays.reshape(-1, 6)


@lru_cache(maxsize=8)
def _quadric_design(rings: int, vertices: int) -> np.ndarray:
    """(V, 6) the monomials 1, u, v, u^2, uv, v^2 of the ring vertices (lip radii)."""
    r = np.repeat(np.arange(1, rings + 1) / rings, vertices)
    phi = np.tile(2 * np.pi * np.arange(vertices) / vertices, rings)
    u, v = r * np.cos(phi), r * np.sin(phi)
    return np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=1)


@lru_cache(maxsize=8)
def _quadric_fit(rings: int, vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """(6, V) the least-squares pseudo-inverse of the monomials 1, u, v, u^2, uv, v^2 of the
    ring vertices' in-plane offsets (u, v in lip radii), and (V, 6) what each ring edge's
    change of the fitted t is per coefficient over its undeformed length (the closing edge
    of each ring last), for rings of unit outer radius."""
    a = _quadric_design(rings, vertices).reshape(rings, vertices, 6)
    edge = np.roll(a, -1, axis=1) - a  # vertex j+1 minus j, the last to the first
    l0 = 2 * (np.arange(1, rings + 1) / rings) * np.sin(np.pi / vertices)
    return np.linalg.pinv(a.reshape(-1, 6)), (edge / l0[:, None, None]).reshape(-1, 6)


def smooth_ratio(t: np.ndarray, cup: CupSpec) -> np.ndarray:
    """(M,) the Sim-Suction edge ratio (largest |dt| / undeformed edge over the rings) of
    the smooth surface the hit distances ``t`` (M, rings, vertices) fit: the quadric in the
    in-plane offsets that fits all of a candidate's hits in the least-squares sense.

    Why: on a surface estimated from a noisy sensor each edge may change by the slope the
    sensor cannot resolve (``slope_tolerance``), about 0.4 of the 0.46 that breaks the seal
    at 1 m: read edge by edge, a cone's side 2 cm across or a cup tilted 20 degrees off
    the surface then passes (twin, level 1: 6 of 7 failed attempts were cones that did not
    seal, strain 0.13-0.19 at the lip). Tilt and curvature are the same over the whole
    ring, and a fit over its 960 hits averages the noise away (0.2 mm of noise per vertex
    moves the ratio by about 0.01), so they are judged in full."""
    m, rings, nv = t.shape
    pinv, edge = _quadric_fit(rings, nv)
    # einsum's own loops, not BLAS (see :func:`seal_rays`); offsets in lip radii, so the
    # coefficients are in m per lip radius and the edge lengths in lip radii as well
    coef = np.einsum("kv,mv->mk", pinv, np.asarray(t, np.float64).reshape(m, -1))
    ratio = np.abs(np.einsum("ek,mk->me", edge, coef)) / cup.radius
    return ratio.max(axis=1).astype(np.float32)


def quadric_residual(t: np.ndarray, cup: CupSpec) -> np.ndarray:
    """(M,) m, the RMS departure of a candidate's hit distances ``t`` (M, rings, vertices)
    from the quadric they fit (:func:`smooth_ratio`'s): what a smooth surface under the lip
    does not explain, an edge or a step the noise allowance would let pass."""
    m = len(t)
    t = np.asarray(t, np.float64).reshape(m, -1)
    coef = np.einsum("kv,mv->mk", _quadric_fit(cup.rings, cup.vertices)[0], t)
    fit = np.einsum("vk,mk->mv", _quadric_design(cup.rings, cup.vertices), coef)
    return np.sqrt(np.mean((t - fit) ** 2, axis=1))


def lip_roughness(geom: SceneGeometry, grasps: Grasps, cup: CupSpec) -> np.ndarray:
    """(M,) m, :func:`quadric_residual` of the hits of ``cup``'s rings on any surface (0
    where a ray hits nothing: a miss is :func:`simsuction_seal`'s verdict). With a cup wider
    than the lip, how smooth the surface is just past the lip: a ring that runs past the
    object's edge onto what lies below departs from its quadric as a crease does."""
    m = len(grasps)
    if m == 0:
        return np.zeros(0)
    t = geom.cast_rays(seal_rays(grasps, cup)).t.reshape(m, cup.rings, cup.vertices)
    miss = ~(t.reshape(m, -1).max(axis=1) <= cup.standoff + cup.radius * 2)
    return quadric_residual(np.where(miss[:, None, None], 0.0, t), cup)


def simsuction_seal(
    geom: SceneGeometry,
    grasps: Grasps,
    cup: CupSpec,
    slope_tolerance: np.ndarray | None = None,
    roughness_tolerance: np.ndarray | None = None,
) -> SealResult:
    """The 960-ray Sim-Suction seal model; all rays of all candidates in one cast.

    ``slope_tolerance`` (M,), for a surface estimated from a noisy sensor: each edge's
    change of axial distance per undeformed edge length may be this much larger before it
    counts as strain (the slope the sensor cannot resolve), while the tilt and curvature of
    the smooth surface the ring's hits fit count in full (:func:`smooth_ratio`). None
    (exact geometry, the dataset's labels): no allowance, the model as published.

    Ring vertices differ only in-plane (orthogonal to the approach), so the edge between two
    consecutive hits has length sqrt(L0^2 + (t_j+1 - t_j)^2) with L0 the undeformed chord:
    the strain needs only the hit distances t, not the hit points. Every test is one
    per-candidate reduction over the hit arrays (no per-ray boolean masks), so the model
    costs little beyond the ray casting itself."""
    m = len(grasps)
    if m == 0:
        return SealResult(np.zeros(0, bool), np.zeros(0, np.int8), np.zeros(0, np.float32))
    hits = geom.cast_rays(seal_rays(grasps, cup))
    nv = cup.vertices
    t = hits.t.reshape(m, cup.rings, nv)
    ids = hits.ids.reshape(m, -1)
    # a miss is no hit (inf) or a hit too far to touch: the largest t tells for all rays
    any_miss = ~(t.reshape(m, -1).max(axis=1) <= cup.standoff + cup.radius * 2)
    # with no miss, every id must equal the target: its min and max tell
    tgt = grasps.object_id.astype(ids.dtype)
    other = (ids.min(axis=1) != tgt) | (ids.max(axis=1) != tgt)
    radii = cup.radius * np.arange(1, cup.rings + 1, dtype=np.float32) / cup.rings
    l0 = 2 * radii * np.float32(np.sin(np.pi / nv))
    with np.errstate(invalid="ignore"):  # inf - inf on misses; those are MISS anyway
        dt = np.abs(np.diff(t, axis=2)).max(axis=2)
        dt = np.maximum(dt, np.abs(t[:, :, 0] - t[:, :, -1]))  # the closing edge of each ring
        # strain grows with |dt| / l0 monotonically: take the max of that, then convert
        ratio = (dt / l0[None, :]).max(axis=1)
        if slope_tolerance is not None:
            ratio = np.maximum(ratio - np.asarray(slope_tolerance, np.float32), 0.0)
            # the allowance is for noise, which differs from ray to ray; the surface's tilt
            # and curvature under the lip span the whole ring and are resolved there: judged
            # in full on the quadric the ring's hits fit (:func:`smooth_ratio`)
            ratio = np.maximum(ratio, smooth_ratio(np.where(any_miss[:, None, None], 0.0, t), cup))
    max_strain = np.sqrt(1 + ratio * ratio) - 1
    reason = np.full(m, OK, np.int8)
    if roughness_tolerance is not None:
        rough = quadric_residual(np.where(any_miss[:, None, None], 0.0, t), cup)
        reason[rough > np.asarray(roughness_tolerance)] = ROUGH
    reason[max_strain > cup.deformation_threshold] = DEFORMED
    reason[other] = OTHER_OBJECT
    reason[any_miss] = MISS
    max_strain = np.where(any_miss, 1e3, np.minimum(max_strain, 1e3))
    return SealResult(reason == OK, reason, max_strain.astype(np.float32))


def dexnet_seal(
    geom: SceneGeometry,
    grasps: Grasps,
    cup: CupSpec,
    check_interior: bool = False,
    n: int = 8,
    tolerance: np.ndarray | None = None,
) -> SealResult:
    """The DexNet 3.0 spring-pyramid seal model, evaluated on the target object only.

    ``tolerance`` (M,) m: each spring's change of length may be this much larger before it
    counts as strain, and the surface may reach this far into the cone before it counts as
    a collision (what a noisy sensor cannot resolve); None: no allowance."""
    m = len(grasps)
    if m == 0:
        return SealResult(np.zeros(0, bool), np.zeros(0, np.int8), np.zeros(0, np.float32))
    phi = 2 * np.pi * np.arange(n) / n
    offs = cup.radius * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    back = cup.standoff
    origins = ring_points(grasps, offs, back)
    a = grasps.approach
    dirs = np.broadcast_to(a[:, None, :], origins.shape)
    t, hit_ok = _cast_target_only(geom, origins, dirs, grasps.object_id, back + 2 * cup.radius)
    v = origins + np.where(hit_ok, t, 0.0)[..., None] * dirs  # contact ring vertices
    s = np.where(hit_ok, t - back, 0.0)  # axial depth of each vertex below the contact plane
    # apex on the axis, so that the mean axial apex-to-rim distance is the cone height
    apex = grasps.position + (s.mean(axis=1) - cup.dexnet_cone_height)[:, None] * a
    per = np.linalg.norm(np.roll(v, -1, axis=1) - v, axis=2)
    flex = np.linalg.norm(np.roll(v, -2, axis=1) - v, axis=2)
    cone = np.linalg.norm(v - apex[:, None, :], axis=2)
    l_per, l_flex = 2 * cup.radius * np.sin(np.pi / n), 2 * cup.radius * np.sin(2 * np.pi / n)
    l_cone = np.hypot(cup.radius, cup.dexnet_cone_height)
    tol = 0.0 if tolerance is None else np.asarray(tolerance, np.float64).reshape(m, 1)

    def change(length, rest):
        d = np.abs(length - rest)
        return (d if tolerance is None else np.maximum(d - tol, 0.0)) / rest

    strain = np.concatenate(
        [change(per, l_per), change(flex, l_flex), change(cone, l_cone)], axis=1
    )
    missing = ~hit_ok.all(axis=1)
    max_strain = np.where(missing, np.inf, strain.max(axis=1))
    # cone faces: segments from the apex to points along each perimeter edge must not cut the target
    fr = np.linspace(0.0, 1.0, 5)[:-1]
    edge_pts = (
        v[:, :, None, :] + fr[None, None, :, None] * (np.roll(v, -1, axis=1) - v)[:, :, None, :]
    )
    edge_pts = edge_pts.reshape(m, -1, 3)
    seg = edge_pts - apex[:, None, :]
    seg_len = np.linalg.norm(seg, axis=2)
    seg_dir = seg / np.maximum(seg_len, 1e-12)[..., None]
    tc, hc = _cast_target_only(
        geom, np.broadcast_to(apex[:, None, :], seg.shape), seg_dir, grasps.object_id, None
    )
    # a noisy surface may rise into the cone by what the sensor cannot resolve
    cone_hit = (hc & (tc < seg_len * 0.97 - 1e-4 - tol)).any(axis=1)
    reason = np.full(m, OK, np.int8)
    reason[max_strain > cup.deformation_threshold] = DEFORMED
    reason[cone_hit & ~missing] = CONE_COLLISION
    if check_interior:
        offsets, _ = ring_offsets(CupSpec(**{**cup.to_dict(), "rings": 4, "vertices": 16}))
        inner = offsets[np.linalg.norm(offsets, axis=1) < cup.radius * 0.999]
        o2 = ring_points(grasps, inner, back)
        t2, ok2 = _cast_target_only(
            geom,
            o2,
            np.broadcast_to(a[:, None, :], o2.shape),
            grasps.object_id,
            back + 2 * cup.radius,
        )
        reason[~ok2.all(axis=1) & (reason == OK)] = HOLE
    reason[missing] = MISS
    return SealResult(reason == OK, reason, np.minimum(max_strain, 1e3).astype(np.float32))


def _cast_target_only(geom, origins, dirs, target, max_t):
    """First hit on the target object alone (DexNet sees a singulated object): rays that hit
    something else first are continued past it."""
    shape = origins.shape[:-1]
    o = np.array(origins, dtype=np.float64).reshape(-1, 3)
    d = np.array(dirs, dtype=np.float64).reshape(-1, 3)
    tgt = np.broadcast_to(np.asarray(target)[:, None], shape).reshape(-1)
    total = np.zeros(len(o))
    t_out = np.full(len(o), np.inf)
    active = np.ones(len(o), bool)
    for _ in range(6):  # at most a few other surfaces in the way
        idx = np.nonzero(active)[0]
        if len(idx) == 0:
            break
        h = geom.cast(o[idx], d[idx])
        finite = np.isfinite(h.t)
        on_target = finite & (h.ids == tgt[idx])
        t_out[idx[on_target]] = total[idx[on_target]] + h.t[on_target]
        cont = finite & ~on_target
        step = h.t[cont].astype(np.float64) + 1e-5
        o[idx[cont]] += step[:, None] * d[idx[cont]]
        total[idx[cont]] += step
        active[:] = False
        active[idx[cont]] = True
    ok = np.isfinite(t_out) if max_t is None else (t_out <= max_t)
    return t_out.reshape(shape), ok.reshape(shape)
