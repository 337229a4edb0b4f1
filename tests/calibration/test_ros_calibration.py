"""``calibration head-camera --robot ros2`` against the twin served on a live ROS 2 graph
(``deploy twin-node --carry-plate``: the tag plate pressed on its cup): the whole
real-robot path (joint states, TF, camera, FollowJointTrajectory, the vacuum check) must
recover the twin's true camera mount."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from calibration.procedures import DEFAULT_PLATE, pose_error
from calibration.result import CameraCalibration, IntrinsicsCalibration, save_calibration, utc_now
from tests.deploy.test_ros_live import TwinNodeProcess, _ros_env

pytest.importorskip("rclpy", reason="needs rclpy: run scripts/setup_ros.sh")
pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_head_camera_over_ros2_recovers_the_twin_mount(tmp_path, monkeypatch):
    from deploy.calibrate import SimRig

    warnings.filterwarnings("ignore")
    rig = SimRig(error_seed=0)  # the same twin's truth (the node's error seed is 0 too)
    truth = rig.truth()
    rig.close()
    out = tmp_path / "head_camera.yaml"
    # the intrinsics as `calibration intrinsics` would have left them: the true camera
    cal = CameraCalibration(
        "fetch_suction",
        "head_camera_rgb_optical_frame",
        IntrinsicsCalibration(utc_now(), "test", (640, 480), truth.K, np.zeros(5)),
    )
    save_calibration(cal, out)
    node = TwinNodeProcess(
        "--scene",
        "0",
        "--num-objects",
        "0",
        "--camera-hz",
        "2",
        "--carry-plate",
        str(DEFAULT_PLATE),
    )
    try:
        for k, v in _ros_env().items():
            monkeypatch.setenv(k, v)
        ws = tmp_path / "workspace.yaml"
        ws.write_text(yaml.safe_dump(node.info["workspace"]))
        cfg = tmp_path / "ros2.yaml"
        cfg.write_text("observe_timeout_s: 60\n")
        from calibration.cli import app

        res = CliRunner().invoke(
            app,
            [
                "head-camera",
                "--robot",
                "ros2",
                "--ros-config",
                str(cfg),
                "--workspace",
                str(ws),
                "--poses",
                "8",
                "--out",
                str(out),
                "--json",
            ],
        )
    finally:
        node.stop()
    assert res.exit_code == 0, res.output + node.stderr()
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["source"] == "ros2" and got["poses_used"] >= 6
    m = np.eye(4)
    from sim.transforms import quat_wxyz_to_matrix

    m[:3, :3] = quat_wxyz_to_matrix(np.array(got["rotation_wxyz"]))
    m[:3, 3] = got["translation"]
    after = pose_error(m, truth.mount_T_camera)
    before = pose_error(truth.believed_mount_T_camera, truth.mount_T_camera)
    assert before[0] == pytest.approx(0.004, abs=1e-4)
    assert after[0] < 0.003 and after[1] < 0.3, (after, before)
