"""Head-camera extrinsics against a synthetic truth: a plate of four tags on the cup, seen by
a fixed head camera from 12-15 arm poses, projected by OpenCV with distortion, plus noise."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibration.errors import CalibrationInputError
from calibration.hand_eye import (
    INIT_METHODS,
    HandEyeConfig,
    PoseObservation,
    solve_head_camera,
)
from sim.transforms import look_at

K = np.array([[570.34, 0.0, 319.5], [0.0, 570.34, 239.5], [0.0, 0.0, 1.0]])
DIST = np.array([0.05, -0.12, 0.001, -0.0008, 0.03])
# The head camera about 1.1 m up, looking forward and down at the arm's workspace.
BASE_T_CAM = look_at([0.05, 0.02, 1.1], [0.85, -0.05, 0.55])
TIP_T_PLATE = np.eye(4)
TIP_T_PLATE[:3, :3] = Rotation.from_rotvec([0.08, -0.05, 1.2]).as_matrix()
TIP_T_PLATE[:3, 3] = [0.012, -0.006, 0.035]


def plate_corners() -> np.ndarray:
    """2x2 grid of 4.5 cm tags spanning 12 cm, 16 corners on the plane z = 0."""
    tag, c = 0.045, (0.12 - 0.045) / 2
    return np.array(
        [
            [cx + dx * tag / 2, cy + dy * tag / 2, 0.0]
            for cx in (-c, c)
            for cy in (-c, c)
            for dx, dy in ((-1, -1), (1, -1), (1, 1), (-1, 1))
        ]
    )


def make_poses(
    seed: int,
    n: int = 14,
    noise_px: float = 0.15,
    tilt_deg: float = 30.0,
    fixed_rotation: np.ndarray | None = None,
) -> list[PoseObservation]:
    """``n`` poses with the plate 0.5-1.0 m in front of the camera, facing it within
    ``tilt_deg``, random roll; a tag is missing in about a third of them."""
    rng = np.random.default_rng(seed)
    obj = plate_corners()
    out = []
    while len(out) < n:
        z = rng.uniform(0.5, 1.0)
        p = np.array([rng.uniform(-0.25, 0.25) * z, rng.uniform(-0.18, 0.18) * z, z])
        if fixed_rotation is None:
            axis = np.r_[rng.normal(size=2), 0.0]
            tilt = Rotation.from_rotvec(
                axis / np.linalg.norm(axis) * np.radians(rng.uniform(0, tilt_deg))
            )
            rot = (tilt * Rotation.from_rotvec([0, 0, rng.uniform(-np.pi, np.pi)])).as_matrix()
        else:
            rot = fixed_rotation
        cam_T_plate = np.eye(4)
        cam_T_plate[:3, :3], cam_T_plate[:3, 3] = rot, p
        img = cv2.projectPoints(obj, cv2.Rodrigues(rot)[0], p, K, DIST)[0].reshape(-1, 2)
        if not (img.min() > 5 and img[:, 0].max() < 635 and img[:, 1].max() < 475):
            continue
        keep = np.ones(len(obj), bool)
        if rng.uniform() < 0.3:
            keep[4 * rng.integers(4) :][:4] = False
        base_T_tip = BASE_T_CAM @ cam_T_plate @ np.linalg.inv(TIP_T_PLATE)
        img = img + rng.normal(scale=noise_px, size=img.shape)
        out.append(PoseObservation(base_T_tip, img[keep], obj[keep], f"pose_{len(out):02d}"))
    return out


def pose_error(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(translation error in mm, rotation error in deg)."""
    d = estimate[:3, :3] @ truth[:3, :3].T
    return (
        float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3]) * 1e3),
        float(np.degrees(Rotation.from_matrix(d).magnitude())),
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_camera_and_plate_at_low_noise(seed):
    r = solve_head_camera(make_poses(seed, n=14, noise_px=0.15), K, DIST)
    mm, deg = pose_error(r.base_T_cam, BASE_T_CAM)
    assert mm < 1.0 and deg < 0.05, (mm, deg)
    mm, deg = pose_error(r.tip_T_plate, TIP_T_PLATE)
    assert mm < 1.0 and deg < 0.2, (mm, deg)
    assert r.dropped == () and r.n_poses_used == 14
    assert len(r.per_pose_rms) == 14
    # per-corner RMS of 2-D Gaussian noise with 0.15 px per axis is about 0.21 px
    assert 0.15 < r.rms_px < 0.3
    assert np.all(r.sigma_translation > 0) and np.all(r.sigma_translation < 1e-3)
    assert np.all(r.sigma_rotation > 0) and np.all(r.sigma_rotation < np.radians(0.05))


@pytest.mark.parametrize("seed", [3, 4])
def test_recovers_camera_at_higher_noise(seed):
    r = solve_head_camera(make_poses(seed, n=12, noise_px=0.3), K, DIST)
    mm, deg = pose_error(r.base_T_cam, BASE_T_CAM)
    assert mm < 3.0 and deg < 0.3, (mm, deg)
    mm, deg = pose_error(r.tip_T_plate, TIP_T_PLATE)
    assert mm < 3.0 and deg < 0.5, (mm, deg)


@pytest.mark.parametrize("method", [m for m in INIT_METHODS if m != "daniilidis"])
def test_each_closed_form_arrangement_lands_near_the_truth(method):
    # The initial guess alone: shows that the robot poses are passed to OpenCV in the right
    # (eye-to-hand) arrangement; a wrong one is off by decimetres, not millimetres.
    # Daniilidis is left out: it is the noise-sensitive one (decimetres off on some seeds)
    # and "auto" need not pick it. Li's translation is the loosest (about 2 cm).
    cfg = HandEyeConfig(init_method=method, refine=False)
    r = solve_head_camera(make_poses(1, n=14, noise_px=0.15), K, DIST, cfg)
    assert r.init_method == method
    mm, deg = pose_error(r.base_T_cam, BASE_T_CAM)
    assert mm < 30.0 and deg < 2.0, (method, mm, deg)
    mm, deg = pose_error(r.tip_T_plate, TIP_T_PLATE)
    assert mm < 30.0 and deg < 2.0, (method, mm, deg)


def test_refinement_beats_the_initial_guess():
    obs = make_poses(1, n=14, noise_px=0.15)
    guess = solve_head_camera(obs, K, DIST, HandEyeConfig(init_method="park", refine=False))
    refined = solve_head_camera(obs, K, DIST, HandEyeConfig(init_method="park"))
    assert refined.rms_px < 0.5 * guess.rms_px
    assert (
        pose_error(refined.base_T_cam, BASE_T_CAM)[0]
        < 0.3 * pose_error(guess.base_T_cam, BASE_T_CAM)[0]
    )


def test_pose_with_corrupted_kinematics_is_dropped():
    obs = make_poses(5, n=14, noise_px=0.15)
    bad = obs[6]
    base_T_tip = bad.base_T_tip.copy()
    base_T_tip[:3, 3] += [0.02, 0.0, 0.0]  # a 2 cm FK error
    obs[6] = PoseObservation(base_T_tip, bad.image_points, bad.object_points, bad.name)
    r = solve_head_camera(obs, K, DIST)
    assert [d.index for d in r.dropped] == [6]
    assert r.dropped[0].name == "pose_06" and "threshold" in r.dropped[0].reason
    assert r.n_poses_used == 13
    assert len(r.per_pose_rms) == 14 and r.per_pose_rms[6] > 3.0
    assert max(v for i, v in enumerate(r.per_pose_rms) if i != 6) < 0.5
    mm, deg = pose_error(r.base_T_cam, BASE_T_CAM)
    assert mm < 1.0 and deg < 0.05, (mm, deg)


def test_no_more_than_the_allowed_fraction_is_dropped():
    obs = make_poses(6, n=12, noise_px=0.15)
    for i in (1, 4, 7, 10):  # 4 of 12 corrupted, only floor(0.3 * 12) = 3 may go
        o = obs[i]
        t = o.base_T_tip.copy()
        t[:3, 3] += [0.0, 0.01 * i, 0.0]
        obs[i] = PoseObservation(t, o.image_points, o.object_points, o.name)
    r = solve_head_camera(obs, K, DIST)
    # the worst three go (the first solve hides the 1 cm one behind them; a second round
    # finds it but has no room left), and the one kept is reported
    assert {d.index for d in r.dropped} == {4, 7, 10}
    assert len(r.warnings) == 1 and r.warnings[0].startswith("pose 1 ('pose_01')")
    assert "kept" in r.warnings[0]


def test_covariance_matches_the_actual_errors():
    # Over seeds, the Mahalanobis distance of the true error under the reported covariance
    # follows chi-square with 6 dof (mean 6) when the covariance is right.
    d2 = []
    for seed in range(100, 115):
        r = solve_head_camera(make_poses(seed, n=12, noise_px=0.3), K, DIST)
        dt = r.base_T_cam[:3, 3] - BASE_T_CAM[:3, 3]
        dw = Rotation.from_matrix(r.base_T_cam[:3, :3] @ BASE_T_CAM[:3, :3].T).as_rotvec()
        e = np.r_[dt, dw]
        d2.append(e @ np.linalg.solve(r.covariance, e))
    assert 3.5 < np.mean(d2) < 9.5, np.mean(d2)
    assert np.allclose(r.sigma_translation, np.sqrt(np.diag(r.covariance)[:3]))


def test_fewer_than_min_poses_refused():
    obs = make_poses(0, n=5)
    with pytest.raises(CalibrationInputError, match="need at least 6 poses, got 5"):
        solve_head_camera(obs, K, DIST)
    r = solve_head_camera(obs, K, DIST, HandEyeConfig(min_poses=5))
    assert r.n_poses_used == 5


def test_poses_with_one_rotation_refused():
    rot = Rotation.from_rotvec([0.2, -0.1, 0.4]).as_matrix()
    obs = make_poses(0, n=10, fixed_rotation=rot)
    with pytest.raises(CalibrationInputError, match="lack rotation variety.*same rotation"):
        solve_head_camera(obs, K, DIST)


def test_poses_rotating_about_one_axis_refused():
    obs = []
    rng = np.random.default_rng(0)
    for o in make_poses(0, n=10, fixed_rotation=np.eye(3)):
        # the plate spins about its normal only: the camera's depth is not observable
        spin = np.eye(4)
        spin[:3, :3] = Rotation.from_rotvec([0, 0, rng.uniform(-np.pi, np.pi)]).as_matrix()
        obs.append(PoseObservation(o.base_T_tip @ spin, o.image_points, o.object_points))
    with pytest.raises(CalibrationInputError, match="lack rotation variety.*one axis"):
        solve_head_camera(obs, K, DIST)


def test_bad_inputs_refused():
    obs = make_poses(0, n=8)
    with pytest.raises(CalibrationInputError, match="3x3"):
        solve_head_camera(obs, K[:2], DIST)
    with pytest.raises(CalibrationInputError, match="dist must hold"):
        solve_head_camera(obs, K, DIST[:3])
    few = obs[:]
    few[2] = PoseObservation(
        obs[2].base_T_tip, obs[2].image_points[:3], obs[2].object_points[:3], "x"
    )
    with pytest.raises(CalibrationInputError, match=r"pose 2 \('x'\): 3 plate corners"):
        solve_head_camera(few, K, DIST)
    with pytest.raises(CalibrationInputError, match="not a rigid transform"):
        PoseObservation(np.diag([1.0, 1.0, 2.0, 1.0]), obs[0].image_points, obs[0].object_points)
    with pytest.raises(CalibrationInputError, match="matching image_points"):
        PoseObservation(obs[0].base_T_tip, obs[0].image_points, obs[0].object_points[:-1])
    with pytest.raises(CalibrationInputError, match="init_method"):
        HandEyeConfig(init_method="magic")
