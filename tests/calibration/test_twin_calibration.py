"""The three calibrations on the twin, against its truth, and the round trip into deploy:
calibrate, write the YAML, load it with ``--calibration``, and the observed cloud of an
object lands on its true surface."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import trimesh

from calibration.boards import TagBoard, board_extent, board_image, load_board
from calibration.errors import CalibrationInputError
from calibration.procedures import (
    DEFAULT_BOARD,
    DEFAULT_PLATE,
    intrinsics_error,
    pose_error,
    rig_frames,
    run_head_camera,
    run_intrinsics,
)
from calibration.result import load_calibration

ERROR_SEED = 11  # a calibration error the benchmark (seeds 0-9) does not use


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """One twin rig: intrinsics from 15 board views, then the head camera from 8 plate
    poses, both into one file."""
    from deploy.calibrate import SimRig

    warnings.filterwarnings("ignore")
    out = tmp_path_factory.mktemp("cal") / "head_camera.yaml"
    rig = SimRig(error_seed=ERROR_SEED)
    truth = rig.truth()
    board = load_board(DEFAULT_BOARD)
    frames = [(f.name, f.rgb) for f in rig_frames(rig, "board", board, 15, 0)]
    intr, _ = run_intrinsics(frames, board, rig.source, rig.robot, rig.camera_frame, out)
    plate = load_board(DEFAULT_PLATE)
    pframes = rig_frames(rig, "plate", plate, 8, 0)
    he, cal, _ = run_head_camera(
        pframes,
        plate,
        intr.K,
        intr.dist,
        rig.source,
        rig.robot,
        rig.camera_frame,
        rig.camera_mount,
        out,
    )
    yield dict(rig=rig, truth=truth, intr=intr, he=he, path=out, plate=plate)
    rig.close()


def test_intrinsics_recover_the_true_camera(calibrated):
    err = intrinsics_error(calibrated["intr"].K, calibrated["truth"].K)
    before = intrinsics_error(calibrated["truth"].believed_K, calibrated["truth"].K)
    assert abs(before["fx"]) == pytest.approx(0.005)  # the twin's believed focal is 0.5 % off
    assert abs(err["fx"]) < 0.005 and abs(err["fy"]) < 0.005
    assert abs(err["cx"]) < 2.0 and abs(err["cy"]) < 2.0


def test_head_camera_recovers_the_true_mount(calibrated):
    cal = load_calibration(calibrated["path"])
    truth = calibrated["truth"]
    assert cal.intrinsics is not None and cal.extrinsics is not None  # both sections kept
    assert cal.extrinsics.parent_frame == "head_tilt_link"
    before = pose_error(truth.believed_mount_T_camera, truth.mount_T_camera)
    after = pose_error(cal.extrinsics.parent_T_camera, truth.mount_T_camera)
    assert before[0] == pytest.approx(0.004, abs=1e-4)  # the seeded error it starts from
    assert after[0] < 0.003 and after[1] < 0.3
    assert after[0] < 0.7 * before[0]
    # how the plate sits on the cup comes out too (the rig drew it 2 mm / 1.5 deg off)
    plate_err = pose_error(calibrated["he"].tip_T_plate, calibrated["rig"].tip_T_plate)
    assert plate_err[0] < 0.003 and plate_err[1] < 1.0


def test_board_pose_in_the_twin_within_goal(calibrated, tmp_path):
    """A tag board held 0.6 m from the camera: its pose from the calibrated intrinsics,
    with `calibration board-pose` on the saved image, against the twin's truth."""
    import cv2

    rig = calibrated["rig"]
    t = rig.twin
    board = TagBoard.grid(3, 4, 0.05, 0.012)
    board_file = tmp_path / "board.yaml"
    board.save(board_file)
    ext = board_extent(board, px_per_m=rig.px_per_m)
    centre = np.array([(ext[0] + ext[2]) / 2, (ext[1] + ext[3]) / 2, 0.0])
    cam_T_board = np.eye(4)
    from scipy.spatial.transform import Rotation

    cam_T_board[:3, :3] = Rotation.from_rotvec([0.25, -0.15, 0.3]).as_matrix()
    cam_T_board[:3, 3] = np.array([0.0, -0.05, 0.6]) - cam_T_board[:3, :3] @ centre
    ent = t.show_picture(board_image(board, rig.px_per_m), ext, t.camera_pose() @ cam_T_board)
    try:
        obs = t.observe()
    finally:
        ent.remove_from_scene()
    png = tmp_path / "view.png"
    cv2.imwrite(str(png), obs.rgb[..., ::-1])
    np.save(tmp_path / "depth.npy", obs.depth)
    from typer.testing import CliRunner

    from calibration.cli import app

    res = CliRunner().invoke(
        app,
        [
            "board-pose",
            "--image",
            str(png),
            "--board",
            str(board_file),
            "--calibration",
            str(calibrated["path"]),
            "--depth",
            str(tmp_path / "depth.npy"),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    got = json.loads(res.stdout.strip().splitlines()[-1])
    mm, deg = pose_error(np.array(got["cam_T_board"]), cam_T_board)
    assert mm < 0.002 and deg < 0.5


def test_round_trip_into_deploy_lands_the_cloud_on_the_object(calibrated):
    """Load the file as `deploy --calibration` does; an object's observed points (ideal
    depth: only the camera is in question) lie within 3 mm of its true surface, and
    without the calibration they do not."""
    from deploy.cli import resolve_calibration
    from deploy.robot.twin import CalibrationError, SimFetch, TwinConfig

    cal, lines = resolve_calibration(str(calibrated["path"]), "sim", "fetch_suction")
    assert cal is not None and str(calibrated["path"]) in lines[0]
    cfg = TwinConfig(
        seed=4, num_objects=3, depth_model="ideal", calibration=CalibrationError(seed=ERROR_SEED)
    )

    def surface_error(twin) -> float:
        obs = twin.observe()
        oid = max(twin.objects, key=lambda k: int((obs.seg == k).sum()))
        v, u = np.nonzero((obs.seg == oid) & (obs.depth > 0))
        z = obs.depth[v, u].astype(float)
        pc = np.linalg.solve(obs.K, np.stack([u * z, v * z, z]))
        pw = (obs.cam_to_world[:3, :3] @ pc).T + obs.cam_to_world[:3, 3]
        t = twin.objects[oid].entity.pose.to_transformation_matrix()
        mesh = twin.objects[oid].mesh.copy().apply_transform(t)
        _, dist, _ = trimesh.proximity.closest_point(mesh, pw[:: max(1, len(pw) // 400)])
        return float(np.median(dist))

    calibrated_twin = SimFetch(cfg, calibration=cal)
    try:
        after = surface_error(calibrated_twin)
    finally:
        calibrated_twin.close()
    raw = SimFetch(cfg)
    try:
        before = surface_error(raw)
    finally:
        raw.close()
    assert after < 0.003, (after, before)
    assert before > after


def test_too_few_reachable_poses_is_refused_and_nothing_written(calibrated, tmp_path):
    from deploy.calibrate import PlateMotion, plate_poses

    rig = calibrated["rig"]
    out = tmp_path / "cal.yaml"
    far = PlateMotion(distance=(2.5, 3.0), tries_per_pose=3)  # out of the arm's reach
    frames = list(plate_poses(rig.twin, 4, 0, far, rig.twin.cup))
    with pytest.raises(CalibrationInputError, match="could not reach enough poses"):
        run_head_camera(
            frames,
            calibrated["plate"],
            calibrated["intr"].K,
            calibrated["intr"].dist,
            rig.source,
            rig.robot,
            rig.camera_frame,
            rig.camera_mount,
            out,
        )
    assert not out.exists()
