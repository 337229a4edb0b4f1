"""What one segmented instance looks like, measured from its points: colour, primitive
shape and size; and which instances a parsed prompt names.

**Colour.** Pixels are sRGB; their CIELAB is taken per point, and what names a colour is
its *chromaticity* ``(a*, b*) / (L* + 16)``: a gain on the light (shading from face to
face, the camera's exposure) scales ``L* + 16``, ``a*`` and ``b*`` alike (CIELAB is a cube
root of linear light), so that ratio does not change. Its median over the instance (very
dark points, whose ratio is noise, and clipped or specular ones left out) gives a hue
angle and a saturation (the ratio's length), named by the nearest chromatic palette
colour (``sim.objects.procedural.COLOURS``) in hue (20 degrees count 1) and log
saturation (a factor e^0.5 counts 1). Each palette colour is matched in two renderings:
as the twin renders it (the palette is linear RGB) and read as sRGB values (as displays,
most test images and cameras with a saturating tone curve show it; "blue" is then 15
degrees more violet, "brown" as saturated as the linear "orange"). Colours with a
saturation below :data:`ACHROMATIC_BELOW` are white, grey or black by the lightness of
their lit side (the 90th percentile of L*), with bounds set between the twin's (top faces
at nominal exposure: white L* 83, grey 65, black 29) and the palette's read as sRGB
(90, 54, 6). Lightness does change with exposure: in the twin grey and white stay apart
within about +-10 % gain; beyond, pass the frame's ``gain`` (e.g. the table's colour
against its nominal one). A white-balance shift of 5 % per channel moves an achromatic
colour's saturation to about 0.07, one of 14 % (a 2-sigma draw of the twin's camera model)
to 0.13. On the twin's renders of 108 instances (12 colours, 3 shapes, 3 frames) through
its camera model (``sim.depth_model.apply_rgb_model``): 98 named right; 104 with the gain
measured on the ground; the misses in a frame drawn 1.5 x over-exposed (white clipped).

**Shape.** A camera sees one side of an object: a box shows one to three perpendicular
planar faces, a cylinder a curved side (and maybe a flat cap), a sphere a spherical cap.
Planes are found by RANSAC with open3d (``segment_plane``), one face after the other, each
among the points facing one way; a "face" that bows out of its plane (a strip of a
cylinder's side) is none. open3d has no sphere or cylinder RANSAC, so those are fitted
here: hypotheses from two points and their normals (a sphere's normals meet at its
centre; a cylinder's axis is perpendicular to both normals), scored by inliers (distance
within the inlier distance *and* normal within :attr:`ShapeFitConfig.angle_deg` of the
surface's) whose normals turn enough to be curved, the best refined by least squares; a
cylinder's cap counts when it is a disc. The primitive explaining the largest fraction
of the points wins (:func:`describe`); one planar face alone is ``plane``; less than
:attr:`ShapeFitConfig.min_fit` is ``other``. The inlier distance follows the instance's
own noise (:class:`ShapeFitConfig`). Measured on the twin's renders of 6 cm boxes,
cylinders and spheres in all 12 colours, 3 views (36 of each): with the renderer's
normals 107 / 108 right; with ideal depth and image-space normals (central differences,
as ``geometric``) 102 / 108; with Carmine depth 93 / 108, the misses mostly a single
face read as ``plane`` (which a "box" or "cylinder" prompt still accepts, less surely).

**Size.** The largest extent of the points' oriented bounding box, after trimming the 1 %
outermost points along each principal axis: the *visible* extent. The box has one edge
along the largest face's normal (a box, a plane) or the thinnest principal direction, and
the smallest rectangle across it (OpenCV ``minAreaRect``): principal axes alone would
measure a square face along its diagonal, and open3d's minimal box takes ~0.5 s for
2000 points.

**Selection** (:func:`select`): colours and shapes are checked, sizes ranked. Nouns that
are no attribute ("mug") cannot be checked from geometry: they reject no instance.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from policy.segmentation.base import SegmentationError
from policy.segmentation.prompt import (
    ACHROMATIC,
    BASIC_COLOURS,
    PALETTE_LAB,
    PromptQuery,
    keep_by_size,
    srgb_to_lab,
)
from sim.errors import ConfigError
from sim.objects.procedural import COLOURS

#: chromaticity |(a*, b*) / (L* + 16)| below which a colour is white, grey or black (the
#: palest palette colour, pink, is at 0.28; a neutral under a 14 % white-balance shift at
#: 0.13)
ACHROMATIC_BELOW = 0.15
#: lit lightness (L*) bounds black | grey | white (twin at nominal exposure: 29 | 65 | 83;
#: palette values as sRGB in full light: 6 | 54 | 90)
BLACK_BELOW, WHITE_FROM = 40.0, 73.0
#: an instance whose lit side is darker than this L* is black whatever its chromaticity
BLACK_LIT_BELOW = 16.0
#: points darker than this L* carry no usable chromaticity
DARK_L = 8.0
#: a colour channel at or above this is clipped (a highlight): not the surface's colour
CLIPPED = 250
#: an attribute scoring below this rejects the instance (:func:`select`)
MATCH_FROM = 0.5
#: colour distance (:func:`_colour_distance`) at which a colour's score falls to 1/e
COLOUR_SIGMA = 1.5

SHAPE_NAMES = ("box", "cylinder", "sphere", "plane", "other")
#: score of an instance whose fitted shape differs from the one asked for: a box seen
#: face-on is one planar face; a cylinder seen along its axis shows only its cap
SHAPE_COMPATIBLE = {("box", "plane"): 0.6, ("cylinder", "plane"): 0.5, ("plane", "box"): 0.4}
#: score for a shape asked of an instance no primitive fits
SHAPE_OTHER = 0.3


def _chromaticity(lab: np.ndarray) -> np.ndarray:
    lab = np.asarray(lab, float)
    return lab[..., 1:] / np.maximum(lab[..., :1] + 16.0, 1e-6)


def _hue_saturation(q: np.ndarray) -> tuple[float, float]:
    return float(np.degrees(np.arctan2(q[1], q[0]))), float(np.hypot(q[0], q[1]))


_CHROMATIC = [c for c in BASIC_COLOURS if c not in ACHROMATIC]
#: (hue in degrees, saturation) of each chromatic palette colour, twice: as the twin
#: renders it (the palette is linear RGB) and read as sRGB values (as a display or a
#: camera's saturating tone curve shows it: "blue" is then more violet, "brown" as
#: saturated as the linear "orange")
PALETTE_HS: dict[str, tuple[tuple[float, float], ...]] = {
    c: (
        _hue_saturation(_chromaticity(PALETTE_LAB[c])),
        _hue_saturation(_chromaticity(srgb_to_lab(np.asarray(COLOURS[c][:3])))),
    )
    for c in _CHROMATIC
}
#: the colour distance: this many degrees of hue, or this factor e^x of saturation, is 1
HUE_SCALE_DEG, SATURATION_SCALE = 20.0, 0.5


def _colour_distance(q: np.ndarray, colour: str) -> float:
    """Distance of a chromaticity to a chromatic palette colour (its nearer rendering)."""
    hue, sat = _hue_saturation(q)
    best = np.inf
    for ph, ps in PALETTE_HS[colour]:
        dh = (hue - ph + 180.0) % 360.0 - 180.0
        ds = np.log(max(sat, 1e-6) / ps)
        best = min(best, float(np.hypot(dh / HUE_SCALE_DEG, ds / SATURATION_SCALE)))
    return best


@dataclass(frozen=True)
class ShapeFitConfig:
    """Thresholds of the primitive fits (module docstring)."""

    #: m, least inlier distance to a primitive; it grows to ``noise_factor`` times the
    #: instance's own depth noise (estimated from its points), at most ``max_distance``.
    #: 4 x: a structured-light sensor's noise is larger on oblique surfaces (a cylinder's
    #: side) than on the flattest patch it is measured on (Carmine in the twin: 1.7 mm on
    #: a cap at 0.9 m, cylinder sides need 7 mm)
    distance: float = 0.003
    noise_factor: float = 4.0
    max_distance: float = 0.012
    neighbours: int = 16  #: points of the local plane fits (noise estimate, normals)
    #: given: the caller's normals; estimated: local plane fits on the instance's points;
    #: hybrid: the caller's, except where they are over 30 degrees from the local fit
    #: (image-space normals are wrong along the silhouette, where neighbours are other
    #: objects; local fits are wrong at creases)
    normals: str = "hybrid"
    angle_deg: float = 25.0  #: an inlier's normal is within this of the primitive's
    iterations: int = 200  #: RANSAC hypotheses per primitive
    max_points: int = 3000  #: a larger instance is subsampled (seeded) for the fits
    score_points: int = 600  #: points each hypothesis is scored on
    min_face: float = 0.05  #: a box face holds at least this fraction of the points
    perpendicular_deg: float = 15.0  #: two faces of a box are this close to 90 degrees
    #: m, a face bows out of its plane by at most this (:func:`_sagitta`; measured in the
    #: twin with Carmine depth: box faces up to 0.6 mm, strips of cylinder sides 1.7 to 4)
    face_max_sagitta: float = 0.001
    min_fit: float = 0.6  #: the best primitive explains less: ``other``
    min_radius: float = 0.005  #: m, a sphere or cylinder is no thinner
    #: a sphere's or cylinder's radius is at most this times the visible extent (a flat
    #: patch fits a huge sphere; a visible half-cylinder or half-sphere spans 2 radii)
    max_radius_extent: float = 0.75

    def __post_init__(self):
        if self.normals not in ("given", "estimated", "hybrid"):
            raise ConfigError(
                f"ShapeFitConfig.normals {self.normals!r}: use given, estimated or hybrid"
            )
        if not 0 < self.distance <= self.max_distance:
            raise ConfigError(
                f"ShapeFitConfig: need 0 < distance <= max_distance (m), got "
                f"{self.distance} and {self.max_distance}"
            )


@dataclass(frozen=True)
class Attributes:
    """What one instance looks like (module docstring)."""

    colour: str  #: basic colour term (sim.objects.procedural.COLOURS)
    #: robust mean CIELAB of its points: median L*, (a*, b*) of the median chromaticity
    lab: tuple[float, float, float]
    shape: str  #: box | cylinder | sphere | plane | other
    shape_fit: float  #: fraction of the points the shape explains
    size: float  #: m, largest extent of the visible points' oriented bounding box
    n_points: int


# ----------------------------------------------------------------------------- describe


def describe(
    points: np.ndarray,
    normals: np.ndarray,
    rgb: np.ndarray,
    *,
    gain: float | tuple[float, float, float] | None = None,
    config: ShapeFitConfig = ShapeFitConfig(),
    seed: int = 0,
) -> Attributes:
    """Colour, shape and size of one instance.

    ``points`` (N, 3) m and unit ``normals`` (N, 3) in any one frame (their sign does not
    matter), ``rgb`` (N, 3) uint8 sRGB. ``gain``: the frame's colour gain against nominal
    exposure (one number or per channel R, G, B; e.g. a neutral reference surface's
    observed / nominal colour), divided out before naming; None: nominal. ``seed`` makes
    the RANSAC fits repeatable."""
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    rgb = np.asarray(rgb)
    n = len(points)
    if n == 0:
        raise SegmentationError("describe() got an instance without points")
    if points.shape != (n, 3) or normals.shape != (n, 3) or rgb.shape != (n, 3):
        raise SegmentationError(
            f"describe() needs (N, 3) points, normals and rgb of one length; got "
            f"{points.shape}, {normals.shape}, {rgb.shape}"
        )
    if not (np.isfinite(points).all() and np.isfinite(normals).all()):
        raise SegmentationError("describe() got NaN / inf points or normals: drop them first")
    if rgb.dtype != np.uint8:
        raise SegmentationError(f"rgb must be uint8, got {rgb.dtype}")
    _, size = _trimmed(points)
    if size > 5.0:
        raise SegmentationError(
            f"the instance spans {size:.1f} m: points must be in metres (millimetres given?)"
        )
    colour, lab = _colour(rgb, gain)
    rng = np.random.default_rng(seed)
    if n > config.max_points:
        keep = rng.choice(n, config.max_points, replace=False)
        points, normals = points[keep], normals[keep]
    norms = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = normals / np.maximum(norms, 1e-12)
    local_n, noise = _local_geometry(points, config.neighbours)
    if config.normals == "estimated":
        normals = local_n
    elif config.normals == "hybrid":
        bad = np.abs(np.sum(local_n * normals, axis=1)) < np.cos(np.radians(30.0))
        normals = np.where(bad[:, None], local_n, normals)
    noise = max(noise, _plane_noise(points, normals, config, seed))
    tol = float(np.clip(config.noise_factor * noise, config.distance, config.max_distance))
    shape, fit, axis = _shape(points, normals, size, replace(config, distance=tol), rng, seed)
    size = _size(points, axis)
    return Attributes(colour, tuple(float(x) for x in lab), shape, float(fit), size, n)


def _colour(rgb: np.ndarray, gain) -> tuple[str, np.ndarray]:
    """(basic term, median Lab) of an instance's pixels (module docstring)."""
    x = rgb.astype(np.float64) / 255.0
    clipped = (rgb >= CLIPPED).any(axis=1)
    if gain is not None:
        g = np.broadcast_to(np.asarray(gain, float), (3,))
        if not (np.all(np.isfinite(g)) and np.all(g > 0)):
            raise SegmentationError(f"gain must be positive, got {np.asarray(gain).tolist()}")
        x = x / g
    lab = srgb_to_lab(x)
    L = lab[:, 0]
    keep = ~clipped & (L > DARK_L)
    if keep.sum() >= 10:
        lo, hi = np.percentile(L[keep], [2.0, 97.0])
        keep &= (L >= lo) & (L <= hi)
    if keep.sum() < 10:  # a black or tiny instance: every point counts
        keep = np.ones(len(L), bool)
    med = np.median(lab[keep], axis=0)
    q = np.median(_chromaticity(lab[keep]), axis=0)
    # the lit side's lightness counts clipped points (over-exposed white is white); a
    # specular highlight is too small to move the 90th percentile
    lit = float(np.percentile(L[L > DARK_L] if (L > DARK_L).sum() >= 10 else L, 90.0))
    if lit < BLACK_LIT_BELOW:
        name = "black"
    elif np.hypot(*q) < ACHROMATIC_BELOW:
        name = "black" if lit < BLACK_BELOW else "white" if lit >= WHITE_FROM else "grey"
    else:
        name = min(_CHROMATIC, key=lambda c: _colour_distance(q, c))
    # the chromaticity of the median Lab is what scores use: keep it that of the points
    med = np.array([med[0], *(q * (med[0] + 16.0))])
    return name, med


def _local_geometry(points: np.ndarray, k: int) -> tuple[np.ndarray, float]:
    """(unit normals of the plane through each point's ``k`` nearest neighbours, the
    points' noise: the median RMS distance of those neighbourhoods to their planes, m)."""
    from scipy.spatial import cKDTree

    k = int(min(k, len(points)))
    if k < 4:
        return np.tile([0.0, 0.0, 1.0], (len(points), 1)), 0.0
    _, nb = cKDTree(points).query(points, k)
    q = points[nb] - points[nb].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", q, q) / k
    w, v = np.linalg.eigh(cov)
    # a plane through k points absorbs 3 of their k degrees of freedom
    rms = np.sqrt(np.maximum(w[:, 0], 0.0) * k / (k - 3))
    return v[:, :, 0], float(np.median(rms))


def _plane_noise(P: np.ndarray, N: np.ndarray, cfg: ShapeFitConfig, seed: int) -> float:
    """The points' depth noise (m) off their flattest patch: the points whose normals
    agree within 10 degrees with the most common normal (a strip of a curved surface that
    narrow is flat to 0.1 mm at 3 cm radius), their plane (open3d, ``max_distance``) and
    the robust spread (1.4826 MAD) of their distances to it; 0 if too few. Unlike the
    local planes of :func:`_local_geometry` it sees noise that is correlated over
    neighbouring pixels, as a structured-light sensor's is."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    cands = N[rng.choice(len(N), min(64, len(N)), replace=False)]
    agree = np.abs(N @ cands.T) >= np.cos(np.radians(10.0))
    idx = np.nonzero(agree[:, int(np.argmax(agree.sum(axis=0)))])[0]
    if len(idx) < 30:
        return 0.0
    o3d.utility.random.seed(int(seed))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P[idx]))
    model, inl = pcd.segment_plane(cfg.max_distance, 3, cfg.iterations)
    if len(inl) < 30:
        return 0.0
    r = P[idx[np.asarray(inl, int)]] @ np.asarray(model[:3]) + model[3]
    r /= max(np.linalg.norm(model[:3]), 1e-12)
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def _trimmed(points: np.ndarray) -> tuple[np.ndarray, float]:
    """The points without the 1 % outermost along each principal axis, and the largest
    extent along those axes (m)."""
    if len(points) < 4:
        return points, float(np.ptp(points, axis=0).max()) if len(points) > 1 else 0.0
    c = np.median(points, axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    proj = (points - c) @ vt.T
    lo, hi = np.percentile(proj, [1.0, 99.0], axis=0)
    inside = np.all((proj >= lo) & (proj <= hi), axis=1)
    return (points[inside] if inside.sum() >= 4 else points), float(np.max(hi - lo))


def _size(points: np.ndarray, axis: np.ndarray | None) -> float:
    """Largest extent (m) of the smallest box around the (trimmed) points that has one
    edge along ``axis`` (a box's largest face normal; None: the thinnest principal
    direction): the minimum-area rectangle (OpenCV) of the points seen along it."""
    pts, pca_extent = _trimmed(points)
    if len(pts) < 4:
        return pca_extent
    c = pts.mean(axis=0)
    if axis is None:
        _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
        axis = vt[2]
    axis = axis / np.linalg.norm(axis)
    u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    d = pts - c
    import cv2

    (_, _), (w, h), _ = cv2.minAreaRect(np.c_[d @ u, d @ v].astype(np.float32))
    return float(max(w, h, np.ptp(d @ axis)))


# ----------------------------------------------------------------------------- shapes


def _shape(P, N, size, cfg: ShapeFitConfig, rng, seed) -> tuple[str, float, np.ndarray | None]:
    """(shape, fraction of the points it explains, the largest planar face's normal or
    None) of one instance (module docstring)."""
    m = len(P)
    if m < 20:
        return "other", 0.0, None
    cos_t = np.cos(np.radians(cfg.angle_deg))
    faces = _planes(P, N, cfg, cos_t, seed)
    sin_p = np.sin(np.radians(cfg.perpendicular_deg))
    box = faces[:1]
    for normal, inl in faces[1:]:
        if all(abs(float(normal @ g)) < sin_p for g, _ in box):
            box.append((normal, inl))
    f_box = sum(len(inl) for _, inl in box) / m
    planar = ("box" if len(box) >= 2 else "plane", f_box)
    r_max = max(cfg.max_radius_extent * size, cfg.min_radius * 2)
    # curved fits also on the points off the largest face: a cylinder seen from above is
    # mostly its flat cap, and with it in, a rounded edge joining cap and side (a lying
    # cylinder of about the same radius) holds more points than the true side does
    off = np.ones(m, bool)
    if faces:
        off[faces[0][1]] = False
    off_idx = np.nonzero(off)[0]
    f_sphere = _sphere(P, N, cfg, cos_t, r_max, rng, off_idx)
    f_cyl = _cylinder(P, N, cfg, cos_t, r_max, rng, np.arange(m))
    if faces and len(off_idx) < m:
        f_cyl = max(f_cyl, _cylinder(P, N, cfg, cos_t, r_max, rng, off_idx))
    # the simpler primitive wins a near tie: planes, then cylinder, then sphere
    cands = [(planar[1] + 0.02, *planar), (f_cyl + 0.01, "cylinder", f_cyl)]
    cands.append((f_sphere, "sphere", f_sphere))
    _, shape, fit = max(cands, key=lambda c: c[0])
    axis = faces[0][0] if faces and shape in ("box", "plane") else None
    if fit < cfg.min_fit:
        return "other", float(max(f_box, f_cyl, f_sphere)), None
    return shape, float(min(fit, 1.0)), axis


def _planes(
    P, N, cfg: ShapeFitConfig, cos_t: float, seed: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Up to three planar faces (unit normal, inlier indices), largest first.

    Each face is searched among the remaining points that face its way: the normal that
    most remaining normals agree with (of 64 candidates) picks them, open3d fits the
    plane. Without that, two small faces meeting at an edge (a box's sides seen at a
    grazing angle) lose to a plane slicing both, whose inliers then disagree in normal."""
    import open3d as o3d

    o3d.utility.random.seed(int(seed))
    rng = np.random.default_rng(seed)
    m = len(P)
    remaining = np.ones(m, bool)
    faces = []
    for _ in range(3):
        idx = np.nonzero(remaining)[0]
        if len(idx) < max(3, cfg.min_face * m):
            break
        cands = N[idx[rng.choice(len(idx), min(64, len(idx)), replace=False)]]
        agree = np.abs(N[idx] @ cands.T) >= cos_t
        idx = idx[agree[:, int(np.argmax(agree.sum(axis=0)))]]
        if len(idx) < max(3, cfg.min_face * m):
            break
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P[idx]))
        model, inl = pcd.segment_plane(cfg.distance, 3, cfg.iterations)
        normal = np.asarray(model[:3], float)
        normal /= max(np.linalg.norm(normal), 1e-12)
        # every remaining point on it (the plane was fitted on one normal group)
        on = remaining & (np.abs((P - P[idx[inl[0]]]) @ normal) < cfg.distance)
        cand = np.nonzero(on & (np.abs(N @ normal) >= cos_t))[0]
        if len(cand) < cfg.min_face * m:
            break
        remaining[cand] = False
        if _sagitta(P[cand], normal) <= cfg.face_max_sagitta:
            faces.append((normal, cand))
    return faces


def _sagitta(pts: np.ndarray, normal: np.ndarray) -> float:
    """How far (m) a face bows out of its plane across its width: a quadratic fitted to
    the distances from the plane, its largest principal curvature times (width / 2)^2 / 2
    along that direction. A flat face bows by its noise only; a strip of a curved side
    that lies within the inlier distance of one plane (a cylinder's) bows by about that
    distance. A sliver too thin to tell bows little either way."""
    if len(pts) < 10:
        return 0.0
    u = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    d = pts - pts.mean(axis=0)
    x, y, z = d @ u, d @ v, d @ normal
    A = np.c_[x * x, x * y, y * y, x, y, np.ones(len(x))]
    (a, b, c, *_), *_ = np.linalg.lstsq(A, z, rcond=None)
    k, vec = np.linalg.eigh(np.array([[2 * a, b], [b, 2 * c]]))
    out = 0.0
    for i in range(2):
        t = x * vec[0, i] + y * vec[1, i]
        w = float(np.percentile(t, 95) - np.percentile(t, 5))
        out = max(out, abs(float(k[i])) * w * w / 8.0)
    return out


#: a cylinder's cap is a disc: the area of its outline over that of its smallest
#: rectangle is pi / 4 = 0.79 (a box's top: 1.0, 0.88 with a corner occluded)
CAP_MAX_RECTANGULARITY = 0.85


def _rectangularity(xy: np.ndarray) -> float:
    """Convex hull area / minimum-area rectangle area of 2D points (OpenCV)."""
    import cv2

    pts = np.ascontiguousarray(xy, np.float32)
    hull = cv2.convexHull(pts)
    (_, _), (w, h), _ = cv2.minAreaRect(pts)
    return float(cv2.contourArea(hull) / max(w * h, 1e-12))


def _pairs(m: int, h: int, rng, off: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``h`` random point pairs: half among all points, half among ``off``."""
    i, j = rng.integers(0, m, (2, h))
    if len(off) >= 20:
        k = h // 2
        i[:k], j[:k] = off[rng.integers(0, len(off), (2, k))]
    return i, j


def _closest_on_lines(p1, n1, p2, n2):
    """Closest points of the lines p1 + s n1 and p2 + t n2 (unit directions), batched:
    (c1, c2, ok) with ok False where the lines are within 10 degrees of parallel."""
    b = np.sum(n1 * n2, axis=1)
    w = p1 - p2
    d, e = np.sum(n1 * w, axis=1), np.sum(n2 * w, axis=1)
    ok = np.abs(b) < np.cos(np.radians(10.0))
    den = np.where(ok, 1.0 - b * b, 1.0)
    s = (b * e - d) / den
    t = (e - b * d) / den
    return p1 + s[:, None] * n1, p2 + t[:, None] * n2, ok


#: a curved fit's inliers must turn their normals: 1 - |mean of their unit radial
#: directions| at least this. A sphere's visible half scores 0.5, a cap of 33 degrees
#: 0.08; a cylinder side's arc of 180 degrees 0.36, of 63 degrees 0.05; a flat patch
#: fitted by a large radius (the trap: an upright cylinder's cap read as the top of a
#: lying one) 0.01 to 0.03.
MIN_TURN = {"sphere": 0.08, "cylinder": 0.05}


def _turn(inl: np.ndarray, unit: np.ndarray) -> np.ndarray:
    """(H,) 1 - |mean unit radial direction| over each hypothesis's inliers."""
    n = np.maximum(inl.sum(axis=-1), 1)
    mean = np.sum(unit * inl[..., None], axis=-2) / n[..., None]
    return 1.0 - np.linalg.norm(mean, axis=-1)


def _sphere(P, N, cfg: ShapeFitConfig, cos_t: float, r_max: float, rng, off) -> float:
    """Fraction of the points on the best sphere (RANSAC from point pairs and normals)."""
    m = len(P)
    i, j = _pairs(m, cfg.iterations, rng, off)
    c1, c2, ok = _closest_on_lines(P[i], N[i], P[j], N[j])
    centre = (c1 + c2) / 2
    r = (np.linalg.norm(P[i] - centre, axis=1) + np.linalg.norm(P[j] - centre, axis=1)) / 2
    ok &= np.linalg.norm(c1 - c2, axis=1) < 2 * cfg.distance  # the normals must meet
    ok &= (r >= cfg.min_radius) & (r <= r_max)
    if not ok.any():
        return 0.0
    centre, r = centre[ok], r[ok]
    sub = rng.choice(m, min(m, cfg.score_points), replace=False)
    inl, unit = _sphere_inliers(P[sub], N[sub], centre, r, cfg.distance, cos_t)
    counts = np.where(_turn(inl, unit) >= MIN_TURN["sphere"], inl.sum(axis=1), 0)
    if counts.max() == 0:
        return 0.0
    best = int(np.argmax(counts))
    c, radius = centre[best], float(r[best])
    inl = _sphere_inliers(P, N, c[None], np.array([radius]), cfg.distance, cos_t)[0][0]
    for _ in range(2):  # least squares on the inliers: |p|^2 = 2 c.p + (r^2 - |c|^2)
        if inl.sum() < 4:
            break
        A = np.c_[2 * P[inl], np.ones(int(inl.sum()))]
        sol, *_ = np.linalg.lstsq(A, np.sum(P[inl] ** 2, axis=1), rcond=None)
        if not cfg.min_radius <= np.sqrt(max(sol[3] + sol[:3] @ sol[:3], 0.0)) <= r_max:
            break
        c = sol[:3]
        radius = float(np.sqrt(sol[3] + c @ c))
        inl = _sphere_inliers(P, N, c[None], np.array([radius]), cfg.distance, cos_t)[0][0]
    unit = (P - c) / np.maximum(np.linalg.norm(P - c, axis=1, keepdims=True), 1e-12)
    if _turn(inl, unit) < MIN_TURN["sphere"]:
        return 0.0
    return float(inl.mean())


def _sphere_inliers(P, N, centres, radii, tol, cos_t):
    """((H, M) bool: point m lies on sphere h (distance and normal), (H, M, 3) unit
    radial directions)."""
    v = P[None, :, :] - centres[:, None, :]
    dist = np.linalg.norm(v, axis=2)
    unit = v / np.maximum(dist, 1e-12)[..., None]
    on = np.abs(dist - radii[:, None]) < tol
    return on & (np.abs(np.sum(unit * N[None], axis=2)) >= cos_t), unit


def _cylinder(P, N, cfg: ShapeFitConfig, cos_t: float, r_max: float, rng, use) -> float:
    """Fraction of the points on the best cylinder: its curved side, fitted to the points
    ``use``, plus a flat cap among all points."""
    m = len(P)
    if len(use) < 20:
        return 0.0
    Pu, Nu = P[use], N[use]
    i, j = rng.integers(0, len(use), (2, cfg.iterations))
    axis = np.cross(Nu[i], Nu[j])
    norm = np.linalg.norm(axis, axis=1)
    ok = norm > np.sin(np.radians(10.0))
    axis = axis / np.maximum(norm, 1e-12)[:, None]
    # both normals are perpendicular to the axis: bring p2 into p1's cross-section, where
    # the two normal lines meet on the axis
    p1 = Pu[i]
    p2 = Pu[j] - np.sum((Pu[j] - p1) * axis, axis=1)[:, None] * axis
    n1 = Nu[i] - np.sum(Nu[i] * axis, axis=1)[:, None] * axis
    n2 = Nu[j] - np.sum(Nu[j] * axis, axis=1)[:, None] * axis
    n1 /= np.maximum(np.linalg.norm(n1, axis=1), 1e-12)[:, None]
    n2 /= np.maximum(np.linalg.norm(n2, axis=1), 1e-12)[:, None]
    c1, c2, ok2 = _closest_on_lines(p1, n1, p2, n2)
    centre = (c1 + c2) / 2
    r = (np.linalg.norm(p1 - centre, axis=1) + np.linalg.norm(p2 - centre, axis=1)) / 2
    ok &= ok2 & (r >= cfg.min_radius) & (r <= r_max)
    if not ok.any():
        return 0.0
    axis, centre, r = axis[ok], centre[ok], r[ok]
    sub = rng.choice(len(use), min(len(use), cfg.score_points), replace=False)
    inl, unit = _cylinder_inliers(Pu[sub], Nu[sub], axis, centre, r, cfg.distance, cos_t)
    counts = np.where(_turn(inl, unit) >= MIN_TURN["cylinder"], inl.sum(axis=1), 0)
    if counts.max() == 0:
        return 0.0
    best = int(np.argmax(counts))
    a, c, radius = axis[best], centre[best], float(r[best])

    def side(a, c, radius, pts=Pu, nrm=Nu):
        inl, unit = _cylinder_inliers(
            pts, nrm, a[None], c[None], np.array([radius]), cfg.distance, cos_t
        )
        return inl[0], unit[0]

    inl, unit = side(a, c, radius)
    for _ in range(2):  # refine: axis from the side's normals, then a circle fit
        if inl.sum() < 6:
            break
        _, vecs = np.linalg.eigh(Nu[inl].T @ Nu[inl])
        a_new = vecs[:, 0]  # the normals span the cross-section: the axis is their null
        u = np.cross(a_new, [1.0, 0, 0] if abs(a_new[0]) < 0.9 else [0, 1.0, 0])
        u /= np.linalg.norm(u)
        w = np.cross(a_new, u)
        xy = np.c_[(Pu[inl] - c) @ u, (Pu[inl] - c) @ w]
        A = np.c_[2 * xy, np.ones(len(xy))]
        sol, *_ = np.linalg.lstsq(A, np.sum(xy**2, axis=1), rcond=None)
        r_new = float(np.sqrt(max(sol[2] + sol[0] ** 2 + sol[1] ** 2, 0.0)))
        if not cfg.min_radius <= r_new <= r_max:
            break
        c_new = c + sol[0] * u + sol[1] * w
        inl_new, unit_new = side(a_new, c_new, r_new)
        if inl_new.sum() < inl.sum():
            break
        a, c, radius, inl, unit = a_new, c_new, r_new, inl_new, unit_new
    inl, unit = side(a, c, radius, P, N)
    if _turn(inl, unit) < MIN_TURN["cylinder"]:
        return 0.0
    n_side = int(inl.sum())
    # a flat cap: points facing along the axis, at one height, within the radius
    h = (P - c) @ a
    radial = np.linalg.norm((P - c) - h[:, None] * a, axis=1)
    facing = ~inl & (np.abs(N @ a) >= cos_t) & (radial <= radius + cfg.distance)
    cap = 0
    if facing.sum() >= cfg.min_face * m:
        u = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        u /= np.linalg.norm(u)
        w = np.cross(a, u)
        for end in (h[facing].max(), h[facing].min()):
            on = facing & (np.abs(h - end) < cfg.distance)
            if on.sum() < 10:
                continue
            d = P[on] - c
            if _rectangularity(np.c_[d @ u, d @ w]) <= CAP_MAX_RECTANGULARITY:
                cap = max(cap, int(on.sum()))
    return (n_side + cap) / m


def _cylinder_inliers(P, N, axes, centres, radii, tol, cos_t):
    """((H, M) bool: point m lies on the side of cylinder h (distance and normal),
    (H, M, 3) unit radial directions)."""
    v = P[None, :, :] - centres[:, None, :]
    along = np.sum(v * axes[:, None, :], axis=2)
    radial = v - along[..., None] * axes[:, None, :]
    dist = np.linalg.norm(radial, axis=2)
    unit = radial / np.maximum(dist, 1e-12)[..., None]
    on = np.abs(dist - radii[:, None]) < tol
    return on & (np.abs(np.sum(unit * N[None], axis=2)) >= cos_t), unit


# ----------------------------------------------------------------------------- scoring


def colour_score(wanted: str, attrs: Attributes) -> float:
    """How well the instance's colour is ``wanted`` (a basic term), in [0, 1]: falls with
    the colour distance to the palette colour (:data:`COLOUR_SIGMA`); at least
    :data:`MATCH_FROM` when the instance's colour *is* ``wanted``, below it otherwise (the
    name decides the match, the distance the ranking)."""
    q = _chromaticity(np.asarray(attrs.lab))
    if wanted in ACHROMATIC:
        # every achromatic colour is at chromaticity 0: lightness classes a step apart
        steps = 0
        if attrs.colour in ACHROMATIC:
            steps = abs(ACHROMATIC.index(wanted) - ACHROMATIC.index(attrs.colour))
        d = float(np.hypot(*q)) / ACHROMATIC_BELOW + steps
    else:
        d = _colour_distance(q, wanted)
    s = float(np.exp(-((d / COLOUR_SIGMA) ** 2)))
    if attrs.colour == wanted:
        return max(s, MATCH_FROM)
    return min(s, MATCH_FROM * 0.98)


def shape_score(wanted: str, attrs: Attributes) -> float:
    """How well the instance's fitted shape is ``wanted``, in [0, 1]: the same shape
    scores 0.5 + 0.5 x its fit; related ones :data:`SHAPE_COMPATIBLE`; none fitted
    :data:`SHAPE_OTHER`; another shape 0.1 x (1 - its fit)."""
    if attrs.shape == wanted:
        return 0.5 + 0.5 * attrs.shape_fit
    if (wanted, attrs.shape) in SHAPE_COMPATIBLE:
        return SHAPE_COMPATIBLE[(wanted, attrs.shape)]
    if attrs.shape == "other":
        return SHAPE_OTHER
    return 0.1 * (1.0 - attrs.shape_fit)


def score(query: PromptQuery, attrs: Attributes) -> float:
    """How well one instance is what ``query`` names, in [0, 1]: the product of its colour
    and shape scores (1 when every colour and shape matches perfectly). Size is relative
    (see :func:`select`); nouns cannot be checked from geometry and do not count."""
    if query.everything:
        return 1.0
    s = 1.0
    for c in query.colours:
        s *= colour_score(c, attrs)
    for sh in query.shapes:
        s *= shape_score(sh, attrs)
    return float(s)


def _matches(query: PromptQuery, attrs: Attributes) -> bool:
    return all(colour_score(c, attrs) >= MATCH_FROM for c in query.colours) and all(
        shape_score(s, attrs) >= MATCH_FROM for s in query.shapes
    )


def select(query: PromptQuery, attrs_list: list[Attributes]) -> list[tuple[int, float]]:
    """``(index, score)`` of the instances ``query`` names, best first.

    An instance matches when each of its colour and shape scores is at least
    :data:`MATCH_FROM`. "small" / "large" rank the matches by size (smallest / largest
    first) and keep the half at or beyond the median size; the score then carries the
    rank (x 1 for the first down to x 0.5 for the last, never above the one before), so
    callers that sort by score keep the order. A singular prompt ("the red box",
    ``query.single``) returns only the best match; a plural or "all ..." every match;
    ``everything`` every instance with score 1. Nouns that are no attribute ("mug")
    cannot be checked here and reject nothing; a prompt with nothing but such nouns
    ("the mug") returns every instance with score 1, singular or not: none is better.
    """
    if query.everything:
        return [(i, 1.0) for i in range(len(attrs_list))]
    hits = [(i, score(query, a)) for i, a in enumerate(attrs_list) if _matches(query, a)]
    if query.size is not None and hits:
        keep = keep_by_size([attrs_list[i].size for i, _ in hits], query)
        n = max(len(hits) - 1, 1)
        ranked: list[tuple[int, float]] = []
        for rank, k in enumerate(keep):
            i, s = hits[k]
            s *= 1.0 - 0.5 * rank / n
            ranked.append((i, min(s, ranked[-1][1]) if ranked else s))
        hits = ranked
    else:
        hits.sort(key=lambda h: (-h[1], h[0]))
    checkable = bool(query.colours or query.shapes or query.size)
    return hits[:1] if query.single and checkable else hits
