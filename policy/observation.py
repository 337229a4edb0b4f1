"""What a policy sees: a cloud with normals, optional instance ids and camera, checked.

Observations come from a rendered or real view (depth + intrinsics + camera pose, instance
masks optional), from a scene directory (one view or the fused cloud), or from a cloud file
(.npz with ``points`` and optional ``normals``, ``seg``, ``rgb``; .ply / .pcd through open3d).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sim.cloud import check_metres, view_cloud, voxel_downsample
from sim.errors import SimError

log = logging.getLogger(__name__)

MIN_POINTS = 50  #: fewer valid points than this is no observation


class ObservationError(SimError):
    """An observation a policy cannot use (empty, too small, wrong units, unreadable)."""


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

    def __len__(self) -> int:
        return len(self.points)

    @property
    def has_instances(self) -> bool:
        return bool(np.any(self.instance >= 0))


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
    """Check and clean a cloud: non-finite points are dropped and counted, centimetre clouds
    and clouds under :data:`MIN_POINTS` points are refused, missing normals are estimated
    (and oriented to the camera, or upwards), ``voxel`` > 0 downsamples."""
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ObservationError(f"points must be an (N, 3) array, got shape {pts.shape}")
    n = len(pts)
    ok = np.all(np.isfinite(pts), axis=1)
    if normals is not None:
        normals = np.asarray(normals, np.float32)
        if normals.shape != pts.shape:
            raise ObservationError(f"normals {normals.shape} do not match points {pts.shape}")
        ok &= np.all(np.isfinite(normals), axis=1) & (np.linalg.norm(normals, axis=1) > 0.5)
    dropped = int(n - ok.sum())
    if dropped:
        log.info("dropped %d of %d points (NaN / inf / zero normal)", dropped, n)
    if ok.sum() < MIN_POINTS:
        raise ObservationError(
            f"the cloud has {int(ok.sum())} valid points (of {n}); a policy needs at least "
            f"{MIN_POINTS}: check the depth image and the crop"
        )
    check_metres(pts[ok], "observed cloud")
    inst = (
        np.full(n, -1, np.int32) if instance is None else np.asarray(instance, np.int32).reshape(-1)
    )
    if len(inst) != n:
        raise ObservationError(f"instance ids ({len(inst)}) do not match points ({n})")
    colours = None if rgb is None else np.asarray(rgb, np.uint8).reshape(-1, 3)
    from sim.cloud import Cloud

    cloud = Cloud(
        pts[ok],
        np.zeros((int(ok.sum()), 3), np.float32) if normals is None else normals[ok],
        inst[ok],
        np.zeros((int(ok.sum()), 3), np.uint8) if colours is None else colours[ok],
        np.zeros(int(ok.sum()), np.int16),
    )
    if voxel > 0:
        cloud = voxel_downsample(cloud, voxel)
    nrm = cloud.normals
    if normals is None:
        nrm = estimate_normals(cloud.points, normal_radius, camera_position)
    else:
        nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    return Observation(
        cloud.points,
        nrm.astype(np.float32),
        cloud.seg,
        None if colours is None else cloud.rgb,
        None if camera_position is None else np.asarray(camera_position, float),
        ground_z,
        None,
        None,
        dropped,
        dict(meta or {}),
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
    """(H,W,3) world-frame normals of an organised depth image: the cross product of the
    back-projected neighbours' central differences, facing the camera; zero where a
    neighbour is missing or across a depth jump (the policy layer then drops the point)."""
    from sim.cloud import backproject

    h, w = depth.shape
    pts, valid = backproject(depth, K, cam_to_world)
    p = pts.reshape(h, w, 3).astype(np.float64)
    ok = valid.reshape(h, w)
    n = np.zeros((h, w, 3))
    dx = p[1:-1, 2:] - p[1:-1, :-2]
    dy = p[2:, 1:-1] - p[:-2, 1:-1]
    c = np.cross(dx, dy)
    z = depth.astype(np.float64)
    good = ok[1:-1, 2:] & ok[1:-1, :-2] & ok[2:, 1:-1] & ok[:-2, 1:-1] & ok[1:-1, 1:-1]
    jump = np.maximum(np.abs(z[1:-1, 2:] - z[1:-1, :-2]), np.abs(z[2:, 1:-1] - z[:-2, 1:-1]))
    good &= jump < max_jump
    norm = np.linalg.norm(c, axis=2)
    good &= norm > 0
    c = c / np.maximum(norm, 1e-12)[..., None]
    to_cam = cam_to_world[:3, 3] - p[1:-1, 1:-1]
    c[np.sum(c * to_cam, axis=2) < 0] *= -1
    n[1:-1, 1:-1] = np.where(good[..., None], c, 0.0)
    return n.astype(np.float32)


def observation_from_view(view, voxel: float = 0.002, crop: np.ndarray | None = None, **kw):
    """A single-view observation from a :class:`sim.camera.View` (rendered or real)."""
    c = view_cloud(view, crop=crop)
    obs = make_observation(
        c.points,
        c.normals,
        c.seg if view.seg is not None else None,
        c.rgb,
        camera_position=np.asarray(view.cam_to_world)[:3, 3],
        voxel=voxel,
        **kw,
    )
    obs.view, obs.crop = view, crop
    return obs


def observation_from_scene(
    path: str | Path, view: int | None = 0, voxel: float = 0.002
) -> Observation:
    """One saved view of a scene directory (``view`` index), or its fused cloud (None)."""
    from sim.scene_dir import read_scene

    rec = read_scene(path)
    if view is None:
        c = rec.cloud()
        return make_observation(
            c.points, c.normals, c.seg, c.rgb, meta=dict(scene=str(path), view="fused")
        )
    n_views = len(rec.view_paths())
    if not 0 <= view < n_views:
        raise ObservationError(f"{path}: view {view} does not exist ({n_views} views saved)")
    crop = _scene_crop(rec)
    obs = observation_from_view(rec.view(view), voxel=voxel, crop=crop)
    obs.meta.update(scene=str(path), view=view)
    return obs


def _scene_crop(rec) -> np.ndarray | None:
    half = rec.meta.get("generator", {}).get("crop_half")
    if half is None:
        return None
    return np.array([[-half, -half, -0.01], [half, half, 1.0]])


def load_observation(path: str | Path, view: int | None = 0, voxel: float = 0.002) -> Observation:
    """A scene directory, a cloud ``.npz`` or a ``.ply`` / ``.pcd`` file."""
    p = Path(path)
    if p.is_dir():
        return observation_from_scene(p, view, voxel)
    if not p.is_file():
        raise ObservationError(f"{p}: no such file or scene directory")
    if p.suffix == ".npz":
        with np.load(p) as z:
            if "points" not in z:
                raise ObservationError(f"{p}: a cloud .npz needs a 'points' (N,3) array")
            get = lambda k: z[k] if k in z else None  # noqa: E731
            return make_observation(
                z["points"],
                get("normals"),
                get("seg") if "seg" in z else get("instance"),
                get("rgb"),
                camera_position=get("camera_position"),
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
        rgb = (np.asarray(pc.colors) * 255).astype(np.uint8) if pc.has_colors() else None
        return make_observation(pts, nrm, None, rgb, voxel=voxel, meta=dict(file=str(p)))
    raise ObservationError(f"{p}: unknown cloud format '{p.suffix}' (use .npz, .ply or .pcd)")
