"""Synthetic RGB-D cameras: intrinsics around the PrimeSense Carmine 1.09, poses on a sphere
cap around the scene, and rendering of RGB, depth, instance segmentation and normals.

Frames: ``cam_to_world`` is in the OpenCV convention (x right, y down, z forward), the one
``K`` refers to. Depth is the z coordinate along the optical axis in metres; 0 = no return.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import sapien

from sim.transforms import CV_TO_SAPIEN, look_at, matrix_to_quat_wxyz


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


#: PrimeSense Carmine 1.09 depth stream, 640 x 480, OpenNI's nominal focal length.
CARMINE_109 = CameraIntrinsics(640, 480, 570.34, 570.34, 319.5, 239.5)


@dataclass(frozen=True)
class CameraSampling:
    """How views are placed: on a sphere cap around ``target``."""

    distance: tuple[float, float] = (0.55, 0.95)  #: m from target
    polar_deg: tuple[float, float] = (0.0, 60.0)  #: angle from straight down
    target: tuple[float, float, float] = (0.0, 0.0, 0.04)  #: m, the point looked at
    target_jitter: float = 0.03  #: m, uniform jitter of the look-at point
    focal_jitter: float = 0.03  #: relative, uniform
    principal_jitter: float = 4.0  #: px, uniform
    near: float = 0.1  #: m; the Carmine sees nothing closer than ~0.35 m anyway
    far: float = 3.0  #: m


@dataclass
class View:
    """One rendered view. Arrays are (H, W[, C]); seg holds object ids (0 = background)."""

    rgb: np.ndarray  #: uint8 (H,W,3)
    depth: np.ndarray  #: float32 (H,W) m, 0 = no return
    seg: np.ndarray  #: int32 (H,W)
    normals: np.ndarray  #: float32 (H,W,3), world frame, unit, facing the camera
    K: np.ndarray  #: (3,3)
    cam_to_world: np.ndarray  #: (4,4) OpenCV convention


def sample_cameras(
    n: int,
    rng: np.random.Generator,
    base: CameraIntrinsics = CARMINE_109,
    s: CameraSampling = CameraSampling(),
) -> list[tuple[CameraIntrinsics, np.ndarray]]:
    """``n`` (intrinsics, cam_to_world) pairs. Azimuths are stratified so that few views
    still surround the scene; polar angles are uniform in solid angle over the cap."""
    out = []
    cos_lo, cos_hi = np.cos(np.radians(s.polar_deg[1])), np.cos(np.radians(s.polar_deg[0]))
    for i in range(n):
        az = 2 * np.pi * (i + rng.uniform()) / n
        polar = np.arccos(rng.uniform(cos_lo, cos_hi))
        dist = rng.uniform(*s.distance)
        target = np.asarray(s.target) + rng.uniform(-s.target_jitter, s.target_jitter, 3)
        eye = target + dist * np.array(
            [np.sin(polar) * np.cos(az), np.sin(polar) * np.sin(az), np.cos(polar)]
        )
        # near-vertical views: take "up" along the azimuth so the image does not spin
        up = np.array([np.cos(az), np.sin(az), 0.0]) if polar < np.radians(5) else (0.0, 0.0, 1.0)
        f = 1.0 + rng.uniform(-s.focal_jitter, s.focal_jitter)
        intr = replace(
            base,
            fx=base.fx * f,
            fy=base.fy * f,
            cx=base.cx + rng.uniform(-s.principal_jitter, s.principal_jitter),
            cy=base.cy + rng.uniform(-s.principal_jitter, s.principal_jitter),
        )
        out.append((intr, look_at(eye, target, up)))
    return out


class Renderer:
    """One SAPIEN camera that is moved from view to view (one pipeline compile per process)."""

    def __init__(
        self, scene: sapien.Scene, intr: CameraIntrinsics, near: float = 0.1, far: float = 3.0
    ):
        self.scene = scene
        self.near, self.far = near, far
        self.camera = scene.add_camera("synthetic", intr.width, intr.height, 1.0, near, far)
        self._size = (intr.width, intr.height)

    def render(
        self, intr: CameraIntrinsics, cam_to_world: np.ndarray, id_map: dict[int, int]
    ) -> View:
        """Render one view. ``id_map`` maps SAPIEN entity ids to object ids."""
        if (intr.width, intr.height) != self._size:
            self.scene.remove_camera(self.camera)
            self.camera = self.scene.add_camera(
                "synthetic", intr.width, intr.height, 1.0, self.near, self.far
            )
            self._size = (intr.width, intr.height)
        cam = self.camera
        # SAPIEN puts pixel centres at u + 0.5; K here is OpenCV's (centres at integer u)
        cam.set_perspective_parameters(
            self.near, self.far, intr.fx, intr.fy, intr.cx + 0.5, intr.cy + 0.5, 0.0
        )
        r = cam_to_world[:3, :3] @ CV_TO_SAPIEN.T
        cam.entity.set_pose(sapien.Pose(cam_to_world[:3, 3], matrix_to_quat_wxyz(r)))
        self.scene.update_render()
        cam.take_picture()
        pos = cam.get_picture("Position")  # OpenGL camera frame: x right, y up, z backward
        seg_raw = cam.get_picture("Segmentation")[..., 1].astype(np.int64)
        color = cam.get_picture("Color")
        nrm_gl = cam.get_picture("Normal")[..., :3]
        valid = pos[..., 3] < 1.0
        depth = np.where(valid, -pos[..., 2], 0.0).astype(np.float32)
        lut = np.zeros(max(int(seg_raw.max()), max(id_map, default=0)) + 1, np.int32)
        for ent_id, obj_id in id_map.items():
            lut[ent_id] = obj_id
        seg = np.where(valid, lut[seg_raw], 0).astype(np.int32)
        model = cam.get_model_matrix()  # OpenGL camera -> world
        n = nrm_gl @ model[:3, :3].T.astype(np.float32)
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        # point the normal at the camera: thin or open meshes show their back faces too
        pts_w = pos[..., :3] @ model[:3, :3].T + model[:3, 3]
        to_cam = cam_to_world[:3, 3] - pts_w
        flip = np.sum(n * to_cam, axis=-1) < 0
        n[flip] *= -1
        n[~valid] = 0
        rgb = (np.clip(color[..., :3], 0, 1) * 255 + 0.5).astype(np.uint8)
        return View(rgb, depth, seg, n.astype(np.float32), intr.K, cam_to_world)


def add_depth_noise(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Structured-light (Kinect / Carmine class) axial noise: sigma(z) = 1.2 mm +
    1.9 mm * (z - 0.4 m)^2 / m^2 (Nguyen et al., 3DIMPVT 2012), then 1/8-pixel disparity
    quantisation at a 75 mm baseline. Pixels without a return stay 0."""
    z = depth.astype(np.float64)
    valid = z > 0
    sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2
    noisy = z + rng.standard_normal(z.shape) * sigma
    f_b = 570.34 * 0.075  # focal (px) x baseline (m)
    disp = np.round(8 * f_b / np.maximum(noisy, 1e-3)) / 8
    noisy = f_b / np.maximum(disp, 1e-6)
    return np.where(valid, noisy, 0.0).astype(np.float32)
