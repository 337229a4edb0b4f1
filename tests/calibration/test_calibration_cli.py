"""The ``calibration`` commands on images: results, and bad input refused with a clear
message and nothing written."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from calibration.boards import CharucoBoard, TagBoard, render_board_view
from calibration.cli import app
from calibration.result import CameraCalibration, IntrinsicsCalibration, save_calibration, utc_now

K = np.array([[570.34, 0, 319.5], [0, 570.34, 239.5], [0, 0, 1.0]])
SIZE = (640, 480)
runner = CliRunner()


def _pose(rotvec, t) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    m[:3, 3] = t
    return m


def _view(board, rotvec, t, seed=0) -> np.ndarray:
    img = render_board_view(board, K, _pose(rotvec, t), SIZE).astype(float)
    img += np.random.default_rng(seed).normal(0, 2.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _run(*args):
    res = runner.invoke(app, [*map(str, args)])
    return res.exit_code, res.output


@pytest.fixture()
def calib_file(tmp_path):
    cal = CameraCalibration(
        "fetch_suction",
        "head_camera_rgb_optical_frame",
        intrinsics=IntrinsicsCalibration(utc_now(), "test", SIZE, K, np.zeros(5)),
    )
    return save_calibration(cal, tmp_path / "cal.yaml")


def test_intrinsics_from_images_writes_the_file(tmp_path):
    board = CharucoBoard.parse("charuco:7x5:0.04:0.03")
    rng = np.random.default_rng(1)
    for i in range(10):
        rv = np.concatenate([rng.uniform(-0.6, 0.6, 2), rng.uniform(-0.4, 0.4, 1)])
        t = [rng.uniform(-0.16, -0.10), rng.uniform(-0.12, -0.06), rng.uniform(0.45, 0.6)]
        cv2.imwrite(str(tmp_path / f"v{i:02d}.png"), _view(board, rv, t, i))
    out = tmp_path / "out" / "cal.yaml"
    code, text = _run(
        "intrinsics",
        "--images",
        tmp_path,
        "--board",
        board.spec,
        "--out",
        out,
        "--picture",
        tmp_path / "coverage.png",
        "--json",
    )
    assert code == 0, text
    got = json.loads(text.strip().splitlines()[-1])
    assert got["K"][0][0] == pytest.approx(570.34, rel=0.005)
    assert out.is_file() and (tmp_path / "coverage.png").is_file()


def test_images_of_different_sizes_are_refused_and_nothing_written(tmp_path):
    board = CharucoBoard.parse("charuco:7x5:0.04:0.03")
    img = _view(board, [0.2, 0.1, 0], [-0.13, -0.09, 0.5])
    cv2.imwrite(str(tmp_path / "a.png"), img)
    cv2.imwrite(str(tmp_path / "b.png"), cv2.resize(img, (320, 240)))
    out = tmp_path / "cal.yaml"
    code, text = _run("intrinsics", "--images", tmp_path, "--board", board.spec, "--out", out)
    assert code == 2 and "b.png" in text
    assert not out.exists()


def test_intrinsics_needs_images_or_a_robot(tmp_path):
    code, text = _run("intrinsics", "--out", tmp_path / "x.yaml")
    assert code == 2 and "--images DIR or --robot" in text
    code, text = _run("head-camera", "--robot", "nope", "--out", tmp_path / "x.yaml")
    assert code == 2 and "no such calibration rig" in text and "sim" in text


def test_board_pose_from_an_image(tmp_path, calib_file):
    board = TagBoard.grid(3, 4, 0.05, 0.012)
    board.save(tmp_path / "board.yaml")
    truth = _pose([0.3, -0.2, 0.1], [-0.1, -0.07, 0.8])
    img = render_board_view(board, K, truth, SIZE)
    cv2.imwrite(str(tmp_path / "view.png"), img)
    code, text = _run(
        "board-pose",
        "--image",
        tmp_path / "view.png",
        "--board",
        tmp_path / "board.yaml",
        "--calibration",
        calib_file,
        "--picture",
        tmp_path / "axes.png",
        "--json",
    )
    assert code == 0, text
    got = np.array(json.loads(text.strip().splitlines()[-1])["cam_T_board"])
    assert np.linalg.norm(got[:3, 3] - truth[:3, 3]) < 0.002
    assert (tmp_path / "axes.png").is_file()


@pytest.mark.parametrize(
    "what, expect",
    [
        ("blank", "no tags visible"),
        ("other-family", "DICT_4X4_50"),
        ("other-ids", "does not match the detections"),
    ],
)
def test_board_pose_refusals(tmp_path, calib_file, what, expect):
    board = TagBoard.grid(3, 4, 0.05, 0.012)
    board.save(tmp_path / "board.yaml")
    pose = _pose([0.2, 0.1, 0.0], [-0.1, -0.07, 0.7])
    if what == "blank":
        img = np.full((480, 640), 180, np.uint8)
    elif what == "other-family":
        d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
        img = np.full((480, 640), 255, np.uint8)
        img[140:340, 220:420] = cv2.aruco.generateImageMarker(d, 3, 200)
    else:
        img = render_board_view(TagBoard.grid(3, 4, 0.05, 0.012, first_id=100), K, pose, SIZE)
    cv2.imwrite(str(tmp_path / "view.png"), img)
    code, text = _run(
        "board-pose",
        "--image",
        tmp_path / "view.png",
        "--board",
        tmp_path / "board.yaml",
        "--calibration",
        calib_file,
        "--picture",
        tmp_path / "axes.png",
    )
    assert code == 2 and expect in text, text
    assert not (tmp_path / "axes.png").exists()


def test_board_pose_refuses_an_image_of_another_size(tmp_path, calib_file):
    cv2.imwrite(str(tmp_path / "view.png"), np.full((240, 320), 200, np.uint8))
    code, text = _run(
        "board-pose",
        "--image",
        tmp_path / "view.png",
        "--board",
        "charuco:7x5:0.04:0.03",
        "--calibration",
        calib_file,
    )
    assert code == 2 and "320x240" in text and "640x480" in text


def test_printable_board_has_its_physical_size(tmp_path):
    code, text = _run(
        "board",
        "--board",
        "charuco:7x5:0.04:0.03",
        "--out",
        tmp_path / "b.png",
        "--dpi",
        "300",
        "--json",
    )
    assert code == 0, text
    got = json.loads(text.strip().splitlines()[-1])
    img = cv2.imread(str(tmp_path / "b.png"), cv2.IMREAD_GRAYSCALE)
    assert img.shape[1] / (300 / 0.0254) == pytest.approx(got["width_m"], abs=1e-3)
    assert got["width_m"] == pytest.approx(0.28 + 0.02, abs=1e-3)  # 7 x 4 cm + margins


def test_deploy_resolves_the_calibration(tmp_path, calib_file, monkeypatch):
    from deploy.cli import resolve_calibration
    from sim.errors import ConfigError

    monkeypatch.setenv("SIMSUCTION_CACHE", str(tmp_path / "cache"))
    cal, lines = resolve_calibration(None, "sim", "fetch_suction")
    assert cal is None and "none" in lines[0]
    cal, lines = resolve_calibration(None, "ros2", "fetch_suction")
    assert cal is None and lines[0].startswith("warning") and "calibration head-camera" in lines[0]
    cal, lines = resolve_calibration(str(calib_file), "sim", "fetch_suction")
    assert cal is not None and cal.intrinsics is not None
    assert any("extrinsics" in line for line in lines[1:])  # a partial file is warned about
    other = CameraCalibration("other_robot", "head_camera_rgb_optical_frame", cal.intrinsics)
    save_calibration(other, tmp_path / "other.yaml")
    with pytest.raises(ConfigError, match="other_robot"):
        resolve_calibration(str(tmp_path / "other.yaml"), "sim", "fetch_suction")
