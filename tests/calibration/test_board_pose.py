"""Board pose against a known truth at 0.6 and 1.2 m, its 1-sigma estimate, and the depth
refinement under the twin's structured-light depth model."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calibration.board_pose import default_depth_sigma, estimate_board_pose
from calibration.boards import CharucoBoard, TagBoard, board_extent, render_board_view
from calibration.detect import detect
from calibration.errors import CalibrationInputError, DetectionError
from sim.depth_model import apply_depth_model

K = np.array([[570.34, 0, 319.5], [0, 570.34, 239.5], [0, 0, 1.0]])
SIZE = (640, 480)
TAGS = TagBoard.grid(3, 4, 0.05, 0.015)  # 27 x 20 cm, an A4 sheet
CHARUCO = CharucoBoard.parse("charuco:9x6:0.045:0.034")  # 40 x 27 cm, an A3 sheet


def centre(board) -> np.ndarray:
    x0, y0, x1, y1 = board.own_rect()
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])


def random_pose(board, dist, rng) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rng.uniform(-0.45, 0.45, 3) * [1.0, 1.0, 0.3])[0]
    T[:3, 3] = [*rng.uniform(-0.05, 0.05, 2), dist] - T[:3, :3] @ centre(board)
    return T


def camera_image(board, T, rng, K=K) -> tuple[np.ndarray, np.ndarray]:
    """(noisy image, clean image) of the board at pose T."""
    clean = render_board_view(board, K, T, SIZE)
    img = cv2.GaussianBlur(clean.astype(float), (0, 0), 0.6) + rng.normal(0, 2.0, clean.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), clean


def carmine_depth(board, T, clean, rng, scale=1.0) -> np.ndarray:
    """The twin's Carmine depth of the board (background beyond range, no return)."""
    uu, vv = np.meshgrid(np.arange(SIZE[0], dtype=float), np.arange(SIZE[1], dtype=float))
    rays = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], -1)
    n = T[:3, 2]
    z = (n @ T[:3, 3]) / (rays @ n)
    pb = (rays * z[..., None] - T[:3, 3]) @ T[:3, :3]
    x0, y0, x1, y1 = board_extent(board, 0.01)
    on = (pb[..., 0] >= x0) & (pb[..., 0] <= x1) & (pb[..., 1] >= y0) & (pb[..., 1] <= y1)
    exact = np.where(on, z, 1.8).astype(np.float32)
    normals = np.where(on[..., None], -n, [0.0, 0.0, -1.0]).astype(np.float32)
    rgb = np.repeat(clean[..., None], 3, axis=-1)
    return apply_depth_model(exact, K, rng, normals_cam=normals, rgb=rgb) * np.float32(scale)


def errors(est, T, board):
    """(origin translation error (3,) m, rotation error vector (3,) rad in the camera frame,
    distance-to-centre error m)."""
    dt = est.cam_T_board[:3, 3] - T[:3, 3]
    dr = cv2.Rodrigues(est.cam_T_board[:3, :3] @ T[:3, :3].T)[0].ravel()
    c = centre(board)
    dd = np.linalg.norm(est.cam_T_board[:3, :3] @ c + est.cam_T_board[:3, 3]) - np.linalg.norm(
        T[:3, :3] @ c + T[:3, 3]
    )
    return dt, dr, dd


@pytest.mark.parametrize("board", [TAGS, CHARUCO], ids=["tags", "charuco"])
def test_pose_accuracy_and_sigma(board):
    z_scores = []
    for dist in (0.6, 1.2):
        for seed in range(5):
            rng = np.random.default_rng(seed)
            T = random_pose(board, dist, rng)
            img, _ = camera_image(board, T, rng)
            est = estimate_board_pose(img, K, None, board)
            dt, dr, _ = errors(est, T, board)
            assert np.linalg.norm(dt) < 0.002, (dist, seed, dt)
            assert np.degrees(np.linalg.norm(dr)) < 0.5, (dist, seed, dr)
            assert not est.used_depth and est.depth_status == "not given"
            assert est.rms_px < 0.2 and est.n_points >= 20
            z_scores.append(np.concatenate([dt / est.sigma_translation, dr / est.sigma_rotation]))
    z = np.abs(np.array(z_scores))
    # the 1-sigma estimate is of the right order: errors within ~3 sigma, rms near 1
    assert z.max() < 4.0
    assert 0.3 < np.sqrt(np.mean(z**2)) < 2.0


def test_depth_helps_at_1_2_m():
    """Under the twin's depth model (Nguyen noise, 1/8-px disparity steps, 1 mm output,
    dark squares without return) the depth term cuts the distance error at 1.2 m."""
    err_img, err_depth = [], []
    for seed in range(4):
        rng = np.random.default_rng(100 + seed)
        T = random_pose(TAGS, 1.2, rng)
        img, clean = camera_image(TAGS, T, rng)
        depth = carmine_depth(TAGS, T, clean, rng)
        det = detect(img, TAGS)
        plain = estimate_board_pose(img, K, None, TAGS, detection=det)
        fused = estimate_board_pose(img, K, None, TAGS, depth=depth, detection=det)
        assert fused.used_depth and fused.depth_status == "used"
        assert fused.n_depth_points > 1000
        assert fused.depth_rms == pytest.approx(float(default_depth_sigma(1.2)), rel=0.3)
        dt, dr, dd = errors(fused, T, TAGS)
        assert np.linalg.norm(dt) < 0.002 and np.degrees(np.linalg.norm(dr)) < 0.5
        # the fused sigma says depth constrains the distance better
        assert fused.sigma_translation[2] < plain.sigma_translation[2]
        err_img.append(errors(plain, T, TAGS)[2])
        err_depth.append(dd)
    rms_img = np.sqrt(np.mean(np.square(err_img)))
    rms_depth = np.sqrt(np.mean(np.square(err_depth)))
    assert rms_depth < rms_img, (rms_depth, rms_img)


def test_depth_does_not_hurt_at_0_6_m():
    rng = np.random.default_rng(5)
    T = random_pose(CHARUCO, 0.6, rng)
    img, clean = camera_image(CHARUCO, T, rng)
    fused = estimate_board_pose(img, K, None, CHARUCO, depth=carmine_depth(CHARUCO, T, clean, rng))
    dt, dr, dd = errors(fused, T, CHARUCO)
    assert fused.used_depth
    assert np.linalg.norm(dt) < 0.001 and np.degrees(np.linalg.norm(dr)) < 0.2 and abs(dd) < 5e-4


def test_depth_with_a_scale_error_is_not_used():
    """A 1 % depth scale error (12 mm at 1.2 m) disagrees with the image: the image-only
    pose comes back, and the disagreement is reported."""
    rng = np.random.default_rng(3)
    T = random_pose(TAGS, 1.2, rng)
    img, clean = camera_image(TAGS, T, rng)
    est = estimate_board_pose(img, K, None, TAGS, depth=carmine_depth(TAGS, T, clean, rng, 1.01))
    assert not est.used_depth and "depth not used" in est.depth_status
    assert est.depth_offset == pytest.approx(0.012, abs=0.003)
    assert np.linalg.norm(errors(est, T, TAGS)[0]) < 0.002


def test_depth_without_returns_falls_back():
    rng = np.random.default_rng(4)
    T = random_pose(TAGS, 0.6, rng)
    img, _ = camera_image(TAGS, T, rng)
    est = estimate_board_pose(img, K, None, TAGS, depth=np.zeros(SIZE[::-1], np.float32))
    assert not est.used_depth and est.depth_status.startswith("too few depth pixels")
    with pytest.raises(CalibrationInputError, match="registered"):
        estimate_board_pose(img, K, None, TAGS, depth=np.zeros((240, 320), np.float32))


def test_distortion_is_used():
    """A view through a lens with barrel distortion: the pose is right with the
    distortion coefficients and off without them."""
    dist = np.array([-0.25, 0.08, 0.0, 0.0, 0.0])
    rng = np.random.default_rng(8)
    T = random_pose(TAGS, 0.6, rng)
    pinhole, _ = camera_image(TAGS, T, rng)
    # each distorted pixel shows what the pinhole camera sees along its undistorted ray
    uu, vv = np.meshgrid(np.arange(SIZE[0], dtype=np.float64), np.arange(SIZE[1], dtype=np.float64))
    pix = np.stack([uu.ravel(), vv.ravel()], -1)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-6)
    und = (
        cv2.undistortPoints(pix, K, dist, R=None, P=K, criteria=crit)
        .reshape(SIZE[1], SIZE[0], 2)
        .astype(np.float32)
    )
    img = cv2.remap(pinhole, und[..., 0], und[..., 1], cv2.INTER_LINEAR, borderValue=100)
    good = estimate_board_pose(img, K, dist, TAGS)
    bad = estimate_board_pose(img, K, None, TAGS)
    assert np.linalg.norm(errors(good, T, TAGS)[0]) < 0.002
    assert good.rms_px < 0.3 < bad.rms_px
    assert np.linalg.norm(errors(bad, T, TAGS)[0]) > 0.004


def test_no_board_refused():
    with pytest.raises(DetectionError, match="no tags visible"):
        estimate_board_pose(np.full(SIZE[::-1], 90, np.uint8), K, None, TAGS)
