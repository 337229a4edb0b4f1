"""The three calibrations as plain functions (the command line is a thin layer over them):
camera intrinsics from board views, a board's pose in one image, and the head camera's
extrinsics from a plate held on the cup. Each checks all its inputs before it writes
anything, and writes the calibration file atomically (:mod:`calibration.result`)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from calibration.errors import CalibrationInputError, DetectionError
from calibration.rig import CalibrationRig, RigFrame

log = logging.getLogger(__name__)

#: the tag plate shipped for head-camera calibration (a 2 x 2 grid of 36h11 tags)
DEFAULT_PLATE = Path(__file__).resolve().parent / "assets" / "tag_plate.yaml"
#: the ChArUco board shipped for intrinsics (A4: 7 x 5 squares of 4 cm)
DEFAULT_BOARD = "charuco:7x5:0.04:0.03"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def pose_error(a_T_b: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation deg) between two poses of the same frame."""
    d = np.linalg.inv(ref) @ a_T_b
    ang = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1.0, 1.0)))
    return float(np.linalg.norm(a_T_b[:3, 3] - ref[:3, 3])), float(ang)


def intrinsics_error(K: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """Relative fx, fy errors (fractions) and cx, cy errors (px) of ``K`` against ``ref``."""
    return dict(
        fx=float(K[0, 0] / ref[0, 0] - 1),
        fy=float(K[1, 1] / ref[1, 1] - 1),
        cx=float(K[0, 2] - ref[0, 2]),
        cy=float(K[1, 2] - ref[1, 2]),
    )


def read_images(folder: Path) -> list[tuple[str, np.ndarray]]:
    """Every image in ``folder`` (sorted by name), as RGB uint8."""
    if not folder.is_dir():
        raise CalibrationInputError(f"--images {folder}: not a folder of images")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationInputError(f"--images {folder}: no {'/'.join(IMAGE_SUFFIXES)} files in it")
    out = []
    for p in files:
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise CalibrationInputError(f"{p}: not a readable image")
        out.append((p.name, img[..., ::-1].copy()))
    return out


# ----------------------------------------------------------------------------- intrinsics
@dataclass(frozen=True)
class IntrinsicsRun:
    """One ``calibration intrinsics`` run (logged whole in ``--json``)."""

    board: str = DEFAULT_BOARD
    views: int = 30  #: views taken from a robot (30: fx 0.07 % median vs 0.13 % with 15)
    seed: int = 0  #: the twin's board poses


def run_intrinsics(
    frames: list[tuple[str, np.ndarray]],
    board,
    source: str,
    robot: str,
    camera_frame: str,
    out: Path,
    overwrite: bool = False,
    picture: Path | None = None,
    cfg=None,
):
    """Calibrate from ``frames`` (name, RGB), write the intrinsics section of ``out``
    (keeping its extrinsics), and return (result, calibration file). ``cfg``: an
    :class:`~calibration.intrinsics.IntrinsicsConfig`; the default fixes k3 = 0 (on a
    narrow lens such as the Carmine's, 15 views over-fit it while fx barely moves)."""
    from calibration.intrinsics import IntrinsicsConfig, calibrate_intrinsics, coverage_image
    from calibration.result import IntrinsicsCalibration, update_calibration, utc_now

    result = calibrate_intrinsics(frames, board, cfg or IntrinsicsConfig(fix_k3=True))
    section = IntrinsicsCalibration(
        created=utc_now(),
        source=source,
        image_size=result.image_size,
        K=result.K,
        dist=result.dist,
        rms_px=result.rms,
        views=len(result.accepted),
        per_view_rms_px=result.per_view_rms,
    )
    if picture is not None:
        _write_png(picture, coverage_image(result))
    cal = update_calibration(out, robot, camera_frame, intrinsics=section, overwrite=overwrite)
    return result, cal


# ----------------------------------------------------------------------------- head camera
def run_head_camera(
    frames: list[RigFrame],
    plate,
    K: np.ndarray,
    dist: np.ndarray,
    source: str,
    robot: str,
    camera_frame: str,
    camera_mount: str,
    out: Path,
    overwrite: bool = False,
    picture: Path | None = None,
):
    """Solve the head camera's pose on its mount link from plate frames (the torso and
    head may move between them: each tip pose is taken in the mount's frame), write the extrinsics section of ``out`` (keeping its intrinsics), and return
    (hand-eye result, calibration file, refusals name -> reason)."""
    from calibration.detect import detect
    from calibration.hand_eye import HandEyeConfig, PoseObservation, solve_head_camera
    from calibration.result import ExtrinsicsCalibration, update_calibration

    if not frames:
        raise CalibrationInputError(
            "no plate frames were taken: the arm could not reach enough poses in the "
            "camera's view (none); move the robot to open space"
        )
    # In the mount link's frame the camera stays put whatever the torso and head do, and
    # the tip's pose there is forward kinematics: solve for mount_T_camera directly.
    obs, refused, shown = [], {}, []
    for f in frames:
        try:
            d = detect(f.rgb, plate)
        except DetectionError as e:
            refused[f.name] = str(e)
            continue
        mount_T_tip = np.linalg.inv(f.base_T_mount) @ f.base_T_tip
        obs.append(PoseObservation(mount_T_tip, d.image_points, d.object_points, f.name))
        shown.append((f, d))
    need = HandEyeConfig().min_poses
    if len(obs) < need:
        raise CalibrationInputError(
            f"the plate was seen at {len(obs)} of {len(frames)} poses, the solver needs "
            f"{need}: the arm could not reach enough poses in the camera's view (move the "
            "robot closer to open space, or give more --poses)"
            + "".join(f"; {k}: {v}" for k, v in refused.items())
        )
    result = solve_head_camera(obs, K, dist)
    section = ExtrinsicsCalibration.from_hand_eye(result, np.eye(4), camera_mount, source)
    if picture is not None and shown:
        _write_png(picture, _plate_montage(shown))
    cal = update_calibration(out, robot, camera_frame, extrinsics=section, overwrite=overwrite)
    return result, cal, refused


def _plate_montage(shown) -> np.ndarray:
    """The detected plate corners drawn on each pose's image, tiled 4 per row."""
    from calibration.intrinsics import detection_image

    tiles = [cv2.resize(detection_image(f.rgb, d), (320, 240)) for f, d in shown]
    while len(tiles) % 4:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i : i + 4]) for i in range(0, len(tiles), 4)]
    return np.vstack(rows)


def _write_png(path: Path, img: np.ndarray) -> None:
    from sim.files import atomic_write_bytes

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise CalibrationInputError(f"{path}: could not encode the picture")
    atomic_write_bytes(path, buf.tobytes())


def rig_frames(rig: CalibrationRig, what: str, target, n: int, seed: int) -> list[RigFrame]:
    """All frames of a rig procedure ("board" views or "plate" poses), with a progress
    line per frame on stderr."""
    it = rig.board_views(target, n, seed) if what == "board" else rig.plate_poses(target, n, seed)
    frames = []
    for f in it:
        frames.append(f)
        log.info("%s: %d of %d", f.name, len(frames), n)
    return frames


def read_depth(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """A registered depth image as float32 metres (0 = no return): ``.npy`` in metres or a
    16-bit PNG in millimetres (OpenNI's), of the colour image's ``shape`` (H, W)."""
    if path.suffix.lower() == ".npy":
        try:
            d = np.load(path).astype(np.float32)
        except (OSError, ValueError) as e:
            raise CalibrationInputError(f"--depth {path}: not a readable .npy ({e})") from e
    else:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
            raise CalibrationInputError(
                f"--depth {path}: give a 16-bit single-channel PNG in millimetres or a .npy "
                "in metres"
            )
        d = raw.astype(np.float32) / 1000.0
    if d.shape != tuple(shape):
        raise CalibrationInputError(
            f"--depth {path} is {d.shape[1]}x{d.shape[0]}, the image is {shape[1]}x{shape[0]}"
        )
    if not np.all(np.isfinite(d)) or (d < 0).any():
        raise CalibrationInputError(f"--depth {path}: NaN, inf or negative depth")
    if np.median(d[d > 0]) > 20 if (d > 0).any() else False:
        raise CalibrationInputError(
            f"--depth {path}: values look like millimetres; give metres in a .npy"
        )
    return d
