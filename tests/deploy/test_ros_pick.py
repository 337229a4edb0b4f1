"""``deploy pick-all --robot ros2`` against the twin served on a live ROS 2 graph: the same
loop through Ros2Fetch, in this process, and the twin in ``deploy twin-node`` (loopback,
a domain of its own). It must clear the small scene as the direct twin does for the same
seed, and log the same topics."""

from __future__ import annotations

import pytest
import yaml

from deploy.cli import run_picks
from deploy.log.trial_log import read_trials
from deploy.nudge import is_nudge
from tests.deploy.test_ros_live import TwinNodeProcess, _ros_env

pytest.importorskip("rclpy", reason="needs rclpy: run scripts/setup_ros.sh")
pytestmark = pytest.mark.ros

SEED, OBJECTS = 1, 2


def _run(tmp_path, name: str, **kw) -> tuple[dict, object]:
    log = tmp_path / f"{name}.mcap"
    res = run_picks(
        prompt="all objects",
        policy="analytic",
        seed=SEED,
        num_objects=OBJECTS,
        level="1",
        max_attempts=6,
        log_path=log,
        video=None,
        search=False,
        cup_name="bellows_15mm",
        quiet=True,
        **kw,
    )
    return res, read_trials(log)


def test_pick_all_over_ros2_matches_the_direct_twin(tmp_path, monkeypatch):
    direct, direct_log = _run(tmp_path, "direct", robot_kind="sim")
    # 2 camera frames per simulated second: on a CPU the renderer, not the physics, sets
    # how fast the node's clock runs
    node = TwinNodeProcess(
        "--scene", str(SEED), "--num-objects", str(OBJECTS), "--level", "1", "--camera-hz", "2"
    )
    try:
        for k, v in _ros_env().items():
            monkeypatch.setenv(k, v)
        ws = tmp_path / "workspace.yaml"
        ws.write_text(yaml.safe_dump(node.info["workspace"]))
        # a busy CPU renders a frame in seconds: patient observes (a real camera: 5 s), and
        # a node starved by other runs on the machine acknowledges goals late (one took
        # over the default 10 s in a full suite beside two pick-all runs on 2 cores)
        cfg = tmp_path / "ros2.yaml"
        cfg.write_text("observe_timeout_s: 60\nserver_timeout_s: 60\n")
        ros, ros_log = _run(tmp_path, "ros", robot_kind="ros2", workspace=ws, ros_config=cfg)
    finally:
        node.stop()
    assert direct["successes"] == OBJECTS and direct["cleared"], direct
    # the same result: every object picked. Attempt
    # by attempt it may differ: the node's camera and physics run on while the loop thinks,
    # so its frames carry other noise draws and the objects have settled longer
    # (without the twin's truth the ROS run cannot know the table is clear: a leftover
    # fragment the segmenter still sees may end it with "no grasp" instead)
    why = {
        "stopped": ros["stopped"],
        "attempts": [(a["object_id"], a["reason"]) for a in ros["per_attempt"]],
        "nudges": ros["nudges"],
    }
    assert ros["successes"] == OBJECTS, why
    assert ros["cleared"] or ros["stopped"].startswith(("no grasp", "plan failed")), why
    assert ros["robot"] == "ros2" and ros_log.metadata["run"]["robot"] == "ros2"
    assert ros_log.metadata["run"]["twin"] is None  # nothing but the robot's sensors
    # the same log structure: topics (but the renderer's masks, which only the twin has),
    # and per attempt the same kinds of records
    # (the further head views, and a nudge that logs them, come only where a run got stuck
    # on a leftover fragment: the ROS run, without the twin's truth, may)
    views = {t for t in set(ros_log.topics) | set(direct_log.topics) if "/views/" in t}
    seg = {"/head_camera/seg/image_raw"}
    assert set(ros_log.topics) - views == set(direct_log.topics) - seg - views
    # (a seal that slips in one run and not the other adds an attempt: compare the
    # successful attempts, which both runs have one per object; a nudge is no attempt)
    won = [
        [a for a in log.attempts if a.success and not is_nudge(a.details)]
        for log in (ros_log, direct_log)
    ]
    assert len(won[0]) == len(won[1]) == OBJECTS
    for a, b in zip(*won, strict=True):
        assert a.planned is not None and b.planned is not None
        assert a.observation.depth.shape == b.observation.depth.shape
