"""The :class:`~deploy.types.Robot` protocol over a live ROS 2 graph (a real Fetch).

``rclpy`` does not come from pip: it is imported lazily when :class:`Ros2Fetch` is built,
and its absence raises :class:`RosUnavailableError`. Everything that can be pure is pure
and tested without ROS: the configuration (:func:`load_ros2_config`), the adapters that
copy rclpy messages to and from the ``rosbags`` Jazzy messages of :mod:`deploy.ros.messages`
(:func:`from_ros_message`, :func:`fill_message`), joint-state merging, colour/depth frame
matching, trajectory checks against the joint limits and the reading of action results.

Interfaces (names in ``deploy/assets/ros2_fetch.yaml``): /joint_states, the head camera's
colour, registered depth and camera info, the arm-with-torso and head
FollowJointTrajectory actions, a std_msgs/Bool vacuum command and vacuum (seal) state, and
TF from ``world_frame`` (base_link) to the camera's optical frame. World frame = base_link.
"""

from __future__ import annotations

import array
import importlib
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from rosbags.interfaces import Nodetype

from deploy.planning.limits import LimitError, check_trajectory
from deploy.robot.description import RobotDescription, load_description
from deploy.robot.workspace import Workspace, load_workspace
from deploy.ros import messages as rm
from deploy.types import (
    STOPPED,
    ExecResult,
    JointTrajectory,
    RobotObservation,
    VacuumEvent,
    empty_trajectory,
)
from sim.errors import SimError

if TYPE_CHECKING:
    from calibration.result import CameraCalibration

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "assets" / "ros2_fetch.yaml"
RCLPY_MISSING = (
    "rclpy not found: run scripts/setup_ros.sh (ROS 2 Jazzy's rclpy from PyPI into the "
    "project's venv, plus control_msgs and tf2_msgs built from their definitions)"
)


class RosUnavailableError(SimError):
    """rclpy or a ROS 2 message package is not importable here."""


class RosTimeoutError(SimError):
    """A topic, action server or transform did not answer in time."""


class RosAdapterStoppedError(SimError):
    """The adapter's executor thread has died; nothing is received any more."""


class RosConfigError(SimError):
    """The ROS 2 configuration YAML is malformed."""


# ----------------------------------------------------------------------------- config


@dataclass
class Ros2Config:
    """Names and limits of the ROS 2 interfaces (defaults: a standard Fetch; the shipped
    ``deploy/assets/ros2_fetch.yaml`` documents every key)."""

    node_name: str = "sim_suction_fetch"
    world_frame: str = "base_link"
    camera_frame: str = "head_camera_rgb_optical_frame"
    joint_states_topic: str = "/joint_states"
    rgb_topic: str = "/head_camera/rgb/image_raw"
    depth_topic: str = "/head_camera/depth_registered/image_raw"
    camera_info_topic: str = "/head_camera/rgb/camera_info"
    vacuum_command_topic: str = "/vacuum/command"
    vacuum_state_topic: str = "/vacuum/state"
    arm_action: str = "/arm_with_torso_controller/follow_joint_trajectory"
    head_action: str = "/head_controller/follow_joint_trajectory"
    head_settle_s: float = 0.3  #: s the head holds still after a move before a frame is used
    sync_tolerance_s: float = 0.05
    goal_time_tolerance_s: float = 0.5
    observe_timeout_s: float = 5.0
    server_timeout_s: float = 10.0
    result_margin_s: float = 5.0
    tf_timeout_s: float = 1.0
    vacuum_state_timeout_s: float = 2.0
    #: wall s a trajectory waits for the joint state to come within the start tolerance of
    #: its first point before it is refused: the arm settling after the goal before, and
    #: the joint states still on their way when its result arrived
    start_wait_s: float = 2.0
    #: the head camera's depth noise model (sim.depth_model) the policies estimate the
    #: surface with: "carmine" for a Fetch's PrimeSense Carmine 1.09
    depth_model: str = "carmine"


def _parse_config(data: dict[str, Any], base: Ros2Config, source: str) -> Ros2Config:
    known = {f.name: f for f in fields(Ros2Config)}
    unknown = sorted(set(data) - set(known))
    moved = sorted(set(unknown) & {"arm_joints", "head_joints", "joint_limits", "start_tolerance"})
    if moved:
        raise RosConfigError(
            f"{source}: {moved} describe the robot, not its ROS interfaces: they are in the "
            "robot description (deploy/assets/fetch_suction.yaml); remove them here"
        )
    if unknown:
        raise RosConfigError(f"{source}: unknown keys {unknown}; known keys are {sorted(known)}")
    values = asdict(base)
    for key, value in data.items():
        default = values[key]
        if isinstance(default, str):
            if not isinstance(value, str) or not value:
                raise RosConfigError(f"{source}: {key} must be a non-empty string")
            values[key] = value
        else:
            if isinstance(value, bool) or not isinstance(value, int | float) or value < 0:
                raise RosConfigError(f"{source}: {key} must be a number >= 0, got {value!r}")
            values[key] = float(value)
    return Ros2Config(**values)


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as e:
        raise RosConfigError(f"cannot read ROS 2 config {path}: {e}") from e
    except yaml.YAMLError as e:
        raise RosConfigError(f"ROS 2 config {path} is not valid YAML: {e}") from e
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise RosConfigError(f"ROS 2 config {path} must be a mapping of keys to values")
    return data


def load_ros2_config(path: str | Path | None = None) -> Ros2Config:
    """The shipped defaults (``deploy/assets/ros2_fetch.yaml``), with the keys of the YAML
    file at ``path`` put over them when given."""
    cfg = _parse_config(_read_yaml(DEFAULT_CONFIG), Ros2Config(), str(DEFAULT_CONFIG))
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise RosConfigError(f"ROS 2 config {p} does not exist: check the path")
        cfg = _parse_config(_read_yaml(p), cfg, str(p))
    return cfg


# ----------------------------------------------------------------------------- adapters

_NUMPY_BASE = {
    "bool": np.bool_,
    "byte": np.uint8,
    "char": np.uint8,
    "int8": np.int8,
    "uint8": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
}


def _get(src: Any, name: str) -> Any:
    return src[name] if isinstance(src, dict) else getattr(src, name)


def _scalar(value: Any, base: str) -> Any:
    if base == "string":
        return str(value)
    if isinstance(value, bytes | bytearray):  # rclpy gives byte/octet fields as bytes
        value = value[0] if value else 0
    if base == "bool":
        return bool(value)
    if base.startswith("float"):
        return float(value)
    return int(value)


def _array(value: Any, base: str) -> Any:
    if base == "string":
        return [str(v) for v in value]
    dtype = _NUMPY_BASE[base]
    if isinstance(value, bytes | bytearray | memoryview):
        return np.frombuffer(bytes(value), dtype=np.uint8).astype(dtype)
    if isinstance(value, array.array):
        return np.frombuffer(value, dtype=value.typecode).astype(dtype)
    if len(value) and isinstance(value[0], bytes | bytearray):
        return np.array([v[0] for v in value], dtype=dtype)
    return np.array(value, dtype=dtype)


def from_ros_message(src: Any, typename: str) -> Any:
    """A ``rosbags`` Jazzy message of ``typename`` with the field values of ``src``: an rclpy
    message (array.array / numpy / list fields), another rosbags message, or a dict."""
    msgdef = rm.TYPESTORE.get_msgdef(typename)
    kwargs = {}
    for name, (kind, detail) in msgdef.fields:
        value = _get(src, name)
        if kind == Nodetype.BASE:
            kwargs[name] = _scalar(value, detail[0])
        elif kind == Nodetype.NAME:
            kwargs[name] = from_ros_message(value, detail)
        else:
            (sub_kind, sub_detail), _count = detail
            if sub_kind == Nodetype.BASE:
                kwargs[name] = _array(value, sub_detail[0])
            elif sub_kind == Nodetype.NAME:
                kwargs[name] = [from_ros_message(v, sub_detail) for v in value]
            else:
                raise ValueError(f"{typename}.{name}: nested arrays are not supported")
    return msgdef.cls(**kwargs)


def to_plain(msg: Any) -> dict[str, Any]:
    """A rosbags message as nested dicts, lists and Python scalars (JSON-able)."""
    msgdef = rm.TYPESTORE.get_msgdef(msg.__msgtype__)
    out: dict[str, Any] = {}
    for name, (kind, detail) in msgdef.fields:
        value = getattr(msg, name)
        if kind == Nodetype.BASE:
            out[name] = _scalar(value, detail[0])
        elif kind == Nodetype.NAME:
            out[name] = to_plain(value)
        else:
            (sub_kind, sub_detail), _ = detail
            if sub_kind == Nodetype.NAME:
                out[name] = [to_plain(v) for v in value]
            elif sub_detail[0] == "string":
                out[name] = [str(v) for v in value]
            else:
                out[name] = np.asarray(value).tolist()
    return out


def fill_message(target: Any, src: Any, new_message: Callable[[str], Any]) -> Any:
    """Copy a rosbags message ``src`` into an rclpy message ``target`` (returned).

    rclpy keeps numeric sequences as ``array.array``, fixed arrays as numpy and nested
    messages as pre-built instances; each field is set in the form the target already
    holds. ``new_message(typename)`` builds an empty target-side message of a rosbags type
    name (``pkg/msg/Name``) for sequences of messages; with rclpy it is
    :func:`rclpy_message`.
    """
    msgdef = rm.TYPESTORE.get_msgdef(src.__msgtype__)
    for name, (kind, detail) in msgdef.fields:
        value = getattr(src, name)
        if kind == Nodetype.BASE:
            setattr(target, name, _scalar(value, detail[0]))
        elif kind == Nodetype.NAME:
            fill_message(getattr(target, name), value, new_message)
        else:
            (sub_kind, sub_detail), _ = detail
            if sub_kind == Nodetype.NAME:
                setattr(
                    target,
                    name,
                    [fill_message(new_message(sub_detail), v, new_message) for v in value],
                )
            elif sub_detail[0] == "string":
                setattr(target, name, [str(v) for v in value])
            else:
                current = getattr(target, name)
                a = np.asarray(value)
                if isinstance(current, array.array):
                    out = array.array(current.typecode)
                    out.frombytes(np.ascontiguousarray(a, dtype=current.typecode).tobytes())
                    setattr(target, name, out)
                elif isinstance(current, np.ndarray):
                    setattr(target, name, np.array(a, dtype=current.dtype))
                elif isinstance(current, bytes | bytearray):
                    setattr(target, name, a.astype(np.uint8).tobytes())
                else:
                    setattr(target, name, a.tolist())
    return target


# ----------------------------------------------------------------------------- pure helpers


class JointStateCache:
    """Latest position (and stamp) of every joint, merged over JointState messages that may
    each carry a subset of the joints."""

    def __init__(self) -> None:
        self._pos: dict[str, float] = {}
        self._stamp: dict[str, int] = {}

    def update(self, sample: rm.JointStateSample) -> None:
        for n, p in zip(sample.names, sample.positions, strict=True):
            self._pos[n] = float(p)
            self._stamp[n] = sample.stamp_ns

    def has(self, names: list[str]) -> bool:
        return all(n in self._pos for n in names)

    def positions(self, names: list[str]) -> np.ndarray:
        missing = [n for n in names if n not in self._pos]
        if missing:
            raise RosTimeoutError(
                f"no joint state yet for {missing}: check that /joint_states is published"
            )
        return np.array([self._pos[n] for n in names])

    def stamp(self, names: list[str]) -> int:
        """Oldest stamp among ``names`` (ns)."""
        return min(self._stamp[n] for n in names)


def match_frames(
    rgb_stamps: list[int], depth_stamps: list[int], tolerance_ns: int
) -> tuple[int, int] | None:
    """Indices of the newest colour frame with a depth frame within ``tolerance_ns`` (the
    closest such depth), or None."""
    for i in sorted(range(len(rgb_stamps)), key=lambda k: rgb_stamps[k], reverse=True):
        if not depth_stamps:
            return None
        j = min(range(len(depth_stamps)), key=lambda k: abs(depth_stamps[k] - rgb_stamps[i]))
        if abs(depth_stamps[j] - rgb_stamps[i]) <= tolerance_ns:
            return i, j
    return None


def trajectory_from_samples(
    names: list[str], stamps_ns: list[int], positions: list[np.ndarray]
) -> JointTrajectory:
    """A measured JointTrajectory from joint-state samples (times from the first sample;
    velocities and accelerations by finite differences)."""
    n = len(names)
    if not stamps_ns:
        z = np.zeros((0, n))
        return JointTrajectory(list(names), np.zeros(0), z, z.copy(), z.copy())
    order = np.argsort(np.asarray(stamps_ns), kind="stable")
    t_ns = np.asarray(stamps_ns, dtype=np.int64)[order]
    keep = np.concatenate([[True], np.diff(t_ns) > 0])  # drop repeated stamps
    t = (t_ns[keep] - t_ns[0]) / 1e9
    q = np.asarray(positions, dtype=float)[order][keep].reshape(-1, n)
    if len(t) >= 2:
        v = np.gradient(q, t, axis=0)
        a = np.gradient(v, t, axis=0)
    else:
        v, a = np.zeros_like(q), np.zeros_like(q)
    return JointTrajectory(list(names), t, q, v, a)


_GOAL_STATUS = {4: "succeeded", 5: "canceled", 6: "aborted"}
_FJT_ERRORS = {
    -1: "invalid goal",
    -2: "invalid joints",
    -3: "old header timestamp",
    -4: "path tolerance violated",
    -5: "goal tolerance violated",
}


def interpret_result(status: int, error_code: int, error_string: str = "") -> tuple[bool, str]:
    """(completed, reason) from an action GoalStatus and a FollowJointTrajectory result."""
    if status == 4 and error_code == 0:
        return True, ""
    what = _GOAL_STATUS.get(int(status), f"status {status}")
    reason = f"controller {what}"
    if error_code != 0:
        reason += f": {_FJT_ERRORS.get(int(error_code), f'error {error_code}')}"
    if error_string:
        reason += f" ({error_string})"
    return False, reason


def observation_from_ros(
    rgb: Any,
    depth: Any,
    info: Any,
    camera_tf: Any,
    joint_names: list[str],
    joint_positions: np.ndarray,
) -> RobotObservation:
    """A RobotObservation from rclpy (or rosbags) Image, Image, CameraInfo and
    TransformStamped (world -> optical frame) messages and the merged joint positions."""
    rgb_m = from_ros_message(rgb, "sensor_msgs/msg/Image")
    depth_m = from_ros_message(depth, "sensor_msgs/msg/Image")
    info_m = from_ros_message(info, "sensor_msgs/msg/CameraInfo")
    cam_to_world = rm.from_transform_stamped(
        from_ros_message(camera_tf, "geometry_msgs/msg/TransformStamped")
    )[0]
    stamp, _ = rm.from_header(rgb_m.header)
    js = rm.to_joint_state(joint_names, joint_positions, stamp)
    return rm.observation_from_msgs(rgb_m, depth_m, info_m, cam_to_world, js, joint_names)


class TfBuffer:
    """Transforms from /tf and /tf_static, composed along the frame tree (tf2_ros has no
    wheel on PyPI). Each child frame has one parent; dynamic transforms keep ``cache_s`` of
    history and are interpolated between samples (translation linearly, rotation by slerp).
    Not thread safe: the caller locks."""

    def __init__(self, cache_s: float = 10.0) -> None:
        self.cache_ns = int(cache_s * 1e9)
        self._static: dict[str, tuple[str, np.ndarray]] = {}
        self._dynamic: dict[str, tuple[str, deque]] = {}

    def add(self, msg: Any, static: bool) -> None:
        """Store the transforms of a tf2_msgs/TFMessage (rosbags or dict form)."""
        for ts in _get(msg, "transforms"):
            m, child, parent, stamp = rm.from_transform_stamped(
                from_ros_message(ts, "geometry_msgs/msg/TransformStamped")
            )
            if static:
                self._static[child] = (parent, m)
                self._dynamic.pop(child, None)
                continue
            entry = self._dynamic.get(child)
            if entry is None or entry[0] != parent:
                entry = (parent, deque())
                self._dynamic[child] = entry
            hist = entry[1]
            if hist and stamp < hist[-1][0]:  # out of order: keep the history sorted
                items = sorted([*hist, (stamp, m)], key=lambda x: x[0])
                hist.clear()
                hist.extend(items)
            else:
                hist.append((stamp, m))
            while hist and hist[-1][0] - hist[0][0] > self.cache_ns:
                hist.popleft()

    def _edge(self, child: str, stamp_ns: int | None) -> tuple[str, np.ndarray]:
        if child in self._static:
            return self._static[child]
        parent, hist = self._dynamic[child]
        if stamp_ns is None:
            return parent, hist[-1][1]
        stamps = [s for s, _ in hist]
        if stamp_ns < stamps[0] or stamp_ns > stamps[-1]:
            raise LookupError(
                f"{parent} -> {child} is known from {stamps[0]} to {stamps[-1]} ns, not at "
                f"{stamp_ns} ns"
            )
        k = int(np.searchsorted(stamps, stamp_ns))
        if stamps[k] == stamp_ns:
            return parent, hist[k][1]
        (s0, m0), (s1, m1) = hist[k - 1], hist[k]
        return parent, _interpolate(m0, m1, (stamp_ns - s0) / (s1 - s0))

    def _chain(self, frame: str, stamp_ns: int | None) -> dict[str, np.ndarray]:
        """{ancestor: pose of ``frame`` in it}, from ``frame`` itself up to its root."""
        out, pose, cur = {frame: np.eye(4)}, np.eye(4), frame
        while cur in self._static or cur in self._dynamic:
            parent, m = self._edge(cur, stamp_ns)
            if parent in out:
                raise LookupError(f"the TF tree has a loop through {parent}")
            pose = m @ pose
            out[parent] = pose
            cur = parent
        return out

    def lookup(self, target: str, source: str, stamp_ns: int | None = None) -> np.ndarray:
        """(4,4) pose of ``source`` in ``target`` at ``stamp_ns`` (None: the latest), or
        :class:`LookupError` saying what is missing."""
        up_s = self._chain(source, stamp_ns)
        up_t = self._chain(target, stamp_ns)
        common = next((f for f in up_s if f in up_t), None)
        if common is None:
            known = sorted(set(self._static) | set(self._dynamic))
            raise LookupError(f"no TF path from {target} to {source} (child frames known: {known})")
        return np.linalg.inv(up_t[common]) @ up_s[common]


def _interpolate(m0: np.ndarray, m1: np.ndarray, s: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    out = np.eye(4)
    rots = Rotation.from_matrix(np.stack([m0[:3, :3], m1[:3, :3]]))
    out[:3, :3] = Slerp([0.0, 1.0], rots)(s).as_matrix()
    out[:3, 3] = (1 - s) * m0[:3, 3] + s * m1[:3, 3]
    return out


def rclpy_message(typename: str) -> Any:
    """An empty rclpy message of a ``pkg/msg/Name`` type (what rosidl_runtime_py's
    get_message gives; that package has no wheel on PyPI)."""
    pkg, kind, name = typename.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)()
    except (ImportError, AttributeError) as e:
        raise RosUnavailableError(
            f"ROS message type {typename} not importable ({e}): run scripts/setup_ros.sh"
        ) from e


# ----------------------------------------------------------------------------- the robot


def _import_ros() -> dict[str, Any]:
    try:
        rclpy = importlib.import_module("rclpy")
    except ImportError as e:
        raise RosUnavailableError(RCLPY_MISSING) from e
    mods = {"rclpy": rclpy}
    needed = {
        "action": ("rclpy.action", "rclpy"),
        "executors": ("rclpy.executors", "rclpy"),
        "qos": ("rclpy.qos", "rclpy"),
        "control_msgs": ("control_msgs.action", "control_msgs"),
        "tf2_msgs": ("tf2_msgs.msg", "tf2_msgs"),
        "sensor_msgs": ("sensor_msgs.msg", "ros-jazzy-sensor-msgs"),
        "std_msgs": ("std_msgs.msg", "ros-jazzy-std-msgs"),
    }
    for key, (module, package) in needed.items():
        try:
            mods[key] = importlib.import_module(module)
        except ImportError as e:
            raise RosUnavailableError(
                f"{module} not found ({package}): run scripts/setup_ros.sh, which installs "
                "the ROS 2 Jazzy wheels and builds control_msgs and tf2_msgs into the venv"
            ) from e
    return mods


class Ros2Fetch:
    """A Fetch over ROS 2 (see the module docstring). Spins its own node in a background
    thread; use as a context manager or call :meth:`close`.

    The world frame is ``cfg.world_frame`` (base_link). ``execute`` refuses trajectories
    beyond the configured limits or not starting at the current state, and reports the
    joint states measured while the controller ran.
    """

    def __init__(
        self,
        config: Ros2Config | str | Path | None = None,
        description: RobotDescription | None = None,
        workspace: Workspace | None = None,
        calibration: CameraCalibration | None = None,
    ) -> None:
        self._ros = _import_ros()
        #: the head camera's calibration: its extrinsics replace TF's camera frame (the
        #: camera is ``parent_T_camera`` on its mount link) and its intrinsics the camera
        #: info's; None: TF and camera info as published (the URDF's camera)
        self.camera_calibration = calibration
        self.cfg = config if isinstance(config, Ros2Config) else load_ros2_config(config)
        self.description = description or load_description()
        self.workspace = workspace or load_workspace()
        self.limits = self.description.limits()
        self.joint_names: list[str] = list(self.description.arm_joints)
        self._vacuum_events: list[VacuumEvent] = []
        ros, cfg = self._ros, self.cfg
        rclpy = ros["rclpy"]
        self._owns_context = not rclpy.ok()
        if self._owns_context:
            rclpy.init()
        self._lock = threading.Lock()
        self._joints = JointStateCache()
        self._js_stamp = 0  #: ns, stamp of the latest joint state (the robot's clock)
        self._js_wall = time.monotonic()  #: when it arrived (monotonic s)
        self._recording: list[tuple[int, np.ndarray]] | None = None
        self._rgb: deque = deque(maxlen=6)
        self._depth: deque = deque(maxlen=6)
        self._info: Any = None
        self._vacuum_state: Any = None
        self._received = {"rgb": 0, "depth": 0}
        self._goals: dict[int, Any] = {}  #: id -> active goal handle (not hashable)
        self._vacuum_on = False

        node = rclpy.create_node(cfg.node_name)
        self._node = node
        # Camera topics: reliable from a reliable driver (Fast DDS's defaults drop 60-70 % of
        # best-effort 640x480 frames between processes), best effort from a best-effort one
        # (a reliable reader would get nothing from it). Decided when subscribing.
        sensor_qos = ros["qos"].QoSProfile(
            depth=5, reliability=ros["qos"].ReliabilityPolicy.BEST_AVAILABLE
        )
        sm, std = ros["sensor_msgs"], ros["std_msgs"]
        node.create_subscription(sm.JointState, cfg.joint_states_topic, self._on_joints, 50)
        node.create_subscription(sm.Image, cfg.rgb_topic, self._on_rgb, sensor_qos)
        node.create_subscription(sm.Image, cfg.depth_topic, self._on_depth, sensor_qos)
        node.create_subscription(sm.CameraInfo, cfg.camera_info_topic, self._on_info, sensor_qos)
        node.create_subscription(std.Bool, cfg.vacuum_state_topic, self._on_vacuum, 10)
        self._vacuum_pub = node.create_publisher(std.Bool, cfg.vacuum_command_topic, 10)
        fjt = ros["control_msgs"].FollowJointTrajectory
        self._fjt = fjt
        self._arm = ros["action"].ActionClient(node, fjt, cfg.arm_action)
        self._head = ros["action"].ActionClient(node, fjt, cfg.head_action)
        self._tf = TfBuffer()
        qos = ros["qos"]
        static_qos = qos.QoSProfile(
            depth=100,
            durability=qos.DurabilityPolicy.TRANSIENT_LOCAL,
            reliability=qos.ReliabilityPolicy.RELIABLE,
        )
        tfm = ros["tf2_msgs"].TFMessage
        node.create_subscription(tfm, "/tf", lambda m: self._on_tf(m, False), 100)
        node.create_subscription(tfm, "/tf_static", lambda m: self._on_tf(m, True), static_qos)
        self._executor = ros["executors"].MultiThreadedExecutor()
        self._executor.add_node(node)
        self._spin_error: BaseException | None = None
        self._closing = False
        self._spin = threading.Thread(target=self._spin_forever, daemon=True)
        self._spin.start()

    def _spin_forever(self) -> None:
        # An exception inside rclpy's executor ends the thread; keep it, so that a command
        # after it says the adapter is dead instead of timing out on an unanswered goal.
        try:
            self._executor.spin()
        except BaseException as e:  # noqa: BLE001 - reported by _check_spinning
            self._spin_error = e

    def _check_spinning(self) -> None:
        if not self._spin.is_alive() and not self._closing:
            e = self._spin_error
            why = "it returned" if e is None else f"{type(e).__name__}: {e}"
            raise RosAdapterStoppedError(
                f"the ROS 2 executor thread of {self.cfg.node_name} has stopped ({why}); "
                "nothing is received "
                "any more: close this adapter and make a new one (an entity destroyed while "
                "spinning does this: destroy clients on a node that is not being spun)"
            )

    # -- callbacks (executor thread): keep raw messages, convert on demand
    def _on_joints(self, msg: Any) -> None:
        sample = rm.from_joint_state(from_ros_message(msg, "sensor_msgs/msg/JointState"))
        with self._lock:
            self._joints.update(sample)
            self._js_stamp, self._js_wall = max(self._js_stamp, sample.stamp_ns), time.monotonic()
            if self._recording is not None and self._joints.has(self.joint_names):
                self._recording.append((sample.stamp_ns, self._joints.positions(self.joint_names)))

    def _on_rgb(self, msg: Any) -> None:
        with self._lock:
            self._rgb.append(msg)
            self._received["rgb"] += 1

    def _on_depth(self, msg: Any) -> None:
        with self._lock:
            self._depth.append(msg)
            self._received["depth"] += 1

    def _on_info(self, msg: Any) -> None:
        with self._lock:
            self._info = msg

    def _on_vacuum(self, msg: Any) -> None:
        with self._lock:
            before = self._vacuum_state
            self._vacuum_state = msg
            sealed = rm.from_bool(from_ros_message(msg, "std_msgs/msg/Bool"))
            was = before is not None and rm.from_bool(from_ros_message(before, "std_msgs/msg/Bool"))
            if before is None or sealed != was:  # a seal made or lost
                self._vacuum_events.append(VacuumEvent(self.now(), self._vacuum_on, sealed))

    # -- helpers
    @staticmethod
    def _stamp_ns(msg: Any) -> int:
        return rm.from_time(msg.header.stamp)

    def _wait(self, future: Any, timeout_s: float) -> bool:
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        return done.wait(timeout_s) or future.done()

    def _wait_result(self, future: Any, duration: float, until=None) -> str:
        """Wait for a goal's result: "" once it came, else why it did not. The deadline,
        ``duration + result_margin_s``, runs on the robot's clock (the stamps of its joint
        states: a twin slower than real time gets its sim time), within ten times that in
        wall time; joint states that stop for ``result_margin_s`` mean the robot stopped
        answering."""
        cfg = self.cfg
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        allowed = duration + cfg.result_margin_s
        with self._lock:
            t0 = self._js_stamp
        wall_deadline = time.monotonic() + 10 * allowed  # a twin 10x slower than real time
        while not done.wait(0.02):
            if until is not None and until():
                return STOPPED
            with self._lock:
                stamp, seen = self._js_stamp, self._js_wall
            now = time.monotonic()
            if now - seen > cfg.result_margin_s:
                return (
                    f"no joint states for {now - seen:.1f} s while the trajectory ran: the "
                    "robot stopped answering"
                )
            if (stamp - t0) / 1e9 > allowed or now > wall_deadline:
                return f"no result within {allowed:.1f} s (trajectory + result_margin_s)"
        return ""

    def _to_rclpy(self, msg: Any, target: Any) -> Any:
        return fill_message(target, msg, rclpy_message)

    def _on_tf(self, msg: Any, static: bool) -> None:
        m = from_ros_message(msg, "tf2_msgs/msg/TFMessage")
        with self._lock:
            self._tf.add(m, static)

    # -- Robot protocol
    def joint_positions(self) -> np.ndarray:
        """Current positions of :attr:`joint_names` (rad / m)."""
        self._check_spinning()
        deadline = time.monotonic() + self.cfg.observe_timeout_s
        while True:
            with self._lock:
                if self._joints.has(self.joint_names):
                    return self._joints.positions(self.joint_names)
            if time.monotonic() > deadline:
                with self._lock:
                    return self._joints.positions(self.joint_names)  # raises, naming joints
            time.sleep(0.01)

    def observe(self) -> RobotObservation:
        """A fresh colour + registered depth pair (received after this call), with camera
        info, the camera pose from TF at the frame's stamp and the joint state."""
        cfg = self.cfg
        self._check_spinning()
        with self._lock:
            seen = dict(self._received)
        deadline = time.monotonic() + cfg.observe_timeout_s
        tol = int(cfg.sync_tolerance_s * 1e9)
        while True:
            with self._lock:
                fresh = all(self._received[k] > seen[k] for k in seen)
                rgbs, depths, info = list(self._rgb), list(self._depth), self._info
                pair = None
                if fresh and info is not None and self._joints.has(self.joint_names):
                    pair = match_frames(
                        [self._stamp_ns(m) for m in rgbs], [self._stamp_ns(m) for m in depths], tol
                    )
                    q = self._joints.positions(self.joint_names)
            if pair is not None:
                break
            if time.monotonic() > deadline:
                raise RosTimeoutError(
                    f"no fresh synchronised frames on {cfg.rgb_topic} and {cfg.depth_topic} "
                    f"(with {cfg.camera_info_topic} and {cfg.joint_states_topic}) within "
                    f"{cfg.observe_timeout_s} s: check the camera driver "
                    "(ros2 topic hz) and sync_tolerance_s"
                )
            time.sleep(0.01)
        rgb, depth = rgbs[pair[0]], depths[pair[1]]
        tf = self._lookup_camera(rgb.header.stamp)
        obs = observation_from_ros(rgb, depth, info, tf, self.joint_names, q)
        cal = self.camera_calibration
        if cal is not None and cal.extrinsics is not None:
            ext = cal.extrinsics
            mount = self._lookup(ext.parent_frame, self._stamp_ns(rgb))[0]
            obs.cam_to_world = mount @ ext.parent_T_camera
        if cal is not None and cal.intrinsics is not None:
            if tuple(cal.intrinsics.image_size) != (obs.rgb.shape[1], obs.rgb.shape[0]):
                raise RosConfigError(
                    f"the calibration {cal.path} is for {cal.intrinsics.image_size[0]}x"
                    f"{cal.intrinsics.image_size[1]} images, the camera sends "
                    f"{obs.rgb.shape[1]}x{obs.rgb.shape[0]}: calibrate this camera mode"
                )
            obs.K = cal.intrinsics.K.copy()
        # TF gives the camera in the base frame; the loop works in the table frame
        obs.cam_to_world = self.workspace.base_pose @ obs.cam_to_world
        obs.depth_model = self.cfg.depth_model
        return obs

    def _lookup_camera(self, stamp: Any) -> Any:
        """TransformStamped (rosbags) of the camera in the world frame at ``stamp`` (a
        builtin_interfaces/Time; None: the latest), as :meth:`_lookup` finds it."""
        cfg = self.cfg
        at = None if stamp is None else rm.from_time(stamp)
        m, when = self._lookup(cfg.camera_frame, at)
        return rm.to_transform_stamped(m, cfg.camera_frame, cfg.world_frame, when or 0)

    def _lookup(self, frame: str, at: int | None) -> tuple[np.ndarray, int | None]:
        """(pose of ``frame`` in the world frame, the stamp it is for) at ``at`` ns (None:
        the latest). Waits up to ``tf_timeout_s`` for the stamp to be covered, then takes
        the latest (stamp None)."""
        cfg = self.cfg
        deadline = time.monotonic() + cfg.tf_timeout_s
        error: Exception | None = None
        while True:
            for when in (at, None) if time.monotonic() > deadline else (at,):
                try:
                    with self._lock:
                        return self._tf.lookup(cfg.world_frame, frame, when), when
                except (LookupError, KeyError, IndexError) as e:
                    error = e
            if time.monotonic() > deadline:
                raise RosTimeoutError(
                    f"no transform {cfg.world_frame} -> {frame} within "
                    f"{cfg.tf_timeout_s} s ({error}): check robot_state_publisher and /tf"
                )
            time.sleep(0.005)

    def _send(self, client: Any, traj: JointTrajectory, until=None) -> ExecResult:
        cfg, names = self.cfg, list(traj.joint_names)
        self._check_spinning()
        if not client.wait_for_server(timeout_sec=cfg.server_timeout_s):
            raise RosTimeoutError(
                f"action server for {names} not available within {cfg.server_timeout_s} s: "
                "check the controllers (ros2 action list)"
            )
        goal = self._fjt.Goal()
        self._to_rclpy(rm.to_ros_joint_trajectory(traj, 0), goal.trajectory)
        self._to_rclpy(rm.to_duration(cfg.goal_time_tolerance_s), goal.goal_time_tolerance)
        with self._lock:
            self._recording = []
        try:
            sent = client.send_goal_async(goal)
            if not self._wait(sent, cfg.server_timeout_s):
                return self._result(names, False, "goal not acknowledged in time")
            handle = sent.result()
            if not handle.accepted:
                return self._result(names, False, "controller rejected the goal")
            with self._lock:
                self._goals[id(handle)] = handle
            try:
                res = handle.get_result_async()
                late = self._wait_result(res, traj.duration, until)
                if late:
                    handle.cancel_goal_async()
                    return self._result(names, False, f"{late}: goal cancelled")
                wrapped = res.result()
                completed, reason = interpret_result(
                    wrapped.status, wrapped.result.error_code, wrapped.result.error_string
                )
                return self._result(names, completed, reason)
            finally:
                with self._lock:
                    self._goals.pop(id(handle), None)
        finally:
            with self._lock:
                self._recording = None

    def _result(self, names: list[str], completed: bool, reason: str) -> ExecResult:
        with self._lock:
            rec = list(self._recording or [])
        order = [self.joint_names.index(n) for n in names if n in self.joint_names]
        if len(order) == len(names):
            samples = [q[order] for _, q in rec]
        else:
            samples = []
        executed = trajectory_from_samples(names, [s for s, _ in rec][: len(samples)], samples)
        return ExecResult(executed=executed, completed=completed, reason=reason)

    def execute(self, traj: JointTrajectory, until=None) -> ExecResult:
        """Run ``traj`` (arm + torso) on the controller; refused (completed=False, nothing
        sent) where the twin refuses it: :func:`deploy.planning.limits.check_trajectory` against
        the robot description, from the current joint state (waited for up to
        ``start_wait_s`` to reach the trajectory's start). ``until`` is polled every
        20 ms while the goal runs; once it is True the goal is cancelled."""
        try:
            check_trajectory(traj, self.limits, start=self._state_near(traj.positions[0]))
        except LimitError as e:
            return ExecResult(empty_trajectory(traj.joint_names), completed=False, reason=str(e))
        return self._send(self._arm, traj, until)

    def _state_near(self, q: np.ndarray) -> np.ndarray:
        """The joint state, as soon as it is within the start tolerance of ``q``, or the
        latest one after ``start_wait_s``. A result can arrive before the last joint states of
        its goal are read (another topic, another callback), and the arm still settles on
        the goal's last point: read right after a result, the twin node's arm was 0.02-0.06
        rad from it (a refused approach in the ROS pick test), the direct twin's, read in
        step, 0.002."""
        deadline = time.monotonic() + self.cfg.start_wait_s
        while True:
            now = self.joint_positions()
            gap = np.abs(now - q).max()
            if gap <= self.limits.start_tolerance or time.monotonic() > deadline:
                return now
            time.sleep(0.01)

    def head_positions(self) -> np.ndarray:
        """The head's (pan, tilt) from /joint_states, rad."""
        self._check_spinning()
        names = list(self.description.head_joints)
        deadline = time.monotonic() + self.cfg.observe_timeout_s
        while True:
            with self._lock:
                if self._joints.has(names) or time.monotonic() > deadline:
                    return self._joints.positions(names)  # raises, naming the joints
            time.sleep(0.01)

    def point_head(self, q: np.ndarray) -> ExecResult:
        """Turn the head to (pan, tilt) ``q``: a jerk-limited trajectory within the
        description's head limits (:func:`deploy.views.head_motion`) sent to the head
        controller, then ``settle_s`` for the camera to stop; refused beyond the range."""
        from deploy.views import head_motion

        names = tuple(self.description.head_joints)
        lim = self.description.limits(names)
        q = np.asarray(q, float)
        if q.shape != (len(names),) or np.any(q < lim.lower) or np.any(q > lim.upper):
            return ExecResult(
                empty_trajectory(names),
                False,
                f"head target {q} outside {lim.lower} .. {lim.upper}",
            )
        res = self._send(self._head, head_motion(self.head_positions(), q, lim))
        if res.completed:
            self.wait(self.cfg.head_settle_s)
        return res

    def seal_strain(self) -> float | None:
        """None: the Fetch interface here reports the seal as sensed or not
        (``vacuum_state_topic``, std_msgs/Bool), no vacuum level, so slips are not
        detected on a real robot yet."""
        return None

    def set_vacuum(self, on: bool) -> None:
        """Command the vacuum (std_msgs/Bool on the command topic)."""
        msg = self._to_rclpy(rm.to_bool(on), self._ros["std_msgs"].Bool())
        self._vacuum_pub.publish(msg)
        with self._lock:
            sealed = self._vacuum_state is not None and rm.from_bool(
                from_ros_message(self._vacuum_state, "std_msgs/msg/Bool")
            )
            self._vacuum_on = bool(on)
            self._vacuum_events.append(VacuumEvent(self.now(), bool(on), sealed))

    def vacuum_events(self, since: float) -> list[VacuumEvent]:
        """The commands sent and the seal changes sensed, at or after ``since`` (s, node
        clock)."""
        with self._lock:
            return [e for e in self._vacuum_events if e.t >= since]

    def now(self) -> float:
        """The node's clock (s): ROS time, or /clock's sim time with use_sim_time."""
        return self._node.get_clock().now().nanoseconds * 1e-9

    def wait(self, seconds: float) -> None:
        """Hold still: nothing is commanded for ``seconds`` of wall time."""
        time.sleep(max(0.0, seconds))

    def tf(self) -> dict[str, np.ndarray]:
        """The base, the head camera (calibrated where a calibration is loaded), its mount
        link and the cup tip in the table frame, from TF now."""
        base = self.workspace.base_pose
        fr = self.description.frames
        cam = rm.from_transform_stamped(
            from_ros_message(self._lookup_camera(None), "geometry_msgs/msg/TransformStamped")
        )[0]
        mount, tip = self._lookup(fr.camera_mount, None)[0], self._lookup(fr.tip, None)[0]
        cal = self.camera_calibration
        if cal is not None and cal.extrinsics is not None:
            cam = self._lookup(cal.extrinsics.parent_frame, None)[0]
            cam = cam @ cal.extrinsics.parent_T_camera
        return {
            self.cfg.world_frame: base,
            self.cfg.camera_frame: base @ cam,
            fr.camera_mount: base @ mount,
            fr.tip: base @ tip,
        }

    def vacuum_sealed(self) -> bool:
        """The latest sensed seal state; waits for a first message."""
        deadline = time.monotonic() + self.cfg.vacuum_state_timeout_s
        while True:
            with self._lock:
                msg = self._vacuum_state
            if msg is not None:
                return rm.from_bool(from_ros_message(msg, "std_msgs/msg/Bool"))
            if time.monotonic() > deadline:
                raise RosTimeoutError(
                    f"no message on {self.cfg.vacuum_state_topic} within "
                    f"{self.cfg.vacuum_state_timeout_s} s: check the vacuum controller node"
                )
            time.sleep(0.01)

    def stop(self) -> None:
        """Cancel every active trajectory goal (the vacuum is left as it is, so a held
        object is not dropped)."""
        with self._lock:
            goals = list(self._goals.values())
        for g in goals:
            g.cancel_goal_async()

    def close(self) -> None:
        """Cancel goals, stop spinning and destroy the node."""
        self.stop()
        self._closing = True
        self._executor.shutdown(timeout_sec=2.0)
        # a spin thread still inside rcl when the interpreter exits aborts the process
        self._spin.join(timeout=2.0)
        self._node.destroy_node()
        if self._owns_context and self._ros["rclpy"].ok():
            self._ros["rclpy"].shutdown()

    def __enter__(self) -> Ros2Fetch:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def fetch_on_graph(cfg: Ros2Config, timeout_s: float = 2.0) -> tuple[bool, str]:
    """Whether a Fetch answers on the ROS 2 graph: its arm controller's action server is
    seen within ``timeout_s``; (found, why) and never an exception (no rclpy: not found)."""
    try:
        ros = _import_ros()
    except RosUnavailableError as e:
        return False, f"no ROS 2 here ({e})"
    rclpy = ros["rclpy"]
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f"{cfg.node_name}_probe", context=context)
    try:
        client = ros["action"].ActionClient(
            node, ros["control_msgs"].FollowJointTrajectory, cfg.arm_action
        )
        if client.wait_for_server(timeout_sec=timeout_s):
            return True, f"{cfg.arm_action} answered"
        return False, f"no {cfg.arm_action} on the ROS 2 graph within {timeout_s:g} s"
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
