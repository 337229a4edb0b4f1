"""Boards, their pictures and detection: the picture <-> board mapping is exact, detected
corners land on the projected truth, and every refusal names its cause."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calibration.boards import (
    CharucoBoard,
    Tag,
    TagBoard,
    board_extent,
    board_image,
    load_board,
    render_board_view,
)
from calibration.detect import detect
from calibration.errors import BoardError, CalibrationInputError, DetectionError

K = np.array([[570.34, 0, 319.5], [0, 570.34, 239.5], [0, 0, 1.0]])
SIZE = (640, 480)
CHARUCO = CharucoBoard.parse("charuco:7x5:0.04:0.03")
TAGS = TagBoard.grid(3, 4, 0.05, 0.015)


def look_at(board, dist, rvec=(0.0, 0.0, 0.0), offset=(0.0, 0.0)) -> np.ndarray:
    """cam_T_board: board centre ``dist`` m in front of the camera (plus ``offset``),
    rotated by ``rvec``."""
    x0, y0, x1, y1 = board.own_rect()
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, float))[0]
    T[:3, 3] = np.array([offset[0], offset[1], dist]) - T[:3, :3] @ c
    return T


def project(T, pts):
    p, _ = cv2.projectPoints(pts, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K, None)
    return p.reshape(-1, 2)


def camera_noise(img, rng, sigma=2.0, blur=0.6):
    f = cv2.GaussianBlur(img.astype(np.float64), (0, 0), blur) if blur > 0 else img.astype(float)
    f = f + rng.normal(0.0, sigma, f.shape)
    return np.clip(np.rint(f), 0, 255).astype(np.uint8)


# --- spec strings and board files -------------------------------------------------------


def test_parse_charuco_spec_and_round_trip():
    b = CharucoBoard.parse("charuco:7x5:0.04:0.03")
    assert (b.cols, b.rows, b.square, b.marker, b.dictionary) == (7, 5, 0.04, 0.03, "DICT_5X5_100")
    assert b.size == pytest.approx((0.28, 0.20))
    assert CharucoBoard.parse(b.spec) == b
    b6 = CharucoBoard.parse("charuco:9x6:0.045:0.034:DICT_6X6_250")
    assert b6.dictionary == "DICT_6X6_250" and b6.n_corners == 40


@pytest.mark.parametrize(
    "spec, needle",
    [
        ("charuco:7x5:0.04", "COLSxROWS:SQUARE:MARKER"),
        ("charuco:7by5:0.04:0.03", "COLSxROWS:SQUARE:MARKER"),
        ("charuco:7x5:0.03:0.04", "smaller than the square"),
        ("charuco:7x5:0.04:0.04", "smaller than the square"),
        ("charuco:7x5:-0.04:0.03", "COLSxROWS"),
        ("charuco:7x5:0:0.03", "positive"),
        ("charuco:7x5:abc:0.03", "numbers in metres"),
        ("charuco:7x5:0.04:0.03:DICT_9X9_1", "unknown aruco dictionary"),
        ("charuco:7x5:40:30", "metres"),
        ("charuco:20x20:0.04:0.03:DICT_4X4_50", "needs 200 markers"),
    ],
)
def test_malformed_charuco_spec_refused(spec, needle):
    with pytest.raises(BoardError, match=needle):
        CharucoBoard.parse(spec)


def test_charuco_corner_points_are_the_inner_corners():
    p = CHARUCO.corner_points()
    assert p.shape == (24, 3)
    assert np.allclose(p[0], [0.04, 0.04, 0]) and np.allclose(p[5], [0.24, 0.04, 0])
    assert np.allclose(p[6], [0.04, 0.08, 0]) and np.allclose(p[23], [0.24, 0.16, 0])
    assert np.allclose(CHARUCO.corner_points([23, 0]), p[[23, 0]])
    with pytest.raises(BoardError, match="0..23"):
        CHARUCO.corner_points([24])


def test_tag_corners_in_opencv_order():
    c = TAGS.corners([0])
    s, m = 0.05, 0.05 / 8  # default margin: one tag cell
    tl = np.array([m, m, 0.0])
    want = tl + np.array([[0, 0, 0], [s, 0, 0], [s, s, 0], [0, s, 0]])
    assert np.allclose(c, want)
    # tag 5: second row, second column
    assert np.allclose(TAGS.corners([5])[0], [m + 0.065, m + 0.065, 0])
    assert TAGS.own_rect() == pytest.approx((0, 0, 2 * m + 4 * s + 3 * 0.015, 2 * m + 3 * s + 0.03))


def test_board_file_round_trip(tmp_path):
    path = tmp_path / "board.yaml"
    TAGS.save(path)
    text = path.read_text()
    assert "sim-suction-board/1" in text and "tag36h11" in text
    b = load_board(path)
    assert b == TAGS
    assert load_board("charuco:7x5:0.04:0.03") == CHARUCO


BAD_FILES = {
    "missing key": ("format: sim-suction-board/1\nfamily: tag36h11\n", "missing key 'tags'"),
    "duplicate ids": (
        "format: sim-suction-board/1\nfamily: tag36h11\ntags:\n"
        "  - {id: 3, size: 0.05, center: [0.1, 0.1]}\n  - {id: 3, size: 0.05, center: [0.3, 0.1]}\n",
        "appears twice",
    ),
    "overlapping": (
        "format: sim-suction-board/1\nfamily: tag36h11\ntags:\n"
        "  - {id: 1, size: 0.05, center: [0.1, 0.1]}\n  - {id: 2, size: 0.05, center: [0.14, 0.1]}\n",
        "tags 1 and 2 overlap",
    ),
    "quiet zone": (  # 2 mm apart: less than one 6.25 mm cell of white between them
        "format: sim-suction-board/1\nfamily: tag36h11\ntags:\n"
        "  - {id: 1, size: 0.05, center: [0.1, 0.1]}\n  - {id: 2, size: 0.05, center: [0.152, 0.1]}\n",
        "closer than one tag cell",
    ),
    "unknown family": (
        "format: sim-suction-board/1\nfamily: tag25h9\ntags:\n"
        "  - {id: 1, size: 0.05, center: [0.1, 0.1]}\n",
        "unknown tag family 'tag25h9'",
    ),
    "other format": (
        "format: kalibr/1\nfamily: tag36h11\ntags: [{id: 1, size: 0.05, center: [0, 0]}]\n",
        "is not 'sim-suction-board/1'",
    ),
    "tag missing size": (
        "format: sim-suction-board/1\nfamily: tag36h11\ntags: [{id: 1, center: [0, 0]}]\n",
        "missing key 'size'",
    ),
    "millimetres": (
        "format: sim-suction-board/1\nfamily: tag36h11\ntags: [{id: 1, size: 50, center: [0, 0]}]\n",
        "millimetres",
    ),
    "not yaml": ("format: [unclosed\n", "not valid YAML"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_board_file_refused(tmp_path, case):
    text, needle = BAD_FILES[case]
    path = tmp_path / "board.yaml"
    path.write_text(text)
    with pytest.raises(BoardError, match=needle) as e:
        load_board(path)
    assert str(path) in str(e.value)


def test_missing_board_file_refused(tmp_path):
    with pytest.raises(BoardError, match="no such file"):
        load_board(tmp_path / "nope.yaml")


def test_tags_as_lists_are_normalised_and_hashable():
    b = TagBoard((Tag(1, 0.05, [0.1, 0.1]),))
    assert b.tags[0].center == (0.1, 0.1)
    hash(b)


# --- pictures: the picture <-> board mapping ---------------------------------------------


def test_picture_extent_is_whole_pixels():
    for board in (CHARUCO, TAGS):
        for ppm in (1000.0, 2345.6):
            img = board_image(board, ppm, margin_m=0.012)
            x0, y0, x1, y1 = board_extent(board, 0.012, ppm)
            assert img.dtype == np.uint8 and img.ndim == 2
            assert (img.shape[1], img.shape[0]) == (round((x1 - x0) * ppm), round((y1 - y0) * ppm))
            ox0, oy0, ox1, oy1 = board.own_rect()
            assert (x0, y0) == pytest.approx((ox0 - 0.012, oy0 - 0.012))
            # the picture reaches the board's far edge plus the margin, by under a pixel more
            assert -1e-9 <= x1 - (ox1 + 0.012) < 1 / ppm and -1e-9 <= y1 - (oy1 + 0.012) < 1 / ppm
            assert img[0].min() == 255 and img[:, 0].min() == 255  # white margin


def test_charuco_picture_corners_exact():
    """At whole pixels per square the chessboard corners are found exactly where the
    mapping puts them (OpenCV's own detector, so this checks the layout and the mapping)."""
    ppm = 2500.0  # 100 px per square
    img = board_image(CHARUCO, ppm)
    x0, y0, _, _ = board_extent(CHARUCO, 0.01, ppm)
    cc, ids, _, _ = cv2.aruco.CharucoDetector(CHARUCO.cv_board()).detectBoard(img)
    assert len(ids) == 24
    want = (CHARUCO.corner_points(ids.ravel())[:, :2] - [x0, y0]) * ppm - 0.5
    assert np.abs(cc.reshape(-1, 2) - want).max() < 1e-3


def test_tag_picture_corners_exact_at_any_resolution():
    """Area-coverage drawing: at a resolution where cell edges fall inside pixels, the
    sub-pixel tag corners still land on the mapped board corners."""
    ppm = 2345.6
    img = board_image(TAGS, ppm)
    x0, y0, _, _ = board_extent(TAGS, 0.01, ppm)
    det = detect(img, TAGS)
    assert det.n_points == 48
    want = (det.object_points[:, :2] - [x0, y0]) * ppm - 0.5
    assert np.abs(det.image_points - want).max() < 0.01


@pytest.mark.parametrize("rvec", [(0.0, 0.0, 0.0), (0.5, -0.3, 0.2), (0.2, 0.6, -0.4)])
def test_rendered_view_corners_land_where_projected(rvec):
    T = look_at(TAGS, 0.6, rvec)
    img = render_board_view(TAGS, K, T, SIZE)
    assert img.shape == (480, 640)
    det = detect(img, TAGS)
    err = np.linalg.norm(det.image_points - project(T, det.object_points), axis=1)
    assert det.n_points == 48 and err.max() < 0.1


# --- detection ------------------------------------------------------------------------------


@pytest.mark.parametrize("board", [CHARUCO, TAGS], ids=["charuco", "tags"])
@pytest.mark.parametrize(
    "dist, rvec",
    [(0.5, (0.0, 0.0, 0.0)), (0.6, (0.4, 0.2, 0.1)), (0.8, (-0.3, 0.5, -0.2)), (0.9, (0.6, 0, 0))],
)
def test_detected_corners_on_projected_truth(board, dist, rvec):
    rng = np.random.default_rng(int(dist * 10))
    T = look_at(board, dist, rvec)
    img = camera_noise(render_board_view(board, K, T, SIZE), rng)
    bgr = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    det = detect(bgr, board)
    assert det.image_size == SIZE
    assert det.n_points == (24 if board is CHARUCO else 48)
    err = np.linalg.norm(det.image_points - project(T, det.object_points), axis=1)
    assert err.max() < 0.2, err.max()
    if board is TAGS:
        assert det.kind == "tags" and sorted(det.ids[::4]) == list(range(12))
        assert np.all(det.ids.reshape(-1, 4) == det.ids[::4, None])


def test_blank_image_no_tags_visible():
    with pytest.raises(DetectionError, match="no tags visible"):
        detect(np.full((480, 640), 128, np.uint8), TAGS)
    with pytest.raises(DetectionError, match="no tags visible"):
        detect(np.full((480, 640, 3), 200, np.uint8), CHARUCO)


def _aruco_sheet(dict_id: int) -> np.ndarray:
    d = cv2.aruco.getPredefinedDictionary(dict_id)
    img = np.full((480, 640), 255, np.uint8)
    for k, (x, y) in enumerate([(60, 60), (300, 60), (60, 260), (300, 260)]):
        img[y : y + 160, x : x + 160] = cv2.aruco.generateImageMarker(d, k + 3, 160)
    return img


def test_other_family_named():
    img = _aruco_sheet(cv2.aruco.DICT_4X4_50)
    with pytest.raises(DetectionError, match="another family.*DICT_4X4_50.*tag36h11"):
        detect(img, TAGS)
    # AprilTags shown to a ChArUco board of 5x5 markers
    img = _aruco_sheet(cv2.aruco.DICT_APRILTAG_36h11)
    with pytest.raises(DetectionError, match="another family.*tag36h11.*DICT_5X5_100"):
        detect(img, CHARUCO)


def test_board_file_with_other_ids_mismatch():
    img = render_board_view(TAGS, K, look_at(TAGS, 0.6), SIZE)
    other = TagBoard.grid(3, 4, 0.05, 0.015, first_id=100)
    with pytest.raises(
        DetectionError,
        match=r"board file does not match the detections: saw ids \[0, 1, .*board has \[100..111\]",
    ):
        detect(img, other)


def test_too_few_corners_refused():
    img = render_board_view(TAGS, K, look_at(TAGS, 0.6), SIZE)
    one = TagBoard((Tag(5, 0.05, (0.0, 0.0)),))
    det = detect(img, one)  # 4 corners of tag 5 only, in the one-tag board's frame
    assert det.n_points == 4 and np.all(det.ids == 5)
    with pytest.raises(DetectionError, match="too few corners: 4 tag corners detected, need 12"):
        detect(img, one, min_points=12)


def test_non_uint8_image_refused():
    with pytest.raises(CalibrationInputError, match="8-bit"):
        detect(np.zeros((48, 64), np.float32), TAGS)
