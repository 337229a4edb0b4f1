"""``geometric``: instance masks from RGB-D alone, with no weights and no ground truth.

What a real robot can run out of the box, and what the stack defaults to:

1. **Support surfaces out.** Large planes (the table, a bin's floor and walls, the floor
   beyond) are found by RANSAC (open3d ``segment_plane``) on a strided sample of the
   cloud, one after the other, and their inliers removed. A plane counts as support when
   it is large: one connected region of its inliers spans more than ``support_span``
   along both principal directions (a table), or is long and narrow beside a known ground
   (a bin's wall or rim). A bin's floor in a full bin is seen only in fragments between
   the objects, none of them large: a plane also counts as support when it *bounds* the
   scene, that is when its fragments together span ``support_span`` both ways and almost
   nothing is seen behind it inside their image hull (objects lie on one side of a floor
   or a wall; several objects' faces at one height always show the table behind and
   between them). Once a plane is support, each of its inlier regions of
   ``min_fragment_pixels`` or more inside that hull is support too (the table beyond the
   bin, the wall between two objects leaning on it).
2. **Boundaries.** Between neighbouring pixels the surface is cut where the depth jumps
   (more than the sensor's noise allows at that range), where two surfaces meet in a
   concave crease (touching objects, an object standing on another: convex creases, the
   edges of one box, are kept whole), and where the colour changes (chroma and lightness
   in CIELAB; shading changes lightness mostly, so it is weighted down).
3. **Instances.** Connected regions of what is left (scipy ``ndimage.label``) large enough
   to be objects seed the instances; boundary pixels join their nearest seed.
4. **The prompt.** Each instance is described (colour, fitted primitive, size:
   :mod:`policy.segmentation.attributes`) and the prompt's words, mapped to attributes by
   :mod:`policy.segmentation.prompt`, select among them. Words that are no attribute (e.g.
   "mug") cannot be checked from geometry: they do not reject an instance.

Callers zero the depth of what must be ignored (the robot's own arm: ``deploy`` does so
with the arm's collision spheres at the observed joint state).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from policy.segmentation.base import Instance, SegmenterConfig, check_frame


@dataclass(frozen=True)
class GeometricConfig:
    """The geometric pipeline's thresholds (documented in the module docstring)."""

    plane_dist: float = 0.005  #: m, RANSAC inlier distance
    plane_rel: float = 0.004  #: m / m^2, added to it for the inliers: the noise at range
    max_planes: int = 16  #: planes searched at most
    seed: int = 0  #: seed of the RANSAC draws
    support_span: float = 0.25  #: m, a plane region wider than this is support
    min_support_pixels: int = 300  #: a smaller plane region is no support
    #: m: a plane region longer than support_span and narrower than this is a bin's wall
    #: or rim (an object's face that long and that narrow is rare)
    max_wall_height: float = 0.20
    #: a plane whose fragments span support_span both ways and with fewer than this
    #: fraction of the pixels inside their image hull behind it bounds the scene: support
    max_behind: float = 0.01
    #: a wide region or a fragment of a plane's inliers is part of it only when at least
    #: ``min_facing`` of its pixels face the plane's way within ``plane_normal_deg`` (a
    #: normal constraint, as in PCL's normal-plane model, judged per region: pixel by pixel
    #: it would cut the table's pixels next to every object, whose normals straddle the
    #: edge; a bin's walls and rim, thin strips seen edge-on, are not judged). A shallow
    #: dish on a bin's floor lies within the noise band of a plane through it, 2-3 deg off
    #: the floor, whose fragments then span the bin; its inside faces up to 50 deg away
    plane_normal_deg: float = 25.0
    min_facing: float = 0.7
    #: a fragment of a support plane whose mean distance from it exceeds this share of the
    #: inlier tolerance lies off the plane: a dish's inside bottom, one wall (6 mm) above
    #: the floor, is within the tolerance pixel by pixel but not on average
    fragment_offset: float = 0.5
    min_fragment_pixels: int = 30  #: a support plane's inlier region this large is support
    #: a wide region must fill this much of its image hull (a bin's rim is a ring)
    min_fill: float = 0.35
    rim_width: float = 0.03  #: m: a level strip narrower than this beside the ground is a rim
    #: depth jump (m) that separates surfaces: jump_abs + jump_rel * z^2 (the Carmine's
    #: axial noise grows with the square of the range)
    jump_abs: float = 0.006
    jump_rel: float = 0.012
    crease_deg: float = 30.0  #: concave crease angle that separates surfaces
    normal_step: int = 3  #: px, stencil of the normal estimate (wider is smoother)
    colour_delta: float = 22.0  #: CIELAB distance (lightness weighted 0.35) that separates
    min_seed_pixels: int = 60  #: a region smaller than this is no seed (it joins a neighbour)
    max_grow_px: float = 10.0  #: px a boundary pixel may be from the seed it joins


class GeometricSegmenter:
    """Support removal, boundary cuts, region growing, attribute-based prompt matching."""

    name = "geometric"

    def __init__(
        self, cfg: SegmenterConfig = SegmenterConfig(), geo: GeometricConfig | None = None
    ):
        self.cfg = cfg
        self.geo = geo or GeometricConfig()

    # ------------------------------------------------------------------ public
    def segment(self, rgb, depth, K, prompt: str) -> list[Instance]:
        from policy.segmentation.prompt import parse_prompt

        query = parse_prompt(prompt)  # a prompt naming nothing is refused before any work
        check_frame(rgb, depth, K)
        labels = self.instances(rgb, depth, K)
        return self.select(labels, rgb, depth, K, query)

    def instances(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray) -> np.ndarray:
        """int32 (H, W) instance ids (0: support, background or no depth), every object."""
        g = self.geo
        depth = np.asarray(depth, np.float32)
        pts = _points(depth, K)
        valid = depth > 0
        smooth = _smooth_depth(depth)
        normals = _normals(_points(smooth, K), valid, g.normal_step)
        fg = valid & ~self._support(pts, valid, float(K[0, 0]), normals)
        cut = self._boundaries(pts, smooth, normals, rgb, fg)
        # thin leftovers (the edges of removed planes, a bin's rim) seed nothing
        core = ndimage.binary_opening(fg & ~cut, iterations=1)
        seeds, n = ndimage.label(core)
        if n == 0:
            return np.zeros(depth.shape, np.int32)
        sizes = np.bincount(seeds.ravel(), minlength=n + 1)
        keep = sizes >= g.min_seed_pixels
        keep[0] = False
        relabel = np.zeros(n + 1, np.int32)
        relabel[keep] = np.arange(1, int(keep.sum()) + 1)
        seeds = relabel[seeds]
        if seeds.max() == 0:
            return np.zeros(depth.shape, np.int32)
        # boundary pixels and small regions join the nearest seed
        dist, (iy, ix) = ndimage.distance_transform_edt(seeds == 0, return_indices=True)
        grown = np.where(fg & (dist <= g.max_grow_px), seeds[iy, ix], 0)
        # a grown pixel must be on its seed's surface: not across a depth jump from it
        near = np.abs(depth - depth[iy, ix]) < 4 * (g.jump_abs + g.jump_rel * depth**2)
        grown = np.where(near | (seeds > 0), grown, 0)
        counts = np.bincount(grown.ravel(), minlength=int(grown.max()) + 1)
        small = counts < self.cfg.min_pixels
        small[0] = True
        relabel = np.zeros(len(counts), np.int32)
        relabel[~small] = np.arange(1, int((~small).sum()) + 1)
        return relabel[grown]

    def select(self, labels, rgb, depth, K, query) -> list[Instance]:
        """The instances of ``labels`` that ``query`` names, described and scored."""
        from policy.segmentation.attributes import describe, select

        flat = labels.ravel()
        ids = [i for i in range(1, int(labels.max()) + 1) if (flat == i).any()]
        if query.everything:  # nothing to check: no instance is described (it takes time)
            out = [Instance.from_mask(labels == i, 1.0, "object") for i in ids]
            out.sort(key=lambda inst: -int(inst.mask.sum()))
            return out
        pts = _points(np.asarray(depth, np.float32), K).reshape(-1, 3)
        normals = _normals(_points(_smooth_depth(depth), K), depth > 0, 1).reshape(-1, 3)
        attrs = []
        for i in ids:
            m = flat == i
            attrs.append(describe(pts[m], normals[m], np.asarray(rgb).reshape(-1, 3)[m]))
        out = []
        for k, score in select(query, attrs):
            a = attrs[k]
            label = " ".join(x for x in (a.colour, a.shape) if x and x != "other") or "object"
            out.append(Instance.from_mask(labels == ids[k], score, label, **_attr_dict(a)))
        out.sort(key=lambda inst: (-inst.score, -int(inst.mask.sum())))
        return out

    # ----------------------------------------------------------------- stages
    def _support(
        self, pts: np.ndarray, valid: np.ndarray, fpx: float, normals: np.ndarray
    ) -> np.ndarray:
        """(H, W) bool: pixels on a large plane (table, bin floor and walls, floor).

        RANSAC finds planes in a strided sample of the cloud; a plane's inliers (at full
        resolution, within the sensor's noise) are split into connected image regions, and
        a region is support when it is large: wider than ``support_span`` along both of its
        principal directions (a table, a floor), or, once a ground is known, longer than
        that and narrower than ``max_wall_height`` (a bin's wall or rim). A plane through several objects'
        faces at one height has many inliers but no large connected region. An inlier
        must also face the plane's way (``normals``, (H, W, 3) in the camera frame, 0 where
        unknown: :attr:`GeometricConfig.plane_normal_deg`)."""
        import open3d as o3d

        g = self.geo
        o3d.utility.random.seed(g.seed)  # RANSAC draws: the same frame gives the same masks
        h, w = valid.shape
        s = 4  # sample stride (px): ~19k points of a 640x480 image
        sample_mask = np.zeros_like(valid)
        sample_mask[::s, ::s] = True
        sample_mask &= valid
        flat = pts.reshape(-1, 3).astype(np.float64)
        support = np.zeros((h, w), bool)
        z = pts[..., 2]
        tol = g.plane_dist + g.plane_rel * z**2  # the sensor's noise at each pixel's range
        ground: np.ndarray | None = None
        gd = 0.0
        remaining = sample_mask.copy()
        for _ in range(g.max_planes):
            idx = np.nonzero(remaining.ravel())[0]
            if len(idx) < 200:
                break
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(flat[idx]))
            plane, inl = pcd.segment_plane(
                distance_threshold=g.plane_dist, ransac_n=3, num_iterations=200
            )
            if len(inl) < 50:
                break
            n = np.asarray(plane[:3], float)
            n /= np.linalg.norm(n)
            d = float(plane[3]) / np.linalg.norm(plane[:3])
            dist = np.abs(pts.reshape(-1, 3) @ n + d).reshape(h, w)
            on = valid & ~support & (dist < tol)
            facing = _facing(normals, n, g.plane_normal_deg)
            regions, k = ndimage.label(on)
            if not k:
                remaining &= ~(dist < max(g.plane_dist, 1e-4))
                continue
            up = 0.0 if ground is None else abs(float(n @ ground))
            level, upright = up > np.cos(np.deg2rad(10)), up < np.sin(np.deg2rad(15))
            accepted = False
            sizes = np.bincount(regions.ravel(), minlength=k + 1)
            share = _share(facing, regions, k)
            for r in np.nonzero(sizes >= g.min_support_pixels)[0]:
                if r == 0:
                    continue
                m = regions == r
                span = _spans(pts[m])
                # wide and filled: a ring (a bin's rim) or a plane through a pile's many
                # faces spans as much but fills little of its hull
                wide = (
                    min(span) > g.support_span
                    and m.sum() > g.min_fill * (_image_hull(m) & valid).sum()
                    and share[r] >= g.min_facing
                )
                # a bin's wall: upright, long and narrow
                wall = upright and max(span) > g.support_span and min(span) < g.max_wall_height
                if wide or wall:
                    support |= m
                    accepted = True
                    if ground is None and wide:
                        ground, gd = n, d
                elif level and max(span) > g.support_span:
                    # a bin's rim and what touches it at its height: only the thin part
                    # (narrower than rim_width) is the rim
                    r_px = max(1, int(0.5 * g.rim_width * fpx / float(np.median(z[m]))))
                    support |= m & ~ndimage.binary_opening(m, iterations=r_px)
            if ground is None or level or upright:
                before = support.sum()
                accepted = self._bounding(
                    pts, valid, regions, sizes, n, d, tol, accepted, support, share
                )
                if ground is None and accepted and support.sum() > before:
                    ground, gd = n, d
            # the plane's sample points are done with, whether support or an object's face
            remaining &= ~(dist < max(g.plane_dist, 1e-4))
            remaining &= ~support
        if ground is not None:
            self._floor(pts, valid, support, ground, gd, tol, normals)
        return support

    def _bounding(self, pts, valid, regions, sizes, n, d, tol, accepted, support, share) -> bool:
        """Adds to ``support`` (in place) the fragments of plane (n, d) when it is support
        (``accepted``) or bounds the scene (see the module docstring); whether it is.
        ``share``: per region of ``regions``, the share of its pixels facing the plane's
        way (:func:`_share`)."""
        g = self.geo
        h, w = valid.shape
        big = np.nonzero(sizes >= g.min_fragment_pixels)[0]
        big = big[big > 0]
        frag = np.isin(regions, big)
        if not frag.any():
            return accepted
        hull = _image_hull(frag)
        side = (pts.reshape(-1, 3) @ n + d).reshape(h, w) * (np.sign(d) or 1.0)
        behind = valid & hull & (side < -3 * tol)  # beyond the plane, seen from the camera
        bounds = behind.sum() < g.max_behind * max(int((valid & hull).sum()), 1)
        known = accepted  # support already by one of its regions (a table, a wall)
        if not accepted and bounds and min(_spans(pts[frag])) > g.support_span:
            accepted = True
        if accepted and bounds:
            # whether the plane is support is judged on all its fragments, as before; of
            # those, the ones that lie on it on average are support and, where only the
            # fragments made it support, that face its way (a known table's fragments
            # between objects are mostly edge pixels, whose normals straddle the edge)
            off = np.abs(ndimage.mean(side, regions, big))
            on = off <= g.fragment_offset * np.asarray(ndimage.mean(tol, regions, big))
            if not known:
                on &= share[big] >= g.min_facing
            support |= np.isin(regions, big[on])
        return accepted

    def _floor(self, pts, valid, support, ground, gd, tol, normals) -> None:
        """A bin's floor (in place into ``support``): the lowest level plane above the
        ground, seen in fragments between the objects, that bounds the scene. RANSAC
        rarely proposes it in a full bin: planes through the pile's many faces hold more
        points. Candidates are the peaks of the heights above the ground."""
        g = self.geo
        h, w = valid.shape
        height = (pts.reshape(-1, 3) @ ground + gd).reshape(h, w) * (np.sign(gd) or 1.0)
        left = valid & ~support & (height > 0.003) & (height < 0.15)
        if left.sum() < g.min_support_pixels:
            return
        hist, edges = np.histogram(height[left], bins=np.arange(0.003, 0.15, 0.004))
        facing = _facing(normals, ground, g.plane_normal_deg)  # the floor is level
        for i in np.argsort(-hist)[:3]:
            if hist[i] < g.min_support_pixels:
                break
            hf = 0.5 * (edges[i] + edges[i + 1])
            on = valid & ~support & (np.abs(height - hf) < tol)
            regions, k = ndimage.label(on)
            if not k:
                continue
            sizes = np.bincount(regions.ravel(), minlength=k + 1)
            if self._bounding(
                pts,
                valid,
                regions,
                sizes,
                ground,
                gd - hf * (np.sign(gd) or 1.0),
                tol,
                False,
                support,
                _share(facing, regions, k),
            ):
                return

    def _boundaries(self, pts, depth, normals, rgb, fg) -> np.ndarray:
        """(H, W) bool: pixels next to a depth jump, a concave crease or a colour edge."""
        g = self.geo
        lab = cv2.cvtColor(cv2.GaussianBlur(np.asarray(rgb), (5, 5), 0), cv2.COLOR_RGB2LAB)
        lab = lab.astype(np.float32) * np.array([100 / 255, 1, 1], np.float32)
        lab -= np.array([0, 128, 128], np.float32)
        z = depth
        cut = np.zeros(fg.shape, bool)
        h, w = fg.shape

        def pairs(dy, dx):  # index pairs (a, b) with b = a + (dy, dx), dy >= 0
            ca = slice(0, w - dx) if dx >= 0 else slice(-dx, w)
            cb = slice(dx, w) if dx >= 0 else slice(0, w + dx)
            return (slice(0, h - dy), ca), (slice(dy, h), cb)

        cut = np.zeros(fg.shape, bool)
        k = 2 * g.normal_step  # creases are compared across the normals' smoothing width
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a, b = pairs(dy, dx)
            both = fg[a] & fg[b]
            za, zb = z[a], z[b]
            jump = np.abs(za - zb) > g.jump_abs + g.jump_rel * np.minimum(za, zb) ** 2
            dl = lab[a] - lab[b]
            colour = np.sqrt((0.35 * dl[..., 0]) ** 2 + dl[..., 1] ** 2 + dl[..., 2] ** 2)
            edge = both & (jump | (colour > g.colour_delta))
            cut[a] |= edge
            cut[b] |= edge
            a, b = pairs(k * dy, k * dx)
            na, nb = normals[a], normals[b]
            cosang = np.sum(na * nb, axis=-1)
            # concave: the normals turn towards each other across the step between points
            concave = np.sum((na - nb) * (pts[a] - pts[b]), axis=-1) < 0
            crease = fg[a] & fg[b] & (cosang < np.cos(np.deg2rad(g.crease_deg))) & concave
            cut[a] |= crease
            cut[b] |= crease
        return cut


def _spans(p: np.ndarray) -> np.ndarray:
    """(2,) extent (m, 1st to 99th percentile) of points along their two principal
    directions (an SVD of at most ~3000 of them)."""
    p = p[:: max(1, len(p) // 3000)]
    c = p - p.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    proj = c @ vt[:2].T
    return np.percentile(proj, 99, axis=0) - np.percentile(proj, 1, axis=0)


def _image_hull(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the convex hull of a mask's pixels (OpenCV)."""
    ys, xs = np.nonzero(mask)
    hull = cv2.convexHull(np.stack([xs, ys], 1).astype(np.int32))
    out = np.zeros(mask.shape, np.uint8)
    cv2.fillConvexPoly(out, hull, 1)
    return out.astype(bool)


def _attr_dict(a) -> dict:
    return dict(
        colour=a.colour,
        lab=[float(x) for x in a.lab],
        shape=a.shape,
        shape_fit=float(a.shape_fit),
        size=float(a.size),
        n_points=int(a.n_points),
    )


def _points(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) camera-frame points of a depth image (m)."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    z = depth.astype(np.float32)
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], -1)


def _smooth_depth(depth: np.ndarray) -> np.ndarray:
    """Edge-preserving smoothing (bilateral, 1 cm range kernel): the Carmine's quantisation
    steps and noise would otherwise read as creases; holes stay holes."""
    d = np.asarray(depth, np.float32)
    s = cv2.bilateralFilter(d, 7, 0.01, 3.0)
    return np.where(d > 0, s, 0.0).astype(np.float32)


def _share(mask: np.ndarray, regions: np.ndarray, k: int) -> np.ndarray:
    """(k + 1,) share of each region's pixels (labels 0..k of ``regions``) in ``mask``."""
    total = np.bincount(regions.ravel(), minlength=k + 1)
    inside = np.bincount(regions.ravel(), weights=mask.ravel(), minlength=k + 1)
    return inside / np.maximum(total, 1)


def _facing(normals: np.ndarray, n: np.ndarray, max_deg: float) -> np.ndarray:
    """(H, W) bool: the normal lies within ``max_deg`` of the plane normal ``n`` (either
    sign), or is unknown (0)."""
    c = np.abs(normals @ np.asarray(n, np.float32))
    return (c >= np.cos(np.deg2rad(max_deg))) | ~np.any(normals != 0, axis=-1)


def _normals(p: np.ndarray, valid: np.ndarray, step: int) -> np.ndarray:
    """(H, W, 3) unit normals facing the camera from an organised point image, central
    differences ``step`` pixels wide (zero where a neighbour has no depth)."""
    k = max(1, int(step))
    pp = np.pad(p, ((k, k), (k, k), (0, 0)), mode="edge")
    vp = np.pad(valid, k, mode="constant")
    dx = pp[k:-k, 2 * k :] - pp[k:-k, : -2 * k]
    dy = pp[2 * k :, k:-k] - pp[: -2 * k, k:-k]
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(norm > 0, n / np.maximum(norm, 1e-12), 0.0)
    n = np.where(np.sum(n * p, axis=-1, keepdims=True) > 0, -n, n)
    ok = valid & vp[k:-k, 2 * k :] & vp[k:-k, : -2 * k] & vp[2 * k :, k:-k] & vp[: -2 * k, k:-k]
    return np.where(ok[..., None], n, 0.0).astype(np.float32)
