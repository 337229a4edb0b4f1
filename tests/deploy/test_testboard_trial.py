"""Testboard trials in the twin: the board located by its tags, attempts logged for
`testboard compare --trials` and `deploy report`, and the refusals."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from deploy.log.trial_log import read_trials
from deploy.robot.twin import CalibrationError, SimFetch, TwinConfig
from deploy.testboard_trial import _show_tags, locate_board, pose_error, run_trial
from sim.errors import ConfigError
from testboard.board import make_testboard
from testboard.cli import app
from testboard.compare import CandidateConfig
from testboard.scene import BASE_ID, part_meshes
from testboard.trials import BoardPlacement, TrialConfig, read_trial_attempts, trials_table


@pytest.fixture(scope="module")
def board():
    return make_testboard("bellows_15mm")


@pytest.fixture(scope="module")
def twin(board):
    """An exact twin (ideal depth, no calibration error) with the board placed 1 cm and
    2 deg off the nominal placement, judged by the reference seal model."""
    t = SimFetch(
        TwinConfig(
            num_objects=0,
            depth_model="ideal",
            calibration=CalibrationError.none(),
            seal_model="reference",
        ),
        board.cup,
    )
    T = BoardPlacement(0.01, 0.0, 2.0).world_T_board(board)
    meshes = part_meshes(board, T)
    parts = board.parts()
    ids = t.add_parts(
        [(f"testboard/{p.name}", meshes[i], p.loose) for i, p in enumerate(parts, start=BASE_ID)]
    )
    _show_tags(t, board, T)
    t.board_truth, t.board_ids = T, ids
    yield t
    t.close()


def _centre(board):
    return np.array([board.size[0] / 2, board.size[1] / 2, board.top_z])


def test_tags_locate_the_board(board, twin):
    obs = twin.observe()
    loc = locate_board(twin, board, TrialConfig(), twin.board_truth, obs)
    d, deg = pose_error(loc.world_T_board, twin.board_truth, _centre(board))
    assert d < 0.002 and deg < 0.3
    # nominal: where the user said, 1 cm and 2 deg off the truth
    nominal = locate_board(twin, board, TrialConfig(locate="nominal"), twin.board_truth, obs)
    d, deg = pose_error(nominal.world_T_board, twin.board_truth, _centre(board))
    assert d == pytest.approx(0.01, abs=1e-6) and deg == pytest.approx(2.0, abs=1e-6)


def test_no_tags_in_view_is_a_clear_error(board, twin):
    obs = twin.observe()
    blank = replace(obs, rgb=np.full_like(obs.rgb, 128))
    with pytest.raises(ConfigError, match="tags were not found"):
        locate_board(twin, board, TrialConfig(), None, blank)
    with pytest.raises(ConfigError, match="only the twin"):
        locate_board(twin, board, TrialConfig(locate="truth"), None, obs)


def test_trial_logs_attempts_that_compare_and_report_read(board, twin, tmp_path):
    log = tmp_path / "trial.mcap"
    cfg = TrialConfig(
        model="both",
        cells=("r1", "a3", "b1"),
        candidates=CandidateConfig(spacing=1.0, tilts_deg=(0.0,)),  # the centre of each
        locate="tags",
        hold_s=0.5,
    )
    out = run_trial(twin, board, cfg, log, truth=twin.board_truth)
    assert out["located"]["how"] == "tags" and out["located"]["board_error_mm"] < 2.0
    rows = read_trial_attempts(log)
    assert [r["cell"] for r in rows] == ["r1", "a3", "b1"]
    by_cell = {r["cell"]: r for r in rows}
    # flat: both predict a seal and it holds. Through-hole: only DexNet predicts one. Post
    # (the cup's centre on its top): DexNet does, and so does Sim-Suction, whose rings lie
    # each wholly on the post or on the base (its false positive). The twin (the
    # reference model, neither of the two) says both leak.
    assert by_cell["r1"]["success"] and all(by_cell["r1"]["predicted"].values())
    assert by_cell["a3"]["predicted"] == {"simsuction": False, "dexnet": True}
    assert by_cell["b1"]["predicted"]["dexnet"]
    for c in ("a3", "b1"):
        assert not by_cell[c]["success"] and by_cell[c]["reason"] == "no seal"
    t = trials_table(rows)["table"]
    assert t["dexnet"] == {"predicted": 3, "held": 1, "rate": pytest.approx(100 / 3)}
    n_ss = 1 + by_cell["b1"]["predicted"]["simsuction"]
    assert t["simsuction"] == {"predicted": n_ss, "held": 1, "rate": pytest.approx(100 / n_ss)}
    # the deploy side reads the same file as a trial log: per-cell "levels"
    tf = read_trials(log)
    assert len(tf.attempts) == 3 and tf.metadata["kind"] == "testboard_trial"
    assert [a.level for a in tf.attempts] == ["r1", "a3", "b1"]
    assert tf.attempts[0].details["testboard"]["cell"] == "r1"
    assert any(e.sealed for e in tf.attempts[0].vacuum)
    res = CliRunner().invoke(app, ["compare", "--trials", str(log), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["table"] == t


def test_a_pointnet_trial_scores_the_observed_board(board, twin, tmp_path):
    """``--model pointnet``: the network's verdict at the observed point under each
    candidate (a tiny random network: what it predicts is arbitrary, that it reads the
    cloud at the candidates is not). A threshold of 0 predicts every seen candidate
    sealed, 1 (nearly) none; the verdicts are logged beside the seal models' and counted."""
    from policy.pointnet import PointNetConfig, SetAbstractionConfig, build_model
    from policy.pointnet.checkpoint import save_checkpoint

    tiny = PointNetConfig(
        name="tiny",
        sa=(SetAbstractionConfig(128, 0.02, 16, (16,)), SetAbstractionConfig(32, 0.1, 16, (32,))),
        fp=((32,), (16,)),
        head=(16,),
    )
    ckpt = save_checkpoint(
        tmp_path / "tiny.pt",
        build_model(tiny, seed=0),
        board.cup,
        "ideal",
        dataset=dict(points_per_crop=4000),
    )
    cells = ("r1", "a3")
    base = dict(
        model="pointnet",
        checkpoint=str(ckpt),
        cells=cells,
        candidates=CandidateConfig(spacing=1.0, tilts_deg=(0.0,)),
        locate="truth",
        hold_s=0.2,
    )
    out = run_trial(
        twin,
        board,
        TrialConfig(**base, pointnet_threshold=0.0),
        tmp_path / "pn.mcap",
        truth=twin.board_truth,
    )
    rows = read_trial_attempts(tmp_path / "pn.mcap")
    assert [r["cell"] for r in rows] == list(cells)  # both centres seen, both tried
    assert all(r["predicted"]["pointnet"] for r in rows)
    assert set(rows[0]["predicted"]) == {"simsuction", "dexnet", "pointnet"}
    assert out["table"]["pointnet"]["predicted"] == 2
    with pytest.raises(ConfigError, match="predicted sealed by pointnet"):
        cfg = TrialConfig(**base, pointnet_threshold=1.0)
        run_trial(twin, board, cfg, tmp_path / "none.mcap", truth=twin.board_truth)
    assert not (tmp_path / "none.mcap").exists()
    with pytest.raises(ConfigError, match="--model pointnet"):
        TrialConfig(model="dexnet", checkpoint=str(ckpt))


def test_unreachable_board_is_refused(board, twin, tmp_path):
    cfg = TrialConfig(locate="nominal", placement=BoardPlacement(1.5, 0.0, 0.0), cells=("r1",))
    with pytest.raises(ConfigError, match="out of the arm's reach"):
        run_trial(twin, board, cfg, tmp_path / "far.mcap")
    assert not (tmp_path / "far.mcap").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--robot", "moon"], "no such testboard robot"),
        (["--model", "oracle"], "--model"),
        (["--locate", "guess"], "--locate"),
        (["--board-xy", "a,b"], "--board-xy"),
        (["--cup", "bellows_99mm"], "bellows_99mm"),
        (["--model", "dexnet", "--checkpoint", "net.pt"], "--model pointnet"),
        (["--model", "pointnet", "--checkpoint", "missing.pt"], "missing.pt"),
        (["--model", "pointnet"], "shipped checkpoint"),
    ],
)
def test_cli_trial_bad_input(args, message, tmp_path, monkeypatch):
    from policy.pointnet import infer

    # an installation without the shipped checkpoint: refused before the robot starts
    monkeypatch.setattr(infer, "SHIPPED_CHECKPOINT", tmp_path / "absent.pt")
    res = CliRunner().invoke(app, ["trial", "--log", str(tmp_path / "t.mcap"), *args])
    assert res.exit_code == 2, res.output
    assert message in res.output
    assert not (tmp_path / "t.mcap").exists()
