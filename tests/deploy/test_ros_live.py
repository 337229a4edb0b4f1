"""Ros2Fetch against a live ROS 2 graph: the twin served by ``deploy twin-node`` in a
subprocess (loopback discovery, a domain of its own), the adapter in this process.

One node serves the module (its first camera frame compiles the renderer: tens of seconds
on a CPU); faults are switched on through its parameters, and the test that kills it runs
last. The pure parts (the adapter's TF buffer, the node's goal checks) are tested first,
without ROS.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from deploy.types import JointTrajectory

ROOT = Path(__file__).resolve().parents[2]
#: a domain per test run, so that two runs on one machine do not meet
DOMAIN = str(1 + os.getpid() % 100)
READY_TIMEOUT_S = 300.0  #: scene + first render; about 30 s on 2 busy cores


def _ros_env() -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=DOMAIN, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    # let the child's ROS bootstrapper set its own library path (an inherited mark without
    # it breaks rclpy)
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


class TwinNodeProcess:
    """``deploy twin-node --json`` in a subprocess; :attr:`info` is its ready object."""

    def __init__(self, *args: str) -> None:
        self.frames = Path(tempfile.mkdtemp(prefix="twin-frames-"))
        self.log = tempfile.NamedTemporaryFile(prefix="twin-node-", suffix=".log", delete=False)
        cmd = [sys.executable, "-m", "deploy.cli", "twin-node", "--json"]
        cmd += ["--record-frames", str(self.frames), *args]
        self.proc = subprocess.Popen(
            cmd, cwd=ROOT, env=_ros_env(), stdout=subprocess.PIPE, stderr=self.log, text=True
        )
        self.info = self._wait_ready()

    def _wait_ready(self) -> dict:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                pytest.fail(f"twin node exited with {self.proc.returncode}:\n{self.stderr()}")
            ready, _, _ = select.select([self.proc.stdout], [], [], 1.0)
            if ready:
                line = self.proc.stdout.readline()
                if line.strip():
                    return json.loads(line)
        self.stop()
        pytest.fail(f"twin node not ready within {READY_TIMEOUT_S} s:\n{self.stderr()}")

    def stderr(self) -> str:
        return Path(self.log.name).read_text()[-4000:]

    def frame(self, stamp_ns: int) -> dict:
        """The twin's own record of the frame published with ``stamp_ns``."""
        with np.load(self.frames / f"frame_{stamp_ns}.npz") as f:
            return {k: f[k] for k in f.files}

    def kill(self) -> None:
        self.proc.kill()
        # SIGKILL is at once, but the reaping waited over 10 s on a machine running four
        # other simulations (a process in uninterruptible I/O dies when it leaves it)
        self.proc.wait(60)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)


@pytest.fixture(scope="module")
def node():
    n = TwinNodeProcess("--scene", "2", "--num-objects", "3", "--camera-hz", "5")
    yield n
    n.stop()


@pytest.fixture(scope="module")
def ros_env():
    with pytest.MonkeyPatch.context() as mp:
        for k, v in _ros_env().items():
            if os.environ.get(k) != v:
                mp.setenv(k, v)
        yield


@pytest.fixture(scope="module")
def robot(node, ros_env):
    from deploy.robot.workspace import Workspace
    from deploy.ros.ros2_fetch import Ros2Fetch, load_ros2_config

    cfg = replace(load_ros2_config(), result_margin_s=4.0, server_timeout_s=5.0)
    r = Ros2Fetch(cfg, workspace=Workspace.from_dict(node.info["workspace"]))
    r.joint_positions()  # discovery done: the node's joint states arrive
    # once in a few runs on 2 busy cores the first frame pair took longer than the 5 s
    # observe timeout: warm up with a patient one, the tests then use the default
    r.cfg = replace(cfg, observe_timeout_s=30.0)
    r.observe()
    r.cfg = cfg
    yield r
    r.close()


def _move(robot, joint: str, delta: float, duration: float = 1.5) -> JointTrajectory:
    """A smooth (cosine) move of one joint by ``delta`` from the current state."""
    q0 = robot.joint_positions()
    k = robot.joint_names.index(joint)
    t = np.linspace(0.0, duration, 31)
    s = (1 - np.cos(np.pi * t / duration)) / 2
    w = np.pi / duration
    q = np.tile(q0, (len(t), 1))
    v, a = np.zeros_like(q), np.zeros_like(q)
    q[:, k] += delta * s
    v[:, k] = delta * w / 2 * np.sin(w * t)
    a[:, k] = delta * w**2 / 2 * np.cos(w * t)
    return JointTrajectory(list(robot.joint_names), t, q, v, a)


def _at_rest(robot, tol: float = 1e-3, timeout: float = 5.0) -> np.ndarray:
    """The joints once two readings 0.2 s apart agree within ``tol`` rad (the arm
    settling after the previous test's motion, slower on a loaded machine)."""
    q = robot.joint_positions()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        time.sleep(0.2)
        q2 = robot.joint_positions()
        if np.abs(q2 - q).max() < tol:
            return q2
        q = q2
    return q


def _send_unchecked(robot, client, traj: JointTrajectory):
    """Send a goal without the adapter's own limit check, so the server's is exercised."""
    return robot._send(client, traj)


def _set_parameter(name: str, value) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    helper = rclpy.create_node("test_parameter_client")
    try:
        client = AsyncParameterClient(helper, "/fetch_twin")
        assert client.wait_for_services(timeout_sec=10.0), "twin node parameter services"
        future = client.set_parameters([Parameter(name, value=value)])
        ex = SingleThreadedExecutor()
        ex.add_node(helper)
        ex.spin_until_future_complete(future, timeout_sec=10.0)
        assert future.done() and all(r.successful for r in future.result().results)
        ex.shutdown()
    finally:
        helper.destroy_node()


# --------------------------------------------------------------------- pure parts (no ROS)


def _pose(yaw: float, xyz) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    m[:3, 3] = xyz
    return m


def _tf_msg(parent: str, child: str, pose: np.ndarray, stamp_ns: int):
    from deploy.ros import messages as rm

    return rm.TFMessage(transforms=[rm.to_transform_stamped(pose, child, parent, stamp_ns)])


def test_tf_buffer_composes_static_and_interpolated_dynamic_transforms():
    from deploy.ros.ros2_fetch import TfBuffer

    tf = TfBuffer()
    base = _pose(0.3, [-0.58, 0.0, -0.72])
    tf.add(_tf_msg("table", "base_link", base, 0), static=True)
    cam0, cam1 = _pose(0.0, [0.1, 0.0, 1.2]), _pose(0.4, [0.3, 0.2, 1.0])
    tf.add(_tf_msg("base_link", "cam", cam1, 2_000), static=False)
    tf.add(_tf_msg("base_link", "cam", cam0, 1_000), static=False)  # out of order
    np.testing.assert_allclose(tf.lookup("table", "cam", 1_000), base @ cam0, atol=1e-9)
    np.testing.assert_allclose(tf.lookup("base_link", "cam", None), cam1, atol=1e-9)
    mid = tf.lookup("base_link", "cam", 1_500)
    np.testing.assert_allclose(mid, _pose(0.2, [0.2, 0.1, 1.1]), atol=1e-9)  # halfway
    np.testing.assert_allclose(
        tf.lookup("cam", "table", 2_000), np.linalg.inv(base @ cam1), atol=1e-9
    )
    with pytest.raises(LookupError, match="not at 3000 ns"):
        tf.lookup("table", "cam", 3_000)  # beyond the newest: not extrapolated
    with pytest.raises(LookupError, match="no TF path from table to map"):
        tf.lookup("table", "map", None)


def test_tf_buffer_forgets_old_samples():
    from deploy.ros.ros2_fetch import TfBuffer

    tf = TfBuffer(cache_s=1.0)
    for k in range(5):
        tf.add(_tf_msg("a", "b", _pose(0.0, [k, 0, 0]), k * 500_000_000), static=False)
    with pytest.raises(LookupError):
        tf.lookup("a", "b", 0)
    assert tf.lookup("a", "b", 1_500_000_000)[0, 3] == pytest.approx(3.0)


def _goal(names, times, positions, velocities=None):
    from deploy.ros import messages as rm

    t = np.asarray(times, float)
    q = np.asarray(positions, float)
    v = np.zeros_like(q) if velocities is None else np.asarray(velocities, float)
    msg = rm.to_ros_joint_trajectory(JointTrajectory(list(names), t, q, v, np.zeros_like(q)))
    if velocities is None:
        for p in msg.points:
            p.velocities = np.zeros(0)
            p.accelerations = np.zeros(0)
    return msg


def test_goal_trajectory_reorders_joints_and_fills_velocities():
    from deploy.ros.twin_node import INVALID_GOAL, INVALID_JOINTS, SUCCESSFUL, goal_trajectory

    msg = _goal(["b", "a"], [0.0, 1.0, 2.0], [[0.0, 1.0], [1.0, 1.5], [2.0, 2.0]])
    traj, code, why = goal_trajectory(msg, ["a", "b"])
    assert code == SUCCESSFUL and why == ""
    assert traj.joint_names == ["a", "b"]
    np.testing.assert_allclose(traj.positions[:, 0], [1.0, 1.5, 2.0])  # a's column
    np.testing.assert_allclose(traj.velocities[:, 1], [1.0, 1.0, 1.0])  # b at 1 rad/s
    given = _goal(["a", "b"], [0.0, 1.0], [[0, 0], [1, 1]], velocities=[[0, 0], [0.5, 0.5]])
    np.testing.assert_allclose(goal_trajectory(given, ["a", "b"])[0].velocities[1], 0.5)
    _, code, why = goal_trajectory(msg, ["a", "c"])
    assert code == INVALID_JOINTS and "['b', 'a']" in why and "['a', 'c']" in why
    empty = _goal(["a", "b"], [0.0], [[0.0, 0.0]])
    empty.points = []
    assert goal_trajectory(empty, ["a", "b"])[1] == INVALID_GOAL


def test_goal_tolerances_and_violations():
    from deploy.ros.twin_node import goal_tolerances, sibling_topic, tolerance_violation

    def JT(name: str, position: float):  # control_msgs/JointTolerance's fields read
        return SimpleNamespace(name=name, position=position, velocity=0.0, acceleration=0.0)

    given = [JT("b", 0.1), JT("c", -1.0)]
    tol, why = goal_tolerances(given, ["a", "b", "c"], 0.02)
    assert why == "" and tol[0] == 0.02 and tol[1] == 0.1 and np.isinf(tol[2])
    assert np.isinf(goal_tolerances([], ["a"], 0.0)[0]).all()  # 0: not checked by default
    assert "'z'" in goal_tolerances([JT("z", 1.0)], ["a"], 0.02)[1]
    goal = np.zeros(3)
    assert tolerance_violation(["a", "b", "c"], [0.01, 0.09, 5.0], goal, tol) == ""
    why = tolerance_violation(["a", "b", "c"], [0.05, 0.09, 0.0], goal, tol)
    assert why == "a ended 0.0500 from its goal (tolerance 0.0200)"
    assert sibling_topic("/head_camera/depth_registered/image_raw", "camera_info") == (
        "/head_camera/depth_registered/camera_info"
    )


# --------------------------------------------------------------------- sensing


@pytest.mark.ros
def test_observe_matches_the_twins_frame(node, robot):
    from deploy.ros.ros2_fetch import RosTimeoutError

    try:
        obs = robot.observe()
    except RosTimeoutError as e:  # say what the node was doing
        info = robot._node.get_publishers_info_by_topic(robot.cfg.rgb_topic)
        info += robot._node.get_subscriptions_info_by_topic(robot.cfg.rgb_topic)
        qos = [f"{i.node_name}: {i.qos_profile.reliability}" for i in info]
        pytest.fail(f"{e}\nreceived {robot._received}, endpoints {qos}\n{node.stderr()}")
    own = node.frame(obs.stamp_ns)  # the frame the twin rendered and published
    assert obs.depth_encoding == "16UC1" and str(own["depth_encoding"]) == "16UC1"
    assert obs.depth.dtype == np.float32 and obs.depth.shape == (480, 640)
    # whole millimetres on the wire: the twin's (Carmine) depth comes back exactly, in m
    np.testing.assert_allclose(obs.depth, own["depth"], atol=1e-6)
    assert 0.3 < np.median(obs.depth[obs.depth > 0]) < 3.0
    np.testing.assert_array_equal(obs.rgb, own["rgb"])
    np.testing.assert_allclose(obs.K, own["K"], atol=1e-9)
    base = np.array(node.info["base_pose"])
    np.testing.assert_allclose(obs.cam_to_world, base @ own["cam_to_base"], atol=1e-6)
    # independently of the twin's record: the depth, K and pose put the table top at z = 0
    v, u = np.nonzero(obs.depth > 0)
    d = obs.depth[v, u]
    rays = np.linalg.inv(obs.K) @ np.stack([u, v, np.ones_like(u)]).astype(float)
    pts = (obs.cam_to_world[:3, :3] @ (rays * d) + obs.cam_to_world[:3, 3:4]).T
    half = node.info["workspace"]["table_half"]
    on_table = pts[(np.abs(pts[:, 0]) < half - 0.05) & (np.abs(pts[:, 1]) < half - 0.05)]
    assert len(on_table) > 0.2 * len(pts)
    assert abs(np.percentile(on_table[:, 2], 20)) < 0.01  # the table top, within 1 cm


@pytest.mark.ros
def test_camera_that_stops_is_a_timeout_not_a_hang(node, robot):
    from deploy.ros.ros2_fetch import RosTimeoutError

    _set_parameter("fault_camera_paused", True)
    cfg, robot.cfg = robot.cfg, replace(robot.cfg, observe_timeout_s=1.5)
    try:
        time.sleep(3.0)  # frames already rendering or in flight (a frame takes ~1 s busy)
        t0 = time.monotonic()
        with pytest.raises(RosTimeoutError, match="no fresh synchronised frames"):
            robot.observe()
        assert time.monotonic() - t0 < 5.0
    finally:
        robot.cfg = cfg
        _set_parameter("fault_camera_paused", False)
    robot.cfg = replace(cfg, observe_timeout_s=30.0)  # a busy CPU renders slowly
    try:
        assert robot.observe().depth.shape == (480, 640)  # back once the camera is
    finally:
        robot.cfg = cfg


# --------------------------------------------------------------------- motion


@pytest.mark.ros
def test_execute_a_short_trajectory(robot):
    traj = _move(robot, "shoulder_pan_joint", 0.15)
    res = robot.execute(traj)
    assert res.completed, res.reason
    q = robot.joint_positions()
    np.testing.assert_allclose(q, traj.positions[-1], atol=0.02)
    ex = res.executed
    assert ex.joint_names == traj.joint_names and len(ex) > 10
    assert np.all(np.diff(ex.times) > 0)
    assert 1.0 < ex.duration < 3.0  # sim time of the measured joint states
    k = robot.joint_names.index("shoulder_pan_joint")
    assert ex.positions[0, k] < traj.positions[0, k] + 0.03  # started where it was
    assert abs(ex.positions[-1, k] - traj.positions[-1, k]) < 0.02


@pytest.mark.ros
def test_invalid_trajectories_are_refused(robot):
    before = _at_rest(robot)
    far = _move(robot, "elbow_flex_joint", 0.1)
    far.positions[:, robot.joint_names.index("elbow_flex_joint")] += 0.3  # not from here
    res = robot.execute(far)
    assert not res.completed and "refused" in res.reason and len(res.executed) == 0
    # the server refuses what the adapter would: a limit broken, from the current state
    beyond = _move(robot, "shoulder_pan_joint", 2.0 - robot.joint_positions()[1], 6.0)
    res = _send_unchecked(robot, robot._arm, beyond)
    assert not res.completed
    assert "aborted: invalid goal" in res.reason and "shoulder_pan_joint" in res.reason
    wrong = _move(robot, "shoulder_pan_joint", 0.05)
    wrong.joint_names = ["head_pan_joint", *wrong.joint_names[1:]]
    res = _send_unchecked(robot, robot._arm, wrong)
    assert not res.completed and "invalid joints" in res.reason
    np.testing.assert_allclose(robot.joint_positions(), before, atol=0.005)  # nothing moved


@pytest.mark.ros
def test_goal_tolerances_are_checked_when_the_goal_gives_them(robot):
    import rclpy
    from control_msgs.action import FollowJointTrajectory
    from control_msgs.msg import JointTolerance
    from rclpy.action import ActionClient
    from rclpy.executors import SingleThreadedExecutor

    from deploy.ros import messages as rm

    # its own node and executor: destroying a client on the adapter's node while the adapter
    # spins it kills the adapter's executor thread (rcl: "action client pointer is invalid")
    helper = rclpy.create_node("test_tolerance_client")
    client = ActionClient(helper, FollowJointTrajectory, robot.cfg.arm_action)
    executor = SingleThreadedExecutor()
    executor.add_node(helper)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        assert client.wait_for_server(timeout_sec=5.0)

        def run(tolerance: float) -> tuple[int, str]:
            goal = FollowJointTrajectory.Goal()
            traj = _move(robot, "wrist_flex_joint", 0.1, duration=1.0)
            robot._to_rclpy(rm.to_ros_joint_trajectory(traj), goal.trajectory)
            for name in robot.joint_names:
                goal.goal_tolerance.append(JointTolerance(name=name, position=tolerance))
            goal.goal_time_tolerance.nanosec = 1_000_000  # 1 ms to get there
            done = threading.Event()
            sent = client.send_goal_async(goal)
            sent.add_done_callback(lambda _f: done.set())
            assert done.wait(5.0) and sent.result().accepted
            done.clear()
            res = sent.result().get_result_async()
            res.add_done_callback(lambda _f: done.set())
            assert done.wait(15.0), "no result"
            return res.result().result.error_code, res.result().result.error_string

        code, why = run(1e-6)  # no drive settles to a micro-radian in 1 ms
        assert code == FollowJointTrajectory.Result.GOAL_TOLERANCE_VIOLATED
        assert "from its goal (tolerance 0.0000)" in why
        # the aborted goal's arm still settles: plan the next one from where it came to
        # rest (on a loaded machine the joint state read at once could lag past the start
        # tolerance and the goal was refused)
        last = robot.joint_positions()
        for _ in range(100):
            time.sleep(0.05)
            now = robot.joint_positions()
            if np.abs(now - last).max() < 1e-4:
                break
            last = now
        assert run(0.05) == (FollowJointTrajectory.Result.SUCCESSFUL, "")
    finally:
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=2.0)
        client.destroy()
        helper.destroy_node()


@pytest.mark.ros
def test_a_dead_executor_thread_is_named_not_a_goal_timeout(node, ros_env):
    from deploy.robot.workspace import Workspace
    from deploy.ros.ros2_fetch import Ros2Fetch, RosAdapterStoppedError, load_ros2_config

    cfg = replace(load_ros2_config(), node_name="test_second_adapter", server_timeout_s=5.0)
    second = Ros2Fetch(cfg, workspace=Workspace.from_dict(node.info["workspace"]))
    try:
        q = second.joint_positions()
        traj = _move(second, "shoulder_pan_joint", 0.05)
        second._executor.shutdown(timeout_sec=2.0)  # what an exception in rclpy's spin does
        second._spin.join(timeout=5.0)
        t0 = time.monotonic()
        with pytest.raises(RosAdapterStoppedError, match="executor thread .* has stopped"):
            second._send(second._arm, traj)
        assert time.monotonic() - t0 < 2.0  # at once, not after the goal timeout
        with pytest.raises(RosAdapterStoppedError):
            second.joint_positions()
        assert q.shape == (len(second.joint_names),)
    finally:
        second.close()


@pytest.mark.ros
def test_head_controller_follows_and_the_camera_moves_with_it(robot):
    from deploy.ros import messages as rm
    from deploy.ros.ros2_fetch import from_ros_message

    with robot._lock:
        pan0, tilt0 = robot._joints.positions(["head_pan_joint", "head_tilt_joint"])
    before = robot.tf()[robot.cfg.camera_frame]
    t = np.linspace(0.0, 1.0, 21)
    s = (1 - np.cos(np.pi * t)) / 2
    q = np.stack([pan0 + 0.2 * s, np.full_like(t, tilt0)], 1)
    v = np.stack([0.1 * np.pi * np.sin(np.pi * t), np.zeros_like(t)], 1)
    a = np.stack([0.1 * np.pi**2 * np.cos(np.pi * t), np.zeros_like(t)], 1)
    head = JointTrajectory(["head_pan_joint", "head_tilt_joint"], t, q, v, a)
    res = _send_unchecked(robot, robot._head, head)
    assert res.completed, res.reason
    # the joint state read at once may lag the head on a loaded machine (0.145 of 0.2 rad
    # once): it must get there within a few of the node's state messages
    for _ in range(50):
        with robot._lock:
            pan = robot._joints.positions(["head_pan_joint"])[0]
        if abs(pan - (pan0 + 0.2)) < 0.02:
            break
        time.sleep(0.1)
    assert abs(pan - (pan0 + 0.2)) < 0.02
    time.sleep(0.3)
    after = rm.from_transform_stamped(
        from_ros_message(robot._lookup_camera(None), "geometry_msgs/msg/TransformStamped")
    )[0]
    after = robot.workspace.base_pose @ after
    turn = np.degrees(
        np.arccos(np.clip((np.trace(before[:3, :3].T @ after[:3, :3]) - 1) / 2, -1, 1))
    )
    assert 8.0 < turn < 15.0  # 0.2 rad = 11.5 deg of pan, seen on /tf


@pytest.mark.ros
def test_vacuum_on_and_off(robot):
    since = robot.now()
    robot.set_vacuum(True)
    time.sleep(0.5)
    assert robot.vacuum_sealed() is False  # the cup is in the air: nothing to seal on
    robot.set_vacuum(False)
    events = robot.vacuum_events(since)
    assert [e.on for e in events][:2] == [True, False]
    assert not any(e.sealed for e in events)


# --------------------------------------------------------------------- faults


@pytest.mark.ros
def test_aborting_controller_gives_a_reason(robot):
    _set_parameter("fault_abort_after_s", 0.3)
    try:
        t0 = time.monotonic()
        res = robot.execute(_move(robot, "shoulder_pan_joint", -0.1))
        assert time.monotonic() - t0 < 10.0
    finally:
        _set_parameter("fault_abort_after_s", -1.0)
    assert not res.completed
    assert "controller aborted" in res.reason and "injected fault" in res.reason
    assert len(res.executed) > 0  # it had started moving


@pytest.mark.ros
@pytest.mark.slow
def test_vacuum_seals_on_an_object_and_lets_go(node, robot):
    """A pick's first half over ROS: plan onto the top of an object the camera sees, press
    the cup on it with the vacuum on: the seal is sensed, holds through the lift, and is
    gone once the vacuum is off."""
    from deploy.planning.planner import make_planner
    from deploy.robot.workspace import Workspace
    from sim.suction.cup import load_cup

    if node.proc.poll() is not None:
        pytest.skip("the twin node was stopped by an earlier test")
    ws = Workspace.from_dict(node.info["workspace"])
    planner = make_planner(ws, load_cup())
    obs = robot.observe()
    v, u = np.nonzero(obs.depth > 0)
    rays = np.linalg.inv(obs.K) @ np.stack([u, v, np.ones_like(u)]).astype(float)
    pts = (obs.cam_to_world[:3, :3] @ (rays * obs.depth[v, u]) + obs.cam_to_world[:3, 3:4]).T
    plan = None
    for o in node.info["objects"].values():
        xy = np.array(o["position"][:2])
        top = pts[np.linalg.norm(pts[:, :2] - xy, axis=1) < 0.01]
        if len(top) < 20 or np.median(top[:, 2]) < 0.01 or np.std(top[:, 2]) > 0.003:
            continue  # not seen, or not a flat top
        contact = np.array([*xy, np.median(top[:, 2])])
        for yaw in np.linspace(0.0, np.pi, 7):  # the cup's roll about the approach
            down, major = np.array([0.0, 0.0, -1.0]), np.array([np.cos(yaw), np.sin(yaw), 0.0])
            rot = np.stack([down, major, np.cross(down, major)], axis=1)
            plan = planner.plan_pick(
                robot.joint_positions(), np.array(ws.home), contact, rot, None, None, ws.drop_xyz
            )
            if hasattr(plan, "segments"):
                break
        if hasattr(plan, "segments"):
            break
    assert plan is not None and hasattr(plan, "segments"), f"no pick planned: {plan}"
    res = robot.execute(plan.segments["transit"])
    assert res.completed, res.reason
    robot.set_vacuum(True)  # as the pick loop does: on before the cup touches
    res = robot.execute(plan.segments["approach"])
    assert res.completed, res.reason
    deadline = time.monotonic() + 3.0
    while not robot.vacuum_sealed() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert robot.vacuum_sealed(), "no seal with the cup pressed on the object's top"
    for name in ("retreat", "lift"):
        res = robot.execute(plan.segments[name])
        assert res.completed, (name, res.reason)
    time.sleep(0.3)
    assert robot.vacuum_sealed()  # the object hangs on the cup
    robot.set_vacuum(False)
    deadline = time.monotonic() + 2.0
    while robot.vacuum_sealed() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not robot.vacuum_sealed()


@pytest.mark.ros
def test_node_killed_mid_trajectory_is_an_error_not_a_hang(node, robot):
    from deploy.ros.ros2_fetch import RosTimeoutError

    traj = _move(robot, "shoulder_pan_joint", 0.1, duration=2.0)
    out: dict = {}
    worker = threading.Thread(target=lambda: out.setdefault("res", robot.execute(traj)))
    worker.start()
    # kill it once the arm is moving (a busy CPU may take a while to start the goal)
    pan = robot.joint_names.index("shoulder_pan_joint")
    q0, deadline = robot.joint_positions()[pan], time.monotonic() + 20.0
    while abs(robot.joint_positions()[pan] - q0) < 0.005 and time.monotonic() < deadline:
        time.sleep(0.05)
    node.kill()
    worker.join(traj.duration + robot.cfg.result_margin_s + 10.0)
    assert not worker.is_alive(), "execute hung after the node died"
    res = out["res"]
    assert not res.completed and "the robot stopped answering" in res.reason
    assert len(res.executed) > 0  # what it did before it died
    robot.cfg = replace(robot.cfg, observe_timeout_s=1.0)
    with pytest.raises(RosTimeoutError):
        robot.observe()
