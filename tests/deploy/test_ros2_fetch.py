"""Ros2Fetch without ROS: config, the rclpy-missing error and the pure adapters."""

from __future__ import annotations

import array
import os
import sys

import numpy as np
import pytest
from rosbags.interfaces import Nodetype

from deploy.robot.fetch_model import FETCH
from deploy.ros import messages as rm
from deploy.ros.ros2_fetch import (
    DEFAULT_CONFIG,
    RCLPY_MISSING,
    JointStateCache,
    Ros2Config,
    Ros2Fetch,
    RosConfigError,
    RosTimeoutError,
    RosUnavailableError,
    fill_message,
    from_ros_message,
    interpret_result,
    load_ros2_config,
    match_frames,
    observation_from_ros,
    to_plain,
    trajectory_from_samples,
)
from deploy.types import ExecResult, JointTrajectory
from sim.errors import SimError

# --------------------------------------------------------------------- rclpy-like messages

_TYPECODES = {
    "float64": "d",
    "float32": "f",
    "int8": "b",
    "uint8": "B",
    "int16": "h",
    "uint16": "H",
    "int32": "i",
    "uint32": "I",
    "int64": "q",
    "uint64": "Q",
}


def rclpy_like(typename: str):
    """A message class shaped like rclpy's: numeric sequences as array.array, fixed arrays as
    numpy, nested messages pre-built, everything else lists; no rosbags class involved."""
    msgdef = rm.TYPESTORE.get_msgdef(typename)

    class Msg:
        def __init__(self):
            for name, (kind, detail) in msgdef.fields:
                if kind == Nodetype.BASE:
                    base = detail[0]
                    value = "" if base == "string" else False if base == "bool" else 0
                elif kind == Nodetype.NAME:
                    value = rclpy_like(detail)()
                else:
                    (sub_kind, sub), count = detail
                    numeric = sub_kind == Nodetype.BASE and sub[0] in _TYPECODES
                    if kind == Nodetype.ARRAY and numeric:
                        value = np.zeros(count, dtype=sub[0])
                    elif numeric:
                        value = array.array(_TYPECODES[sub[0]])
                    else:
                        value = []
                setattr(self, name, value)

    Msg.__name__ = typename.rsplit("/", 1)[1]
    return Msg


def new_rclpy_like(typename: str):
    return rclpy_like(typename)()


def through_rclpy(msg):
    """rosbags msg -> rclpy-like msg -> rosbags msg."""
    target = fill_message(new_rclpy_like(msg.__msgtype__), msg, new_rclpy_like)
    return target, from_ros_message(target, msg.__msgtype__)


# --------------------------------------------------------------------- config


def test_config_defaults_match_shipped_yaml():
    cfg = load_ros2_config()
    assert cfg == Ros2Config()
    assert cfg.depth_topic == "/head_camera/depth_registered/image_raw"
    assert cfg.arm_action == "/arm_with_torso_controller/follow_joint_trajectory"
    assert cfg.camera_frame == "head_camera_rgb_optical_frame"
    assert DEFAULT_CONFIG.is_file()


def test_config_overrides(tmp_path):
    p = tmp_path / "robot.yaml"
    p.write_text("vacuum_command_topic: /suction/cmd\nobserve_timeout_s: 2\n")
    cfg = load_ros2_config(p)
    assert cfg.vacuum_command_topic == "/suction/cmd"
    assert cfg.observe_timeout_s == 2.0
    # untouched keys keep the defaults
    assert cfg.vacuum_state_topic == "/vacuum/state"


@pytest.mark.parametrize(
    "text,match",
    [
        ("rgb_topc: /x\n", "unknown keys"),
        ("observe_timeout_s: soon\n", "number"),
        ("arm_joints: [a_new_joint]\n", "in the robot description"),
        ("joint_limits: {wrist_flex_joint: {velocity: 1}}\n", "remove them here"),
        ("- a\n- b\n", "mapping"),
        ("rgb_topic: [unclosed\n", "not valid YAML"),
    ],
)
def test_config_errors(tmp_path, text, match):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(RosConfigError, match=match):
        load_ros2_config(p)


def test_config_missing_file(tmp_path):
    with pytest.raises(RosConfigError, match="does not exist"):
        load_ros2_config(tmp_path / "nope.yaml")


# --------------------------------------------------------------------- no rclpy


def test_constructing_without_rclpy_raises(monkeypatch):
    monkeypatch.setitem(sys.modules, "rclpy", None)  # import rclpy -> ImportError
    with pytest.raises(RosUnavailableError) as e:
        Ros2Fetch()
    assert str(e.value) == RCLPY_MISSING
    assert "rclpy not found: run scripts/setup_ros.sh" in str(e.value)
    assert issubclass(RosUnavailableError, SimError)


@pytest.mark.ros
def test_constructs_and_closes_with_rclpy(monkeypatch):
    # loopback discovery, a domain of its own: nothing answers, only building is tested
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(1 + (os.getpid() + 50) % 100))
    with Ros2Fetch() as robot:
        assert robot.joint_names == list(FETCH.arm_joints)
        assert robot._spin.is_alive()
    assert not robot._spin.is_alive()  # close() stopped the executor thread


# --------------------------------------------------------------------- adapters


def test_adapters_round_trip_image_through_rclpy_shapes():
    rgb = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    msg = rm.to_rgb_image(rgb, 1_500_000_000_000, "head_camera_rgb_optical_frame")
    target, back = through_rclpy(msg)
    assert isinstance(target.data, array.array) and target.data.typecode == "B"
    assert (target.header.stamp.sec, target.header.frame_id) == (
        1500,
        "head_camera_rgb_optical_frame",
    )
    assert rm.serialize(back) == rm.serialize(msg)
    assert np.array_equal(rm.from_rgb_image(back), rgb)


@pytest.mark.parametrize(
    "msg",
    [
        rm.to_camera_info(np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]), 640, 480, 3, "c"),
        rm.to_joint_state(["a", "b"], [0.5, -0.25], 9, velocities=[1.0, 2.0]),
        rm.to_point_cloud2(np.ones((4, 3), np.float32), np.full((4, 3), 7, np.uint8), 2),
        rm.to_tf_message({"base_link": np.eye(4)}, 4, "world"),
        rm.to_bool(True),
        rm.to_float32_array(np.array([0.5, 0.25], np.float32)),
        rm.to_pose_array(np.zeros((2, 3)), np.stack([np.eye(3)] * 2), 1),
    ],
    ids=lambda m: m.__msgtype__,
)
def test_adapters_round_trip_bytes(msg):
    target, back = through_rclpy(msg)
    assert rm.serialize(back) == rm.serialize(msg)
    # a rosbags message and a plain dict are accepted as sources too
    assert rm.serialize(from_ros_message(msg, msg.__msgtype__)) == rm.serialize(msg)
    assert rm.serialize(from_ros_message(to_plain(msg), msg.__msgtype__)) == rm.serialize(msg)


def test_trajectory_goal_through_rclpy_shapes():
    traj = JointTrajectory(
        ["torso_lift_joint", "shoulder_pan_joint"],
        np.array([0.0, 0.5, 1.25]),
        np.array([[0.1, 0.0], [0.12, 0.2], [0.15, 0.4]]),
        np.zeros((3, 2)),
        np.zeros((3, 2)),
    )
    target, back = through_rclpy(rm.to_ros_joint_trajectory(traj))
    assert len(target.points) == 3 and isinstance(target.points[1].positions, array.array)
    assert target.points[2].time_from_start.nanosec == 250_000_000
    out = rm.from_ros_joint_trajectory(back)
    assert np.array_equal(out.positions, traj.positions)
    np.testing.assert_allclose(out.times, traj.times)


def test_camera_info_fixed_arrays_stay_numpy():
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    target, _ = through_rclpy(rm.to_camera_info(K, 640, 480, 0, "c"))
    assert isinstance(target.k, np.ndarray) and target.k.dtype == np.float64
    assert target.k.reshape(3, 3).tolist() == K.tolist()
    assert isinstance(target.d, array.array) and list(target.d) == [0.0] * 5


def test_observation_from_rclpy_shaped_messages():
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    depth_mm = rng.integers(400, 3000, (6, 8)).astype("<u2")
    depth_msg = rm.to_depth_image(depth_mm / 1000.0, 0, "cam", encoding="16UC1")
    cam = np.eye(4)
    cam[:3, 3] = [0.2, 0.0, 1.1]
    msgs = [
        rm.to_rgb_image(rgb, 5_000, "cam"),
        depth_msg,
        rm.to_camera_info(np.array([[10.0, 0, 4], [0, 10, 3], [0, 0, 1]]), 8, 6, 5_000, "cam"),
        rm.to_transform_stamped(cam, "cam", "base_link", 5_000),
    ]
    rgb_t, depth_t, info_t, tf_t = (through_rclpy(m)[0] for m in msgs)
    obs = observation_from_ros(rgb_t, depth_t, info_t, tf_t, ["a", "b"], np.array([1.0, 2.0]))
    assert np.array_equal(obs.rgb, rgb)
    np.testing.assert_allclose(obs.depth, depth_mm / 1000.0, rtol=1e-6)  # mm -> m
    np.testing.assert_allclose(obs.cam_to_world, cam)
    assert obs.stamp_ns == 5_000 and obs.joint_positions.tolist() == [1.0, 2.0]


# --------------------------------------------------------------------- pure helpers


def test_joint_state_cache_merges_partial_messages():
    cache = JointStateCache()
    cache.update(rm.from_joint_state(rm.to_joint_state(["a", "b"], [1.0, 2.0], 10)))
    assert not cache.has(["a", "c"])
    with pytest.raises(RosTimeoutError, match=r"\['c'\]"):
        cache.positions(["a", "c"])
    cache.update(rm.from_joint_state(rm.to_joint_state(["c", "a"], [3.0, 1.5], 20)))
    assert cache.positions(["c", "b", "a"]).tolist() == [3.0, 2.0, 1.5]
    assert cache.stamp(["a", "b"]) == 10


def test_match_frames_picks_newest_synchronised_pair():
    rgb = [100, 200, 300]
    depth = [195, 310, 90]
    assert match_frames(rgb, depth, 15) == (2, 1)
    assert match_frames(rgb, depth, 9) == (1, 0)  # 300 has no depth within 9 ns
    assert match_frames(rgb, depth, 1) is None
    assert match_frames(rgb, [], 100) is None


def test_trajectory_from_samples_differentiates():
    t = [2_000_000_000 + k * 10_000_000 for k in range(11)]  # 100 Hz, out of order below
    q = [np.array([0.5 * k * 0.01, 1.0]) for k in range(11)]
    order = [3, 0, 1, 2, 4, 5, 6, 7, 8, 10, 9]
    traj = trajectory_from_samples(["a", "b"], [t[i] for i in order], [q[i] for i in order])
    np.testing.assert_allclose(traj.times, np.arange(11) * 0.01, atol=1e-12)
    np.testing.assert_allclose(traj.velocities[:, 0], 0.5, atol=1e-9)
    np.testing.assert_allclose(traj.velocities[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(traj.accelerations, 0.0, atol=1e-6)
    assert len(trajectory_from_samples(["a"], [], [])) == 0


class _Offline(Ros2Fetch):
    """Ros2Fetch's own ``execute`` with no ROS graph: at a fixed joint state, sending
    nothing (what reaches the controller is the live tests' business)."""

    def __init__(self, q, start_wait_s: float = 0.0):
        self.description, self.limits = FETCH, FETCH.limits()
        self.joint_names, self._q, self.sent = list(FETCH.arm_joints), q, []
        self._arm = None  # the arm controller's action client
        self.cfg = Ros2Config(start_wait_s=start_wait_s)
        self.reads = 0

    def joint_positions(self):
        self.reads += 1
        return self._q(self.reads) if callable(self._q) else self._q

    def _send(self, client, traj, until=None):
        self.sent.append(traj)
        return ExecResult(traj, True, "")


def test_ros2fetch_refuses_exactly_what_the_twin_refuses():
    """The one check: the same trajectories refused, for the same reason, by the twin's
    limits and by the ROS 2 adapter, jerk and the torso floor included."""
    from deploy.planning.limits import LimitError, check_trajectory

    q0 = np.array(FETCH.tuck)
    t = np.linspace(0.0, 2.0, 121)
    s_ = t / 2.0
    h = 10 * s_**3 - 15 * s_**4 + 6 * s_**5
    dh = (30 * s_**2 - 60 * s_**3 + 30 * s_**4) / 2.0
    ddh = (60 * s_ - 180 * s_**2 + 120 * s_**3) / 4.0
    d = np.r_[-0.05, np.full(7, 0.1)]
    good = JointTrajectory(
        list(FETCH.arm_joints), t, q0 + h[:, None] * d, dh[:, None] * d, ddh[:, None] * d
    )
    jerky = JointTrajectory(
        good.joint_names, t, good.positions, good.velocities, good.accelerations.copy()
    )
    jerky.accelerations[60, 1] += 1.0  # a 1 rad/s^2 step in one sample: ~60 rad/s^3
    low = JointTrajectory(
        good.joint_names, t, good.positions.copy(), good.velocities, good.accelerations
    )
    low.positions[:, 0] = 0.15  # above the URDF's 0, below the torso floor
    far = JointTrajectory(
        good.joint_names, t, good.positions + 0.2, good.velocities, good.accelerations
    )
    robot = _Offline(q0)
    assert robot.execute(good).completed and len(robot.sent) == 1
    for traj, why in ((jerky, "jerk"), (low, "torso_lift_joint position below"), (far, "starts")):
        with pytest.raises(LimitError, match=why) as e:
            check_trajectory(traj, FETCH.limits(), start=q0 if traj is far else traj.positions[0])
        robot._q = q0 if traj is far else traj.positions[0]
        res = robot.execute(traj)
        assert not res.completed and res.reason == str(e.value) and len(res.executed) == 0
    assert len(robot.sent) == 1  # nothing refused was sent


def test_a_trajectory_waits_for_the_arm_to_reach_its_start():
    """Joint states that reach the trajectory's first point within start_wait_s (the arm
    settling, states in flight when the last result came): sent; still off after it:
    refused, naming the gap, nothing sent."""
    q0 = np.array(FETCH.tuck)
    t = np.linspace(0.0, 1.0, 11)
    z = np.zeros((11, 8))
    traj = JointTrajectory(list(FETCH.arm_joints), t, np.tile(q0, (11, 1)), z, z)
    off = q0 + np.r_[0.0, 0.08, np.zeros(6)]  # 0.08 rad: past the 0.05 tolerance

    settling = _Offline(lambda k: off if k < 5 else q0, start_wait_s=5.0)
    res = settling.execute(traj)
    assert res.completed and len(settling.sent) == 1 and settling.reads >= 5

    stuck = _Offline(off, start_wait_s=0.05)
    res = stuck.execute(traj)
    assert not res.completed and "starts 0.0800 from the current shoulder_pan_joint" in res.reason
    assert stuck.sent == [] and stuck.reads > 1  # it read again before refusing


def test_interpret_result():
    assert interpret_result(4, 0) == (True, "")
    ok, why = interpret_result(6, -4, "elbow off path")
    assert not ok and why == "controller aborted: path tolerance violated (elbow off path)"
    assert interpret_result(5, 0) == (False, "controller canceled")
