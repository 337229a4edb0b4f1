"""The seal testboard: closed printable parts, features where and as large as documented
(checked with rays on the exact meshes), a flat top elsewhere, the layout, the exported
files and the ``export`` command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from sim.errors import ConfigError
from sim.suction.geometry import GROUND, SceneGeometry
from testboard.board import KINDS, make_testboard
from testboard.cli import app
from testboard.export import export_testboard

CUPS = ("bellows_15mm", "bellows_25mm")
BASE_ID = 1
# rays aimed a hair off exact mesh vertices and edges (a ray through a shared edge may slip)
NUDGE = np.array([1.3e-7, 0.7e-7])
Z0 = 0.1  #: rays start just above the boards (float32 ray distances: keep them short)


@pytest.fixture(scope="module")
def boards():
    return {c: make_testboard(c) for c in CUPS}


@pytest.fixture(scope="module")
def scenes(boards):
    """cup -> (parts, SceneGeometry with part k at id k + 1; the table is z = 0)."""
    out = {}
    for cup, b in boards.items():
        parts = b.parts()
        out[cup] = (parts, SceneGeometry({k + 1: p.mesh for k, p in enumerate(parts)}))
    return out


@pytest.fixture(scope="module")
def exported(boards, tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "board15"
    return out, export_testboard(boards["bellows_15mm"], out)


def _down(geom: SceneGeometry, xy) -> tuple[np.ndarray, np.ndarray]:
    """Height (m) and part id where vertical rays from ``Z0`` above ``xy`` (N,2) land."""
    xy = np.atleast_2d(np.asarray(xy, float))
    o = np.c_[xy, np.full(len(xy), Z0)]
    d = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    hits = geom.cast(o, d)
    return Z0 - hits.t.astype(float), hits.ids


def test_every_part_is_a_closed_volume_resting_in_place(boards, scenes):
    for cup, b in boards.items():
        parts, _ = scenes[cup]
        assert parts[0].name == "board" and not parts[0].loose and parts[0].cell is None
        assert {p.cell for p in parts if p.loose} == {"d1", "d2", "f1", "f2"}
        for p in parts:
            assert p.mesh.is_watertight and p.mesh.is_volume, (cup, p.name)
            assert p.mesh.volume > 0
        lo, hi = parts[0].mesh.bounds
        np.testing.assert_allclose(lo, [0, 0, 0], atol=1e-9)
        np.testing.assert_allclose(hi[:2], b.size, atol=1e-9)
        for p in parts[1:]:
            (x0, y0, z0), (x1, y1, _) = p.mesh.bounds
            cx0, cy0, cx1, cy1 = b.cell(p.cell).rect
            assert cx0 <= x0 < x1 <= cx1 and cy0 <= y0 < y1 <= cy1, p.name
            # a loose part rests on the base's top or on another loose part
            others = [q for q in parts[1:] if q is not p and q.cell == p.cell]
            assert math.isclose(z0, b.top_z, abs_tol=1e-9) or any(
                math.isclose(z0, q.mesh.bounds[1, 2], abs_tol=1e-9) for q in others
            )
        mass = b.mass()
        assert set(mass) == {p.name for p in parts}
        assert mass["board"] == pytest.approx(parts[0].mesh.volume * 1240.0)
    # a 2.5 cm cup's board is the 1.5 cm one scaled by 25/15
    r15, r25 = (boards[c].cup.radius for c in CUPS)
    np.testing.assert_allclose(np.array(boards[CUPS[1]].size) / boards[CUPS[0]].size, r25 / r15)


def test_features_scale_with_the_cup_radius(boards, scenes):
    for cup, b in boards.items():
        r, H = b.cup.radius, b.top_z
        _, geom = scenes[cup]
        n = 4001
        for label, across, want in (("a1", 0.2, 0.2), ("a2", 0.2, 0.07), ("a3", 0.3, 0.2)):
            cx, cy = b.cell(label).center
            x = np.linspace(cx - across * r, cx + across * r, n)
            dx = x[1] - x[0]
            z, ids = _down(geom, np.c_[x, np.full(n, cy + NUDGE[1])])
            if label == "a3":  # through: these rays reach the table
                inside = ids == GROUND
                assert np.allclose(z[inside], 0.0, atol=1e-7)
            else:
                inside = z < H - 0.075 * r
                assert z[inside].min() == pytest.approx(H - 0.15 * r, abs=1e-7)
            width = inside.sum() * dx
            assert width == pytest.approx(want * r, abs=2 * dx), (cup, label)
            assert np.allclose(z[~inside], H, atol=1e-7)  # vertical walls, flat top around
        # the post: 0.3 r wide, 0.2 r high
        cx, cy = b.cell("b1").center
        x = np.linspace(cx - 0.3 * r, cx + 0.3 * r, n)
        z, _ = _down(geom, np.c_[x, np.full(n, cy + NUDGE[1])])
        on = z > H + 0.1 * r
        assert on.sum() * (x[1] - x[0]) == pytest.approx(0.3 * r, abs=1e-3 * r)
        assert z.max() == pytest.approx(H + 0.2 * r, abs=1e-7)


def test_rays_land_where_the_construction_says(boards, scenes):
    b = boards["bellows_15mm"]
    parts, geom = scenes["bellows_15mm"]
    r, H = b.cup.radius, b.top_z
    pid = {p.name: k + 1 for k, p in enumerate(parts)}

    def at(label, dx=0.0, dy=0.0):
        z, ids = _down(geom, np.array(b.cell(label).center) + NUDGE + (dx, dy))
        return float(z[0]), int(ids[0])

    assert at("r1") == pytest.approx((H, BASE_ID), abs=1e-7)
    assert at("r2") == pytest.approx((H, BASE_ID), abs=1e-7)
    assert at("a1") == pytest.approx((H - 0.15 * r, BASE_ID), abs=1e-7)
    assert at("a3") == pytest.approx((0.0, GROUND), abs=1e-7)  # through the base, to the table
    assert at("a4") == pytest.approx((H - 0.15 * r, BASE_ID), abs=1e-7)
    assert at("b1") == pytest.approx((H + 0.2 * r, BASE_ID), abs=1e-7)
    assert at("b2") == pytest.approx((H + 0.03 * r, BASE_ID), abs=1e-7)
    for label, amp, pitch in (("c1", 0.01, 0.05), ("c2", 0.05, 0.2), ("c3", 0.15, 0.5)):
        assert at(label) == pytest.approx((H, BASE_ID), abs=1e-6)  # an apex at the centre
        valley = at(label, pitch * r / 2, pitch * r / 2)  # where four pyramids meet
        assert valley == pytest.approx((H - amp * r, BASE_ID), abs=1e-6)
    assert at("e1")[0] == pytest.approx(H - b.cell("e1").param("depth"), abs=1e-6)
    assert at("e2")[0] == pytest.approx(H - 0.6 * r, abs=1e-6)
    # the groove and the trough run across the whole cell, past the lip on both sides
    for label, bottom in (("a1", H - 0.15 * r), ("e2", H - 0.6 * r)):
        c = b.cell(label)
        y = np.linspace(c.rect[1] + 1e-6, c.rect[3] - 1e-6, 200)
        z, _ = _down(geom, np.c_[np.full(200, c.center[0]), y] + NUDGE)
        np.testing.assert_allclose(z, bottom, atol=1e-6)

    # d1: the two blocks meet under the centre, flush; d2: 0.1 r apart, the base between
    cx = b.cell("d1").center[0]
    assert parts[pid["d1_0"] - 1].mesh.bounds[1, 0] == pytest.approx(cx, abs=1e-12)
    assert parts[pid["d1_1"] - 1].mesh.bounds[0, 0] == pytest.approx(cx, abs=1e-12)
    left, right = at("d1", -1e-5), at("d1", 1e-5)
    assert left == pytest.approx((H + 0.4 * r, pid["d1_0"]), abs=1e-7)
    assert right == pytest.approx((H + 0.4 * r, pid["d1_1"]), abs=1e-7)
    assert at("d2") == pytest.approx((H, BASE_ID), abs=1e-7)
    assert at("d2", -0.06 * r)[1] == pid["d2_0"] and at("d2", 0.06 * r)[1] == pid["d2_1"]
    # f1: the plate's edge under the centre; f2: the plate lies on the block
    assert at("f1", 1e-5) == pytest.approx((H + 0.1 * r, pid["f1_0"]), abs=1e-7)
    assert at("f1", -1e-5) == pytest.approx((H, BASE_ID), abs=1e-7)
    assert at("f2") == pytest.approx((H + 0.4 * r, pid["f2_1"]), abs=1e-7)
    assert at("f2", -1.15 * r) == pytest.approx((H + 0.3 * r, pid["f2_0"]), abs=1e-7)

    # a3's vent: a ray along the channel from in front of the board enters it and stops at
    # its end under the hole, not at the base's front face (y = 0)
    a3 = b.cell("a3")
    vh = a3.param("vent_height")
    hit = geom.cast(np.array([[a3.center[0], -0.01, vh / 2]]), np.array([[0.0, 1.0, 0.0]]))
    stop_y = -0.01 + float(hit.t[0])
    assert stop_y == pytest.approx(a3.center[1] + a3.param("vent_width") / 2, abs=1e-7)


def test_top_z_is_where_a_descending_cup_first_touches(boards, scenes):
    for cup, b in boards.items():
        r = b.cup.radius
        _, geom = scenes[cup]
        th = np.linspace(0, 2 * np.pi, 96, endpoint=False)
        ring = np.c_[np.cos(th), np.sin(th)] * r
        g = np.linspace(-r, r, 41)
        gx, gy = np.meshgrid(g, g)
        disc = np.c_[gx.ravel(), gy.ravel()]
        disc = np.concatenate([disc[np.hypot(*disc.T) < r], ring, [[0.0, 0.0]]])
        for c in b.cells:
            z, _ = _down(geom, np.array(c.center) + NUDGE + disc)
            # 128 facets around the dimple leave its surface up to 1e-4 r above the sphere
            assert z.max() == pytest.approx(c.top_z, abs=2e-4 * r), (cup, c.label)
            if c.kind in ("flat", "rough", "groove", "hole", "neighbours", "overlap"):
                assert z.max() == pytest.approx(c.top_z, abs=1e-7), (cup, c.label)


def test_the_top_is_flat_outside_the_cells(boards, scenes):
    for cup, b in boards.items():
        _, geom = scenes[cup]
        rng = np.random.default_rng(0)
        xy = rng.uniform((0, 0), b.size, (20000, 2))
        rects = np.array([c.rect for c in b.cells])
        in_cell = (
            (xy[:, None, 0] >= rects[:, 0])
            & (xy[:, None, 0] <= rects[:, 2])
            & (xy[:, None, 1] >= rects[:, 1])
            & (xy[:, None, 1] <= rects[:, 3])
        ).any(1)
        z, ids = _down(geom, xy[~in_cell])
        assert (~in_cell).sum() > 5000
        assert np.all(ids == BASE_ID)
        np.testing.assert_allclose(z, b.top_z, atol=1e-7)


def test_cells_and_tag_sheet_fit_the_outline_without_overlap(boards):
    labels = {"r1", "r2", "a1", "a2", "a3", "a4", "b1", "b2", "c1", "c2", "c3", "d1", "d2"}
    labels |= {"e1", "e2", "f1", "f2"}
    for cup, b in boards.items():
        r = b.cup.radius
        assert {c.label for c in b.cells} == labels and set(KINDS) == {c.kind for c in b.cells}
        X, Y = b.size
        rects = np.array([c.rect for c in b.cells])
        assert np.all(rects[:, :2] >= 0) and np.all(rects[:, 2] <= X) and np.all(rects[:, 3] <= Y)
        for c in b.cells:
            assert c.size >= 2 * r + 0.4 * r  # the lip disc with margins
        sheet = np.array(b.tag_sheet)
        everything = np.vstack([rects, sheet])
        for i in range(len(everything)):
            for j in range(i):
                a, o = everything[i], everything[j]
                apart = a[2] <= o[0] or o[2] <= a[0] or a[3] <= o[1] or o[3] <= a[1]
                assert apart, (cup, i, j)
        assert sheet[0] >= 0 and sheet[1] >= 0 and sheet[2] <= X and sheet[3] <= Y
        # the tag frame: x along x, y down the picture = -y, z into the sheet = -z,
        # on the top; every tag lies on the sheet
        T = b.board_T_tags
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
        np.testing.assert_allclose(T[:3, 2], [0, 0, -1])
        corners = b.tags.corners() @ T[:3, :3].T + T[:3, 3]
        np.testing.assert_allclose(corners[:, 2], b.top_z)
        assert np.all(corners[:, :2] > sheet[:2]) and np.all(corners[:, :2] < sheet[2:])
        assert b.tags.tags[0].size == pytest.approx(2.4 * r)
    b15 = boards["bellows_15mm"]
    assert b15.size[0] <= 0.25 and b15.size[1] <= 0.25 and b15.size[0] >= b15.size[1]
    assert set(b15.tags.ids).isdisjoint(boards["bellows_25mm"].tags.ids)
    assert [b15.cell(x).expected for x in ("r1", "a1", "a2", "a3", "b1", "d1", "d2", "f1")] == [
        "seal",
        *["leak"] * 7,
    ]
    assert all(b15.cell(x).expected is None for x in ("a4", "b2", "c2", "c3", "e1", "e2", "f2"))


def test_exported_files_read_back_at_their_scale(boards, exported):
    b = boards["bellows_15mm"]
    out, summary = exported
    assert summary["parts"] == 8 and len(summary["files"]) == 13
    assert all((out / f).is_file() for f in summary["files"])
    stl = trimesh.load(out / "testboard_bellows_15mm.stl", force="mesh")
    assert stl.is_watertight and stl.is_volume
    np.testing.assert_allclose(stl.extents[:2], np.array(b.size) * 1e3, atol=0.5)
    np.testing.assert_allclose(summary["size_mm"][:2], np.array(b.size) * 1e3)
    parts = {p.name: p for p in b.parts()}
    plate = trimesh.load(out / "f1_0.stl", force="mesh")
    np.testing.assert_allclose(plate.bounds, parts["f1_0"].mesh.bounds * 1e3, atol=1e-3)
    twin = trimesh.load(out / "twin_bellows_15mm.glb")
    assert set(twin.geometry) == set(parts)
    np.testing.assert_allclose(twin.geometry["board"].bounds, parts["board"].mesh.bounds, atol=1e-6)
    doc = json.loads((out / "testboard.json").read_text())
    assert doc["cup"]["radius"] == b.cup.radius and len(doc["cells"]) == 17
    a1 = next(c for c in doc["cells"] if c["label"] == "a1")
    assert a1["params"]["width"] == pytest.approx(0.2 * b.cup.radius) and a1["expected"] == "leak"
    np.testing.assert_allclose(doc["tags"]["board_T_tags"], b.board_T_tags)
    # the tag sheet picture is at 300 dpi: its width matches the sheet's
    from PIL import Image

    with Image.open(out / "tags.png") as im:
        dpi = im.info["dpi"][0]
        assert dpi == pytest.approx(300, abs=0.01)
        sheet_w = (b.tag_sheet[2] - b.tag_sheet[0]) / 0.0254 * 300
        assert sheet_w < im.size[0] < sheet_w + 0.02 / 0.0254 * 300  # plus the cut margins


def test_export_refuses_to_overwrite(boards, exported):
    out, _ = exported
    before = (out / "testboard.json").read_bytes()
    stl = out / "testboard_bellows_15mm.stl"
    mtime = stl.stat().st_mtime_ns
    with pytest.raises(ConfigError, match="overwrite"):
        export_testboard(boards["bellows_15mm"], out)
    assert (out / "testboard.json").read_bytes() == before and stl.stat().st_mtime_ns == mtime


def test_unknown_names_are_clear_errors(boards):
    with pytest.raises(ConfigError, match="bellows_15mm, bellows_25mm"):
        make_testboard("bellows_99mm")
    with pytest.raises(ConfigError, match="r1, a1"):
        boards["bellows_15mm"].cell("z9")
    with pytest.raises(ConfigError, match="density"):
        boards["bellows_15mm"].mass(density=-1.0)


def test_cli_export_json(tmp_path):
    runner = CliRunner()
    out = tmp_path / "b"
    res = runner.invoke(app, ["export", "--cup", "bellows_15mm", "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["cup"] == "bellows_15mm" and summary["parts"] == 8
    assert all(
        p.startswith(str(out)) and (out / p.rsplit("/", 1)[1]).is_file() for p in summary["files"]
    )
    again = runner.invoke(app, ["export", "--out", str(out)])
    assert again.exit_code == 2 and "--overwrite" in again.stderr
    assert isinstance(again.exception, SystemExit)  # a message, not a traceback
    bad = runner.invoke(app, ["export", "--cup", "nope", "--out", str(tmp_path / "c")])
    assert bad.exit_code == 2 and "bellows_15mm" in bad.stderr
    assert not (tmp_path / "c").exists()
