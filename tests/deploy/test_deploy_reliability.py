"""Issue 10 in ``deploy``: bad input is refused before anything is built or opened (an
existing log stays byte-identical), zero means zero, prompts that name nothing are refused,
reports and replays never raise on odd logs and never count a log twice."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.writer import Writer as McapWriter
from typer.testing import CliRunner

from deploy.cli import app
from deploy.log import trial_log
from deploy.log.replay import replay_log, same_top
from deploy.log.report import trial_report
from deploy.log.trial_log import TOPIC_OUTCOME, TrialLogger, read_trials
from deploy.pick import PickConfig, order_for_picking, pick_all
from deploy.robot.fetch_model import FETCH
from deploy.robot.workspace import Workspace
from deploy.ros import messages as rm
from deploy.types import AttemptRecord, RobotObservation
from sim.errors import ConfigError
from sim.grasp import Grasps

runner = CliRunner()


def _attempt(i: int, success: bool = True, object_id: int = 1) -> AttemptRecord:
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
        candidate_objects=np.array([object_id]),
        chosen=0,
        planned=None,
        executed=None,
        vacuum=[],
        tf={},
        success=success,
        reason="ok" if success else "no seal",
        object_id=object_id,
        level="1",
        policy="analytic",
    )


def _log(path: Path, n: int = 3, meta: dict | None = None) -> Path:
    with TrialLogger(
        path, {"level": "1", "num_objects": 3, "policy": "analytic", **(meta or {})}
    ) as lg:
        for i in range(n):
            lg.write(_attempt(i, success=i != 1, object_id=i + 1))
    return path


def _non_trial_mcap(path: Path) -> Path:
    """A valid MCAP file of someone else's: a JSON chatter topic, no run metadata."""
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start(profile="", library="test")
        sid = w.register_schema("chat", "jsonschema", b"{}")
        cid = w.register_channel("/chatter", "json", sid)
        w.add_message(cid, log_time=1, data=b'{"text": "hi"}', publish_time=1)
        w.finish()
    return path


# ----------------------------------------------------------------------------- pick / pick-all


class _NoTwin:
    def __init__(self, *a, **k):
        raise AssertionError("the twin was built before the arguments were checked")


class _TinyTwin:
    """Enough of SimFetch for ``run_picks`` to reach the prompt check against the scene."""

    def __init__(self, cfg, cup, calibration=None):
        self.objects = {1: SimpleNamespace(name="red box", color="red", category="box", level=1)}
        self.removed = []
        self.screened = None  # no object screen

    def catalogue(self):
        return {1: dict(name="red box", color="red", category="box")}

    def truth_masks(self):
        raise AssertionError("the masks were read before the prompt was checked")

    def close(self):
        pass

    def start_video(self, path):
        raise AssertionError("the video was opened before the prompt was checked")


def _bad_yaml_cup(tmp: Path) -> str:
    p = tmp / "cup.yaml"
    p.write_text("radius: [0.01\n")
    return str(p)


def _list_yaml_cup(tmp: Path) -> str:
    p = tmp / "list.yaml"
    p.write_text("- 1\n- 2\n")
    return str(p)


def _no_checkpoint(tmp) -> str:
    return str(tmp / "none.pt")


# (arguments after ``--log LOG``, the option the message must name, the twin class)
REFUSED = [
    (["--policy", "foo"], "--policy", _NoTwin),
    (["--cup", "nope"], "--cup", _NoTwin),
    (["--cup", _bad_yaml_cup], "--cup", _NoTwin),
    (["--cup", _list_yaml_cup], "--cup", _NoTwin),
    (["--level", "4"], "--level", _NoTwin),
    (["--robot", "foo"], "--robot", _NoTwin),
    (["--robot", "ros3"], "--robot", _NoTwin),
    (["--max-attempts", "-1"], "--max-attempts", _NoTwin),
    (["--give-up-after", "-1"], "--give-up-after", _NoTwin),
    (["--num-objects", "0"], "--num-objects", _NoTwin),
    (["--num-objects", "201"], "--num-objects", _NoTwin),
    (["--scene", "-1"], "--scene", _NoTwin),
    (["--prompt", ""], "--prompt", _NoTwin),
    (["--prompt", "   "], "--prompt", _NoTwin),
    (["--prompt", "the"], "--prompt", _NoTwin),
    (["--prompt", "s"], "--prompt", _NoTwin),
    (["--video", "run.avi"], "--video", _NoTwin),
    (["--video", "LOG"], "--video", _NoTwin),
    # nothing in the scene matches (the sim segmenter knows it from the scene's catalogue;
    # geometric from the first look, before the log opens: test_twin_pick)
    (["--prompt", "green unicorn", "--segmenter", "sim"], "--prompt", _TinyTwin),
    (["NO-OVERWRITE"], "--log", _NoTwin),  # the log exists and --overwrite is not given
    # pointnet's checkpoint is loaded and checked before anything is built
    (["--policy", "pointnet", "--checkpoint", _no_checkpoint], "checkpoint", _NoTwin),
    (["--policy", "analytic", "--checkpoint", _no_checkpoint], "--checkpoint", _NoTwin),
]


@pytest.mark.parametrize("command", ["pick-all", "pick"])
@pytest.mark.parametrize(
    ("args", "option", "twin"),
    REFUSED,
    ids=[" ".join(a if isinstance(a, str) else a.__name__ for a in r[0]) for r in REFUSED],
)
def test_refused_run_leaves_the_existing_log_byte_identical(
    tmp_path, monkeypatch, command, args, option, twin
):
    monkeypatch.setattr("deploy.robot.twin.SimFetch", twin)
    log = _log(tmp_path / "old.mcap")
    before = log.read_bytes()
    # --overwrite in every case but the last: the refusal must come from the bad argument,
    # before the old log is touched, even where replacing it was asked for
    over = [] if args == ["NO-OVERWRITE"] else ["--overwrite"]
    args = [
        str(log) if a == "LOG" else a(tmp_path) if callable(a) else a
        for a in args
        if a != "NO-OVERWRITE"
    ]
    if "--prompt" not in args:
        args += ["--prompt", "all objects"]
    res = runner.invoke(app, [command, "--log", str(log), *over, *args], env={"COLUMNS": "200"})
    assert res.exit_code == 2, res.output
    assert option in res.stderr, res.stderr
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    assert log.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix != ".yaml") == ["old.mcap"]


class _StillRobot:
    """A robot that fails the test as soon as the loop observes or moves it."""

    description = FETCH
    workspace = Workspace()

    def __getattr__(self, name):
        raise AssertionError(f"robot.{name} was used with no attempt allowed")


def test_zero_attempts_never_touch_the_robot(monkeypatch):
    monkeypatch.setattr("deploy.pick.make_planner", lambda *a, **k: None)
    import trimesh

    from sim.suction.cup import load_cup
    from sim.suction.geometry import SceneGeometry

    cup = load_cup("bellows_15mm")
    box = trimesh.creation.box((0.08, 0.06, 0.04))
    box.apply_translation([0.0, 0.0, 0.02])
    oracle = SimpleNamespace(
        catalogue=lambda: {1: dict(name="red box", color="red", category="box")},
        on_table=lambda: [1],
        geometry=lambda: SceneGeometry({1: box}),
        truth_masks=lambda: None,
    )
    res = pick_all(_StillRobot(), cup, PickConfig(max_attempts=0), oracle=oracle)
    assert res.attempts == [] and not res.cleared and res.remaining == [1]
    # the twin's check of what is left: a free box top seals, and no frame was taken
    assert res.left_sealable[1] > 0 and res.left_seen == []
    assert "budget of 0" in res.stopped
    with pytest.raises(AssertionError, match="robot.now"):  # the default budget attempts
        pick_all(_StillRobot(), cup, PickConfig(max_attempts=None), oracle=oracle)
    with pytest.raises(AssertionError, match="robot.now"):  # and so does a real robot's
        pick_all(_StillRobot(), cup, PickConfig(max_attempts=None))
    with pytest.raises(ConfigError, match="max-attempts"):
        PickConfig(max_attempts=-1)


def test_max_attempts_zero_on_the_twin_and_overwrite_replaces_the_log(tmp_path):
    log = _log(tmp_path / "old.mcap")
    old_id = read_trials(log).metadata["run_id"]
    res = runner.invoke(
        app,
        ["pick-all", "--num-objects", "1", "--max-attempts", "0", "--give-up-after", "0"]
        + ["--log", str(log), "--overwrite", "--json"],
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["attempts"] == 0 and out["per_attempt"] == [] and out["log_replaced"]
    assert "budget of 0" in out["stopped"] and not out["cleared"]
    assert "replaced the existing log" in res.stderr and str(log) in res.stderr
    tf = read_trials(log)
    assert tf.intact and tf.attempts == [] and tf.metadata["run_id"] != old_id
    # 0 means "no attempt" and "never give up", recorded as such, not as the defaults
    assert tf.metadata["run"]["pick"]["max_attempts"] == 0
    assert tf.metadata["run"]["pick"]["give_up_after"] is None
    assert [p.name for p in tmp_path.iterdir()] == ["old.mcap"]  # no partial file left


def test_overwrite_keeps_the_old_log_until_the_run_ends(tmp_path):
    log = _log(tmp_path / "run.mcap", n=3)
    log.chmod(0o640)
    before = log.read_bytes()
    # killed mid-run (never closed): the old log is whole, the new attempts are readable
    lg = TrialLogger(log, {"level": "2"}, overwrite=True)
    lg.write(_attempt(0))
    assert lg.replacing and lg.writing_to != log and lg.writing_to.parent == log.parent
    assert log.read_bytes() == before
    partial = read_trials(lg.writing_to)
    assert [a.index for a in partial.attempts] == [0] and not partial.intact
    # interrupted: replaced with what was logged so far
    with pytest.raises(KeyboardInterrupt), TrialLogger(log, {"level": "3"}, overwrite=True) as lg2:
        lg2.write(_attempt(0))
        raise KeyboardInterrupt
    tf = read_trials(log)
    assert tf.intact and tf.metadata["level"] == "3" and len(tf.attempts) == 1
    assert log.stat().st_mode & 0o777 == 0o640  # the replacement keeps the file's mode
    assert not lg2.writing_to.exists()
    with pytest.raises(trial_log.TrialLogError, match="exists"):
        TrialLogger(log, {})


# prompt reading and catalogue matching: tests/policy/test_prompt_attributes.py


# ----------------------------------------------------------------------------- order


def test_failed_spot_exclusion_uses_the_cup_radius():
    rot = np.tile(np.eye(3), (2, 1, 1))
    g = Grasps([1, 1], [[0.0, 0, 0], [0.1, 0, 0]], rot)
    fail = [(1, np.array([0.02, 0, 0]))]  # 2 cm from the first candidate
    small, _ = order_for_picking(g, np.array([0.9, 0.8]), fail, radius=0.015)
    large, _ = order_for_picking(g, np.array([0.9, 0.8]), fail, radius=0.025)
    assert len(small) == 2 and len(large) == 1  # a 2.5 cm cup covers the failed spot
    with pytest.raises(TypeError):  # no silent default radius
        order_for_picking(g, np.array([0.9, 0.8]), fail)


# ----------------------------------------------------------------------------- report


MALFORMED = {
    "truncated json": '{"index": 1, "success": tru',
    "not an object": "[1, 2, 3]",
    "success is text": json.dumps({"index": 1, "success": "yes", "object_id": 2}),
    "no object id": json.dumps({"index": 1, "success": True}),
    "index is bool": json.dumps({"index": True, "success": True, "object_id": 2}),
    "level not text": json.dumps({"index": 1, "success": True, "object_id": 2, "level": 1}),
}


@pytest.mark.parametrize("text", MALFORMED.values(), ids=MALFORMED.keys())
def test_report_skips_and_names_a_malformed_outcome(tmp_path, monkeypatch, text):
    real = trial_log.attempt_messages

    def bad_second(rec):
        msgs = real(rec)
        if rec.index == 1:
            topic, _, t = msgs[-1]
            msgs[-1] = (topic, rm.to_string(text), t)
        return msgs

    monkeypatch.setattr(trial_log, "attempt_messages", bad_second)
    log = _log(tmp_path / "bad.mcap", n=3)
    rep = trial_report([log])
    assert rep["all"]["attempts"] == 2 and rep["all"]["successes"] == 2
    (err,) = rep["errors"]
    assert err["path"] == str(log) and TOPIC_OUTCOME in err["error"] and "#2" in err["error"]
    assert [a.index for a in read_trials(log).attempts] == [0, 2]  # the full reader agrees
    res = runner.invoke(app, ["report", str(log)])
    assert res.exit_code == 0 and "Traceback" not in res.output, res.output
    assert "| all | 2 | 0 | 100.00% |" in res.stdout and "#2" in res.stderr


def test_report_counts_a_log_given_twice_once(tmp_path):
    a = _log(tmp_path / "a.mcap", n=3)
    b = _log(tmp_path / "b.mcap", n=2)  # another run: counted
    copy = tmp_path / "copy.mcap"
    shutil.copy(a, copy)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(a.read_bytes()[: a.stat().st_size // 2])  # a crash copy of run a
    single = trial_report([a, b])["all"]["attempts"]
    assert single == 5
    for paths in ([a, a], [a, tmp_path / "." / "a.mcap"], [a, copy], [cut, a, b], [a, b, a]):
        rep = trial_report(paths)
        n_runs = 1 if b not in paths else 2
        assert rep["all"]["attempts"] == (3 if n_runs == 1 else 5), paths
        assert rep["all"]["runs"] == n_runs and len(rep["duplicates"]) == 1, rep["duplicates"]
    res = runner.invoke(app, ["report", str(a), str(copy)])
    assert res.exit_code == 0 and "counted once" in res.stderr
    assert "| all | 3 | 1 |" in res.stdout


@pytest.mark.parametrize("what", ["missing", "folder", "text", "non-trial", "empty mcap"])
@pytest.mark.parametrize("command", ["report", "replay"])
def test_report_and_replay_refuse_what_is_not_a_trial_log(tmp_path, command, what):
    p = tmp_path / "x.mcap"
    if what == "folder":
        p.mkdir()
    elif what == "text":
        p.write_text("attempt 1: ok\n")
    elif what == "non-trial":
        _non_trial_mcap(p)
    elif what == "empty mcap":
        with open(p, "wb") as f:
            w = McapWriter(f)
            w.start()
            w.finish()
    good = _log(tmp_path / "good.mcap")
    args = [command, str(p)] if command == "replay" else [command, str(good), str(p)]
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("error:") and str(p) in line and "Traceback" not in res.output
    if what in ("non-trial", "empty mcap"):
        assert "not a trial log" in line
        assert trial_report([p])["not_trial"] and not trial_report([p])["files"]


def _out_cases(tmp_path: Path) -> dict[str, Path]:
    taken = tmp_path / "taken"
    taken.write_text("")
    return {"a file": taken, "under a file": taken / "rep"}


def test_report_out_is_checked_before_reading(tmp_path, monkeypatch):
    log = _log(tmp_path / "a.mcap")
    missing = tmp_path / "missing.mcap"  # --out is checked first, before any log is read
    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    # permission bits do not bind for root: the folder is made read-only for the check
    monkeypatch.setattr(
        "sim.files.os.access", lambda p, m: False if Path(p) == ro else real_access(p, m)
    )
    for out in [*_out_cases(tmp_path).values(), ro / "rep"]:
        res = runner.invoke(app, ["report", str(log), str(missing), "--out", str(out)])
        assert res.exit_code == 2, res.output
        (line,) = res.stderr.strip().splitlines()
        assert line.startswith("error: --out") and str(out) in line, line
    assert list(ro.iterdir()) == [] and (tmp_path / "taken").read_text() == ""


def test_report_out_read_only_as_another_user(tmp_path, readonly_dir):
    ro, run = readonly_dir
    log = _log(ro.parent / "a.mcap")
    res = run(["deploy", "report", str(log), "--out", str(ro / "rep")])
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines()[-1].startswith("error: --out")
    assert "Traceback" not in res.stderr and list(ro.iterdir()) == []


# ----------------------------------------------------------------------------- replay


def test_replay_top_must_be_positive(tmp_path):
    log = _log(tmp_path / "a.mcap")
    for top in ("0", "-3"):
        res = runner.invoke(app, ["replay", str(log), "--top", top], env={"COLUMNS": "200"})
        assert res.exit_code == 2 and "--top" in res.stderr, res.output
    with pytest.raises(ConfigError, match="--top"):
        replay_log(log, top=0)


def test_replay_cuts_the_logged_plan_back_into_segments_that_start_at_zero():
    from deploy.log.trial_log import SEGMENTS, split_segments
    from deploy.types import JointTrajectory

    rng = np.random.default_rng(0)
    names = [f"j{i}" for i in range(8)]
    parts, q = [], rng.normal(size=8)
    for _ in SEGMENTS:  # chained: each starts where the previous one ended
        t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.01, 0.03, 40))])
        pos = np.vstack([q, rng.normal(size=(40, 8))])
        parts.append(JointTrajectory(names, t, pos, *np.zeros((2, 41, 8))))
        q = pos[-1]
    planned = JointTrajectory.concat(parts)
    # the durations as logged: a float sum a hair off the concatenation's boundaries
    timings = {f"seg_{n}": p.duration + 3e-11 for n, p in zip(SEGMENTS, parts, strict=True)}
    segs = split_segments(planned, timings)
    assert list(segs) == list(SEGMENTS)
    for name, p in zip(SEGMENTS, parts, strict=True):
        s = segs[name]
        assert s.times[0] == 0.0 and np.all(np.diff(s.times) > 0), name
        np.testing.assert_allclose(s.times, p.times, atol=1e-9)
        np.testing.assert_allclose(s.positions, p.positions)


def test_same_top_compares_the_first_candidates():
    objs = np.array([3, 1, 2])
    pos = np.arange(9.0).reshape(3, 3)
    for top in (1, 2, 3, 10):
        assert same_top(objs, pos, objs.copy(), pos.copy(), top)
    assert same_top(objs[:0], pos[:0], objs[:0], pos[:0], 5)  # both empty: the same
    assert not same_top(objs, pos, objs[:2], pos[:2], 3)  # one ranks fewer within the top
    assert same_top(objs, pos, objs[:2], pos[:2], 2)
    moved = pos.copy()
    moved[1, 0] += 0.01
    assert same_top(objs, pos, objs, moved, 1) and not same_top(objs, pos, objs, moved, 2)
    assert not same_top(objs, pos, objs[::-1], pos, 1)


def test_an_instance_over_no_true_object_is_credited_to_none():
    from deploy.pick import credited_object

    truth = np.zeros((4, 4), np.int32)
    truth[:2] = 7
    labels = np.zeros((4, 4), np.int32)
    labels[2:] = 1  # an instance where the renderer sees only background
    labels[:2] = 2
    assert credited_object(truth, labels, 1) == -1 and credited_object(truth, labels, 2) == 7
    assert credited_object(None, labels, 2) == 2  # a real robot: the instance itself


def test_perception_removes_the_arm_and_keeps_the_workspace():
    """One back-projection: pixels on the arm's spheres go, then what is outside the crop."""
    from deploy.pick import perceive
    from sim.cloud import backproject

    h, w, f = 60, 80, 60.0
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    c2w = np.eye(4)
    c2w[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down from 1 m
    c2w[2, 3] = 1.0
    depth = np.full((h, w), 1.0, np.float32)  # the table plane z = 0
    pts, _ = backproject(depth, K, c2w)
    arm_c = np.array([[0.1, 0.0, 0.0]])
    planner = SimpleNamespace(sphere_centres=lambda q: (arm_c[None], np.array([[0.05]])))
    obs = SimpleNamespace(depth=depth, K=K, cam_to_world=c2w, joint_positions=np.zeros(8))
    crop = np.array([[-0.3, -0.3, -0.01], [0.0, 0.3, 0.6]])
    seen = perceive(obs, planner, crop, margin=0.02)
    on_arm = (np.linalg.norm(pts - arm_c, axis=1) < 0.07).reshape(h, w)
    assert on_arm.any() and (seen.arm_free[on_arm] == 0).all()
    assert (seen.arm_free[~on_arm] == 1.0).all()
    x, y = pts[:, 0].reshape(h, w), pts[:, 1].reshape(h, w)
    inside = (x >= -0.3) & (x <= 0.0) & (np.abs(y) <= 0.3)
    np.testing.assert_array_equal(seen.workspace > 0, inside & ~on_arm)


def test_two_held_back_transits_in_a_row_end_the_run(monkeypatch, twin):
    """The run-end rule for an arm that cannot leave where it stands: once two transits
    in a row were stopped at the path tolerance (the twin's words, or a ROS 2
    controller's abort), the run ends and says so instead of spending its budget there."""
    import deploy.pick as pick
    from deploy.types import JointTrajectory

    reasons = iter(
        [
            "transit: path tolerance violated: elbow_flex_joint 0.051 off its trajectory",
            "transit: controller aborted: path tolerance violated (elbow_flex_joint)",
            "ok",
        ]
    )
    made = []

    def fake_attempt(robot, cup, cfg, policy, planner, segmenter, crop, index, memory, oracle):
        rec = _attempt(index, success=False, object_id=index + 1)
        rec.reason = next(reasons)
        rec.success = rec.reason == "ok"
        q = np.zeros((2, 8))
        rec.planned = JointTrajectory(list(robot.joint_names), np.array([0.0, 0.1]), q, q, q)
        made.append(rec)
        return rec

    monkeypatch.setattr(pick, "attempt", fake_attempt)
    res = pick.pick_all(twin, twin.cup, pick.PickConfig(max_attempts=5))
    assert len(res.attempts) == 2 and len(made) == 2
    assert res.stopped.startswith("the arm is held back where it stands")
