"""The calibration file: exact round trips, section updates, refusals naming the key,
staleness warnings, atomic writes."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from calibration.errors import CalibrationFileError, CalibrationInputError
from calibration.hand_eye import DroppedPose, HandEyeResult
from calibration.result import (
    FORMAT,
    CameraCalibration,
    ExtrinsicsCalibration,
    IntrinsicsCalibration,
    calibration_age,
    check_calibration,
    default_calibration_path,
    load_calibration,
    save_calibration,
    update_calibration,
)

ROBOT, FRAME = "fetch_suction", "head_camera_rgb_optical_frame"
T0 = datetime(2026, 12, 16, 22, 10, 0, tzinfo=timezone.utc)


def intrinsics(created=T0, fx=570.34 + 1 / 3) -> IntrinsicsCalibration:
    return IntrinsicsCalibration(
        created=created,
        source="twin seed 0",
        image_size=(640, 480),
        K=[[fx, 0.0, 319.5 + 1e-7], [0.0, 571.1234567890123, 239.5], [0.0, 0.0, 1.0]],
        dist=[0.05, -0.12, 1e-5, -3.3e-4, np.pi / 100],
        rms_px=0.1234567891234,
        views=14,
        per_view_rms_px={"view_000": 0.11, "001": 1 / 7},
    )


def extrinsics(created=T0 + timedelta(hours=1, microseconds=250)) -> ExtrinsicsCalibration:
    q = Rotation.from_rotvec([0.3, -1.2, 0.7]).as_quat()[[3, 0, 1, 2]]
    return ExtrinsicsCalibration(
        created=created,
        source="14 poses, twin seed 3",
        parent_frame="head_tilt_link",
        translation=[0.05512345678901, -0.0221, 0.0330000001],
        rotation_wxyz=q,
        rms_px=0.21,
        poses=13,
        dropped=(DroppedPose(5, "pose_05", 7.123456789, "RMS 7.12 px > threshold 1.00 px"),),
        per_pose_rms_px=tuple(np.linspace(0.1, 0.3, 14)),
        sigma_translation_m=[1e-4, 2.5e-4, 1 / 3 * 1e-3],
        sigma_rotation_rad=[1e-4, 1e-4, 2e-4],
    )


def full(path=None) -> CameraCalibration:
    return CameraCalibration(ROBOT, FRAME, intrinsics(), extrinsics(), path)


def assert_same_intrinsics(a: IntrinsicsCalibration, b: IntrinsicsCalibration):
    assert a.created == b.created and a.source == b.source and a.image_size == b.image_size
    assert np.array_equal(a.K, b.K) and np.array_equal(a.dist, b.dist)
    assert a.rms_px == b.rms_px and a.views == b.views
    assert dict(a.per_view_rms_px) == dict(b.per_view_rms_px)


def assert_same_extrinsics(a: ExtrinsicsCalibration, b: ExtrinsicsCalibration):
    assert a.created == b.created and a.source == b.source and a.parent_frame == b.parent_frame
    assert np.array_equal(a.translation, b.translation)
    assert np.array_equal(a.rotation_wxyz, b.rotation_wxyz)
    assert a.rms_px == b.rms_px and a.poses == b.poses and a.dropped == b.dropped
    assert a.per_pose_rms_px == b.per_pose_rms_px
    assert np.array_equal(a.sigma_translation_m, b.sigma_translation_m)
    assert np.array_equal(a.sigma_rotation_rad, b.sigma_rotation_rad)


def write_yaml(path, data):
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_round_trip_is_exact(tmp_path):
    path = save_calibration(full(), tmp_path / "head_camera.yaml")
    back = load_calibration(path)
    assert back.robot == ROBOT and back.camera_frame == FRAME and back.path == path
    assert_same_intrinsics(back.intrinsics, intrinsics())
    assert_same_extrinsics(back.extrinsics, extrinsics())
    data = yaml.safe_load(path.read_text())
    assert data["format"] == FORMAT == "sim-suction-calibration/1"
    assert data["extrinsics"]["created"] == "2026-12-16T23:10:00.000250Z"
    # written again, the file is byte for byte the same
    again = save_calibration(back, tmp_path / "again.yaml")
    assert again.read_text() == path.read_text()


def test_round_trip_of_minimal_sections(tmp_path):
    i = IntrinsicsCalibration(
        T0,
        "ros2",
        (640, 480),
        np.diag([500.0, 500.0, 1.0]) + [[0, 0, 320], [0, 0, 240], [0, 0, 0]],
        [0.0] * 5,
    )
    back = load_calibration(
        save_calibration(CameraCalibration(ROBOT, FRAME, i), tmp_path / "c.yaml")
    )
    assert_same_intrinsics(back.intrinsics, i)
    assert back.intrinsics.rms_px is None and back.extrinsics is None


def test_parent_T_camera_matches_the_quaternion():
    e = extrinsics()
    t = e.parent_T_camera
    w, x, y, z = e.rotation_wxyz
    assert np.allclose(t[:3, :3], Rotation.from_quat([x, y, z, w]).as_matrix(), atol=1e-15)
    assert np.array_equal(t[:3, 3], e.translation) and np.array_equal(t[3], [0, 0, 0, 1])
    again = ExtrinsicsCalibration.from_matrix(t, "head_tilt_link", "x", T0)
    assert np.allclose(again.parent_T_camera, t, atol=1e-15)


def test_from_hand_eye_moves_pose_and_uncertainty_into_the_parent_frame():
    base_T_cam = np.eye(4)
    base_T_cam[:3, :3] = Rotation.from_rotvec([0.1, 1.9, -0.4]).as_matrix()
    base_T_cam[:3, 3] = [0.2, 0.0, 1.1]
    base_T_parent = np.eye(4)
    base_T_parent[:3, :3] = Rotation.from_rotvec([0, 0, np.pi / 2]).as_matrix()  # 90 deg yaw
    base_T_parent[:3, 3] = [0.15, 0.0, 1.05]
    cov = np.diag([1e-8, 4e-8, 9e-8, 1e-6, 4e-6, 9e-6])
    result = HandEyeResult(
        base_T_cam=base_T_cam,
        tip_T_plate=np.eye(4),
        rms_px=0.2,
        per_pose_rms=(0.2,) * 12,
        dropped=(),
        sigma_translation=np.sqrt(np.diag(cov)[:3]),
        sigma_rotation=np.sqrt(np.diag(cov)[3:]),
        covariance=cov,
        n_poses_used=12,
        init_method="park",
    )
    e = ExtrinsicsCalibration.from_hand_eye(result, base_T_parent, "head_tilt_link", "test", T0)
    assert np.allclose(base_T_parent @ e.parent_T_camera, base_T_cam, atol=1e-12)
    # a 90 deg yaw swaps x and y: parent x is base y, parent y is base -x
    assert np.allclose(e.sigma_translation_m, [2e-4, 1e-4, 3e-4])
    assert np.allclose(e.sigma_rotation_rad, [2e-3, 1e-3, 3e-3])
    assert e.poses == 12 and e.rms_px == 0.2 and len(e.per_pose_rms_px) == 12


def test_update_keeps_the_other_section(tmp_path):
    path = tmp_path / "robot" / "head_camera.yaml"  # the folder is created
    update_calibration(path, ROBOT, FRAME, intrinsics=intrinsics())
    cal = update_calibration(path, ROBOT, FRAME, extrinsics=extrinsics())
    assert cal.path == path
    back = load_calibration(path)
    assert_same_intrinsics(back.intrinsics, intrinsics())
    assert_same_extrinsics(back.extrinsics, extrinsics())
    newer = intrinsics(created=T0 + timedelta(days=2), fx=600.0)
    update_calibration(path, ROBOT, FRAME, intrinsics=newer)
    back = load_calibration(path)
    assert back.intrinsics.K[0, 0] == 600.0
    assert_same_extrinsics(back.extrinsics, extrinsics())


def test_update_refuses_another_robot_or_frame_unless_overwrite(tmp_path):
    path = save_calibration(full(), tmp_path / "c.yaml")
    before = path.read_text()
    with pytest.raises(CalibrationFileError, match="belongs to robot 'fetch_suction'.*overwrite"):
        update_calibration(path, "other_robot", FRAME, intrinsics=intrinsics())
    with pytest.raises(CalibrationFileError, match="camera frame"):
        update_calibration(path, ROBOT, "other_frame", intrinsics=intrinsics())
    assert path.read_text() == before
    cal = update_calibration(path, "other_robot", FRAME, intrinsics=intrinsics(), overwrite=True)
    back = load_calibration(path)
    assert back.robot == "other_robot" and back.extrinsics is None and cal.extrinsics is None


def test_update_refuses_a_broken_file_unless_overwrite(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("format: [unclosed\n")
    with pytest.raises(CalibrationFileError, match="not valid YAML.*overwrite=True"):
        update_calibration(path, ROBOT, FRAME, extrinsics=extrinsics())
    update_calibration(path, ROBOT, FRAME, extrinsics=extrinsics(), overwrite=True)
    assert load_calibration(path).intrinsics is None
    with pytest.raises(CalibrationInputError, match="give intrinsics, extrinsics or both"):
        update_calibration(path, ROBOT, FRAME)


def test_atomic_write_leaves_no_temporary_file(tmp_path):
    path = tmp_path / "c.yaml"
    save_calibration(full(), path)
    update_calibration(path, ROBOT, FRAME, intrinsics=intrinsics())
    assert [p.name for p in tmp_path.iterdir()] == ["c.yaml"]


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = save_calibration(full(), tmp_path / "c.yaml")
    before = path.read_text()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(yaml, "safe_dump", boom)
    with pytest.raises(RuntimeError):
        update_calibration(path, ROBOT, FRAME, intrinsics=intrinsics(fx=999.0))
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["c.yaml"]


@pytest.mark.parametrize(
    "edit, key, message",
    [
        (lambda d: d.update(format="sim-suction-calibration/2"), "format", "version 2.*upgrade"),
        (lambda d: d.update(format="something-else/1"), "format", "not a Sim-Suction"),
        (lambda d: d.pop("format"), "format", "missing"),
        (lambda d: d.pop("robot"), "robot", "missing"),
        (lambda d: d.update(robot=""), "robot", "non-empty string"),
        (lambda d: d.update(colour="red"), "colour", "unknown key"),
        (lambda d: d["intrinsics"].pop("K"), "intrinsics.K", "missing"),
        (lambda d: d["intrinsics"].update(K=[[1, 0], [0, 1]]), "intrinsics.K", r"shape \[3, 3\]"),
        (lambda d: d["intrinsics"]["K"][0].__setitem__(0, -570.0), "intrinsics.K", "positive"),
        (lambda d: d["intrinsics"]["K"][2].__setitem__(2, 2.0), "intrinsics.K", r"\[0, 0, 1\]"),
        (lambda d: d["intrinsics"].update(dist=[0.1, 0.2, 0.3]), "intrinsics.dist", "got 3"),
        (lambda d: d["intrinsics"].update(image_size=[640]), "intrinsics.image_size", "width"),
        (
            lambda d: d["intrinsics"].update(created="2026-12-16T22:10:00"),
            "intrinsics.created",
            "time zone",
        ),
        (lambda d: d["intrinsics"].update(created="yesterday"), "intrinsics.created", "ISO 8601"),
        (lambda d: d["intrinsics"].update(rms_px=-1.0), "intrinsics.rms_px", ">= 0"),
        (lambda d: d["intrinsics"].update(focal=1.0), "intrinsics.focal", "unknown key"),
        (
            lambda d: d["extrinsics"].update(rotation_wxyz=[1.0, 0.1, 0.0, 0.0]),
            "extrinsics.rotation_wxyz",
            r"norm 1\.00499 is not 1",
        ),
        (
            lambda d: d["extrinsics"].update(translation=[0.0, "a", 0.0]),
            "extrinsics.translation",
            "numbers",
        ),
        (
            lambda d: d["extrinsics"].update(translation=[0.0, float("nan"), 0.0]),
            "extrinsics.translation",
            "NaN",
        ),
        (lambda d: d["extrinsics"].pop("parent_frame"), "extrinsics.parent_frame", "missing"),
        (
            lambda d: d["extrinsics"]["dropped"][0].pop("reason"),
            r"extrinsics.dropped\[0\].reason",
            "missing",
        ),
        (lambda d: d["extrinsics"].update(poses=2.5), "extrinsics.poses", "whole number"),
        (
            lambda d: d["extrinsics"].update(sigma_rotation_rad=[1, -1, 1]),
            "extrinsics.sigma_rotation_rad",
            ">= 0",
        ),
        (lambda d: d.update(extrinsics=[1, 2]), "extrinsics", "mapping"),
    ],
)
def test_malformed_files_refused_with_the_key_named(tmp_path, edit, key, message):
    path = save_calibration(full(), tmp_path / "c.yaml")
    data = yaml.safe_load(path.read_text())
    edit(data)
    write_yaml(path, data)
    with pytest.raises(CalibrationFileError, match=rf"c\.yaml: {key}: .*{message}"):
        load_calibration(path)


def test_unreadable_files_refused(tmp_path):
    with pytest.raises(CalibrationFileError, match="no such calibration file"):
        load_calibration(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: sim-suction-calibration/1\nrobot: [a, b\n")
    with pytest.raises(CalibrationFileError, match="not valid YAML at line"):
        load_calibration(bad)
    bad.write_text("")
    with pytest.raises(CalibrationFileError, match="empty"):
        load_calibration(bad)
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(CalibrationFileError, match="not a mapping"):
        load_calibration(bad)


def test_nearly_unit_quaternion_is_normalised(tmp_path):
    path = save_calibration(full(), tmp_path / "c.yaml")
    data = yaml.safe_load(path.read_text())
    q = np.array(data["extrinsics"]["rotation_wxyz"]) * (1 + 2e-4)  # 4 printed decimals
    data["extrinsics"]["rotation_wxyz"] = q.tolist()
    write_yaml(path, data)
    e = load_calibration(path).extrinsics
    assert abs(np.linalg.norm(e.rotation_wxyz) - 1) < 1e-15
    assert np.allclose(e.rotation_wxyz, extrinsics().rotation_wxyz, atol=1e-15)


def test_unquoted_yaml_timestamps_are_read(tmp_path):
    path = save_calibration(full(), tmp_path / "c.yaml")
    path.write_text(path.read_text().replace("'2026-12-16T22:10:00Z'", "2026-12-16T22:10:00Z"))
    assert "created: 2026-12-16T22:10:00Z" in path.read_text()
    assert load_calibration(path).intrinsics.created == T0


def test_non_orthonormal_rotation_refused():
    t = np.eye(4)
    t[:3, :3] = np.diag([1.0, 1.0, 1.01])
    with pytest.raises(CalibrationInputError, match="not orthonormal"):
        ExtrinsicsCalibration.from_matrix(t, "head_tilt_link", "x", T0)
    t[:3, :3] = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(CalibrationInputError, match="reflection"):
        ExtrinsicsCalibration.from_matrix(t, "head_tilt_link", "x", T0)


def test_sections_checked_when_built_in_code():
    with pytest.raises(CalibrationInputError, match="K: .*positive"):
        intrinsics(fx=0.0)
    with pytest.raises(CalibrationInputError, match="created: .*time zone"):
        intrinsics(created=datetime(2026, 1, 1))


def test_age_and_staleness_warnings():
    cal = full()
    ages = calibration_age(cal, T0 + timedelta(days=10))
    assert ages == {
        "intrinsics": timedelta(days=10),
        "extrinsics": timedelta(days=10) - timedelta(hours=1, microseconds=250),
    }
    assert check_calibration(cal, ROBOT, FRAME, max_age_days=30, now=T0 + timedelta(days=29)) == []
    w = check_calibration(cal, ROBOT, FRAME, max_age_days=30, now=T0 + timedelta(days=31))
    assert len(w) == 2 and "intrinsics are 31 days old" in w[0] and "calibration intrinsics" in w[0]
    assert "extrinsics are 31 days old" in w[1] and "calibration head-camera" in w[1]
    w = check_calibration(cal, ROBOT, FRAME, now=T0 - timedelta(days=3))
    assert len(w) == 2 and all("future" in x for x in w)
    with pytest.raises(CalibrationInputError, match="timezone-aware"):
        calibration_age(cal, datetime(2027, 1, 1))


def test_mismatch_and_missing_section_warnings(tmp_path):
    now = T0 + timedelta(days=1)
    w = check_calibration(full(), "other_robot", "other_frame", now=now)
    assert len(w) == 2 and "robot 'fetch_suction', not 'other_robot'" in w[0]
    assert "camera frame" in w[1]
    cal = CameraCalibration(ROBOT, FRAME, intrinsics(), None, tmp_path / "c.yaml")
    w = check_calibration(cal, ROBOT, FRAME, now=now)
    assert w == [f"{tmp_path / 'c.yaml'}: no extrinsics: run `calibration head-camera`"]
    w = check_calibration(
        CameraCalibration(ROBOT, FRAME, None, extrinsics()), ROBOT, FRAME, now=now
    )
    assert w == ["no intrinsics: run `calibration intrinsics`"]


def test_default_path_is_in_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SIMSUCTION_CACHE", str(tmp_path / "cache"))
    p = default_calibration_path("fetch_suction")
    assert p == tmp_path / "cache" / "calibration" / "fetch_suction" / "head_camera.yaml"
    save_calibration(full(), p)  # its robot folder is created on saving
    assert load_calibration(p).robot == ROBOT
    with pytest.raises(CalibrationInputError, match="cannot name a folder"):
        default_calibration_path("../etc")
