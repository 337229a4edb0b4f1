"""Calibration boards: ChArUco boards and planar AprilTag 36h11 boards, their printable
pictures, and synthetic camera views of them.

Board frame (both kinds, OpenCV's board convention): origin at the board's top-left
corner, x to the right and y *down* in the printed picture, z = x cross y pointing into
the board (away from a viewer in front of it); points on the board have z = 0. Lengths
are in metres.

The picture of a board (:func:`board_image`) maps exactly onto the board frame: pixel
``(u, v)`` of the picture is the square of side ``1 / px_per_m`` centred on the board point
``(x0 + (u + 0.5) / px_per_m, y0 + (v + 0.5) / px_per_m)``, with ``(x0, y0)`` from
:func:`board_extent`. Cells are drawn with exact area coverage (an edge that falls inside
a pixel makes it grey in proportion), so the mapping holds at any resolution; choose
``px_per_m`` so that a cell is a whole number of pixels for crisp prints.

AprilTags are drawn with OpenCV's ``DICT_APRILTAG_36h11`` marker bits, which is what
:mod:`calibration.detect` reads. OpenCV's tag images are the official AprilTag
``tag36h11`` images turned by 180 degrees (same ids, corner order shifted by two): print
this module's picture, not the official PNGs, or every tag's corners will be assigned the
wrong way round.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from calibration.errors import BoardError

DEFAULT_DICTIONARY = "DICT_5X5_100"
BOARD_FORMAT = "sim-suction-board/1"
#: AprilTag families a TagBoard may use -> OpenCV dictionary name.
TAG_FAMILIES = {"tag36h11": "DICT_APRILTAG_36h11"}
CHARUCO_FORM = "charuco:COLSxROWS:SQUARE:MARKER[:DICT], e.g. charuco:7x5:0.04:0.03 (metres)"


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The OpenCV aruco dictionary called ``name`` (e.g. ``"DICT_5X5_100"``)."""
    value = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(value, int):
        known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise BoardError(f"unknown aruco dictionary {name!r}: use one of {', '.join(known)}")
    return cv2.aruco.getPredefinedDictionary(value)


def _marker_cells(dictionary: cv2.aruco.Dictionary, marker_id: int) -> np.ndarray:
    """Black coverage (1 = black) of a marker's cells including its 1-cell black border:
    ((n+2), (n+2)) float, row 0 at the top of the printed marker."""
    n = dictionary.markerSize + 2
    img = cv2.aruco.generateImageMarker(dictionary, int(marker_id), n, borderBits=1)
    return (img < 128).astype(np.float64)


@dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board: ``cols`` x ``rows`` chessboard squares of side ``square`` m, with
    aruco markers of side ``marker`` m centred in the white squares (OpenCV's layout: the
    top-left square is black). Corner ids run row by row over the inner corners."""

    cols: int
    rows: int
    square: float  #: m, chessboard square side
    marker: float  #: m, marker side (black border included)
    dictionary: str = DEFAULT_DICTIONARY  #: OpenCV aruco dictionary name

    def __post_init__(self):
        if not all(isinstance(v, int | np.integer) for v in (self.cols, self.rows)):
            raise BoardError(f"ChArUco board: cols and rows must be integers; use {CHARUCO_FORM}")
        object.__setattr__(self, "cols", int(self.cols))
        object.__setattr__(self, "rows", int(self.rows))
        object.__setattr__(self, "square", float(self.square))
        object.__setattr__(self, "marker", float(self.marker))
        if self.cols < 2 or self.rows < 2 or self.cols * self.rows < 6:
            raise BoardError(
                f"ChArUco board {self.cols}x{self.rows}: needs at least 2 squares each way "
                f"and 6 in all; use {CHARUCO_FORM}"
            )
        if not (math.isfinite(self.square) and math.isfinite(self.marker)):
            raise BoardError(f"ChArUco board: square and marker must be finite; use {CHARUCO_FORM}")
        if self.square <= 0 or self.marker <= 0:
            raise BoardError(
                f"ChArUco board: square ({self.square}) and marker ({self.marker}) must be "
                f"positive lengths in metres; use {CHARUCO_FORM}"
            )
        if self.marker >= self.square:
            raise BoardError(
                f"ChArUco board: marker ({self.marker} m) must be smaller than the square "
                f"({self.square} m), typically 0.75 of it; use {CHARUCO_FORM}"
            )
        if self.square > 1.0:
            raise BoardError(
                f"ChArUco board: a {self.square} m square is implausible: lengths are in "
                "metres (did you pass millimetres?)"
            )
        d = aruco_dictionary(self.dictionary)
        n_markers = (self.cols * self.rows) // 2
        if n_markers > d.bytesList.shape[0]:
            raise BoardError(
                f"ChArUco board {self.cols}x{self.rows} needs {n_markers} markers but "
                f"{self.dictionary} has {d.bytesList.shape[0]}: use a larger dictionary"
            )

    @classmethod
    def parse(cls, spec: str) -> CharucoBoard:
        """A board from ``"charuco:COLSxROWS:SQUARE:MARKER[:DICT]"`` (lengths in m)."""
        m = re.fullmatch(
            r"charuco:(\d+)[xX](\d+):([^:]+):([^:]+)(?::(DICT_[A-Za-z0-9_]+))?", spec.strip()
        )
        if m is None:
            raise BoardError(f"board spec {spec!r} not understood: use {CHARUCO_FORM}")
        try:
            square, marker = float(m.group(3)), float(m.group(4))
        except ValueError:
            raise BoardError(
                f"board spec {spec!r}: square and marker must be numbers in metres; "
                f"use {CHARUCO_FORM}"
            ) from None
        return cls(
            int(m.group(1)), int(m.group(2)), square, marker, m.group(5) or DEFAULT_DICTIONARY
        )

    @property
    def spec(self) -> str:
        """The spec string :meth:`parse` reads back into this board."""
        return f"charuco:{self.cols}x{self.rows}:{self.square:g}:{self.marker:g}:{self.dictionary}"

    @property
    def size(self) -> tuple[float, float]:
        """(width, height) of the chessboard in m."""
        return (self.cols * self.square, self.rows * self.square)

    @property
    def n_corners(self) -> int:
        """Number of inner chessboard corners (the ChArUco corner ids are 0..n-1)."""
        return (self.cols - 1) * (self.rows - 1)

    def cv_board(self) -> cv2.aruco.CharucoBoard:
        """The ``cv2.aruco.CharucoBoard`` (shared; do not modify it)."""
        return _cv_charuco(self)

    def marker_ids(self) -> np.ndarray:
        """The marker ids the board carries, (M,) int."""
        return np.asarray(self.cv_board().getIds(), np.int64).ravel()

    def corner_points(self, ids: np.ndarray | None = None) -> np.ndarray:
        """Board-frame positions (N,3) m of the chessboard corners ``ids`` (all if None)."""
        pts = np.asarray(self.cv_board().getChessboardCorners(), np.float64).reshape(-1, 3)
        # OpenCV stores float32: snap to the exact grid the board is printed on
        pts = np.round(pts / self.square) * self.square
        if ids is None:
            return pts
        ids = np.asarray(ids, np.int64).ravel()
        if ids.size and (ids.min() < 0 or ids.max() >= len(pts)):
            raise BoardError(
                f"ChArUco corner ids must be in 0..{len(pts) - 1} for {self.spec}, got "
                f"{ids.min()}..{ids.max()}"
            )
        return pts[ids]

    def own_rect(self) -> tuple[float, float, float, float]:
        """The board's rectangle (x0, y0, x1, y1) m in its frame, without margin."""
        w, h = self.size
        return (0.0, 0.0, w, h)


@functools.lru_cache(maxsize=32)
def _cv_charuco(board: CharucoBoard) -> cv2.aruco.CharucoBoard:
    d = aruco_dictionary(board.dictionary)
    return cv2.aruco.CharucoBoard((board.cols, board.rows), board.square, board.marker, d)


@dataclass(frozen=True)
class Tag:
    """One AprilTag on a board: ``size`` is the edge of its black square (m), ``center`` its
    centre (x, y) in the board frame (m, z = 0). Tags are unrotated: the printed tag's
    image x runs along the board's x."""

    id: int
    size: float
    center: tuple[float, float]


@dataclass(frozen=True)
class TagBoard:
    """AprilTags of one family on a plane (see the module docstring for the frame).

    Each tag needs a white quiet zone: black squares of two tags must be at least one
    tag cell (``size / 8`` for 36h11) apart.
    """

    tags: tuple[Tag, ...]
    family: str = "tag36h11"

    def __post_init__(self):
        try:  # normalise (lists, numpy scalars) so that boards hash: they key caches
            tags = tuple(
                Tag(
                    int(t.id) if isinstance(t.id, int | np.integer) else t.id,
                    float(t.size),
                    tuple(float(c) for c in t.center),
                )
                for t in self.tags
            )
        except (TypeError, ValueError, AttributeError):
            raise BoardError("a tag board's tags must be Tag(id, size, center) items") from None
        object.__setattr__(self, "tags", tags)
        if self.family not in TAG_FAMILIES:
            raise BoardError(
                f"unknown tag family {self.family!r}: supported are {', '.join(TAG_FAMILIES)}"
            )
        if not self.tags:
            raise BoardError("a tag board needs at least one tag")
        n_codes = self.cv_dictionary().bytesList.shape[0]
        seen: set[int] = set()
        for t in self.tags:
            if not isinstance(t.id, int) or not 0 <= t.id < n_codes:
                raise BoardError(
                    f"tag id {t.id!r}: {self.family} ids are integers 0..{n_codes - 1}"
                )
            if t.id in seen:
                raise BoardError(f"tag id {t.id} appears twice on the board: ids must be unique")
            seen.add(t.id)
            if not (math.isfinite(t.size) and t.size > 0):
                raise BoardError(f"tag {t.id}: size {t.size} must be a positive length in m")
            if t.size > 2.0:
                raise BoardError(
                    f"tag {t.id}: a {t.size} m tag is implausible: lengths are in metres "
                    "(did you pass millimetres?)"
                )
            if len(t.center) != 2 or not all(math.isfinite(c) for c in t.center):
                raise BoardError(f"tag {t.id}: center must be two finite numbers (x, y) in m")
        self._check_overlap()

    def _check_overlap(self) -> None:
        c = np.array([t.center for t in self.tags], np.float64)
        h = np.array([t.size for t in self.tags], np.float64) / 2
        quiet = np.array([t.size for t in self.tags]) / self.cells
        # axis-aligned squares: separated when the gap along x or y reaches the quiet zone
        gap = np.abs(c[:, None, :] - c[None, :, :]) - (h[:, None] + h[None, :])[..., None]
        need = np.maximum(quiet[:, None], quiet[None, :])
        bad = np.all(gap < need[..., None] - 1e-12, axis=-1)
        np.fill_diagonal(bad, False)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            a, b = self.tags[i], self.tags[j]
            raise BoardError(
                f"tags {a.id} and {b.id} overlap or are closer than one tag cell "
                f"({need[i, j] * 1000:.1f} mm): the detector needs a white border around "
                "every tag; move them apart"
            )

    @property
    def cells(self) -> int:
        """Cells across a tag's black square (8 for 36h11: 6 data + 2 border)."""
        return self.cv_dictionary().markerSize + 2

    def cv_dictionary(self) -> cv2.aruco.Dictionary:
        """The OpenCV dictionary of the family."""
        return aruco_dictionary(TAG_FAMILIES[self.family])

    @property
    def ids(self) -> np.ndarray:
        """The board's tag ids (T,) int, in board order."""
        return np.array([t.id for t in self.tags], np.int64)

    def tag(self, tag_id: int) -> Tag:
        """The tag with id ``tag_id``."""
        for t in self.tags:
            if t.id == tag_id:
                return t
        raise BoardError(f"tag {tag_id} is not on the board (ids {self.ids.tolist()})")

    def corners(self, ids: np.ndarray | None = None) -> np.ndarray:
        """Board-frame corners (4N,3) m of tags ``ids`` (all, in board order, if None).

        Per tag in OpenCV aruco's order, the order ``ArucoDetector.detectMarkers`` returns:
        top-left, top-right, bottom-right, bottom-left of the printed tag (x right, y down).
        """
        if ids is None:
            ids = self.ids
        by_id = {t.id: t for t in self.tags}
        out = np.zeros((len(ids), 4, 3))
        sign = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float64)
        for k, i in enumerate(np.asarray(ids, np.int64).ravel()):
            t = by_id.get(int(i))
            if t is None:
                raise BoardError(f"tag {int(i)} is not on the board (ids {self.ids.tolist()})")
            out[k, :, :2] = np.asarray(t.center) + sign * (t.size / 2)
        return out.reshape(-1, 3)

    def own_rect(self) -> tuple[float, float, float, float]:
        """The rectangle (x0, y0, x1, y1) m holding every tag with its one-cell quiet zone."""
        c = np.array([t.center for t in self.tags])
        r = np.array([t.size / 2 + t.size / self.cells for t in self.tags])
        lo, hi = (c - r[:, None]).min(0), (c + r[:, None]).max(0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    @classmethod
    def grid(
        cls,
        rows: int,
        cols: int,
        size: float,
        gap: float,
        first_id: int = 0,
        margin: float | None = None,
        family: str = "tag36h11",
    ) -> TagBoard:
        """A regular grid of ``rows`` x ``cols`` tags with black squares of ``size`` m,
        ``gap`` m of white between neighbouring squares, ids from ``first_id`` row by row.
        The board origin lies ``margin`` m left of and above the top-left tag's black
        square (default one tag cell, the quiet zone, so the board's rectangle starts at
        the origin)."""
        if rows < 1 or cols < 1:
            raise BoardError(f"tag grid {rows}x{cols}: needs at least one row and one column")
        cells = aruco_dictionary(TAG_FAMILIES.get(family, "DICT_APRILTAG_36h11")).markerSize + 2
        if margin is None:
            margin = size / cells
        pitch = size + gap
        tags = tuple(
            Tag(
                first_id + r * cols + c,
                float(size),
                (margin + size / 2 + c * pitch, margin + size / 2 + r * pitch),
            )
            for r in range(rows)
            for c in range(cols)
        )
        return cls(tags, family)

    def to_yaml(self) -> str:
        """The board file text (format ``sim-suction-board/1``, metres)."""
        doc = {
            "format": BOARD_FORMAT,
            "units": "m",
            "family": self.family,
            "tags": [
                {
                    "id": t.id,
                    "size": float(t.size),
                    "center": [float(t.center[0]), float(t.center[1])],
                }
                for t in self.tags
            ],
        }
        return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)

    def save(self, path: str | Path) -> None:
        """Write the board file atomically."""
        from sim.files import atomic_write_text

        atomic_write_text(path, self.to_yaml())

    @classmethod
    def from_yaml(cls, text: str, source: str = "board file") -> TagBoard:
        """A board from board-file text; ``source`` names it in errors."""
        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise BoardError(f"{source}: not valid YAML ({e}); fix the file") from None
        if not isinstance(doc, dict):
            raise BoardError(f"{source}: expected a mapping with format, family and tags")
        for key in ("format", "family", "tags"):
            if key not in doc:
                raise BoardError(
                    f"{source}: missing key {key!r}; a board file has format: {BOARD_FORMAT}, "
                    "family, tags: [{id, size, center: [x, y]}] in metres"
                )
        if doc["format"] != BOARD_FORMAT:
            raise BoardError(
                f"{source}: format {doc['format']!r} is not {BOARD_FORMAT!r}; write the file "
                "with TagBoard.save or convert it"
            )
        if doc.get("units", "m") != "m":
            raise BoardError(f"{source}: units {doc['units']!r}: board files are in metres ('m')")
        if not isinstance(doc["tags"], list) or not doc["tags"]:
            raise BoardError(f"{source}: tags must be a non-empty list")
        tags = []
        for k, t in enumerate(doc["tags"]):
            if not isinstance(t, dict):
                raise BoardError(f"{source}: tag #{k} must be a mapping with id, size, center")
            for key in ("id", "size", "center"):
                if key not in t:
                    raise BoardError(f"{source}: tag #{k} is missing key {key!r}")
            if isinstance(t["id"], bool) or not isinstance(t["id"], int):
                raise BoardError(f"{source}: tag #{k}: id {t['id']!r} must be an integer")
            try:
                cx, cy = (float(v) for v in t["center"])
                tags.append(Tag(int(t["id"]), float(t["size"]), (cx, cy)))
            except (TypeError, ValueError):
                raise BoardError(
                    f"{source}: tag #{k}: id must be an integer, size a number and center "
                    "two numbers [x, y] (metres)"
                ) from None
        try:
            return cls(tuple(tags), str(doc["family"]))
        except BoardError as e:
            raise BoardError(f"{source}: {e}") from None


Board = CharucoBoard | TagBoard


def load_board(spec_or_path: str | Path) -> Board:
    """A board from a ``"charuco:..."`` spec string or a board-file (YAML) path."""
    s = str(spec_or_path)
    if s.startswith("charuco:"):
        return CharucoBoard.parse(s)
    p = Path(s)
    if not p.is_file():
        raise BoardError(
            f"board {s!r}: no such file, and not a spec; pass a board file (YAML) or {CHARUCO_FORM}"
        )
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise BoardError(f"board file {s}: cannot be read ({e})") from None
    return TagBoard.from_yaml(text, source=f"board file {s}")


def board_extent(
    board: Board, margin_m: float = 0.01, px_per_m: float | None = None
) -> tuple[float, float, float, float]:
    """The physical rectangle (x0, y0, x1, y1) m, in the board frame, that the picture of
    :func:`board_image` covers: the board's rectangle grown by ``margin_m`` of white.

    With ``px_per_m`` the right and bottom edges are those of the picture's last pixel
    column and row (the picture is a whole number of pixels, so up to one pixel of extra
    margin there): ``x1 = x0 + width_px / px_per_m``. Map a texture with these.
    """
    if margin_m < 0:
        raise BoardError(f"margin {margin_m} m must not be negative")
    x0, y0, x1, y1 = board.own_rect()
    x0, y0, x1, y1 = x0 - margin_m, y0 - margin_m, x1 + margin_m, y1 + margin_m
    if px_per_m is None:
        return (x0, y0, x1, y1)
    w, h = _picture_shape(board, px_per_m, margin_m)
    return (x0, y0, x0 + w / px_per_m, y0 + h / px_per_m)


def _picture_shape(board: Board, px_per_m: float, margin_m: float) -> tuple[int, int]:
    if not (math.isfinite(px_per_m) and px_per_m > 0):
        raise BoardError(f"px_per_m {px_per_m} must be positive")
    x0, y0, x1, y1 = board_extent(board, margin_m)
    w = max(1, math.ceil((x1 - x0) * px_per_m - 1e-6))
    h = max(1, math.ceil((y1 - y0) * px_per_m - 1e-6))
    if w * h > 400e6:
        raise BoardError(f"a {w}x{h} px picture is too large: lower px_per_m")
    return w, h


def _coverage(edges: np.ndarray, n_px: int) -> tuple[int, np.ndarray]:
    """Overlap of pixels [u, u+1] with the intervals between ``edges`` (in pixel units):
    the first pixel index and the (n_local, n_cells) coverage matrix."""
    u0 = max(0, int(math.floor(edges[0])))
    u1 = min(n_px, int(math.ceil(edges[-1])))
    u = np.arange(u0, u1, dtype=np.float64)[:, None]
    f = np.clip(edges[None, :] - u, 0.0, 1.0)
    return u0, f[:, 1:] - f[:, :-1]


def _paint(cov: np.ndarray, rect, cells: np.ndarray, x0: float, y0: float, ppm: float) -> None:
    """Add the black coverage of a grid of ``cells`` (rows, cols) spanning ``rect``
    (board-frame x0, y0, x1, y1) to ``cov`` (H, W)."""
    rows, cols = cells.shape
    ex = (np.linspace(rect[0], rect[2], cols + 1) - x0) * ppm
    ey = (np.linspace(rect[1], rect[3], rows + 1) - y0) * ppm
    ux, ax = _coverage(ex, cov.shape[1])
    vy, ay = _coverage(ey, cov.shape[0])
    if ax.size and ay.size:
        cov[vy : vy + ay.shape[0], ux : ux + ax.shape[0]] += ay @ cells @ ax.T


@functools.lru_cache(maxsize=8)
def _picture(board: Board, px_per_m: float, margin_m: float) -> np.ndarray:
    w, h = _picture_shape(board, px_per_m, margin_m)
    x0, y0, _, _ = board_extent(board, margin_m)
    cov = np.zeros((h, w))
    if isinstance(board, CharucoBoard):
        cvb = board.cv_board()
        d = cvb.getDictionary()
        s = board.square
        with_marker = set()
        for mid, pts in zip(board.marker_ids(), cvb.getObjPoints(), strict=True):
            pts = np.asarray(pts, np.float64).reshape(4, 3)
            centre = pts[:, :2].mean(0)
            col, row = (int(v) for v in np.floor(centre / s))
            with_marker.add((row, col))
            half = board.marker / 2
            cx, cy = (col + 0.5) * s, (row + 0.5) * s
            rect = (cx - half, cy - half, cx + half, cy + half)
            _paint(cov, rect, _marker_cells(d, mid), x0, y0, px_per_m)
        for row in range(board.rows):
            for col in range(board.cols):
                if (row, col) not in with_marker:
                    rect = (col * s, row * s, (col + 1) * s, (row + 1) * s)
                    _paint(cov, rect, np.ones((1, 1)), x0, y0, px_per_m)
    else:
        d = board.cv_dictionary()
        for t in board.tags:
            half = t.size / 2
            rect = (t.center[0] - half, t.center[1] - half, t.center[0] + half, t.center[1] + half)
            _paint(cov, rect, _marker_cells(d, t.id), x0, y0, px_per_m)
    img = np.rint(255.0 * (1.0 - np.clip(cov, 0.0, 1.0))).astype(np.uint8)
    img.flags.writeable = False
    return img


def board_image(board: Board, px_per_m: float, margin_m: float = 0.01) -> np.ndarray:
    """The printable picture of ``board``: uint8 grayscale (H, W), white margin of
    ``margin_m`` m, ``px_per_m`` pixels per metre (e.g. 300 dpi = 11811 px/m). Pixel
    ``(u, v)`` is centred on board point ``(x0 + (u+0.5)/px_per_m, y0 + (v+0.5)/px_per_m)``
    with ``(x0, y0, ...) = board_extent(board, margin_m, px_per_m)``."""
    return _picture(board, float(px_per_m), float(margin_m)).copy()


def render_board_view(
    board: Board,
    K: np.ndarray,
    cam_T_board: np.ndarray,
    image_size: tuple[int, int],
    *,
    background: int = 100,
    supersample: int = 3,
    px_per_m: float | None = None,
    margin_m: float = 0.01,
) -> np.ndarray:
    """A synthetic pinhole (distortion-free) camera image of the board: uint8 grayscale
    (h, w) for ``image_size = (w, h)``, intrinsics ``K`` (OpenCV: pixel centres at integer
    coordinates) and pose ``cam_T_board``. The picture is warped by its exact homography
    into a ``supersample``-times finer image, then box-filtered down, so edges are area
    sampled; no noise, no blur (add them for realism). Everything outside the picture is
    ``background`` grey. For tests and for checking a set-up."""
    w, h = int(image_size[0]), int(image_size[1])
    K = np.asarray(K, np.float64)
    T = np.asarray(cam_T_board, np.float64)
    x0, y0, x1, y1 = board_extent(board, margin_m)
    outline = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]])
    z = (outline @ T[:3, :3].T + T[:3, 3])[:, 2]
    if np.any(z <= 1e-3):
        raise BoardError("render_board_view: the board must lie entirely in front of the camera")
    s = int(supersample)
    if px_per_m is None:
        # a picture pixel at most ~2/3 of a fine camera pixel at the nearest corner
        px_per_m = min(1.5 * s * max(K[0, 0], K[1, 1]) / float(z.min()), 20000.0)
    pic = _picture(board, float(px_per_m), float(margin_m))
    x0, y0, _, _ = board_extent(board, margin_m, px_per_m)
    # picture pixel -> board point, board -> fine camera pixel
    M = np.array(
        [[1 / px_per_m, 0, x0 + 0.5 / px_per_m], [0, 1 / px_per_m, y0 + 0.5 / px_per_m], [0, 0, 1]]
    )
    S = np.array([[s, 0, (s - 1) / 2], [0, s, (s - 1) / 2], [0, 0, 1.0]])
    H = S @ K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]) @ M
    fine = cv2.warpPerspective(
        pic,
        H,
        (w * s, h * s),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=int(background),
    )
    if s == 1:
        return fine
    return cv2.resize(fine, (w, h), interpolation=cv2.INTER_AREA)
