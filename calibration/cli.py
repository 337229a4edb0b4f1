"""``calibration`` command line: printable boards, camera intrinsics, a board's pose, and the
head camera's extrinsics, on images, the twin (``--robot sim``) or a Fetch over ROS 2
(``--robot ros2``). Every command takes ``--json`` (one JSON object on stdout) and writes
a picture of what it detected with ``--picture``."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import typer

from sim.cli_common import run_app, setup_logging, user_errors
from sim.files import json_default

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Sim-Suction calibration.")
log = logging.getLogger("calibration")

_ROBOT_HELP = "sim (the twin) or ros2 (a Fetch on the ROS 2 graph)."
_OUT_HELP = (
    "Calibration file to write (its other section is kept). Default: "
    "<cache>/calibration/<robot>/head_camera.yaml for ros2, "
    "<cache>/calibration/twin/error_seed_<N>.yaml for the twin."
)


@app.command()
def version() -> None:
    """Print the installed version."""
    from importlib.metadata import version as v

    typer.echo(v("sim-suction"))


def _emit(summary: dict, as_json: bool, lines: list[str]) -> None:
    if as_json:
        typer.echo(json.dumps(summary, default=json_default))
    else:
        for line in lines:
            typer.echo(line)


def _default_out(robot: str, rig_name: str, error_seed: int) -> Path:
    from calibration.result import default_calibration_path
    from sim.paths import cache_dir

    if rig_name == "sim":
        return cache_dir("calibration") / "twin" / f"error_seed_{error_seed}.yaml"
    return default_calibration_path(robot)


def _open_rig(robot: str, error_seed: int, ros_config: Path | None, workspace: Path | None = None):
    from calibration.rig import open_rig

    if robot == "sim":
        return open_rig(robot, error_seed=error_seed)
    return open_rig(robot, ros_config=ros_config, workspace=workspace)


@app.command()
@user_errors
def board(
    board: str = typer.Option(
        "charuco:7x5:0.04:0.03", help="charuco:COLSxROWS:SQ:MARKER or a tag board YAML."
    ),
    out: Path = typer.Option(..., help="PNG to write."),
    dpi: float = typer.Option(300.0, min=50, help="Print resolution (dots per inch)."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """A printable picture of a board: print it at 100 % scale and check its size."""
    from calibration.boards import board_extent, board_image, load_board
    from calibration.procedures import _write_png

    b = load_board(board)
    img = board_image(b, dpi / 0.0254)
    _write_png(out, img)
    x0, y0, x1, y1 = board_extent(b, px_per_m=dpi / 0.0254)
    w, h = x1 - x0, y1 - y0
    _emit(
        dict(out=out, width_m=w, height_m=h, dpi=dpi, pixels=list(img.shape[1::-1])),
        as_json,
        [f"{out}: {w * 100:.1f} x {h * 100:.1f} cm at {dpi:g} dpi; print at 100 % and measure it"],
    )


@app.command()
@user_errors
def intrinsics(
    images: Path = typer.Option(None, help="A folder of board images (instead of --robot)."),
    robot: str = typer.Option(None, help=_ROBOT_HELP),
    board: str = typer.Option(
        "charuco:7x5:0.04:0.03", help="charuco:COLSxROWS:SQ:MARKER or a tag board YAML."
    ),
    views: int = typer.Option(
        30, min=1, help="Views to take from --robot (30 measured: fx within 0.2 %%)."
    ),
    seed: int = typer.Option(0, help="Seed of the twin's board poses."),
    error_seed: int = typer.Option(0, help="Twin: seed of its calibration error."),
    ros_config: Path = typer.Option(None, help="ROS 2 interface YAML (--robot ros2)."),
    camera_frame: str = typer.Option("head_camera_rgb_optical_frame", help="With --images."),
    robot_name: str = typer.Option("fetch_suction", help="With --images: the robot's name."),
    out: Path = typer.Option(None, help=_OUT_HELP),
    overwrite: bool = typer.Option(False, help="Replace a file of another robot or camera."),
    picture: Path = typer.Option(None, help="PNG: where the corners fell (coverage)."),
    as_json: bool = typer.Option(False, "--json"),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Camera matrix and distortion from ChArUco (or tag board) views."""
    from calibration.boards import load_board
    from calibration.errors import CalibrationInputError
    from calibration.procedures import intrinsics_error, read_images, rig_frames, run_intrinsics

    setup_logging(verbose)
    if (images is None) == (robot is None):
        raise CalibrationInputError("give either --images DIR or --robot sim|ros2")
    b = load_board(board)
    truth = None
    if images is not None:
        frames, source, name, frame = (
            read_images(images),
            f"images {images}",
            robot_name,
            camera_frame,
        )
        out = out or _default_out(name, "images", 0)
    else:
        rig = _open_rig(robot, error_seed, ros_config)
        try:
            frames = [(f.name, f.rgb) for f in rig_frames(rig, "board", b, views, seed)]
            source, name, frame, truth = rig.source, rig.robot, rig.camera_frame, rig.truth()
        finally:
            rig.close()
        out = out or _default_out(name, robot, error_seed)
    result, cal = run_intrinsics(frames, b, source, name, frame, out, overwrite, picture)
    summary = dict(
        file=cal.path,
        K=result.K,
        dist=result.dist,
        rms_px=result.rms,
        views_used=len(result.accepted),
        refused=result.refused,
        per_view_rms_px=result.per_view_rms,
        source=source,
    )
    lines = [
        f"wrote {cal.path}",
        f"fx {result.K[0, 0]:.2f} fy {result.K[1, 1]:.2f} cx {result.K[0, 2]:.2f} "
        f"cy {result.K[1, 2]:.2f} px; RMS {result.rms:.3f} px over {len(result.accepted)} views",
    ]
    lines += [f"refused {k}: {v}" for k, v in result.refused.items()]
    if truth is not None:
        err = intrinsics_error(result.K, truth.K)
        before = intrinsics_error(truth.believed_K, truth.K)
        summary.update(error=err, error_before=before)
        lines.append(
            "twin truth: fx {fx:+.3%} fy {fy:+.3%} cx {cx:+.2f} px cy {cy:+.2f} px".format(**err)
        )
    _emit(summary, as_json, lines)


@app.command("board-pose")
@user_errors
def board_pose(
    image: Path = typer.Option(..., help="Colour image (PNG/JPG) of the board."),
    board: str = typer.Option(
        ..., help="Tag board YAML (e.g. the testboard's) or a charuco: spec."
    ),
    calibration: Path = typer.Option(..., help="Calibration file with an intrinsics section."),
    depth: Path = typer.Option(None, help="Registered depth: .npy (m) or 16-bit PNG (mm)."),
    picture: Path = typer.Option(None, help="PNG: the detections and the board's axes."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """The pose of a tag board in the camera frame, refined with depth where given, with its
    1-sigma uncertainty."""
    import cv2

    from calibration.board_pose import estimate_board_pose
    from calibration.boards import load_board
    from calibration.errors import CalibrationFileError, CalibrationInputError
    from calibration.procedures import _write_png, read_depth
    from calibration.result import load_calibration

    b = load_board(board)
    cal = load_calibration(calibration)
    if cal.intrinsics is None:
        raise CalibrationFileError(
            f"{calibration}: no intrinsics section; run `calibration intrinsics` first"
        )
    img = cv2.imread(str(image), cv2.IMREAD_COLOR)
    if img is None:
        raise CalibrationInputError(f"--image {image}: not a readable image")
    rgb = img[..., ::-1].copy()
    if tuple(cal.intrinsics.image_size) != (rgb.shape[1], rgb.shape[0]):
        raise CalibrationInputError(
            f"--image {image} is {rgb.shape[1]}x{rgb.shape[0]}, the calibration is for "
            f"{cal.intrinsics.image_size[0]}x{cal.intrinsics.image_size[1]}"
        )
    d = read_depth(depth, rgb.shape[:2]) if depth is not None else None
    pose = estimate_board_pose(rgb, cal.intrinsics.K, cal.intrinsics.dist, b, depth=d)
    if picture is not None:
        vis = img.copy()
        cv2.drawFrameAxes(
            vis,
            cal.intrinsics.K,
            cal.intrinsics.dist,
            cv2.Rodrigues(pose.cam_T_board[:3, :3])[0],
            pose.cam_T_board[:3, 3],
            0.05,
        )
        _write_png(picture, vis)
    t = pose.cam_T_board[:3, 3]
    summary = dict(
        cam_T_board=pose.cam_T_board,
        sigma_translation_m=pose.sigma_translation,
        sigma_rotation_rad=pose.sigma_rotation,
        rms_px=pose.rms_px,
        points=pose.n_points,
        used_depth=pose.used_depth,
    )
    st, sr = pose.sigma_translation, np.degrees(pose.sigma_rotation)
    _emit(
        summary,
        as_json,
        [
            f"board at ({t[0]:+.4f}, {t[1]:+.4f}, {t[2]:+.4f}) m in the camera frame "
            f"({pose.n_points} points, RMS {pose.rms_px:.2f} px"
            f"{', depth-refined' if pose.used_depth else ''})",
            f"1-sigma: {st[0] * 1e3:.1f} {st[1] * 1e3:.1f} {st[2] * 1e3:.1f} mm, "
            f"{sr[0]:.2f} {sr[1]:.2f} {sr[2]:.2f} deg",
        ],
    )


@app.command("head-camera")
@user_errors
def head_camera(
    robot: str = typer.Option(..., help=_ROBOT_HELP),
    plate: str = typer.Option(
        None, help="Tag board YAML of the plate on the cup (default: the shipped 2x2 plate)."
    ),
    poses: int = typer.Option(14, min=1, help="Arm poses to show the plate at."),
    seed: int = typer.Option(0, help="Seed of the planned poses."),
    error_seed: int = typer.Option(0, help="Twin: seed of its calibration error."),
    ros_config: Path = typer.Option(None, help="ROS 2 interface YAML (--robot ros2)."),
    workspace: Path = typer.Option(None, help="Where the table is (--robot ros2), as for deploy."),
    out: Path = typer.Option(None, help=_OUT_HELP + " Its intrinsics, if any, are used."),
    overwrite: bool = typer.Option(False, help="Replace a file of another robot or camera."),
    picture: Path = typer.Option(None, help="PNG: the plate's detections at every pose."),
    as_json: bool = typer.Option(False, "--json"),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """The head camera's pose on its mount link: the arm shows a tag plate held on the
    cup at planned poses, the head still; solved with OpenCV's hand-eye family and refined
    on every corner, outlier poses dropped."""
    from calibration.boards import load_board
    from calibration.procedures import (
        DEFAULT_PLATE,
        intrinsics_error,
        pose_error,
        rig_frames,
        run_head_camera,
    )
    from calibration.result import load_calibration

    setup_logging(verbose)
    p = load_board(plate or DEFAULT_PLATE)
    rig = _open_rig(robot, error_seed, ros_config, workspace)
    try:
        out = out or _default_out(rig.robot, robot, error_seed)
        K, dist, k_from = rig.believed_K, np.zeros(5), "the camera's nominal intrinsics"
        if out.exists():
            cal = load_calibration(out)
            if cal.intrinsics is not None:
                K, dist, k_from = cal.intrinsics.K, cal.intrinsics.dist, f"{out} (intrinsics)"
        if k_from.startswith("the camera"):
            log.warning("no intrinsics calibration in %s: using %s", out, k_from)
        frames = rig_frames(rig, "plate", p, poses, seed)
        truth = rig.truth()
        result, cal, refused = run_head_camera(
            frames,
            p,
            K,
            dist,
            rig.source,
            rig.robot,
            rig.camera_frame,
            rig.camera_mount,
            out,
            overwrite,
            picture,
        )
    finally:
        rig.close()
    ext = cal.extrinsics
    summary = dict(
        file=cal.path,
        parent_frame=ext.parent_frame,
        translation=ext.translation,
        rotation_wxyz=ext.rotation_wxyz,
        rms_px=result.rms_px,
        poses_taken=len(frames),
        poses_used=result.n_poses_used,
        dropped=[dict(index=d.index, reason=d.reason) for d in result.dropped],
        refused=refused,
        per_pose_rms_px=list(result.per_pose_rms),
        intrinsics_from=k_from,
        source=rig.source,
    )
    lines = [
        f"wrote {cal.path}",
        f"camera on {ext.parent_frame}: t = {np.round(ext.translation, 4).tolist()} m, "
        f"RMS {result.rms_px:.3f} px over {result.n_poses_used} of {len(frames)} poses "
        f"(intrinsics: {k_from})",
    ]
    lines += [f"dropped pose {d.index}: {d.reason}" for d in result.dropped]
    lines += [f"no plate at {k}: {v}" for k, v in refused.items()]
    if truth is not None:
        after = pose_error(ext.parent_T_camera, truth.mount_T_camera)
        before = pose_error(truth.believed_mount_T_camera, truth.mount_T_camera)
        summary.update(
            error_after=dict(mm=after[0] * 1e3, deg=after[1]),
            error_before=dict(mm=before[0] * 1e3, deg=before[1]),
            intrinsics_error=intrinsics_error(K, truth.K),
        )
        lines.append(
            f"twin truth: {before[0] * 1e3:.2f} mm / {before[1]:.3f} deg before, "
            f"{after[0] * 1e3:.2f} mm / {after[1]:.3f} deg after"
        )
    _emit(summary, as_json, lines)


def main() -> None:
    run_app(app)
