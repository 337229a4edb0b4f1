"""A surface reconstructed from what the camera saw, for the ray-based suction models.

Noisy depth (a structured-light camera's) is first turned into an estimate of the surface
(:func:`estimate_surface`): a local plane fit per pixel, weighted in space and in depth by
the sensor's documented noise at that range, within one instance, so that millimetre
noise is averaged out while depth edges and object boundaries stay where they are. Each
estimated pixel carries the standard deviations of its depth and slope, what the sensor
resolves there, against which the seal models judge strain (:func:`resolution_at`).
Exact depth is used as it is. See docs/policies.md for the measured effect.

The analytic and DexNet policies cast the seal model's rays onto the observed surface
instead of the exact meshes (which a robot never has):

- an organised view (a depth image) is meshed in image space: each 2x2 pixel block gives two
  triangles, kept where the depth jump between their corners is small and all corners belong
  to the same instance. The result is continuous on smooth surfaces and open at depth
  discontinuities, so a cup over an occluding edge sees a miss or a deformation, not a false
  bridge (written here because range-image meshing with instance labels is a few lines of
  numpy and open3d's meshing of unorganised clouds would bridge the gaps);
- an unorganised cloud (fused or from a file) becomes oriented square surfels, one per point,
  sized from the local point spacing.

Triangles carry the instance id of their points (0 ground, >0 objects; clouds without masks
get 1 for everything above the ground), so "a ray hits another object" keeps its meaning.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree

from policy.observation import Observation, SensorModel
from sim.cloud import backproject
from sim.errors import ConfigError
from sim.suction.geometry import SceneGeometry

#: m above the support plane still counted as ground (also :class:`policy.layer.LayerConfig`'s
#: default, so a policy's clusters are the ones its candidates were made from)
GROUND_TOL = 0.005


@dataclass(frozen=True)
class DepthFilterConfig:
    """How the observed surface is estimated from a noisy depth image (exact depth is used
    as it is). Change the window for a sensor whose noise is correlated over more pixels
    than the Carmine's, ``min_support`` if thin objects lose their rims."""

    radius_px: int = 3  #: radius (px) of the round window of each pixel's plane fit
    sigma_px: float = 2.0  #: spatial Gaussian weight's standard deviation (px)
    #: the depth weight's reach, in sensor sigmas at the pixel's range (Tukey: zero beyond;
    #: Gauss: its sigma). 4 keeps the noise band of one surface (measured: the estimate's
    #: slope noise is what its weights predict) while a 5 mm groove at 0.7 m (3.4 sigmas)
    #: keeps most of its depth; 3 keeps steps sharper but is 30 % noisier
    range_k: float = 4.0
    #: a pixel further than this many sensor sigmas from the median of its 3x3 instance
    #: neighbours is an outlier (a flying pixel at an edge): estimated from its neighbours
    outlier_k: float = 4.0
    #: share of the window's spatial weight a pixel needs on its own surface to be
    #: estimated; less (a silhouette, a sliver) leaves it without depth
    min_support: float = 0.4
    #: of its 8 neighbours, instance neighbours with depth a dropout (no return) needs to
    #: be filled by the fit: single-pixel holes are filled, shadows and silhouettes are not
    fill_neighbours: int = 6
    #: a hole (connected pixels without data) of at most this many pixels that only one
    #: instance's surface surrounds is a dropout inside that surface, filled by the fit as
    #: Dex-Net inpaints its depth images: the Carmine leaves 1-5 px holes on dark or
    #: grazing patches, and a seal's 8 perimeter rays must not fall through them. A shadow
    #: or a silhouette touches another surface (or the image's edge) and stays a hole
    max_hole_px: int = 16
    passes: int = 2  #: fits, each around the previous one (the first around a median)
    #: depth weight: "tukey" (biweight, zero beyond range_k) or "gauss" (a bilateral
    #: filter's, which blurs a few-sigma step over twice the width)
    kernel: str = "tukey"

    def __post_init__(self):
        if not (self.radius_px >= 1 and self.sigma_px > 0 and self.range_k > 0):
            raise ConfigError("depth filter: need radius_px >= 1, sigma_px > 0, range_k > 0")
        if not (self.outlier_k > 0 and 0 < self.min_support <= 1):
            raise ConfigError("depth filter: need outlier_k > 0 and min_support in (0, 1]")
        if self.max_hole_px < 0:
            raise ConfigError("depth filter: max_hole_px must be >= 0 (0: fill no holes)")
        if not 0 <= self.fill_neighbours <= 9:
            raise ConfigError("depth filter: fill_neighbours must be in 0..8 (9: never fill)")
        if not (self.passes >= 1 and self.kernel in ("tukey", "gauss")):
            raise ConfigError("depth filter: need passes >= 1 and kernel 'tukey' or 'gauss'")


@dataclass
class SurfaceEstimate:
    """The surface a policy works on, as a depth image, with what the sensor resolves."""

    depth: np.ndarray  #: float32 (H,W) m, 0 = no surface
    sigma: np.ndarray  #: float32 (H,W) m, standard deviation of ``depth`` (0: exact)
    #: float32 (H,W), standard deviation of the surface's slope (depth change per metre
    #: across the image, dimensionless; 0: exact): how far apart in depth two points a
    #: millimetre apart may be read for noise alone
    slope_sigma: np.ndarray


def _shift(a: np.ndarray, dv: int, du: int, fill) -> np.ndarray:
    """``a[v + dv, u + du]`` for every pixel, ``fill`` beyond the image."""
    h, w = a.shape
    out = np.full_like(a, fill)
    out[max(0, -dv) : h - max(0, dv), max(0, -du) : w - max(0, du)] = a[
        max(0, dv) : h + min(0, dv), max(0, du) : w + min(0, du)
    ]
    return out


def estimate_surface(
    depth: np.ndarray,
    K: np.ndarray,
    seg: np.ndarray | None,
    sensor: SensorModel,
    cfg: DepthFilterConfig = DepthFilterConfig(),
) -> SurfaceEstimate:
    """The surface seen in ``depth`` (H,W) m, 0 = no return, by a sensor of known noise.

    Exact depth is returned as it is (same array values, sigma 0). Otherwise each pixel's
    depth is the value at its centre of a plane ``z = a + b du + c dv`` fitted by weighted
    least squares over the window: weight = spatial Gaussian x Tukey biweight of the depth
    difference to the pixel's reference, in units of :meth:`SensorModel.sigma` at that
    range; only pixels of the same instance (``seg``; all one without masks) count. The
    first reference is the median of the 3x3 instance neighbours (robust to flying pixels),
    later passes refit around the previous fit, which the noise no longer blurs, so that a
    step of a few sensor sigmas (a groove, a lid) stays a step. A plane (not a mean) keeps
    slopes unbiased where the window is one-sided, at a silhouette. The standard
    deviations of the fitted depth and slope are the sensor sigma times the fit's noise
    gains (the norms of its effective weights, independent pixel noise assumed); ``K``'s
    focal length turns the slope per pixel into one per metre."""
    z = np.asarray(depth, np.float64)
    if sensor.exact:
        zero = np.zeros(z.shape, np.float32)
        return SurfaceEstimate(np.asarray(depth, np.float32), zero, zero)
    h, w = z.shape
    valid = z > 0
    ids = np.zeros((h, w), np.int32) if seg is None else np.asarray(seg, np.int32)
    # robust reference: median of the valid same-instance 3x3 neighbours (centre included),
    # missing ones sorted last as +inf
    nb = np.empty((h, w, 9), np.float32)
    k = 0
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            zn = _shift(z, dv, du, 0.0)
            same = (zn > 0) & (_shift(ids, dv, du, -2) == ids)
            nb[..., k] = np.where(same, zn, np.inf)
            k += 1
    nb.sort(axis=2)
    count = np.sum(np.isfinite(nb), axis=2)
    mid = np.maximum(count - 1, 0) // 2
    ref = np.where(count > 0, np.take_along_axis(nb, mid[..., None], 2)[..., 0], 0.0)
    sig = np.where(ref > 0, sensor.sigma(np.maximum(ref, 1e-3)), np.inf)
    outlier = valid & (np.abs(z - ref) > cfg.outlier_k * sig)
    data = valid & ~outlier  # the pixels that enter the fits
    neighbours = count - valid  # valid instance neighbours, centre excluded
    target = data | ((~valid | outlier) & (neighbours >= cfg.fill_neighbours) & (ref > 0))
    enclosed, hole_ref, hole_id = _enclosed_holes(z, data, ids, cfg.max_hole_px)
    target |= enclosed
    ids = np.where(enclosed, hole_id, ids)  # fitted from the surface around it
    ref = np.where(enclosed & ~(ref > 0), hole_ref, ref)
    sig = np.where(enclosed, sensor.sigma(np.maximum(ref, 1e-3)), sig)
    # a pixel's label in the fits: its instance where it is data, else none (-3)
    label = np.where(data, ids, -3)
    for _ in range(cfg.passes):
        fit, g_value, g_slope, support, ok = _plane_fit(z, label, ids, ref, sig, cfg)
        ref = np.where(ok, fit, ref)
    keep = target & ok & (support >= cfg.min_support)
    pixel = np.where(keep, fit, 1.0) / float(K[0, 0])  # m one pixel spans at that depth
    with np.errstate(all="ignore"):
        sigma = np.where(keep, sig * np.sqrt(np.maximum(g_value, 0.0)), 0.0)
        slope = np.where(keep, sig * np.sqrt(np.maximum(g_slope, 0.0)) / pixel, 0.0)
    return SurfaceEstimate(
        np.where(keep, fit, 0.0).astype(np.float32),
        sigma.astype(np.float32),
        slope.astype(np.float32),
    )


def _enclosed_holes(z, data, ids, max_px: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pixels of holes (8-connected pixels without ``data``) of at most ``max_px``
    pixels whose outer neighbours are all data of one instance, away from the image's
    edge; for each, the median depth of its hole's outer neighbours and their instance
    (0 elsewhere)."""
    h, w = z.shape
    none = np.zeros((h, w), bool), np.zeros((h, w)), np.zeros((h, w), np.int32)
    if max_px <= 0 or data.all():
        return none
    lab, n = ndimage.label(~data, structure=np.ones((3, 3), bool))
    area = np.bincount(lab.ravel(), minlength=n + 1)
    small = area <= max_px
    small[0] = False
    edge = np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))
    small[edge] = False
    if not small.any():
        return none
    # every (hole, outer neighbour) pair: an 8-neighbour of a hole pixel outside its hole
    # is data (a non-data one would belong to the same 8-connected hole)
    hole_of, nb_id, nb_z = [], [], []
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            if dv == du == 0:
                continue
            ln = _shift(lab, dv, du, 0)
            sel = small[lab] & (ln != lab)
            hole_of.append(lab[sel])
            nb_id.append(_shift(ids, dv, du, -2)[sel])
            nb_z.append(_shift(z, dv, du, 0.0)[sel])
    hole_of, nb_id, nb_z = map(np.concatenate, (hole_of, nb_id, nb_z))
    lo = np.full(n + 1, np.iinfo(np.int32).max)
    hi = np.full(n + 1, np.iinfo(np.int32).min)
    np.minimum.at(lo, hole_of, nb_id)
    np.maximum.at(hi, hole_of, nb_id)
    one = small & (lo == hi) & (lo > 0)  # surrounded by one object's surface
    if not one.any():
        return none
    order = np.lexsort((nb_z, hole_of))
    hole_of, nb_z = hole_of[order], nb_z[order]
    starts = np.searchsorted(hole_of, np.arange(n + 1))
    counts = np.bincount(hole_of, minlength=n + 1)
    med = np.zeros(n + 1)
    k = np.nonzero(one)[0]
    med[k] = nb_z[starts[k] + (counts[k] - 1) // 2]
    enclosed = one[lab]
    return enclosed, np.where(enclosed, med[lab], 0.0), np.where(enclosed, lo[lab], 0)


def _plane_fit(z, label, ids, ref, sig, cfg: DepthFilterConfig):
    """One weighted plane fit per pixel (see :func:`estimate_surface`): the fitted centre
    value, the squared noise gain, the share of the window's spatial weight that took part
    and where the fit is defined. The window's moments are summed in one image-wide pass
    per offset, per window column first (du is constant along it), in float32 views of
    padded images."""
    h, w = z.shape
    r = cfg.radius_px
    f32 = np.float32
    zp = np.pad(z.astype(f32), r)
    labp = np.pad(label, r, constant_values=-3)
    ref32, inv_r = ref.astype(f32), (1.0 / (cfg.range_k * sig)).astype(f32)
    zero = np.zeros((h, w), f32)
    s0, su, sv, suu, suv, svv, sz, szu, szv = (zero.copy() for _ in range(9))
    q0, qu, qv, quu, quv, qvv = (zero.copy() for _ in range(6))  # the same of w^2
    g_total = 0.0
    for du in range(-r, r + 1):
        c_w, c_vw, c_vvw, c_z, c_vz, c_w2, c_vw2, c_vvw2 = (zero.copy() for _ in range(8))
        for dv in range(-r, r + 1):
            if du * du + dv * dv > r * r + r:
                continue  # a round window: the corners weigh little and cost as much
            g = f32(np.exp(-0.5 * (du * du + dv * dv) / cfg.sigma_px**2))
            g_total += float(g)
            win = (slice(r + dv, r + dv + h), slice(r + du, r + du + w))
            zn = zp[win]
            x = (zn - ref32) * inv_r
            if cfg.kernel == "tukey":
                wgt = np.maximum(f32(1.0) - x * x, f32(0.0))
                wgt *= wgt
            else:
                wgt = np.exp(f32(-0.5) * x * x)
            wgt *= labp[win] == ids
            wgt *= g
            wz = wgt * zn
            w2 = wgt * wgt
            c_w += wgt
            c_z += wz
            c_w2 += w2
            if dv:
                c_vw += dv * wgt
                c_vvw += (dv * dv) * wgt
                c_vz += dv * wz
                c_vw2 += dv * w2
                c_vvw2 += (dv * dv) * w2
        s0 += c_w
        sv += c_vw
        svv += c_vvw
        sz += c_z
        szv += c_vz
        q0 += c_w2
        qv += c_vw2
        qvv += c_vvw2
        if du:
            su += du * c_w
            suu += (du * du) * c_w
            suv += du * c_vw
            szu += du * c_z
            qu += du * c_w2
            quu += (du * du) * c_w2
            quv += du * c_vw2
    a11, a12, a13 = (x.astype(np.float64) for x in (s0, su, sv))
    # the inverse of the symmetric normal matrix by cofactors; a small ridge on the slopes
    # keeps a fit on a line of pixels (a sliver) solvable
    ridge = 1e-3 * a11
    a22, a23, a33 = suu + ridge, suv.astype(np.float64), svv + ridge
    c11, c12, c13 = a22 * a33 - a23 * a23, a13 * a23 - a12 * a33, a12 * a23 - a13 * a22
    c22, c23, c33 = a11 * a33 - a13 * a13, a12 * a13 - a11 * a23, a11 * a22 - a12 * a12
    det = a11 * c11 + a12 * c12 + a13 * c13
    q = (q0, qu, qv, quu, quv, qvv)

    def gain2(r1, r2, r3):
        """sum over the window of (w (r1 + r2 du + r3 dv))^2: the squared noise gain of
        the estimate whose effective weights are w (r1 + r2 du + r3 dv)."""
        return (
            r1 * r1 * q[0]
            + 2 * r1 * r2 * q[1]
            + 2 * r1 * r3 * q[2]
            + r2 * r2 * q[3]
            + 2 * r2 * r3 * q[4]
            + r3 * r3 * q[5]
        )

    with np.errstate(all="ignore"):
        inv = det
        fit = (c11 * sz + c12 * szu + c13 * szv) / inv
        g_value = gain2(c11 / inv, c12 / inv, c13 / inv)
        # the fitted slopes (per px) along u and v, rows 2 and 3 of the inverse
        g_slope = 0.5 * (
            gain2(c12 / inv, c22 / inv, c23 / inv) + gain2(c13 / inv, c23 / inv, c33 / inv)
        )
    ok = (det > 0) & np.isfinite(fit) & (fit > 0)
    return fit, g_value, g_slope, a11 / g_total, ok


@dataclass
class Resolution:
    """What the sensor resolves at some points of the observed surface (0: exact)."""

    depth: np.ndarray  #: (M,) m, standard deviation of the surface's depth there
    slope: np.ndarray  #: (M,) standard deviation of its slope there (dimensionless)


def resolution_at(obs: Observation, points: np.ndarray) -> Resolution:
    """What the sensor resolves at world ``points`` (M,3): the largest standard deviations
    of the estimated surface over the 3x3 pixels each projects to; zeros for exact depth
    or without a view (a cloud: nothing is known of its sensor)."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    est, v = obs.surface, obs.view
    if est is None or v is None or obs.sensor.exact or len(pts) == 0:
        return Resolution(np.zeros(len(pts)), np.zeros(len(pts)))
    c2w = np.asarray(v.cam_to_world, np.float64)
    K = np.asarray(v.K, np.float64)
    pc = (pts - c2w[:3, 3]) @ c2w[:3, :3]
    zc = np.maximum(pc[:, 2], 1e-6)
    h, w = est.sigma.shape
    u = np.rint(K[0, 0] * pc[:, 0] / zc + K[0, 2]).astype(np.int64)
    vv = np.rint(K[1, 1] * pc[:, 1] / zc + K[1, 2]).astype(np.int64)
    out = []
    for img in (est.sigma, est.slope_sigma):
        best = np.zeros(len(pts))
        for dv in (-1, 0, 1):
            for du in (-1, 0, 1):
                px = img[np.clip(vv + dv, 0, h - 1), np.clip(u + du, 0, w - 1)]
                best = np.maximum(best, px)
        out.append(best)
    # a point whose pixels hold no estimate: the raw sensor noise at its range, and that
    # of the difference of two raw neighbours a pixel apart
    raw = obs.sensor.sigma(zc)
    return Resolution(
        np.where(out[0] > 0, out[0], raw),
        np.where(out[1] > 0, out[1], np.sqrt(2.0) * raw * K[0, 0] / zc),
    )


def instance_ids(
    obs: Observation, ground_tol: float = GROUND_TOL, eps: float = 0.006
) -> np.ndarray:
    """Per-point ids (N,): the masks when present; else the points more than ``ground_tol``
    m above the support plane are split into Euclidean clusters (open3d's DBSCAN, ``eps``
    m; touching objects merge), computed once per observation and parameters."""
    if obs.has_instances:
        return np.maximum(obs.instance, 0)
    key = (float(ground_tol), float(eps), obs.ground_z)
    cached = obs.clusters.get(key)
    if cached is not None:
        return cached
    above = (
        np.ones(len(obs), bool)
        if obs.ground_z is None
        else obs.points[:, 2] > obs.ground_z + ground_tol
    )
    ids = np.zeros(len(obs), np.int32)
    if above.any():
        import open3d as o3d

        pc = o3d.geometry.PointCloud(
            o3d.utility.Vector3dVector(obs.points[above].astype(np.float64))
        )
        lab = np.asarray(pc.cluster_dbscan(eps=eps, min_points=8, print_progress=False))
        ids[above] = np.where(lab >= 0, lab + 1, 0)  # noise points count as background
    obs.clusters[key] = ids
    return ids


def range_image_mesh(
    depth: np.ndarray,
    K: np.ndarray,
    cam_to_world: np.ndarray,
    seg: np.ndarray | None,
    crop: np.ndarray | None = None,
    step: int = 1,
    max_jump: float = 0.004,
    rel_jump: float = 0.01,
) -> dict[int, trimesh.Trimesh]:
    """Meshes per instance id from a depth image (every ``step``-th pixel)."""
    d = depth[::step, ::step]
    Ks = K.copy()
    Ks[:2] /= step  # pixel (u', v') of the subsampled grid is (step u', step v')
    h, w = d.shape
    pts, valid = backproject(d, Ks, cam_to_world)
    if crop is not None:
        valid &= np.all((pts >= crop[0]) & (pts <= crop[1]), axis=1)
    ids = (
        np.ones(h * w, np.int32)
        if seg is None
        else np.maximum(seg[::step, ::step].reshape(-1).astype(np.int32), 0)
    )
    z = d.reshape(-1).astype(np.float32)
    idx = np.arange(h * w).reshape(h, w)
    a, b = idx[:-1, :-1].reshape(-1), idx[:-1, 1:].reshape(-1)
    c, e = idx[1:, :-1].reshape(-1), idx[1:, 1:].reshape(-1)
    faces, face_ids = [], []
    for tri in ((a, b, c), (b, e, c)):
        t = np.stack(tri, axis=1)
        ok = valid[t].all(axis=1)
        zt = z[t]
        ok &= (zt.max(axis=1) - zt.min(axis=1)) < max_jump + rel_jump * zt.min(axis=1)
        it = ids[t]
        ok &= (it == it[:, :1]).all(axis=1)
        faces.append(t[ok])
        face_ids.append(it[ok, 0])
    faces_all = np.concatenate(faces)
    fid = np.concatenate(face_ids)
    out = {}
    for oid in np.unique(fid):
        f = faces_all[fid == oid]
        used, inv = np.unique(f.reshape(-1), return_inverse=True)
        out[int(oid)] = trimesh.Trimesh(pts[used], inv.reshape(-1, 3), process=False)
    return out


def surfel_mesh(
    points: np.ndarray, normals: np.ndarray, ids: np.ndarray, scale: float = 1.5
) -> dict[int, trimesh.Trimesh]:
    """Square surfels (two triangles each) in every point's tangent plane, half-size
    ``scale`` times the mean distance to the 4 nearest neighbours (large enough to close the
    gaps of an irregular cloud; larger ones add steps on curved surfaces)."""
    tree = cKDTree(points)
    dist, _ = tree.query(points, k=5)
    half = scale * dist[:, 1:].mean(axis=1)
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    hint = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    u = np.cross(n, hint)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(n, u)
    corners = np.stack(
        [
            points + half[:, None] * (sx * u + sy * v)
            for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))
        ],
        axis=1,
    )  # (N,4,3)
    out = {}
    for oid in np.unique(ids):
        sel = np.nonzero(ids == oid)[0]
        verts = corners[sel].reshape(-1, 3)
        base = 4 * np.arange(len(sel))[:, None]
        f = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
        out[int(oid)] = trimesh.Trimesh(verts, f, process=False)
    return out


def observed_geometry(
    obs: Observation, step: int = 1, ids: np.ndarray | None = None
) -> SceneGeometry:
    """Ray-casting geometry of what was observed (see the module doc); ``ids`` (N,) are the
    per-point instance ids to label it with (default :func:`instance_ids`), so that the
    candidates' object ids and the surfaces' agree."""
    v = obs.view
    if v is not None and getattr(v, "depth", None) is not None:
        seg = v.seg if obs.has_instances else None
        meshes = range_image_mesh(v.depth, v.K, v.cam_to_world, seg, obs.crop, step)
        if seg is None and obs.ground_z is not None:
            meshes = _split_ground(meshes, obs.ground_z)
    else:
        ids = instance_ids(obs) if ids is None else ids
        if not obs.has_instances and obs.ground_z is not None:
            # unclustered noise above the plane is still a surface to collide with
            ids = np.where((ids == 0) & (obs.points[:, 2] > obs.ground_z + 0.004), -1, ids)
            ids = np.where(ids == -1, ids.max() + 1, ids)
        meshes = surfel_mesh(obs.points, obs.normals, ids)
    return SceneGeometry(meshes, solid=False, ground_z=obs.ground_z)


def _split_ground(meshes: dict[int, trimesh.Trimesh], ground_z: float, tol: float = 0.004):
    """Without masks: triangles lying on the support plane become ground (id 0)."""
    m = meshes.get(1)
    if m is None:
        return meshes
    low = (m.vertices[m.faces][:, :, 2] < ground_z + tol).all(axis=1)
    out = {}
    for oid, sel in ((0, low), (1, ~low)):
        if sel.any():
            out[oid] = trimesh.Trimesh(m.vertices, m.faces[sel], process=False)
    return out
