"""Table II in the twin on a small board: the models against the reference and the lift."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from sim.suction.dynamics import NOT_LIFTED, LiftConfig
from testboard.board import make_testboard
from testboard.cli import app
from testboard.compare import CandidateConfig, CompareConfig, compare_in_twin

CELLS = ("r1", "a1", "a3", "b1", "d1", "f2")


@pytest.fixture(scope="module")
def board():
    return make_testboard("bellows_15mm")


@pytest.fixture(scope="module")
def small(board):
    cfg = CompareConfig(cells=CELLS, candidates=CandidateConfig(spacing=0.2, tilts_deg=(0.0, 8.0)))
    return compare_in_twin(board, cfg)


def _cell(cmp, label):
    idx = [c["label"] for c in cmp.cells].index(label)
    return cmp.candidates.cell == idx


def test_simsuction_holds_far_more_often_than_dexnet(small):
    t = small.table()
    assert t["simsuction"]["predicted"] >= 20 and t["dexnet"]["predicted"] >= 20
    assert t["simsuction"]["rate"] >= 90.0
    assert t["dexnet"]["rate"] <= 70.0
    assert t["simsuction"]["rate"] - t["dexnet"]["rate"] >= 30.0
    # the table is what the verdicts say: held counts only predicted candidates
    for m in ("dexnet", "simsuction"):
        assert t[m]["held"] == int((small.predicted[m] & small.held).sum())


def test_known_cells_get_their_outcome(small):
    assert small.held[_cell(small, "r1")].all()  # flat: every candidate holds
    for label in ("a1", "a3", "b1", "d1"):  # groove, through-hole, post, seam: none holds
        assert not small.held[_cell(small, label)].any(), label


def test_dexnet_misses_the_hole_and_the_post_that_simsuction_sees(small):
    for label in ("a3", "b1"):
        sel = _cell(small, label) & (small.candidates.tilt_deg == 0)
        assert small.predicted["dexnet"][sel].all(), label  # its 8 vertices sit on the flat
        assert small.predicted["simsuction"][sel].mean() < 0.2, label


def test_candidates_touch_where_the_lip_first_meets_the_board(board, small):
    g = small.candidates.grasps
    r1 = _cell(small, "r1") & (small.candidates.tilt_deg == 0)
    assert np.allclose(g.position[r1, 2], board.cell("r1").top_z, atol=1e-6)
    # over the through-hole the cup stops on the rim, in the plane of the top, not in the hole
    a3 = _cell(small, "a3") & (small.candidates.tilt_deg == 0)
    assert np.allclose(g.position[a3, 2], board.cell("a3").top_z, atol=1e-6)
    # on the neighbours the target is one of the loose blocks, not the base
    assert set(g.object_id[_cell(small, "d1")]) <= {2, 3, 4, 5, 6, 7, 8, 9}
    assert (g.object_id[_cell(small, "d1")] != 1).all()


def test_loose_parts_are_really_lifted(board, small):
    f2 = _cell(small, "f2")
    sealed = f2 & small.reference_ok & small.collision_free
    assert sealed.any()
    assert (small.lift_reason[sealed] == 0).all() and small.held[sealed].all()
    # a lift that must rise higher than it goes fails them: the outcome uses the lift
    cfg = CompareConfig(
        cells=("f2",),
        candidates=CandidateConfig(spacing=0.2, tilts_deg=(0.0,)),
        lift=replace(LiftConfig(), rise_fraction=1.5),
    )
    cmp = compare_in_twin(board, cfg)
    sealed = cmp.reference_ok & cmp.collision_free
    assert sealed.any()
    assert (cmp.lift_reason[sealed] == NOT_LIFTED).all()
    assert not cmp.held.any()


def test_cli_compare_json_and_picture(tmp_path):
    pic = tmp_path / "board.png"
    res = CliRunner().invoke(
        app,
        [
            "compare",
            "--cells",
            "r1,a3",
            "--spacing",
            "0.4",
            "--tilts",
            "0",
            "--picture",
            str(pic),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert [c["label"] for c in out["cells"]] == ["r1", "a3"]
    assert out["table"]["dexnet"]["predicted"] > out["table"]["dexnet"]["held"]
    assert out["config"]["candidates"]["tilts_deg"] == [0.0]
    assert pic.stat().st_size > 10_000
    again = CliRunner().invoke(app, ["compare", "--cells", "r1", "--picture", str(pic)])
    assert again.exit_code == 2 and "exists" in again.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--cells", "z9"], "z9"),
        (["--tilts", "ten"], "--tilts"),
        (["--tilts", "60"], "[0, 45)"),
        (["--cup", "bellows_99mm"], "bellows_99mm"),
    ],
)
def test_cli_compare_bad_input(args, message):
    res = CliRunner().invoke(app, ["compare", *args])
    assert res.exit_code == 2
    assert message in res.output
