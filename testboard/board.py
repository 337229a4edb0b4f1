"""The printable seal testboard: one labelled cell per corner case of the paper's Fig. 6.

Every feature size is a multiple of the cup's lip radius ``r``, so a 2.5 cm cup gets its
own, larger board. A cup at a cell's centre with a vertical approach meets the case below.

Board frame: origin at a corner of the base's underside on the table, x along the long
edge, y along the short one, z up; the table is z = 0. Lengths in metres.

Layout (r = lip radius). Cells are squares of edge 2.5 r (the lip disc plus 0.25 r all
round), 0.15 r of flat top between cells, a 0.25 r flat border, in 3 rows of 6 (row 0 on
the edge y = 0, read left to right)::

    row 2   e1 e2 f1 f2 -- r2        (y high; the tag sheet lies behind this row)
    row 1   b2 c1 c2 c3 d1 d2
    row 0   r1 a1 a2 a3 a4 b1        (y = 0 edge)

The base is a solid plate 0.8 r thick whose flat top is ``top_z = 0.8 r``. A through-hole
opens to the air through a vent channel (0.4 r wide, 0.3 r high) cut into the underside
from under the hole to the nearest board edge, so the table cannot plug it.

Behind row 2 lies a strip with a sheet of 5 AprilTag 36h11 tags (black squares 2.4 r, one
tag cell of quiet zone each, 0.1 r of extra white around the sheet), glued on the flat
top; its picture is ``calibration.boards.board_image(board.tags, px_per_m,
board.tag_sheet_margin)``. Tag ids start at 10 for ``bellows_15mm``, 20 for
``bellows_25mm``, 30 for any other cup, so the boards of two cups cannot be confused.

Sizes: 16.25 r x 11.65 r x 0.8 r, i.e. 243.75 x 174.75 x 12 mm for the 1.5 cm cup (fits a
250 x 210 mm bed) and 406.25 x 291.25 x 20 mm for the 2.5 cm cup, which needs a
large-format printer (a bed of at least 41 x 30 cm) or a print cut in two halves.

Cells, their ``params`` keys (metres) and the verdict known by construction:

``r1``, ``r2`` (flat): the plain top. ``()``. seal.
``a1`` (groove): a straight groove along y across the whole cell through the centre,
    vertical walls; ``width`` 0.2 r, ``depth`` 0.15 r, ``length`` = cell edge. leak.
``a2`` (groove): the same, ``width`` 0.07 r. leak.
``a3`` (hole): a through-hole at the centre, ``diameter`` 0.2 r, ``depth`` = top_z,
    ``through`` 1, ``vent_width`` 0.4 r, ``vent_height`` 0.3 r (the underside channel).
    leak.
``a4`` (hole): a blind hole, ``diameter`` 0.3 r, ``depth`` 0.15 r, ``through`` 0. None:
    it seals physically, but the Sim-Suction rays see the hole (a known false negative,
    not counted in Table II).
``b1`` (protrusion): a cylindrical post at the centre, ``diameter`` 0.3 r, ``height``
    0.2 r; it holds the lip off the top. leak.
``b2`` (protrusion): a low spherical cap, ``diameter`` 0.6 r (its base), ``height``
    0.03 r, ``sphere_radius`` (from the two). None.
``c1``, ``c2``, ``c3`` (rough): a field of square pyramids cut into the cell, apexes at
    top_z, valleys ``amplitude`` below, ``pitch`` apart, ``count`` per side (the largest
    odd count that fits, so an apex sits under the centre), ``extent`` = count x pitch.
    c1: amplitude 0.01 r, pitch 0.05 r -> seal (texture at the scale of a printed
    top's layer lines, which the flat cells have too); c2: 0.05 r / 0.2 r and c3:
    0.15 r / 0.5 r -> None.
``d1`` (neighbours): two loose blocks resting side by side and touching, the seam along
    y under the centre; ``block_width`` 1.15 r (x, each), ``block_length`` 2.3 r (y),
    ``block_height`` 0.4 r, ``gap`` 0. leak: the seam is a leak path and lifting one
    block tears the seal.
``d2`` (neighbours): the same with ``gap`` 0.1 r (``block_width`` 1.1 r). leak.
``e1`` (concave): a spherical dimple, ``radius`` 3 r (of curvature), ``rim_radius``
    1.1 r (the lip fits inside), ``depth`` (from the two, 0.209 r). None.
``e2`` (concave): a cylindrical trough along y across the cell, ``radius`` 1.2 r,
    ``depth`` 0.6 r, ``half_width`` at the top (1.04 r: the lip fits inside),
    ``length`` = cell edge. None.
``f1`` (overlap): a thin loose plate on the base covering the cell's +x half, its edge
    along y under the centre; ``plate_thickness`` 0.1 r, ``plate_width`` 1.15 r (x),
    ``plate_length`` 2.3 r (y), ``edge_offset`` 0 (x of the edge from the centre).
    leak.
``f2`` (overlap): a loose plate (2.2 r square, ``plate_thickness`` 0.1 r) centred on
    the cell, lying on a loose block (``block_width`` 1.6 r in x, ``block_length``
    2.3 r, ``block_height`` 0.3 r) shifted by ``block_offset`` -0.35 r in x, so the
    plate overhangs the block by 0.65 r on +x (its centre of mass stays over the
    block). None.

``Cell.top_z`` is the highest point of the cell's surface within the lip disc (radius r)
around the centre: where a cup descending vertically at the centre first touches. It is
``top_z`` for flat, groove, hole and rough cells, the top of the post, cap, blocks or
plate for the others, and the height of the bowl at radius r for e1, e2.

Everything lies at or below the base's ``top_z`` except posts, the cap and loose parts;
the base's top is exactly ``top_z`` everywhere outside the features (between cells, on
the border, under the tag sheet).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import manifold3d as mf
import numpy as np
import trimesh

from calibration.boards import TagBoard, board_extent
from sim.errors import ConfigError
from sim.suction.cup import PRESETS, CupSpec, load_cup

KINDS = ("flat", "groove", "hole", "protrusion", "rough", "neighbours", "concave", "overlap")

# Layout, in multiples of the lip radius r.
CELL = 2.5  #: cell edge: the lip disc (2 r) plus 0.25 r all round for placement error
GAP = 0.15  #: flat top between neighbouring cells, so no feature runs into the next cell
BORDER = 0.25  #: flat border around the board
BASE = 0.8  #: base thickness = its top's height (the e2 trough, 0.6 r, leaves a 0.2 r floor)
TAG = 2.4  #: tag black square edge
TAG_SHEET_MARGIN = 0.1  #: white around the tags' quiet zones, to cut the sheet out
N_TAGS = 5

_LAYOUT = (
    ("r1", "a1", "a2", "a3", "a4", "b1"),
    ("b2", "c1", "c2", "c3", "d1", "d2"),
    ("e1", "e2", "f1", "f2", None, "r2"),
)
_TAG_FIRST_ID = {"bellows_15mm": 10, "bellows_25mm": 20}
_OTHER_CUP_FIRST_ID = 30

_SEGMENTS = 128  #: facets around a hole, post or cap (0.3 r post: chord error 3e-5 r)
_CURVE_POINTS = 161  #: samples along a dimple's or trough's profile (odd: one on the axis)


@dataclass(frozen=True)
class Cell:
    """One test case on the board (see the module docstring for each kind's params)."""

    label: str  #: printed id, e.g. "a1" (letter = Fig. 6 case; r = flat reference)
    kind: str  #: one of KINDS
    center: tuple[float, float]  #: cell centre (x, y) in the board frame, m
    size: float  #: square cell edge, m
    params: tuple[tuple[str, float], ...]  #: kind-specific feature sizes, m
    expected: str | None  #: "seal" | "leak" known by construction, None when not known
    top_z: float  #: where a cup descending at the centre first touches, m above the table

    def param(self, key: str) -> float:
        """The value of ``params`` entry ``key``."""
        for k, v in self.params:
            if k == key:
                return v
        raise ConfigError(
            f"cell {self.label} ({self.kind}) has no parameter {key!r}; it has "
            f"{', '.join(k for k, _ in self.params) or 'none'}"
        )

    @property
    def rect(self) -> tuple[float, float, float, float]:
        """The cell's square (x0, y0, x1, y1) in the board frame, m."""
        h = self.size / 2
        return (self.center[0] - h, self.center[1] - h, self.center[0] + h, self.center[1] + h)


@dataclass(frozen=True, eq=False)
class Part:
    """One printed piece, positioned as it rests on the table (board frame, metres)."""

    name: str  #: "board" for the base; loose parts "<label>_<k>"
    mesh: trimesh.Trimesh  #: metres, board frame, watertight, outward normals
    cell: str | None  #: cell label of a loose part; None for the base
    loose: bool  #: a separate print that just rests there (cells d, f)


@dataclass(frozen=True, eq=False)
class Testboard:
    """The board for one cup: its cells, outline, tag sheet and printable parts."""

    cup: CupSpec
    cells: tuple[Cell, ...]
    size: tuple[float, float]  #: outline (x, y), m
    top_z: float  #: the base's flat top height over the table, m
    tags: TagBoard  #: the tags of the sheet glued on the base's top
    board_T_tags: np.ndarray  #: 4x4 pose of the TagBoard frame (x right, y down, z into it)

    def cell(self, label: str) -> Cell:
        """The cell called ``label``."""
        for c in self.cells:
            if c.label == label:
                return c
        raise ConfigError(
            f"no cell {label!r} on the testboard; its cells are "
            f"{', '.join(c.label for c in self.cells)}"
        )

    @property
    def tag_sheet_margin(self) -> float:
        """White (m) around the tags' quiet zones on the printed sheet: pass it as
        ``margin_m`` to ``board_image``/``board_extent``."""
        return TAG_SHEET_MARGIN * self.cup.radius

    @property
    def tag_sheet(self) -> tuple[float, float, float, float]:
        """The glued sheet's rectangle (x0, y0, x1, y1) in the board frame, m."""
        x0, y0, x1, y1 = board_extent(self.tags, self.tag_sheet_margin)
        pts = np.array([[x0, y0, 0.0, 1.0], [x1, y1, 0.0, 1.0]]) @ self.board_T_tags.T
        lo, hi = pts[:, :2].min(0), pts[:, :2].max(0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def parts(self) -> tuple[Part, ...]:
        """The base (with its fixed features) first, then the loose parts as they rest.
        Fresh meshes on every call (the geometry itself is computed once)."""
        built = _build_parts(self.cells, self.size, self.top_z)
        return tuple(
            Part(name, trimesh.Trimesh(v.copy(), f.copy(), process=False), cell, loose)
            for name, v, f, cell, loose in built
        )

    def mass(self, density: float = 1240.0) -> dict[str, float]:
        """Mass (kg) of each part printed solid at ``density`` (kg/m^3; PLA 1240)."""
        if not (isinstance(density, int | float) and math.isfinite(density) and density > 0):
            raise ConfigError(
                f"density must be a positive number in kg/m^3 (PLA 1240), got {density!r}"
            )
        return {p.name: float(p.mesh.volume * density) for p in self.parts()}


def make_testboard(cup: CupSpec | str) -> Testboard:
    """The testboard for ``cup`` (a :class:`CupSpec`, a preset name or a cup YAML file)."""
    if isinstance(cup, str):
        cup = load_cup(cup)
    if not isinstance(cup, CupSpec):
        raise ConfigError(
            f"cup must be a CupSpec or a preset name ({', '.join(PRESETS)}), got "
            f"{type(cup).__name__}"
        )
    r = cup.radius
    H = BASE * r
    s, g, b = CELL * r, GAP * r, BORDER * r
    n_cols, n_rows = len(_LAYOUT[0]), len(_LAYOUT)
    specs = _cell_specs(r, H, s)
    cells = []
    for row, labels in enumerate(_LAYOUT):
        for col, label in enumerate(labels):
            if label is None:
                continue
            kind, params, expected = specs[label]
            center = (b + s / 2 + col * (s + g), b + s / 2 + row * (s + g))
            cells.append(
                Cell(label, kind, center, s, _pairs(params), expected, _top(kind, params, H, r))
            )
    first_id = _TAG_FIRST_ID.get(cup.name, _OTHER_CUP_FIRST_ID)
    sheet_w = n_cols * s + (n_cols - 1) * g  # the sheet spans the cells' width
    T, M = TAG * r, TAG_SHEET_MARGIN * r
    quiet = T / 8
    gap_t = (sheet_w - 2 * M - 2 * quiet - N_TAGS * T) / (N_TAGS - 1)
    tags = TagBoard.grid(1, N_TAGS, T, gap_t, first_id=first_id)
    sheet_h = T + 2 * quiet + 2 * M
    cells_top = b + n_rows * s + (n_rows - 1) * g
    size = (2 * b + sheet_w, cells_top + g + sheet_h + b)
    # picture x along board x, picture y (down) along board -y, z into the sheet = -z;
    # the picture's top edge lies on the sheet's far (y high) edge
    board_T_tags = np.diag([1.0, -1.0, -1.0, 1.0])
    board_T_tags[:3, 3] = (b + M, cells_top + g + sheet_h - M, H)
    board_T_tags.flags.writeable = False
    return Testboard(cup, tuple(cells), size, H, tags, board_T_tags)


def _pairs(params: dict[str, float]) -> tuple[tuple[str, float], ...]:
    return tuple((k, float(v)) for k, v in params.items())


def _cell_specs(r: float, H: float, s: float) -> dict[str, tuple[str, dict, str | None]]:
    """label -> (kind, params, expected) for a cup of lip radius r on a base of top H."""
    block = s / 2 - 0.1 * r  # a loose part keeps 0.1 r from the cell's edge
    length = s - 0.2 * r
    out: dict[str, tuple[str, dict, str | None]] = {
        "r1": ("flat", {}, "seal"),
        "r2": ("flat", {}, "seal"),
        "a1": ("groove", dict(width=0.2 * r, depth=0.15 * r, length=s), "leak"),
        "a2": ("groove", dict(width=0.07 * r, depth=0.15 * r, length=s), "leak"),
        "a3": (
            "hole",
            dict(diameter=0.2 * r, depth=H, through=1.0, vent_width=0.4 * r, vent_height=0.3 * r),
            "leak",
        ),
        "a4": ("hole", dict(diameter=0.3 * r, depth=0.15 * r, through=0.0), None),
        "b1": ("protrusion", dict(diameter=0.3 * r, height=0.2 * r), "leak"),
        "d1": (
            "neighbours",
            dict(block_width=block, block_length=length, block_height=0.4 * r, gap=0.0),
            "leak",
        ),
        "d2": (
            "neighbours",
            dict(
                block_width=block - 0.05 * r,
                block_length=length,
                block_height=0.4 * r,
                gap=0.1 * r,
            ),
            "leak",
        ),
        "f1": (
            "overlap",
            dict(plate_thickness=0.1 * r, plate_width=block, plate_length=length, edge_offset=0.0),
            "leak",
        ),
        "f2": (
            "overlap",
            dict(
                plate_thickness=0.1 * r,
                plate_width=2.2 * r,
                plate_length=2.2 * r,
                block_width=1.6 * r,
                block_length=length,
                block_height=0.3 * r,
                block_offset=-0.35 * r,
            ),
            None,
        ),
    }
    a, h = 0.3 * r, 0.03 * r
    out["b2"] = (
        "protrusion",
        dict(diameter=2 * a, height=h, sphere_radius=(a * a + h * h) / (2 * h)),
        None,
    )
    for label, amp, pitch, expected in (
        ("c1", 0.01, 0.05, "seal"),
        ("c2", 0.05, 0.2, None),
        ("c3", 0.15, 0.5, None),
    ):
        count = math.floor(CELL / pitch + 1e-9)
        count -= 1 - count % 2  # odd: an apex under the centre
        out[label] = (
            "rough",
            dict(amplitude=amp * r, pitch=pitch * r, count=count, extent=count * pitch * r),
            expected,
        )
    R, rim = 3.0 * r, 1.1 * r
    out["e1"] = (
        "concave",
        dict(radius=R, rim_radius=rim, depth=R - math.sqrt(R * R - rim * rim)),
        None,
    )
    Rt, d = 1.2 * r, 0.6 * r
    out["e2"] = (
        "concave",
        dict(radius=Rt, depth=d, half_width=math.sqrt(Rt * Rt - (Rt - d) ** 2), length=s),
        None,
    )
    return out


def _top(kind: str, p: dict, H: float, r: float) -> float:
    """The highest surface point within the lip disc around the centre (see module doc)."""
    if kind == "protrusion":
        return H + p["height"]
    if kind == "neighbours":
        return H + p["block_height"]
    if kind == "overlap":
        return H + p.get("block_height", 0.0) + p["plate_thickness"]
    if kind == "concave":  # the bowl at radius r, its highest point under the lip
        R = p["radius"]
        return H - p["depth"] + R - math.sqrt(R * R - r * r)
    return H


# ---------------------------------------------------------------------------- geometry


def _manifold(v: np.ndarray, f: np.ndarray) -> mf.Manifold:
    return mf.Manifold(
        mf.Mesh64(
            vert_properties=np.ascontiguousarray(v, np.float64),
            tri_verts=np.ascontiguousarray(f, np.uint64),
        )
    )


def _arrays(m: mf.Manifold, name: str) -> tuple[np.ndarray, np.ndarray]:
    mesh = m.to_mesh64()
    v = np.asarray(mesh.vert_properties, np.float64)[:, :3].copy()
    f = np.asarray(mesh.tri_verts, np.int64).copy()
    tm = trimesh.Trimesh(v, f, process=False)
    if not (tm.is_watertight and tm.is_volume):  # a bug here, not a user error
        raise RuntimeError(f"testboard part {name}: the mesh is not a closed volume")
    return v, f


def _box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> mf.Manifold:
    return mf.Manifold.cube((x1 - x0, y1 - y0, z1 - z0)).translate((x0, y0, z0))


def _cylinder(cx: float, cy: float, radius: float, z0: float, z1: float) -> mf.Manifold:
    return mf.Manifold.cylinder(z1 - z0, radius, quality=_SEGMENTS).translate((cx, cy, z0))


def _revolved(cx: float, cy: float, profile: np.ndarray) -> mf.Manifold:
    """A solid of revolution about the vertical line through (cx, cy): ``profile`` is a
    counter-clockwise polygon in (radius, z)."""
    cs = mf.CrossSection([np.ascontiguousarray(profile, np.float64)])
    return mf.Manifold.revolve(cs, _SEGMENTS).translate((cx, cy, 0.0))


def _pyramid_cutter(
    cx: float, cy: float, count: int, pitch: float, z_valley: float, z_apex: float, z_top: float
) -> mf.Manifold:
    """The solid above a square field of ``count`` x ``count`` square pyramids (apexes at
    ``z_apex``, base edges at ``z_valley``) up to ``z_top``: subtract it to cut the field."""
    n = count
    x0, y0 = cx - n * pitch / 2, cy - n * pitch / 2
    gx = x0 + pitch * np.arange(n + 1)
    gy = y0 + pitch * np.arange(n + 1)
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    corners = np.stack([X, Y, np.full_like(X, z_valley)], -1).reshape(-1, 3)
    cxs, cys = np.meshgrid(gx[:-1] + pitch / 2, gy[:-1] + pitch / 2, indexing="ij")
    apexes = np.stack([cxs, cys, np.full_like(cxs, z_apex)], -1).reshape(-1, 3)
    x1, y1 = gx[-1], gy[-1]
    top = np.array([[x0, y0, z_top], [x1, y0, z_top], [x1, y1, z_top], [x0, y1, z_top]])
    v = np.concatenate([corners, apexes, top])
    nc, na = len(corners), len(apexes)

    def c(i, j):
        return i * (n + 1) + j

    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a = nc + i * n + j
    c00, c10, c11, c01 = c(i, j), c(i + 1, j), c(i + 1, j + 1), c(i, j + 1)
    # the field is the cutter's underside: its faces point down (clockwise from above)
    faces = [np.stack(t, -1) for t in ((c10, c00, a), (c11, c10, a), (c01, c11, a), (c00, c01, a))]
    t00, t10, t11, t01 = nc + na, nc + na + 1, nc + na + 2, nc + na + 3
    faces.append(np.array([[t00, t10, t11], [t00, t11, t01]]))
    k = np.arange(n + 1)
    # walls: bottom edge points in counter-clockwise order (from above), fanned from the
    # top corner above the first point
    for bottom, ts, te in (
        (c(k, 0), t00, t10),
        (c(n, k), t10, t11),
        (c(n - k, n), t11, t01),
        (c(0, n - k), t01, t00),
    ):
        fan = np.stack([np.full(n, ts), bottom[:-1], bottom[1:]], -1)
        faces.append(np.concatenate([fan, [[ts, bottom[-1], te]]]))
    return _manifold(v, np.concatenate(faces))


def _features(
    cell: Cell, H: float, size: tuple[float, float]
) -> tuple[list[mf.Manifold], list[mf.Manifold], list[mf.Manifold]]:
    """(added to the base, cut from the base, loose parts) of one cell."""
    p = dict(cell.params)
    cx, cy = cell.center
    up = H  # how far cutters reach above the top and adders down into the base
    add: list[mf.Manifold] = []
    cut: list[mf.Manifold] = []
    loose: list[mf.Manifold] = []
    if cell.kind == "groove":
        w, L = p["width"], p["length"]
        cut.append(_box(cx - w / 2, cx + w / 2, cy - L / 2, cy + L / 2, H - p["depth"], H + up))
    elif cell.kind == "hole":
        rad = p["diameter"] / 2
        if p["through"]:
            cut.append(_cylinder(cx, cy, rad, -up, H + up))
            cut.append(_vent(cx, cy, p["vent_width"], p["vent_height"], size, up))
        else:
            cut.append(_cylinder(cx, cy, rad, H - p["depth"], H + up))
    elif cell.kind == "protrusion":
        rad, h = p["diameter"] / 2, p["height"]
        if "sphere_radius" not in p:
            add.append(_cylinder(cx, cy, rad, H - up / 2, H + h))
        else:
            R = p["sphere_radius"]
            zc = H + h - R
            rho_max = min(1.2 * rad, R)  # past the cap's rim, the sphere dips into the base
            rho = np.linspace(rho_max, 0.0, _CURVE_POINTS)
            z = zc + np.sqrt(R * R - rho * rho)
            prof = np.concatenate([[[0.0, H - up / 2], [rho_max, H - up / 2]], np.c_[rho, z]])
            add.append(_revolved(cx, cy, prof))
    elif cell.kind == "rough":
        count = int(round(p["count"]))
        cut.append(_pyramid_cutter(cx, cy, count, p["pitch"], H - p["amplitude"], H, H + up))
    elif cell.kind == "concave":
        R, d = p["radius"], p["depth"]
        zc = H - d + R
        if "rim_radius" in p:  # spherical dimple
            rho_max = min(p["rim_radius"] * 1.05, R)  # past the rim the bowl is above the top
            rho = np.linspace(0.0, rho_max, _CURVE_POINTS)
            z = zc - np.sqrt(R * R - rho * rho)
            prof = np.concatenate([np.c_[rho, z], [[rho_max, H + up], [0.0, H + up]]])
            cut.append(_revolved(cx, cy, prof))
        else:  # cylindrical trough along y
            x_max = min(p["half_width"] * 1.05, R)
            x = np.linspace(-x_max, x_max, _CURVE_POINTS)
            z = zc - np.sqrt(R * R - x * x)
            prof = np.concatenate([[[-x_max, H + up]], np.c_[x, z], [[x_max, H + up]]])
            L = p["length"]
            trough = mf.Manifold.extrude(mf.CrossSection([prof]), L).rotate((90.0, 0.0, 0.0))
            cut.append(trough.translate((cx, cy + L / 2, 0.0)))
    elif cell.kind == "neighbours":
        w, L, h, gap = p["block_width"], p["block_length"], p["block_height"], p["gap"]
        y0, y1 = cy - L / 2, cy + L / 2
        loose.append(_box(cx - gap / 2 - w, cx - gap / 2, y0, y1, H, H + h))
        loose.append(_box(cx + gap / 2, cx + gap / 2 + w, y0, y1, H, H + h))
    elif cell.kind == "overlap":
        t, w, L = p["plate_thickness"], p["plate_width"], p["plate_length"]
        if "block_height" not in p:  # a plate on the base, its -x edge under the centre
            x0 = cx + p["edge_offset"]
            loose.append(_box(x0, x0 + w, cy - L / 2, cy + L / 2, H, H + t))
        else:  # a plate centred on the cell, lying on an off-centre block
            bw, bl, bh, bx = (
                p["block_width"],
                p["block_length"],
                p["block_height"],
                p["block_offset"],
            )
            loose.append(
                _box(cx + bx - bw / 2, cx + bx + bw / 2, cy - bl / 2, cy + bl / 2, H, H + bh)
            )
            loose.append(_box(cx - w / 2, cx + w / 2, cy - L / 2, cy + L / 2, H + bh, H + bh + t))
    return add, cut, loose


def _vent(
    cx: float, cy: float, width: float, height: float, size: tuple[float, float], out: float
) -> mf.Manifold:
    """An underside channel from under (cx, cy) to the nearest board edge."""
    X, Y = size
    w = width / 2
    edge = int(np.argmin([cx, X - cx, cy, Y - cy]))
    if edge == 0:
        return _box(-out, cx + w, cy - w, cy + w, -out, height)
    if edge == 1:
        return _box(cx - w, X + out, cy - w, cy + w, -out, height)
    if edge == 2:
        return _box(cx - w, cx + w, -out, cy + w, -out, height)
    return _box(cx - w, cx + w, cy - w, Y + out, -out, height)


@functools.lru_cache(maxsize=4)
def _build_parts(
    cells: tuple[Cell, ...], size: tuple[float, float], H: float
) -> tuple[tuple[str, np.ndarray, np.ndarray, str | None, bool], ...]:
    """(name, vertices, faces, cell, loose) of every part; computed once per board."""
    adds, cuts = [], []
    loose: list[tuple[str, mf.Manifold, str]] = []
    for cell in cells:
        a, c, parts = _features(cell, H, size)
        adds += a
        cuts += c
        loose += [(f"{cell.label}_{k}", m, cell.label) for k, m in enumerate(parts)]
    base = mf.Manifold.batch_boolean(
        [_box(0.0, size[0], 0.0, size[1], 0.0, H), *adds], mf.OpType.Add
    )
    base = mf.Manifold.batch_boolean([base, *cuts], mf.OpType.Subtract)
    out = [("board", *_arrays(base, "board"), None, False)]
    out += [(name, *_arrays(m, name), label, True) for name, m, label in loose]
    for _, v, _, _, _ in out:
        v.flags.writeable = False
    return tuple(out)
