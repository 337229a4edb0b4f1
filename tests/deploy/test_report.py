"""Table III from trial logs: exact numbers, markdown, files, damaged logs."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from deploy.log.report import format_report, trial_report, write_report_files
from deploy.log.trial_log import TrialLogger
from deploy.types import AttemptRecord, RobotObservation


def attempt(
    i: int, success: bool, object_id: int, level: str = "", policy: str = ""
) -> AttemptRecord:
    obs = RobotObservation(
        rgb=np.zeros((6, 8, 3), np.uint8),
        depth=np.ones((6, 8), np.float32),
        K=np.array([[10.0, 0, 4], [0, 10, 3], [0, 0, 1]]),
        cam_to_world=np.eye(4),
        joint_names=["torso_lift_joint"],
        joint_positions=np.zeros(1),
        stamp_ns=10**18 + i * 10**9,
    )
    return AttemptRecord(
        index=i,
        stamp_ns=10**18 + i * 10**9,
        observation=obs,
        cloud_points=np.zeros((10, 3), np.float32),
        cloud_rgb=None,
        candidate_positions=np.zeros((1, 3)),
        candidate_rotations=np.eye(3)[None],
        candidate_scores=np.ones(1),
        candidate_objects=np.array([max(object_id, 0)]),
        chosen=0 if object_id > 0 else -1,
        planned=None,
        executed=None,
        vacuum=[],
        tf={},
        success=success,
        reason="ok" if success else "no seal",
        object_id=object_id,
        level=level,
        policy=policy,
    )


def write_log(path, meta, outcomes, level="", policy=""):
    with TrialLogger(path, meta) as log:
        for i, (ok, obj) in enumerate(outcomes):
            log.write(attempt(i, ok, obj, level, policy))
    return path


@pytest.fixture
def two_levels(tmp_path):
    # level 1: 5 attempts, 1 failure; objects 1, 2, 3 picked (2 twice): 3 of 4 grasped
    a = write_log(
        tmp_path / "l1.mcap",
        {"level": "1", "num_objects": 4, "policy": "sim-suction"},
        [(True, 1), (False, 2), (True, 2), (True, 3), (True, 2)],
    )
    # mix: 4 attempts, 2 failures (one with no grasp at all); 2 of 6 grasped
    b = write_log(
        tmp_path / "mix.mcap",
        {"level": "mix", "num_objects": 6, "policy": "sim-suction"},
        [(True, 5), (False, -1), (False, 4), (True, 4)],
    )
    return a, b


def test_exact_numbers_per_level(two_levels):
    rep = trial_report(list(two_levels))
    rows = {r["level"]: r for r in rep["levels"]}
    assert list(rows) == ["1", "mix"]
    l1, mix, total = rows["1"], rows["mix"], rep["all"]
    assert (l1["attempts"], l1["failed"], l1["successes"]) == (5, 1, 4)
    assert l1["success_rate"] == pytest.approx(0.8)
    assert (l1["objects_grasped"], l1["objects_total"], l1["runs"]) == (3, 4, 1)
    assert (mix["attempts"], mix["failed"], mix["successes"]) == (4, 2, 2)
    assert mix["success_rate"] == pytest.approx(0.5)
    assert (mix["objects_grasped"], mix["objects_total"]) == (2, 6)
    assert (
        total["attempts"],
        total["failed"],
        total["objects_grasped"],
        total["objects_total"],
    ) == (
        9,
        3,
        5,
        10,
    )
    assert total["success_rate"] == pytest.approx(6 / 9)
    assert rep["errors"] == [] and rep["policies"] == {}
    json.dumps(rep)  # JSON-serialisable


def test_two_runs_of_one_level_sum(tmp_path):
    a = write_log(tmp_path / "a.mcap", {"level": "2", "num_objects": 3}, [(True, 1), (True, 2)])
    b = write_log(tmp_path / "b.mcap", {"level": "2", "num_objects": 3}, [(True, 1), (False, 2)])
    row = trial_report([a, b])["levels"][0]
    # object 1 grasped in both runs counts once per run: 2 + 1
    assert (row["attempts"], row["failed"], row["objects_grasped"], row["objects_total"]) == (
        4,
        1,
        3,
        6,
    )


def test_markdown_table(two_levels):
    md = format_report(trial_report(list(two_levels)))
    lines = md.strip().splitlines()
    assert lines[0] == (
        "| Level | Attempts | Failed | Success rate | Objects grasped/total | Nudges |"
    )
    assert lines[1] == "|---|---|---|---|---|---|"
    assert lines[2] == "| 1 | 5 | 1 | 80.00% | 3/4 | 0 |"
    assert lines[3] == "| mix | 4 | 2 | 50.00% | 2/6 | 0 |"
    assert lines[4] == "| all | 9 | 3 | 66.67% | 5/10 | 0 |"
    assert len(lines) == 5


def test_policy_split_and_attempt_level_fallback(tmp_path):
    a = write_log(
        tmp_path / "a.mcap",
        {"policy": "analytic", "num_objects": 2},
        [(True, 1), (False, 2)],
        level="1",
    )
    b = write_log(
        tmp_path / "b.mcap",
        {"policy": "dexnet", "level": "1", "num_objects": 2},
        [(False, 1), (False, 1), (True, 2)],
    )
    rep = trial_report([a, b])
    assert set(rep["policies"]) == {"analytic", "dexnet"}
    an, dx = rep["policies"]["analytic"]["all"], rep["policies"]["dexnet"]["all"]
    assert (an["attempts"], an["failed"], an["objects_grasped"], an["objects_total"]) == (
        2,
        1,
        1,
        2,
    )
    assert (dx["attempts"], dx["failed"], dx["objects_grasped"], dx["objects_total"]) == (
        3,
        2,
        1,
        2,
    )
    assert rep["levels"][0]["level"] == "1" and rep["levels"][0]["attempts"] == 5
    md = format_report(rep)
    assert "| Level | Policy | Attempts |" in md
    assert "| 1 | analytic | 2 | 1 | 50.00% | 1/2 |" in md
    assert "| 1 | dexnet | 3 | 2 | 33.33% | 1/2 |" in md


def test_missing_num_objects_gives_unknown_total(tmp_path):
    a = write_log(tmp_path / "a.mcap", {"level": "3"}, [(True, 1)])
    rep = trial_report([a])
    assert rep["levels"][0]["objects_total"] is None and rep["all"]["objects_total"] is None
    assert "| 3 | 1 | 0 | 100.00% | 1/n/a |" in format_report(rep)
    assert rep["notes"]


def test_damaged_and_unreadable_files_are_reported_not_raised(two_levels, tmp_path):
    a, b = two_levels
    data = b.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    text = tmp_path / "notes.txt"
    text.write_text("not a log")
    rep = trial_report([a, cut, text, tmp_path / "missing.mcap"])
    paths = [e["path"] for e in rep["errors"]]
    assert paths == [str(cut), str(text), str(tmp_path / "missing.mcap")]
    assert "truncated" in rep["errors"][0]["error"]
    assert "not an MCAP file" in rep["errors"][1]["error"]
    assert rep["all"]["attempts"] >= 5  # level 1 fully counted, plus what survived of mix
    assert "Damaged or unreadable logs" in format_report(rep)


def test_write_report_files(two_levels, tmp_path):
    rep = trial_report(list(two_levels))
    out = tmp_path / "out" / "report"
    paths = write_report_files(rep, out)
    assert sorted(p.rsplit("/", 1)[1] for p in paths) == [
        "report.csv",
        "report.md",
        "success_rate.png",
    ]
    assert (out / "report.md").read_text() == format_report(rep)
    rows = list(csv.DictReader((out / "report.csv").open()))
    assert [r["level"] for r in rows] == ["1", "mix", "all"]
    assert rows[0]["attempts"] == "5" and float(rows[0]["success_rate"]) == pytest.approx(0.8)
    png = (out / "success_rate.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 1000
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temp files left
    write_report_files(rep, out)  # rewriting replaces in place
    assert sorted(p.name for p in out.iterdir()) == ["report.csv", "report.md", "success_rate.png"]
