"""Detect a calibration board in an image: ChArUco corners or AprilTag 36h11 corners, with
their board-frame positions.

Sub-pixel accuracy (measured on synthetic views, 640x480 at f = 570 px, a 7x5 ChArUco
board of 4 cm squares and a 3x4 grid of 5 cm tags at 0.5 to 1.2 m, tilts up to 40 deg,
noise sigma 2 grey levels, blur sigma 0.6 px):

- ChArUco corners: OpenCV's ``CharucoDetector``, then ``cornerSubPix`` again with a window
  that stays inside the white gap between the corner and the nearest marker (the
  detector's own window reaches the markers' edges when the board is small in the image
  and its corners move by up to 0.7 px): 0.04-0.09 px rms, 0.16 px at most.
- Tag corners: OpenCV's corner refinements (``CORNER_REFINE_SUBPIX`` 0.3-0.7 px rms,
  ``CORNER_REFINE_APRILTAG`` 0.6-0.9 px rms, both measured) are not accurate enough for
  the outer corners of a tag, so each corner is the intersection of two straight lines
  fitted to sub-pixel edge points of the tag's black square (as AprilTag's own
  ``refine_edges`` does): 0.01-0.07 px rms (0.11 px at 1.2 m and 40 deg), 0.27 px at
  most.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calibration.boards import Board, CharucoBoard, TagBoard, aruco_dictionary
from calibration.errors import CalibrationInputError, DetectionError

#: Dictionaries tried, when nothing of the board's own family is seen, to say what is seen.
OTHER_FAMILIES = (
    "DICT_4X4_50",
    "DICT_5X5_100",
    "DICT_6X6_250",
    "DICT_APRILTAG_16h5",
    "DICT_APRILTAG_25h9",
    "DICT_APRILTAG_36h11",
)


@dataclass(frozen=True, eq=False)
class Detection:
    """Board points found in one image.

    ``ids`` holds, per point, the ChArUco corner id (``kind == "charuco"``) or the tag id
    (``kind == "tags"``: four points per tag, in OpenCV's corner order).
    """

    ids: np.ndarray  #: (N,) int
    image_points: np.ndarray  #: (N,2) float64 px, OpenCV convention (pixel centres integer)
    object_points: np.ndarray  #: (N,3) float64 m, board frame
    image_size: tuple[int, int]  #: (width, height) px
    kind: str = "charuco"  #: "charuco" | "tags"

    @property
    def n_points(self) -> int:
        return int(len(self.ids))


def to_gray(image: np.ndarray) -> np.ndarray:
    """uint8 grayscale from a uint8 grayscale, BGR/RGB or BGRA image."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise CalibrationInputError(
            f"image of dtype {img.dtype}: pass 8-bit images (grayscale, BGR or RGB uint8)"
        )
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 1:
        return img[..., 0]
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    raise CalibrationInputError(
        f"image of shape {img.shape}: pass (H,W) grayscale or (H,W,3) colour uint8"
    )


def _family_name(dict_name: str) -> str:
    return {
        "DICT_APRILTAG_36h11": "AprilTag tag36h11",
        "DICT_APRILTAG_25h9": "AprilTag tag25h9",
        "DICT_APRILTAG_16h5": "AprilTag tag16h5",
    }.get(dict_name, f"ArUco {dict_name}")


def _detect_markers(gray: np.ndarray, dict_name: str) -> tuple[list[np.ndarray], np.ndarray]:
    """Marker corners [(4,2)] and ids (M,) of one dictionary (no corner refinement)."""
    det = cv2.aruco.ArucoDetector(aruco_dictionary(dict_name), cv2.aruco.DetectorParameters())
    corners, ids, _ = det.detectMarkers(gray)
    if ids is None or len(ids) == 0:
        return [], np.zeros(0, np.int64)
    return [np.asarray(c, np.float64).reshape(4, 2) for c in corners], ids.ravel().astype(np.int64)


def _refuse_no_family(gray: np.ndarray, own: str, what: str) -> None:
    """Nothing of the board's family was seen: name another family that is, or say none."""
    seen = []
    for name in OTHER_FAMILIES:
        if name == own:
            continue
        _, ids = _detect_markers(gray, name)
        if len(ids):
            seen.append((len(ids), name, ids))
    if seen:
        n, name, ids = max(seen, key=lambda s: s[0])
        raise DetectionError(
            f"tags of another family: saw {n} {_family_name(name)} marker(s) (ids "
            f"{sorted(set(ids.tolist()))[:12]}) but the board uses {_family_name(own)}: pass "
            f"the board that is printed ({what})"
        )
    raise DetectionError(
        f"no tags visible: no {_family_name(own)} markers found in the "
        f"{gray.shape[1]}x{gray.shape[0]} image; check that the board ({what}) is in view, "
        "lit, in focus and not over-exposed"
    )


def _refuse_mismatch(seen: np.ndarray, board_ids: np.ndarray) -> None:
    raise DetectionError(
        f"board file does not match the detections: saw ids {sorted(set(seen.tolist()))}, "
        f"board has {_id_ranges(board_ids)}; pass the board file of the printed board"
    )


def _id_ranges(ids: np.ndarray) -> str:
    ids = sorted(set(int(i) for i in ids))
    if ids and ids == list(range(ids[0], ids[-1] + 1)) and len(ids) > 4:
        return f"[{ids[0]}..{ids[-1]}]"
    return str(ids)


def detect(image: np.ndarray, board: Board, min_points: int = 4) -> Detection:
    """Find ``board`` in ``image`` (uint8 grayscale, BGR or RGB).

    Refuses (:class:`DetectionError`) when no tags are visible, when only tags of another
    family are, when none of the seen tags is on the board, or when fewer than
    ``min_points`` board points are found.
    """
    gray = to_gray(image)
    size = (int(gray.shape[1]), int(gray.shape[0]))
    if isinstance(board, CharucoBoard):
        det = _detect_charuco(gray, board)
    elif isinstance(board, TagBoard):
        det = _detect_tags(gray, board)
    else:
        raise TypeError(f"board must be a CharucoBoard or TagBoard, got {type(board).__name__}")
    det = Detection(det[0], det[1], det[2], size, det[3])
    if det.n_points < min_points:
        unit = "corners" if det.kind == "charuco" else "tag corners"
        raise DetectionError(
            f"too few corners: {det.n_points} {unit} detected, need {min_points}; bring more "
            "of the board into view (or closer)"
        )
    return det


def _detect_charuco(gray: np.ndarray, board: CharucoBoard):
    detector = cv2.aruco.CharucoDetector(board.cv_board())
    cc, cids, _, mids = detector.detectBoard(gray)
    if mids is None or len(mids) == 0:
        _refuse_no_family(gray, board.dictionary, board.spec)
    mids = mids.ravel().astype(np.int64)
    if not np.isin(mids, board.marker_ids()).any():
        _refuse_mismatch(mids, board.marker_ids())
    if cids is None or len(cids) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 3)), "charuco"
    ids = cids.ravel().astype(np.int64)
    pts = np.asarray(cc, np.float64).reshape(-1, 2)
    obj = board.corner_points(ids)
    if len(ids) >= 3 and board.cv_board().checkCharucoCornersCollinear(cids):
        raise DetectionError(
            f"too few corners: the {len(ids)} ChArUco corners seen lie on one line; bring "
            "more of the board into view"
        )
    pts = _refine_charuco(gray, pts, obj, board)
    return ids, pts, obj, "charuco"


def _local_scale(img_pts: np.ndarray, obj_pts: np.ndarray) -> np.ndarray:
    """Smallest image length (px) of one board metre at each point, from the homography
    fitted to all points (the most foreshortened direction)."""
    if len(img_pts) < 4:
        d = np.linalg.norm(img_pts[:, None] - img_pts[None], axis=-1)
        D = np.linalg.norm(obj_pts[:, None, :2] - obj_pts[None, :, :2], axis=-1)
        ok = D > 0
        s = np.min(np.where(ok, d / np.where(ok, D, 1), np.inf), axis=1)
        return np.where(np.isfinite(s), s, 0.0)
    H, _ = cv2.findHomography(obj_pts[:, :2], img_pts, 0)
    if H is None:
        return np.zeros(len(img_pts))
    x = np.column_stack([obj_pts[:, :2], np.ones(len(obj_pts))])
    w = x @ H[2]
    p = (x @ H[:2].T) / w[:, None]
    # d p / d (X, Y) = (H[:2, :2] - p H[2, :2]) / w
    J = (H[None, :2, :2] - p[:, :, None] * H[None, 2, None, :2]) / w[:, None, None]
    return np.linalg.svd(J, compute_uv=False)[:, -1]


def _refine_charuco(gray, pts, obj, board: CharucoBoard) -> np.ndarray:
    """cornerSubPix with a window inside the white gap between corner and markers."""
    gap = (board.square - board.marker) / 2
    scale = _local_scale(pts, obj)
    half = np.clip(np.floor(0.9 * gap * scale), 2, 10).astype(int)
    out = pts.copy()
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 0.001)
    for w in np.unique(half):
        sel = half == w
        c = pts[sel].astype(np.float32).reshape(-1, 1, 2)
        c = cv2.cornerSubPix(gray, c, (int(w), int(w)), (-1, -1), crit)
        moved = np.linalg.norm(c.reshape(-1, 2) - pts[sel], axis=1)
        # a corner that ran off (to a marker's edge) keeps the detector's estimate
        out[sel] = np.where((moved < 0.5 * w)[:, None], c.reshape(-1, 2), pts[sel])
    return out


def _detect_tags(gray: np.ndarray, board: TagBoard):
    own = "DICT_APRILTAG_36h11"
    corners, ids = _detect_markers(gray, own)
    if len(ids) == 0:
        _refuse_no_family(gray, own, "a tag36h11 board")
    on_board = np.isin(ids, board.ids)
    if not on_board.any():
        _refuse_mismatch(ids, board.ids)
    # a tag seen twice (a reflection, or a second board) is ambiguous: drop both
    keep = [k for k in range(len(ids)) if on_board[k] and np.count_nonzero(ids == ids[k]) == 1]
    if not keep:
        return np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 3)), "tags"
    gf = gray.astype(np.float32)
    quads = [refine_quad(gf, corners[k], board.cells) for k in keep]
    tag_ids = ids[keep]
    pts = np.concatenate(quads, axis=0)
    obj = board.corners(tag_ids)
    return np.repeat(tag_ids, 4), pts, obj, "tags"


def refine_quad(gray: np.ndarray, quad: np.ndarray, cells: int = 8) -> np.ndarray:
    """Sub-pixel corners (4,2) of a tag's black square from its rough corners ``quad``
    (4,2), order kept: each corner is where the lines fitted to its two edges cross.

    Across each edge, the edge point is the centroid of the positive intensity derivative
    (dark inside to bright outside) within 0.7 tag cell of the rough edge, then twice more
    within 0.5 cell of the last estimate (a narrower window keeps the tag's inner edges
    out); the lines are total least-squares fits with one outlier pass. A corner that would
    move by more than half a cell (at least 2 px) from the rough one keeps the rough
    estimate.
    """
    rough = np.asarray(quad, np.float64)
    out = rough
    for reach in (0.7, 0.5, 0.5):
        nxt = _refine_once(gray, out, cells, reach)
        if nxt is None:
            return rough
        out = nxt
    side = np.linalg.norm(rough - np.roll(rough, -1, axis=0), axis=1)
    far = np.linalg.norm(out - rough, axis=1) > max(0.5 * side.min() / cells, 2.0)
    out[far] = rough[far]
    return out


def _refine_once(gray: np.ndarray, quad: np.ndarray, cells: int, reach_cells: float):
    """One pass of :func:`refine_quad`; None when the quad is too small or degenerate."""
    centre = quad.mean(0)
    side = np.linalg.norm(np.roll(quad, -1, axis=0) - quad, axis=1)  # edge k: quad[k] -> k+1
    lines = []
    for k in range(4):
        a, b = quad[k], quad[(k + 1) % 4]
        if side[k] < 4:
            return None
        d = (b - a) / side[k]
        n = np.array([d[1], -d[0]])
        if np.dot(n, (a + b) / 2 - centre) < 0:
            n = -n
        # a cell across this edge: the neighbouring edges run across it
        cell = 0.5 * (side[(k - 1) % 4] + side[(k + 1) % 4]) / cells
        reach = max(1.0, reach_cells * cell)
        offs = np.arange(-reach, reach + 1e-9, 0.25)
        mid = 0.5 * (offs[1:] + offs[:-1])
        ts = np.linspace(0.15, 0.85, max(4, int(0.7 * side[k])))
        base = a[None] + ts[:, None] * (b - a)[None]
        sx = base[:, None, 0] + offs[None, :] * n[0]
        sy = base[:, None, 1] + offs[None, :] * n[1]
        prof = cv2.remap(
            gray,
            sx.astype(np.float32),
            sy.astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        ).astype(np.float64)
        g = np.clip(np.diff(prof, axis=1), 0, None)
        wsum = g.sum(1)
        ok = wsum > 0.5 * np.median(wsum)
        if ok.sum() < 3:
            return None
        shift = (g[ok] @ mid) / wsum[ok]
        lines.append(_fit_line(base[ok] + shift[:, None] * n[None]))
    out = quad.copy()
    for k in range(4):
        (p1, d1), (p2, d2) = lines[(k - 1) % 4], lines[k]
        A = np.column_stack([d1, -d2])
        if abs(np.linalg.det(A)) < 1e-6:
            return None
        out[k] = p1 + np.linalg.solve(A, p2 - p1)[0] * d1
    return out


def _fit_line(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(point, unit direction) of the total least-squares line through ``p`` (M,2), after
    dropping points beyond 3 robust sigmas once."""
    for _ in range(2):
        c = p.mean(0)
        _, _, vt = np.linalg.svd(p - c, full_matrices=False)
        d = vt[0]
        r = (p - c) @ np.array([-d[1], d[0]])
        mad = 1.4826 * np.median(np.abs(r - np.median(r)))
        keep = np.abs(r) <= max(3 * mad, 0.05)
        if keep.all() or keep.sum() < 3:
            break
        p = p[keep]
    return c, d
