"""Intrinsics from synthetic views with known K: accuracy for two cameras, and each kind of
unusable view refused with its reason."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calibration.boards import CharucoBoard, render_board_view
from calibration.errors import CalibrationInputError
from calibration.intrinsics import (
    IntrinsicsConfig,
    calibrate_intrinsics,
    coverage_fraction,
    coverage_image,
    detection_image,
)

BOARD = CharucoBoard.parse("charuco:7x5:0.04:0.03")
CAM_A = (np.array([[570.34, 0, 319.5], [0, 570.34, 239.5], [0, 0, 1.0]]), (640, 480))
CAM_B = (np.array([[690.0, 0, 404.3], [0, 686.5, 297.8], [0, 0, 1.0]]), (800, 600))


def look_at(board, K, size, dist, rvec, pixel) -> np.ndarray:
    """cam_T_board with the board centre ``dist`` m away on the ray of ``pixel``."""
    x0, y0, x1, y1 = board.own_rect()
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    ray = np.linalg.solve(K, [pixel[0], pixel[1], 1.0])
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, float))[0]
    T[:3, 3] = ray * dist - T[:3, :3] @ c
    return T


def shoot(K, size, T, rng, blur=0.6, noise=2.0) -> np.ndarray:
    img = render_board_view(BOARD, K, T, size).astype(np.float64)
    img = cv2.GaussianBlur(img, (0, 0), blur) + rng.normal(0.0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def good_poses(K, size, n, seed):
    rng = np.random.default_rng(seed)
    w, h = size
    poses = []
    for _ in range(n):
        rvec = rng.uniform(-0.6, 0.6, 3) * [1.0, 1.0, 0.4]
        pixel = (rng.uniform(0.3, 0.7) * w, rng.uniform(0.3, 0.7) * h)
        poses.append(look_at(BOARD, K, size, rng.uniform(0.45, 0.8), rvec, pixel))
    return poses


@pytest.fixture(scope="module")
def session_a():
    """12 good views of camera A plus one of each refusable kind."""
    K, size = CAM_A
    rng = np.random.default_rng(7)
    poses = good_poses(K, size, 12, seed=1)
    views = [(f"v{k:02d}", shoot(K, size, T, rng)) for k, T in enumerate(poses)]
    close = look_at(BOARD, K, size, 0.5, (0.2, -0.1, 0.0), (320, 240))
    views.append(("blurred", shoot(K, size, close, rng, blur=2.0)))
    views.append(("again", shoot(K, size, poses[3], rng)))  # same pose, other noise
    corner = look_at(BOARD, K, size, 0.55, (0.1, 0.1, 0.0), (-10, 470))  # mostly out of frame
    views.append(("off_frame", shoot(K, size, corner, rng)))
    views.append(("blank", np.full(size[::-1], 120, np.uint8)))
    return views, poses, calibrate_intrinsics(views, BOARD)


def test_camera_a_recovered(session_a):
    _, poses, r = session_a
    K = CAM_A[0]
    assert r.image_size == (640, 480)
    assert len(r.accepted) == 12
    assert r.K[0, 0] == pytest.approx(K[0, 0], rel=0.005)
    assert r.K[1, 1] == pytest.approx(K[1, 1], rel=0.005)
    assert abs(r.K[0, 2] - K[0, 2]) < 2.0 and abs(r.K[1, 2] - K[1, 2]) < 2.0
    assert r.rms < 0.2 and max(r.per_view_rms.values()) < 0.3
    assert set(r.per_view_rms) == set(r.accepted) == set(r.cam_T_board)
    assert np.all(np.array(r.sigma_K) > 0) and max(r.sigma_K) < 2.0
    # the per-view board poses come out too (the duplicate check relies on them)
    for k, T in enumerate(poses):
        est = r.cam_T_board[f"v{k:02d}"]
        assert np.linalg.norm(est[:3, 3] - T[:3, 3]) < 0.005
    ci = r.camera_intrinsics()
    assert (ci.width, ci.height, ci.fx) == (640, 480, pytest.approx(r.K[0, 0]))


def test_refusals_named(session_a):
    _, _, r = session_a
    assert set(r.refused) == {"blurred", "again", "off_frame", "blank"}
    assert r.refused["blurred"].startswith("blurred: sharpness")
    assert r.refused["again"].startswith("near-duplicate of v03")
    assert r.refused["off_frame"].startswith("too few corners")
    assert r.refused["blank"].startswith("no tags visible")


def test_camera_b_recovered():
    K, size = CAM_B
    rng = np.random.default_rng(11)
    views = [(f"b{k}", shoot(K, size, T, rng)) for k, T in enumerate(good_poses(K, size, 12, 2))]
    r = calibrate_intrinsics(views, BOARD, IntrinsicsConfig(fix_k3=True))
    assert r.refused == {} and r.image_size == size
    assert r.K[0, 0] == pytest.approx(K[0, 0], rel=0.005)
    assert r.K[1, 1] == pytest.approx(K[1, 1], rel=0.005)
    assert abs(r.K[0, 2] - K[0, 2]) < 2.0 and abs(r.K[1, 2] - K[1, 2]) < 2.0
    assert r.dist.shape == (5,) and r.dist[4] == 0.0  # k3 fixed
    assert np.abs(r.dist[:2]).max() < 0.05  # the views are distortion-free


def test_mixed_sizes_refused(session_a):
    views = list(session_a[0][:8])
    views.insert(2, ("big", np.zeros((600, 800), np.uint8)))
    views.append(("wide", np.zeros((480, 800), np.uint8)))
    with pytest.raises(
        CalibrationInputError, match=r"most are 640x480.*big \(800x600\), wide \(800x480\)"
    ):
        calibrate_intrinsics(views, BOARD)


def test_too_few_views_lists_refusals(session_a):
    views = session_a[0]
    few = views[:4] + [v for v in views if v[0] in ("blank", "blurred")]
    with pytest.raises(CalibrationInputError, match="only 4 usable view") as e:
        calibrate_intrinsics(few, BOARD)
    assert "blank: no tags visible" in str(e.value) and "blurred: blurred" in str(e.value)


def test_repeated_names_refused(session_a):
    v = session_a[0][0]
    with pytest.raises(CalibrationInputError, match="repeat"):
        calibrate_intrinsics([v, v], BOARD)


def test_coverage_picture(session_a):
    _, _, r = session_a
    img = coverage_image(r)
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    frac = coverage_fraction(r.detections, r.image_size)
    assert frac == pytest.approx(r.coverage) and 0.3 < frac < 1.0
    # a covered cell is shaded green, an uncovered one stays dark
    pts = np.concatenate([d.image_points for d in r.detections.values()])
    hit = np.zeros((6, 8), bool)
    hit[(pts[:, 1] * 6 / 480).astype(int), (pts[:, 0] * 8 / 640).astype(int)] = True
    j, i = np.argwhere(~hit)[0]
    assert tuple(img[j * 80 + 40 + 5, i * 80 + 40 + 5]) == (40, 40, 40)
    j, i = np.argwhere(hit)[-1]
    cell = img[j * 80 + 2 : j * 80 + 78, i * 80 + 2 : i * 80 + 78].reshape(-1, 3)
    assert np.any(np.all(cell == (60, 110, 60), axis=1))
    # one detection alone covers less
    one = next(iter(r.detections.values()))
    assert coverage_fraction([one]) < frac


def test_detection_picture(session_a):
    views, _, r = session_a
    name, image = views[0]
    det = r.detections[name]
    out = detection_image(image, det)
    assert out.shape == (480, 640, 3)
    # red dots where the corners are, the input untouched elsewhere
    p = np.round(det.image_points[0]).astype(int)
    assert tuple(out[p[1], p[0]]) == (0, 0, 255)
    assert np.array_equal(out[470:, 600:, 0], image[470:, 600:])


def test_config_checked():
    with pytest.raises(CalibrationInputError, match="min_views"):
        IntrinsicsConfig(min_views=1)
