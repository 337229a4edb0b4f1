"""What a policy sees: a cloud with normals, optional instance ids and camera, checked.

Observations come from a rendered or real view (depth + intrinsics + camera pose, instance
masks optional), from a scene directory (one view or the fused cloud), or from a cloud file
(.npz with ``points`` and optional ``normals``, ``seg``, ``rgb``; .ply / .pcd through open3d).
"""

from __future__ import annotations

import logging
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from sim.cloud import check_metres, view_cloud, voxel_downsample
from sim.depth_model import DEPTH_MODELS, CarmineDepthConfig
from sim.errors import ConfigError, DataFileError, SimError, UnitsError

if TYPE_CHECKING:
    from policy.surface import DepthFilterConfig, SurfaceEstimate

log = logging.getLogger(__name__)

MIN_POINTS = 50  #: fewer distinct valid points than this is no observation
#: m; one labelled object (instance id > 0) larger than this is no tabletop object
MAX_OBJECT_SPAN_M = 2.0
#: m; a median nearest-neighbour spacing above this leaves too few points under a cup
MAX_SPACING_M = 0.02
_SPACING_SAMPLE = 2000  #: points whose nearest neighbour estimates the spacing


class ObservationError(SimError):
    """An observation a policy cannot use (empty, too small, wrong units, unreadable)."""


class CloudUnitsError(ObservationError, UnitsError):
    """A cloud whose scale is not a tabletop in metres: a unit error that is also an
    unusable observation (a pick loop that skips bad observations skips it too)."""


@dataclass(frozen=True)
class SensorModel:
    """What a policy may know of the depth camera behind an observation: which model it
    is and that model's documented noise figures (:mod:`sim.depth_model`), never the
    scene's truth. ``ideal`` is exact depth (the renderer's, or a test's)."""

    name: str = "ideal"  #: one of :data:`sim.depth_model.DEPTH_MODELS`
    #: the structured-light model's figures for ``carmine`` (its defaults when not given);
    #: None for exact depth
    depth: CarmineDepthConfig | None = None

    def __post_init__(self):
        if self.name not in DEPTH_MODELS:
            raise ConfigError(
                f"sensor {self.name!r}: use one of {', '.join(DEPTH_MODELS)} (the depth model "
                "the views were taken with, scene.json's sensing.depth_model)"
            )
        if self.name == "ideal" and self.depth is not None:
            raise ConfigError("sensor 'ideal' is exact depth: it takes no noise figures")
        if self.name == "carmine" and self.depth is None:
            object.__setattr__(self, "depth", CarmineDepthConfig())

    @property
    def exact(self) -> bool:
        return self.depth is None

    def sigma(self, z: np.ndarray) -> np.ndarray:
        """Standard deviation (m) of the delivered depth at range ``z`` (m), facing the
        camera (noise and quantisation, :meth:`CarmineDepthConfig.sigma_measured`);
        0 for exact depth."""
        z = np.asarray(z, np.float64)
        return np.zeros_like(z) if self.depth is None else self.depth.sigma_measured(z)

    @classmethod
    def from_sensing(cls, sensing: dict | None) -> SensorModel:
        """From a scene.json ``sensing`` record (``{"depth_model": ..., "depth": {...}}``);
        scenes written before sensing was recorded had exact depth."""
        if not sensing:
            return IDEAL
        name = sensing.get("depth_model", "ideal")
        figures = sensing.get("depth")
        if name == "ideal" or figures is None:
            return cls(name)
        known = set(CarmineDepthConfig.__dataclass_fields__)
        return cls(name, CarmineDepthConfig(**{k: v for k, v in figures.items() if k in known}))


IDEAL = SensorModel()


@dataclass
class Observation:
    """A cloud in the world frame (m). ``instance`` 0 is ground / background, -1 unknown."""

    points: np.ndarray  #: float32 (N,3)
    normals: np.ndarray  #: float32 (N,3), unit, pointing out of the surface (to the camera)
    instance: np.ndarray  #: int32 (N,); all -1 when no masks are available
    rgb: np.ndarray | None = None  #: uint8 (N,3)
    camera_position: np.ndarray | None = None  #: (3,) world position of the camera, if known
    ground_z: float | None = 0.0  #: height of the support plane in the world frame, if known
    view: object | None = None  #: the organised view (depth image) it came from, if any
    crop: np.ndarray | None = None  #: (2,3) box the view was cropped to
    dropped_nonfinite: int = 0  #: points dropped because they were NaN / inf
    meta: dict = field(default_factory=dict)
    sensor: SensorModel = IDEAL  #: the depth camera the view came from
    #: the surface estimated from the view's depth (``view.depth`` is its depth) with what
    #: the sensor resolves at each pixel; None without a view
    surface: SurfaceEstimate | None = None
    #: Euclidean clusters of a mask-less cloud by (ground_tol, eps), filled by
    #: :func:`policy.surface.instance_ids`; the points of an observation never change
    clusters: dict = field(default_factory=dict, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def has_instances(self) -> bool:
        return bool(np.any(self.instance >= 0))


def _numeric(name: str, a, shape: tuple) -> np.ndarray:
    """``a`` as an array of numbers of ``shape`` (``None`` entries match any length)."""
    arr = np.asarray(a)
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.number):
        raise ObservationError(f"{name} must be an array of numbers, got dtype {arr.dtype}")
    if arr.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, arr.shape, strict=True)
    ):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ObservationError(f"{name} must be a {want} array, got shape {arr.shape}")
    return arr


def _check_arrays(normals, instance, rgb, camera_position, n: int):
    """The optional per-point arrays of a cloud of ``n`` points, checked and converted:
    normals float32 (n,3); instance int32 (n,) of -1 (unknown), 0 (ground), object ids;
    rgb uint8 (n,3) from integers 0..255 or floats 0..1; camera position (3,) finite."""
    if normals is not None:
        normals = _numeric("normals", normals, (n, 3)).astype(np.float32)
    if instance is not None:
        inst = np.asarray(instance)
        if inst.ndim == 2 and inst.shape[1] == 1:
            inst = inst[:, 0]
        inst = _numeric("seg (instance ids)", inst, (n,))
        if not np.all(np.isfinite(inst)) or np.any(inst != np.round(inst)):
            raise ObservationError("seg (instance ids) must be whole numbers")
        if len(inst) and (inst.min() < -1 or inst.max() > np.iinfo(np.int32).max):
            raise ObservationError(
                f"seg (instance ids) must be -1 (unknown), 0 (ground) or object ids >= 1, "
                f"got {inst.min()}..{inst.max()}"
            )
        instance = inst.astype(np.int32)
    if rgb is not None:
        c = _numeric("rgb", rgb, (n, 3))
        if np.issubdtype(c.dtype, np.integer):
            if len(c) and (c.min() < 0 or c.max() > 255):
                raise ObservationError(f"rgb integers must be 0..255, got {c.min()}..{c.max()}")
            rgb = c.astype(np.uint8)
        else:
            if not np.all(np.isfinite(c)) or (len(c) and (c.min() < 0 or c.max() > 1)):
                raise ObservationError(
                    "rgb must be uint8 0..255 or floats 0..1 (got floats outside 0..1)"
                )
            rgb = np.round(c * 255).astype(np.uint8)
    if camera_position is not None:
        camera_position = _numeric("camera_position", camera_position, (3,)).astype(float)
        if not np.all(np.isfinite(camera_position)):
            raise ObservationError("camera_position must be finite")
    return normals, instance, rgb, camera_position


def check_tabletop_scale(points: np.ndarray, instance: np.ndarray, what: str = "cloud") -> None:
    """Refuse a cloud that is not a tabletop scene in metres (finite ``points`` (N,3) in m,
    ``instance`` (N,) ids) with :class:`CloudUnitsError`.

    Three rules, each catching what the others miss: the whole cloud spans more than
    :data:`sim.cloud.MAX_SCENE_SPAN_M` (20 m; millimetres, or centimetres of a wide
    scene); one labelled object spans more than :data:`MAX_OBJECT_SPAN_M` (2 m; a single
    object in centimetres); the median distance from a point to its nearest neighbour is
    above :data:`MAX_SPACING_M` (2 cm; a depth camera gives a few mm on a tabletop, so this
    is a cloud in centimetres even when no masks tell objects apart, or one too sparse to
    put several points under a cup, which no policy can use either).
    """
    try:
        check_metres(points, what)
    except UnitsError as e:
        raise CloudUnitsError(str(e)) from None
    obj = instance > 0
    if obj.any():
        ids, p = instance[obj], points[obj]
        order = np.argsort(ids, kind="stable")
        ids, p = ids[order], p[order]
        starts = np.r_[0, np.nonzero(np.diff(ids))[0] + 1]
        span = np.max(np.maximum.reduceat(p, starts) - np.minimum.reduceat(p, starts), axis=1)
        worst = int(np.argmax(span))
        if span[worst] > MAX_OBJECT_SPAN_M:
            raise CloudUnitsError(
                f"{what}: object {int(ids[starts[worst]])} spans {span[worst]:.2f} m, more than "
                f"any tabletop object ({MAX_OBJECT_SPAN_M:g} m): clouds must be in metres; did "
                "you pass centimetres? Divide by 100."
            )
    if len(points) > 1:
        sample = points[:: max(1, len(points) // _SPACING_SAMPLE)]
        d, _ = cKDTree(points, balanced_tree=False, compact_nodes=False).query(sample, k=2)
        spacing = float(np.median(d[:, 1]))
        if spacing > MAX_SPACING_M:
            raise CloudUnitsError(
                f"{what}: points are {spacing:.3f} m apart (median nearest neighbour), far "
                f"sparser than a depth camera sees a tabletop (< {MAX_SPACING_M:g} m): clouds "
                "must be in metres; did you pass centimetres? Divide by 100 (a cloud truly, or "
                "voxelised, this sparse has too few points under a cup: give a denser one)."
            )


def _distinct(points: np.ndarray) -> int:
    p = np.ascontiguousarray(points)
    return len(np.unique(p.view(np.dtype((np.void, p.dtype.itemsize * 3)))))


def make_observation(
    points: np.ndarray,
    normals: np.ndarray | None = None,
    instance: np.ndarray | None = None,
    rgb: np.ndarray | None = None,
    camera_position: np.ndarray | None = None,
    ground_z: float | None = 0.0,
    voxel: float = 0.0,
    normal_radius: float = 0.01,
    meta: dict | None = None,
) -> Observation:
    """Check and clean a cloud (points (N,3) m; normals (N,3); instance (N,); rgb (N,3)).

    Every array must match the points (else :class:`ObservationError`); non-finite points
    and zero normals are dropped and counted; clouds that are not a tabletop in metres are
    refused (:func:`check_tabletop_scale`, on the downsampled cloud); ``voxel`` > 0 (m)
    downsamples; what is left must hold :data:`MIN_POINTS` distinct points (duplicates do
    not count); missing
    normals are estimated within ``normal_radius`` m (oriented to the camera, or upwards).
    """
    pts = _numeric("points", points, (None, 3)).astype(np.float32)
    n = len(pts)
    normals, inst, colours, camera_position = _check_arrays(
        normals, instance, rgb, camera_position, n
    )
    if not np.isfinite(voxel) or voxel < 0:
        raise ConfigError(f"voxel must be a size >= 0 m (0: no downsampling), got {voxel}")
    if not np.isfinite(normal_radius) or normal_radius <= 0:
        raise ConfigError(f"normal_radius must be > 0 m, got {normal_radius}")
    if ground_z is not None and not np.isfinite(ground_z):
        raise ConfigError(f"ground_z must be finite (m) or None, got {ground_z}")
    ok = np.all(np.isfinite(pts), axis=1)
    if normals is not None:
        ok &= np.all(np.isfinite(normals), axis=1) & (np.linalg.norm(normals, axis=1) > 0.5)
    dropped = int(n - ok.sum())
    if dropped:
        log.info("dropped %d of %d points (NaN / inf / zero normal)", dropped, n)
    n_ok = int(ok.sum())
    if n_ok < MIN_POINTS:
        raise ObservationError(
            f"the cloud has {n_ok} valid points (of {n}); a policy needs at least "
            f"{MIN_POINTS}: check the depth image and the crop"
        )
    inst = np.full(n, -1, np.int32) if inst is None else inst
    from sim.cloud import Cloud

    cloud = Cloud(
        pts[ok],
        np.zeros((n_ok, 3), np.float32) if normals is None else normals[ok],
        inst[ok],
        np.zeros((n_ok, 3), np.uint8) if colours is None else colours[ok],
        np.zeros(n_ok, np.int16),
    )
    if voxel > 0:
        cloud = voxel_downsample(cloud, voxel)
    # on the thinned cloud: the same extents, the spacing the policy gets, a smaller tree
    check_tabletop_scale(cloud.points, cloud.seg, "observed cloud")
    # the minimum holds for what the policy gets: 500 copies of one point are one point
    distinct = len(cloud) if voxel > 0 else _distinct(cloud.points)
    if distinct < MIN_POINTS:
        how = f"after voxelising at {voxel:g} m" if voxel > 0 else "(duplicates removed)"
        raise ObservationError(
            f"the cloud has {n_ok} valid points (of {n}) but only {distinct} distinct point(s) "
            f"{how}; a policy needs at least {MIN_POINTS}: give a denser cloud"
            + (" or a smaller voxel" if voxel > 0 else "")
        )
    nrm = cloud.normals
    if normals is None:
        nrm = estimate_normals(cloud.points, normal_radius, camera_position)
    else:
        nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    return Observation(
        points=cloud.points,
        normals=nrm.astype(np.float32),
        instance=cloud.seg,
        rgb=None if colours is None else cloud.rgb,
        camera_position=camera_position,
        ground_z=ground_z,
        dropped_nonfinite=dropped,
        meta=dict(meta or {}),
    )


def estimate_normals(
    points: np.ndarray, radius: float, camera_position: np.ndarray | None
) -> np.ndarray:
    """Normals by open3d's local PCA, oriented towards the camera (or +z without one)."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=30))
    n = np.asarray(pc.normals)
    to_cam = (
        np.asarray(camera_position, float)[None, :] - points
        if camera_position is not None
        else np.array([[0.0, 0.0, 1.0]])
    )
    flip = np.sum(n * to_cam, axis=1) < 0
    n[flip] *= -1
    return n.astype(np.float32)


def normals_from_depth(
    depth: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray, max_jump: float = 0.01
) -> np.ndarray:
    """(H,W,3) world-frame unit normals of an organised depth image (m), facing the camera:
    :func:`sim.depth_model.normals_from_depth` (the one estimator, camera frame) rotated
    into the world; zero where a neighbour is missing or the depth jumps by ``max_jump``
    m or more across the pixel (the observation then drops the point: across an occluding
    edge the difference is no surface)."""
    from sim.depth_model import normals_from_depth as camera_normals

    z = np.asarray(depth, np.float64)
    zp = np.pad(z, 1, mode="edge")
    jump = np.maximum(np.abs(zp[1:-1, 2:] - zp[1:-1, :-2]), np.abs(zp[2:, 1:-1] - zp[:-2, 1:-1]))
    n = camera_normals(depth, K).astype(np.float64) @ np.asarray(cam_to_world)[:3, :3].T
    return np.where((jump < max_jump)[..., None], n, 0.0).astype(np.float32)


def _check_view(view) -> None:
    """A view's arrays agree with its depth image (a mismatch would index out of range).
    Its ``normals`` are not checked: they are renderer truth and never read."""
    depth = _numeric("depth", view.depth, (None, None))
    h, w = depth.shape
    for name, want in (("rgb", (h, w, 3)), ("seg", (h, w))):
        a = getattr(view, name, None)
        if a is not None:
            _numeric(f"{name} (of a {w}x{h} depth image)", a, want)
    for name, want in (("K", (3, 3)), ("cam_to_world", (4, 4))):
        a = _numeric(name, getattr(view, name), want)
        if not np.all(np.isfinite(a)):
            raise ObservationError(f"{name} must be finite")


def observation_from_view(
    view,
    voxel: float = 0.002,
    crop: np.ndarray | None = None,
    sensor: SensorModel | None = None,
    depth_filter: DepthFilterConfig | None = None,
    **kw,
) -> Observation:
    """A single-view observation from a :class:`sim.camera.View` (rendered or real);
    ``voxel`` m, ``crop`` (2,3) box in m.

    Everything comes from the depth image, as a robot has it: the surface is estimated
    from it for ``sensor`` (:func:`policy.surface.estimate_surface`; exact depth is used
    as it is) and the normals from that surface. The view's own ``normals`` (the
    renderer's) are never read. Its ``seg`` masks are taken as given: a segmenter's in the
    pick loop and ``policy predict`` (:mod:`policy.segmentation`), the renderer's in
    ``policy eval``."""
    from policy.surface import DepthFilterConfig, estimate_surface
    from sim.camera import View

    _check_view(view)
    sensor = sensor or IDEAL
    depth = np.asarray(view.depth, np.float32)
    K, c2w = np.asarray(view.K, float), np.asarray(view.cam_to_world, float)
    seg = None if view.seg is None else np.asarray(view.seg)
    est = estimate_surface(depth, K, seg, sensor, depth_filter or DepthFilterConfig())
    normals = normals_from_depth(est.depth, K, c2w)
    seen = View(
        view.rgb if view.rgb is not None else np.zeros((*depth.shape, 3), np.uint8),
        est.depth,
        seg if seg is not None else np.full(depth.shape, -1, np.int32),
        normals,
        K,
        c2w,
    )
    c = view_cloud(seen, crop=crop)
    obs = make_observation(
        c.points,
        c.normals,
        c.seg if seg is not None else None,
        c.rgb if view.rgb is not None else None,
        camera_position=c2w[:3, 3],
        voxel=voxel,
        **kw,
    )
    # the organised view the policy sees: estimated depth and normals, never the renderer's
    obs.view, obs.crop = seen if seg is not None else replace(seen, seg=None), crop
    obs.sensor, obs.surface = sensor, est
    return obs


@contextmanager
def about(path: str | Path) -> Iterator[None]:
    """A :class:`SimError` about the content of ``path`` gets the file's name in front."""
    try:
        yield
    except SimError as e:
        if str(path) in str(e):
            raise
        raise type(e)(f"{path}: {e}") from None


@contextmanager
def reading(path: str | Path) -> Iterator[None]:
    """Errors while reading ``path`` become one :class:`DataFileError` naming it (numpy
    reports a truncated .npz as "pickled data" or a zip error, naming no file)."""
    try:
        with about(path):
            yield
    except (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile) as e:
        raise DataFileError(
            f"{path}: unreadable ({type(e).__name__}: {e}); regenerate or replace the file"
        ) from None


def observation_from_scene(
    path: str | Path, view: int | None = 0, voxel: float = 0.002, masks=None
) -> Observation:
    """One saved view of a scene directory (``view`` index), or its fused cloud (None).

    ``masks(view, scene_record) -> int32 (H, W)``: the instance ids the policy gets (a
    segmenter, :mod:`policy.segmentation`); None: the renderer's (the dataset's labels).

    A view is observed as the scene's camera delivered it (scene.json ``sensing``; no
    record: exact depth), through :func:`observation_from_view`: its saved normals are not
    read. The fused cloud is the dataset's exact cloud (renderer points, normals and
    masks), the training input, not what one camera sees. A missing, truncated or
    corrupt file raises :class:`DataFileError` naming it."""
    from sim.scene_dir import read_scene

    rec = read_scene(path)
    if view is None:
        f = Path(path) / "cloud.npz"
        with reading(f):
            c = rec.cloud()
        with about(f):
            return make_observation(
                c.points, c.normals, c.seg, c.rgb, meta=dict(scene=str(path), view="fused")
            )
    paths = rec.view_paths()
    if not 0 <= view < len(paths):
        saved = f"views 0..{len(paths) - 1}" if paths else "no views"
        raise ObservationError(
            f"{path}: view {view} (--view) does not exist: the scene has {saved} saved; "
            "choose one of them or use its fused cloud (--fused)"
        )
    crop = _scene_crop(rec)
    with about(Path(path) / "scene.json"):
        sensor = SensorModel.from_sensing(rec.meta.get("sensing"))
    with reading(paths[view]):
        v = rec.view(view)
    if masks is not None:
        v.seg = np.asarray(masks(v, rec), np.int32)
    with about(paths[view]):
        obs = observation_from_view(v, voxel=voxel, crop=crop, sensor=sensor)
    obs.meta.update(scene=str(path), view=view)
    return obs


def _scene_crop(rec) -> np.ndarray | None:
    half = rec.meta.get("generator", {}).get("crop_half")
    if half is None:
        return None
    return np.array([[-half, -half, -0.01], [half, half, 1.0]])


def load_observation(
    path: str | Path, view: int | None = 0, voxel: float = 0.002, masks=None
) -> Observation:
    """A scene directory, a cloud ``.npz`` (``points`` (N,3) m; optional ``normals``,
    ``seg`` or ``instance``, ``rgb``, ``camera_position``) or a ``.ply`` / ``.pcd`` file;
    ``voxel`` m. Every error names the file."""
    p = Path(path)
    if p.is_dir():
        return observation_from_scene(p, view, voxel, masks)
    if not p.is_file():
        raise ObservationError(f"{p}: no such file or scene directory")
    if p.suffix == ".npz":
        from sim.files import load_npz

        z = load_npz(p, required=("points",))
        with about(p):
            return make_observation(
                z["points"],
                z.get("normals"),
                z["seg"] if "seg" in z else z.get("instance"),
                z.get("rgb"),
                camera_position=z.get("camera_position"),
                voxel=voxel,
                meta=dict(file=str(p)),
            )
    if p.suffix in (".ply", ".pcd"):
        import open3d as o3d

        pc = o3d.io.read_point_cloud(str(p))
        pts = np.asarray(pc.points)
        if len(pts) == 0:
            raise ObservationError(f"{p}: no points could be read")
        nrm = np.asarray(pc.normals) if pc.has_normals() else None
        rgb = np.asarray(pc.colors) if pc.has_colors() else None  # floats 0..1
        with about(p):
            return make_observation(pts, nrm, None, rgb, voxel=voxel, meta=dict(file=str(p)))
    raise ObservationError(f"{p}: unknown cloud format '{p.suffix}' (use .npz, .ply or .pcd)")
