"""MCAP logs of pick attempts, readable by Foxglove, ``mcap``, ``mcap_ros2`` and ``rosbags``.

One file is one run. The run's metadata is an MCAP metadata record named ``run``. Each
:class:`~deploy.types.AttemptRecord` becomes a set of ROS 2 Jazzy messages (schema encoding
``ros2msg`` with the full definition text, message encoding ``cdr``, profile ``ros2``), all
in one MCAP chunk that is closed and flushed to disk before :meth:`TrialLogger.write`
returns, so a crash loses at most the attempt in flight. ``/attempt/outcome`` is the last
message of an attempt: an attempt counts as complete only once it has been read.

One clock per file, the robot's: every log time, publish time and header stamp is on the
clock that stamped the attempt's observation (``RobotObservation.stamp_ns``: the twin's
simulated time, a real robot's ROS time), so a viewer's timeline spans the run and
``ros2 bag play`` replays it at its own pace. An attempt is placed on that clock from the
observation's stamp ``t_obs``: the frame and what the loop made of it (images, camera
info, the joint state and ``/tf`` of the frame, the cloud, the grasps) at ``t_obs``; the
plan and the execution start at ``t_obs`` (header stamps of both trajectories), each
measured joint state and vacuum event at ``t_obs`` plus its offset, the outcome 1 ns after
the last of them. The twin's clock stands still while the loop thinks, so there the
execution does start at ``t_obs``; on a robot whose clock runs meanwhile it is drawn
earlier than it happened by the thinking time (the outcome's timings ``segment``,
``infer``, ``plan``). The executed samples keep their offsets in the executed trajectory,
which leaves out the pauses between its segments (settling, the wait for the vacuum to
build), so they may run up to about half a second ahead of the vacuum events, which are at
their true offsets. ``AttemptRecord.stamp_ns`` (the loop's own start of the attempt, which
may be read from another clock) is kept in the outcome JSON only.

Topics of one attempt (frames as in ``deploy.types``)::

    /head_camera/rgb/image_raw     sensor_msgs/msg/Image            rgb8
    /head_camera/rgb/camera_info   sensor_msgs/msg/CameraInfo
    /head_camera/depth/image_raw   sensor_msgs/msg/Image            the driver's encoding:
                                                                    16UC1 mm or 32FC1 m
    /head_camera/depth/camera_info sensor_msgs/msg/CameraInfo       the same (registered)
    /head_camera/seg/image_raw     sensor_msgs/msg/Image            mono16 object ids: the
                                                                    renderer's truth (twin only)
    /head_camera/instances/image_raw  sensor_msgs/msg/Image         mono16 instance ids: the
                                                                    segmenter's, what the
                                                                    policy saw
    /joint_states                  sensor_msgs/msg/JointState       the frame's first, then
                                                                    one per executed sample
    /tf                            tf2_msgs/msg/TFMessage           rec.tf + camera, "world"
    /cloud                         sensor_msgs/msg/PointCloud2      frame "world"
    /grasp/candidates              geometry_msgs/msg/PoseArray      rank order, "world"
    /grasp/scores                  std_msgs/msg/Float32MultiArray   same order
    /grasp/chosen                  geometry_msgs/msg/PoseStamped    only if chosen >= 0
    /plan/trajectory               trajectory_msgs/msg/JointTrajectory   if planned
    /executed/trajectory           trajectory_msgs/msg/JointTrajectory   if executed
    /vacuum/state                  std_msgs/msg/Bool                one per event (sealed)
    /attempt/outcome               std_msgs/msg/String              JSON, last

Trajectories are logged with strictly increasing ``time_from_start`` (a sample repeated at
the time of the one before it is dropped), as a joint_trajectory_controller takes them.
``FOXGLOVE_LAYOUT`` is a Foxglove layout for these topics.
"""

from __future__ import annotations

import json
import os
import stat
import tempfile
import time
import uuid
from collections import defaultdict
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import EndOfFile
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from deploy.ros import messages as rm
from deploy.types import (
    AttemptRecord,
    JointTrajectory,
    RobotObservation,
    VacuumEvent,
    ViewFrame,
)
from sim.errors import SimError
from sim.files import json_default

FORMAT = "sim-suction-trials/2"
#: formats this version reads: /1 logged the loop's wall clock beside the robot's, one
#: /joint_states per attempt and no depth camera info; its attempts read back the same
READABLE_FORMATS = (FORMAT, "sim-suction-trials/1")
FOXGLOVE_LAYOUT = Path(__file__).resolve().parents[1] / "assets" / "foxglove_layout.json"
"""A Foxglove layout (3D scene, camera images, vacuum and joint plots) for trial logs."""
WORLD = "world"
MCAP_MAGIC = b"\x89MCAP0\r\n"

TOPIC_RGB = "/head_camera/rgb/image_raw"
TOPIC_DEPTH = "/head_camera/depth/image_raw"
TOPIC_SEG = "/head_camera/seg/image_raw"
TOPIC_INSTANCES = "/head_camera/instances/image_raw"
TOPIC_INFO = "/head_camera/rgb/camera_info"
TOPIC_DEPTH_INFO = "/head_camera/depth/camera_info"
#: a multi-view attempt's further head views (deploy.views), in the order taken; each
#: view's camera pose and head pose are in the outcome's details["views"]
TOPIC_VIEW_RGB = "/head_camera/views/rgb/image_raw"
TOPIC_VIEW_DEPTH = "/head_camera/views/depth/image_raw"
TOPIC_VIEW_SEG = "/head_camera/views/seg/image_raw"
TOPIC_VIEW_INSTANCES = "/head_camera/views/instances/image_raw"
TOPIC_VIEW_INFO = "/head_camera/views/rgb/camera_info"
TOPIC_JOINTS = "/joint_states"
TOPIC_CLOUD = "/cloud"
TOPIC_CANDIDATES = "/grasp/candidates"
TOPIC_SCORES = "/grasp/scores"
TOPIC_CHOSEN = "/grasp/chosen"
TOPIC_PLAN = "/plan/trajectory"
TOPIC_EXECUTED = "/executed/trajectory"
TOPIC_VACUUM = "/vacuum/state"
TOPIC_TF = "/tf"
TOPIC_OUTCOME = "/attempt/outcome"

TOPIC_TYPES: dict[str, str] = {
    TOPIC_RGB: "sensor_msgs/msg/Image",
    TOPIC_DEPTH: "sensor_msgs/msg/Image",
    TOPIC_SEG: "sensor_msgs/msg/Image",
    TOPIC_INSTANCES: "sensor_msgs/msg/Image",
    TOPIC_INFO: "sensor_msgs/msg/CameraInfo",
    TOPIC_DEPTH_INFO: "sensor_msgs/msg/CameraInfo",
    TOPIC_VIEW_RGB: "sensor_msgs/msg/Image",
    TOPIC_VIEW_DEPTH: "sensor_msgs/msg/Image",
    TOPIC_VIEW_SEG: "sensor_msgs/msg/Image",
    TOPIC_VIEW_INSTANCES: "sensor_msgs/msg/Image",
    TOPIC_VIEW_INFO: "sensor_msgs/msg/CameraInfo",
    TOPIC_JOINTS: "sensor_msgs/msg/JointState",
    TOPIC_CLOUD: "sensor_msgs/msg/PointCloud2",
    TOPIC_CANDIDATES: "geometry_msgs/msg/PoseArray",
    TOPIC_SCORES: "std_msgs/msg/Float32MultiArray",
    TOPIC_CHOSEN: "geometry_msgs/msg/PoseStamped",
    TOPIC_PLAN: "trajectory_msgs/msg/JointTrajectory",
    TOPIC_EXECUTED: "trajectory_msgs/msg/JointTrajectory",
    TOPIC_VACUUM: "std_msgs/msg/Bool",
    TOPIC_TF: "tf2_msgs/msg/TFMessage",
    TOPIC_OUTCOME: "std_msgs/msg/String",
}
"""Every topic a trial log may hold, with its ROS 2 type."""

_JSON_KEYS = "_json_keys"  #: metadata key listing the keys whose values are JSON text
_VERSIONED = ("sim-suction", "sapien", "numpy", "mcap", "rosbags")


class TrialLogError(SimError):
    """A trial log cannot be opened, written or read."""


def package_versions() -> dict[str, str]:
    """Installed versions of the packages a trial depends on ("not installed" if absent)."""
    out = {}
    for name in _VERSIONED:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def encode_metadata(metadata: dict[str, Any]) -> dict[str, str]:
    """MCAP metadata (str -> str) of a dict: strings as they are, anything else as JSON
    text, the keys of the latter listed under ``_json_keys`` so :func:`decode_metadata`
    gives the same dict back."""
    out: dict[str, str] = {}
    json_keys = []
    for k, v in metadata.items():
        if not isinstance(k, str):
            raise TrialLogError(f"metadata keys must be str, got {k!r}")
        if k == _JSON_KEYS:
            raise TrialLogError(f"metadata key {_JSON_KEYS!r} is reserved")
        if isinstance(v, str):
            out[k] = v
        else:
            try:
                out[k] = json.dumps(v, default=json_default, sort_keys=True)
            except (TypeError, ValueError) as e:
                raise TrialLogError(f"metadata {k!r} is not JSON-serialisable: {e}") from e
            json_keys.append(k)
    out[_JSON_KEYS] = json.dumps(json_keys)
    return out


def decode_metadata(data: dict[str, str]) -> dict[str, Any]:
    """Inverse of :func:`encode_metadata` (plain MCAP metadata passes through as strings)."""
    data = dict(data)
    json_keys = set(json.loads(data.pop(_JSON_KEYS, "[]")))
    return {k: json.loads(v) if k in json_keys else v for k, v in data.items()}


# ----------------------------------------------------------------------------- plans

#: the segments of a pick's plan, in the order they run and are logged
SEGMENTS = ("transit", "approach", "retreat", "lift", "place", "home")


def split_segments(planned: JointTrajectory, timings: dict, names=SEGMENTS) -> dict:
    """A logged plan cut back into its segments ``names``, by the durations the attempt
    logged in ``timings`` (``seg_{name}``); {} where one is missing. Logs before
    2026-12-25 had no retreat segment (it was the lift's first part): it reads as empty."""
    out, t0 = {}, 0.0
    tol = 1e-6  # s: the boundaries are sums of durations, the times a concatenation's
    for name in names:
        d = timings.get(f"seg_{name}")
        if d is None and name == "retreat" and "seg_lift" in timings:
            d = 0.0
        if d is None:
            return {}
        sel = (planned.times >= t0 - tol) & (planned.times <= t0 + d + tol)
        # the chained sample at the boundary starts the segment at 0 exactly (a rounding
        # of -3e-11 s made the twin refuse every re-executed approach)
        times = np.maximum(planned.times[sel] - t0, 0.0)
        out[name] = JointTrajectory(
            planned.joint_names,
            times,
            planned.positions[sel],
            planned.velocities[sel],
            planned.accelerations[sel],
        )
        t0 += d
    return out


def as_logged(segments: dict[str, JointTrajectory]) -> dict[str, JointTrajectory]:
    """``segments`` as a replay reads them back from the log: chained into one plan, held to
    the nanosecond a ROS Duration keeps and cut again by their durations. The loop executes
    these, so that ``deploy replay --execute`` moves the arm along bit for bit the same
    joint targets. Why: a pile is chaotic. The raw segments differ from the logged ones by
    under a nanosecond in time and one rounding of the first sample (the concatenation keeps
    the previous segment's last one), and re-executed, a level-2 bin's objects stood up to
    2 mm from the run's after the first approach (twin scene 1000, code 2046835)."""
    planned = JointTrajectory.concat(list(segments.values()))
    back = rm.from_ros_joint_trajectory(rm.to_ros_joint_trajectory(rm.drop_repeated_times(planned)))
    timings = {f"seg_{name}": seg.duration for name, seg in segments.items()}
    return split_segments(back, timings, tuple(segments))


# ----------------------------------------------------------------------------- writing


def _ns(seconds: float) -> int:
    return int(round(float(seconds) * 1e9))


def attempt_messages(rec: AttemptRecord) -> list[tuple[str, Any, int]]:
    """(topic, message, log time ns) of one attempt, in writing order, outcome last.

    Every time is on the robot's clock, placed from the observation's stamp (see the module
    docstring). Pure: raises ValueError (from :mod:`deploy.ros.messages`) on malformed data
    before anything is written.
    """
    obs = rec.observation
    t_obs = int(obs.stamp_ns)
    t_exec = t_obs  # the execution's start (see the module docstring)
    frame = obs.frame_id
    h, w = obs.depth.shape[:2]
    info = rm.to_camera_info(obs.K, w, h, t_obs, frame)
    msgs: list[tuple[str, Any, int]] = [
        (TOPIC_RGB, rm.to_rgb_image(obs.rgb, t_obs, frame), t_obs),
        (TOPIC_INFO, info, t_obs),
        (TOPIC_DEPTH, rm.to_depth_image(obs.depth, t_obs, frame, obs.depth_encoding), t_obs),
        (TOPIC_DEPTH_INFO, info, t_obs),
    ]
    if obs.seg is not None:
        msgs.append((TOPIC_SEG, rm.to_label_image(obs.seg, t_obs, frame), t_obs))
    if rec.instances is not None:
        msgs.append((TOPIC_INSTANCES, rm.to_label_image(rec.instances, t_obs, frame), t_obs))
    # the frame's joint state first: the reader takes it for the observation's
    msgs.append(
        (TOPIC_JOINTS, rm.to_joint_state(obs.joint_names, obs.joint_positions, t_obs), t_obs)
    )
    tf = {k: np.asarray(v, dtype=float) for k, v in rec.tf.items()}
    tf_all = dict(tf)
    tf_all.setdefault(frame, np.asarray(obs.cam_to_world, dtype=float))
    msgs.append((TOPIC_TF, rm.to_tf_message(tf_all, t_obs, WORLD), t_obs))
    msgs.append(
        (TOPIC_CLOUD, rm.to_point_cloud2(rec.cloud_points, rec.cloud_rgb, t_obs, WORLD), t_obs)
    )
    if rec.views and len((rec.details or {}).get("views", [])) != len(rec.views) + 1:
        raise ValueError(
            f"{len(rec.views)} further views but details['views'] describes "
            f"{len((rec.details or {}).get('views', []))}: it must hold every view, the first too"
        )
    for v in rec.views:  # the further head views, each at its own stamp
        o, t_v = v.observation, int(v.observation.stamp_ns)
        vh, vw = o.depth.shape[:2]
        msgs += [
            (TOPIC_VIEW_RGB, rm.to_rgb_image(o.rgb, t_v, o.frame_id), t_v),
            (TOPIC_VIEW_INFO, rm.to_camera_info(o.K, vw, vh, t_v, o.frame_id), t_v),
            (
                TOPIC_VIEW_DEPTH,
                rm.to_depth_image(o.depth, t_v, o.frame_id, o.depth_encoding),
                t_v,
            ),
            (TOPIC_VIEW_INSTANCES, rm.to_label_image(v.instances, t_v, o.frame_id), t_v),
        ]
        if o.seg is not None:
            msgs.append((TOPIC_VIEW_SEG, rm.to_label_image(o.seg, t_v, o.frame_id), t_v))
    k = len(rec.candidate_scores)
    if len(rec.candidate_positions) != k or len(rec.candidate_objects) != k:
        raise ValueError(
            f"{len(rec.candidate_positions)} candidate positions, {k} scores and "
            f"{len(rec.candidate_objects)} object ids: they must match"
        )
    msgs.append(
        (
            TOPIC_CANDIDATES,
            rm.to_pose_array(rec.candidate_positions, rec.candidate_rotations, t_obs, WORLD),
            t_obs,
        )
    )
    msgs.append((TOPIC_SCORES, rm.to_float32_array(rec.candidate_scores, "rank"), t_obs))
    if rec.chosen >= 0:
        if rec.chosen >= k:
            raise ValueError(f"chosen index {rec.chosen} is out of range for {k} candidates")
        c = rec.chosen
        pose = rm.to_pose_stamped(
            rec.candidate_positions[c], t_obs, WORLD, rotation=rec.candidate_rotations[c]
        )
        msgs.append((TOPIC_CHOSEN, pose, t_obs))
    t_last = t_obs
    if rec.planned is not None:
        plan = rm.drop_repeated_times(rec.planned)
        msgs.append((TOPIC_PLAN, rm.to_ros_joint_trajectory(plan, t_exec), t_exec))
    if rec.executed is not None:
        ex = rm.drop_repeated_times(rec.executed)
        msgs.append((TOPIC_EXECUTED, rm.to_ros_joint_trajectory(ex, t_exec), t_exec))
        for i in range(len(ex)):  # the measured states, for plots and robot models
            t_i = t_exec + _ns(ex.times[i])
            js = rm.to_joint_state(ex.joint_names, ex.positions[i], t_i, ex.velocities[i])
            msgs.append((TOPIC_JOINTS, js, t_i))
            t_last = max(t_last, t_i)
    for ev in rec.vacuum:
        t_ev = t_exec + _ns(ev.t)
        t_last = max(t_last, t_ev)
        msgs.append((TOPIC_VACUUM, rm.to_bool(ev.sealed), t_ev))
    outcome = {
        "format": FORMAT,
        "index": int(rec.index),
        "stamp_ns": int(rec.stamp_ns),
        "success": bool(rec.success),
        "reason": str(rec.reason),
        "object_id": int(rec.object_id),
        "object_name": str(rec.object_name),
        "level": str(rec.level),
        "scene": str(rec.scene),
        "policy": str(rec.policy),
        "segmenter": str(rec.segmenter),
        "timings": {str(k): float(v) for k, v in rec.timings.items()},
        "chosen": int(rec.chosen),
        "candidate_objects": [int(i) for i in np.asarray(rec.candidate_objects).reshape(-1)],
        "vacuum_on": [bool(ev.on) for ev in rec.vacuum],
        "vacuum_t": [float(ev.t) for ev in rec.vacuum],
        "cam_to_world": np.asarray(obs.cam_to_world, dtype=float).tolist(),
        "tf_frames": list(tf),
        "cloud_has_rgb": rec.cloud_rgb is not None,
        "details": rec.details,
    }
    text = json.dumps(outcome, allow_nan=True, default=json_default)
    msgs.append((TOPIC_OUTCOME, rm.to_string(text), t_last + 1))
    return msgs


class TrialLogger:
    """Writes one run's attempts to an MCAP file (see the module docstring for the layout).

    ``metadata`` (e.g. policy, level, num_objects, scene, seed, cup spec) is stored with the
    package versions and a fresh ``run_id`` under the record name ``run``. An existing file
    is refused unless ``overwrite``; then it is kept whole while the run writes to
    ``writing_to`` (``<name>.<random>.partial`` beside it), renamed over it by
    :meth:`close`. ``fsync`` makes each attempt durable against power loss, not only crashes.
    """

    def __init__(
        self,
        path: str | Path,
        metadata: dict[str, Any] | None = None,
        *,
        overwrite: bool = False,
        fsync: bool = True,
    ) -> None:
        self.path = Path(path)
        self.count = 0
        self._fsync = fsync
        self._closed = False
        if self.path.is_dir():
            raise TrialLogError(f"{self.path} is a folder: give the trial log a file name")
        #: the old log stays whole until this run ends: attempts go to ``writing_to``
        self.replacing = self.path.exists()
        if self.replacing and not overwrite:
            raise TrialLogError(f"{self.path} exists: choose a new log path or pass overwrite=True")
        run = {
            "format": FORMAT,
            "created_ns": time.time_ns(),  # the computer's clock; the messages: the robot's
            "clock": "robot",
            "run_id": uuid.uuid4().hex,
            **(metadata or {}),
        }
        run.setdefault("package_versions", package_versions())
        encoded = encode_metadata(run)
        self.run_id = str(run["run_id"])
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if self.replacing:
                # visible next to the old log, so that after a kill the attempts written so
                # far are found (and readable: every attempt is flushed as it is written)
                fd, tmp = tempfile.mkstemp(
                    dir=self.path.parent, prefix=f"{self.path.name}.", suffix=".partial"
                )
                self.writing_to = Path(tmp)
                self._stream = os.fdopen(fd, "wb")
                # mkstemp makes it private (0600): the replacement keeps the old log's mode
                os.chmod(tmp, stat.S_IMODE(os.stat(self.path).st_mode))
            else:
                self.writing_to = self.path
                self._stream = open(self.path, "xb")  # "x": a log that appeared meanwhile stays
        except OSError as e:
            raise TrialLogError(f"cannot create trial log {self.path}: {e}") from e
        # A chunk per attempt: the size bound is never reached within one attempt,
        # flush() closes the chunk.
        self._writer = McapWriter(
            self._stream, chunk_size=1 << 30, compression=CompressionType.ZSTD
        )
        self._writer.start(profile="ros2", library=f"sim-suction {FORMAT}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._writer.add_metadata("run", encoded)
        self._sync()

    def _sync(self) -> None:
        self._writer.flush()
        self._stream.flush()
        if self._fsync:
            os.fsync(self._stream.fileno())

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            typename = TOPIC_TYPES[topic]
            sid = self._schemas.get(typename)
            if sid is None:
                sid = self._writer.register_schema(
                    typename, "ros2msg", rm.msgdef_text(typename).encode()
                )
                self._schemas[typename] = sid
            cid = self._writer.register_channel(topic, "cdr", sid)
            self._channels[topic] = cid
        return cid

    def write(self, rec: AttemptRecord) -> None:
        """Append one attempt and flush it to disk (all its messages in one chunk)."""
        if self._closed:
            raise TrialLogError(f"{self.path} is closed: open a new TrialLogger to log more")
        try:
            encoded = [
                (topic, rm.serialize(msg, TOPIC_TYPES[topic]), t)
                for topic, msg, t in attempt_messages(rec)
            ]
        except ValueError as e:
            raise TrialLogError(f"attempt {rec.index} cannot be logged: {e}") from e
        seq = defaultdict(int)
        for topic, data, t in encoded:
            cid = self._channel(topic)
            self._writer.add_message(
                cid, log_time=t, data=data, publish_time=t, sequence=seq[topic]
            )
            seq[topic] += 1
        self._sync()
        self.count += 1

    def close(self) -> None:
        """Write the MCAP summary and footer and close the file (idempotent). When an
        existing log is being replaced, the new one is renamed over it only now: an
        interrupted run replaces it too (with what it logged), a killed one leaves both."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
            self._stream.flush()
            if self._fsync:
                os.fsync(self._stream.fileno())
        finally:
            self._stream.close()
        if self.writing_to != self.path:
            os.replace(self.writing_to, self.path)

    def __enter__(self) -> TrialLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ----------------------------------------------------------------------------- reading


@dataclass
class TrialFile:
    """What :func:`read_trials` recovered from one log."""

    metadata: dict[str, Any]
    attempts: list[AttemptRecord]
    intact: bool  #: the whole file was read, up to and including the MCAP footer
    error: str | None = None  #: what went wrong when not intact
    topics: set[str] = field(default_factory=set)
    path: str = ""
    #: each complete attempt's ``/attempt/outcome`` JSON (success, reason, object, level,
    #: policy, timings, ...); with ``outcomes_only`` the only thing read
    outcomes: list[dict[str, Any]] = field(default_factory=list)

    @property
    def is_trial(self) -> bool:
        """Whether the file is a trial log at all: it has the run metadata of a format this
        version reads, or at least one attempt outcome (a log cut inside its first bytes has
        neither)."""
        return self.metadata.get("format") in READABLE_FORMATS or bool(self.outcomes)

    def not_trial_reason(self) -> str | None:
        """Why this is not a trial log to read (None when it is one): a complete MCAP file
        without run metadata or attempts, another format version, or damage before either."""
        fmt = self.metadata.get("format")
        if self.outcomes or fmt in READABLE_FORMATS:
            return None
        if fmt is not None:
            return (
                f"{self.path}: trial log format {fmt!r}, this version reads "
                f"{' and '.join(map(repr, READABLE_FORMATS))}; read it with the version that "
                "wrote it"
            )
        if not self.intact and self.error:
            return f"{self.path}: no run metadata or attempt could be read ({self.error})"
        return (
            f"{self.path}: an MCAP file but not a trial log (no 'run' metadata, no "
            f"{TOPIC_OUTCOME} messages): pass a log written by deploy pick-all / pick --log"
        )


#: outcome fields the readers depend on, with their JSON types
_OUTCOME_FIELDS: dict[str, tuple[type, ...]] = {
    "index": (int,),
    "success": (bool,),
    "object_id": (int,),
}


def check_outcome(out: Any) -> dict[str, Any]:
    """``out`` if it is an attempt outcome the readers can count, else ValueError saying
    which field is missing or of the wrong type."""
    if not isinstance(out, dict):
        raise ValueError(f"outcome is a JSON {type(out).__name__}, not an object")
    for key, types in _OUTCOME_FIELDS.items():
        v = out.get(key)
        # bool is an int in Python: an index or object id of true/false is malformed
        if v is None or not isinstance(v, types) or (bool not in types and isinstance(v, bool)):
            raise ValueError(f"outcome field {key!r} is {v!r}, expected {types[0].__name__}")
    for key in ("level", "policy", "reason", "object_name"):
        if key in out and not isinstance(out[key], str):
            raise ValueError(f"outcome field {key!r} is {out[key]!r}, expected a string")
    return out


def _rebuild(msgs: dict[str, list[Any]], out: dict[str, Any]) -> AttemptRecord:
    """An AttemptRecord from one attempt's decoded messages and its outcome JSON."""

    def one(topic: str, required: bool = True, first: bool = False) -> Any:
        got = msgs.get(topic, [])
        if not got:
            if required:
                raise ValueError(f"attempt {out.get('index')} has no {topic} message")
            return None
        return got[0] if first else got[-1]

    rgb_msg = one(TOPIC_RGB)
    stamp, frame = rm.from_header(rgb_msg.header)
    K, _, _ = rm.from_camera_info(one(TOPIC_INFO))
    # the frame's joint state is the attempt's first; the executed samples follow it
    js = rm.from_joint_state(one(TOPIC_JOINTS, first=True))
    seg_msg = one(TOPIC_SEG, required=False)
    inst_msg = one(TOPIC_INSTANCES, required=False)
    obs = RobotObservation(
        rgb=rm.from_rgb_image(rgb_msg),
        depth=rm.from_depth_image(depth_msg := one(TOPIC_DEPTH)),
        K=K,
        cam_to_world=np.array(out["cam_to_world"], dtype=float),
        joint_names=js.names,
        joint_positions=js.positions,
        stamp_ns=stamp,
        seg=None if seg_msg is None else rm.from_label_image(seg_msg),
        frame_id=frame,
        depth_encoding=depth_msg.encoding,
    )
    points, colours = rm.from_point_cloud2(one(TOPIC_CLOUD))
    positions, rotations = rm.from_pose_array(one(TOPIC_CANDIDATES))
    scores = rm.from_float32_array(one(TOPIC_SCORES))
    objects = np.array(out["candidate_objects"], dtype=np.int64)
    if not len(positions) == len(scores) == len(objects):
        raise ValueError(
            f"attempt {out['index']}: {len(positions)} candidates, {len(scores)} scores, "
            f"{len(objects)} object ids"
        )
    tf_all = rm.from_tf_message(one(TOPIC_TF), parent=WORLD)
    missing = [f for f in out["tf_frames"] if f not in tf_all]
    if missing:
        raise ValueError(f"attempt {out['index']}: /tf lacks frames {missing}")
    sealed = [rm.from_bool(m) for m in msgs.get(TOPIC_VACUUM, [])]
    if len(sealed) != len(out["vacuum_on"]):
        raise ValueError(
            f"attempt {out['index']}: {len(sealed)} /vacuum/state messages for "
            f"{len(out['vacuum_on'])} vacuum events"
        )
    plan, executed = one(TOPIC_PLAN, False), one(TOPIC_EXECUTED, False)
    views = _rebuild_views(msgs, out, js)
    return AttemptRecord(
        index=int(out["index"]),
        stamp_ns=int(out["stamp_ns"]),
        observation=obs,
        cloud_points=points,
        cloud_rgb=colours if out.get("cloud_has_rgb", colours is not None) else None,
        candidate_positions=positions,
        candidate_rotations=rotations,
        candidate_scores=scores,
        candidate_objects=objects,
        chosen=int(out["chosen"]),
        planned=None if plan is None else rm.from_ros_joint_trajectory(plan),
        executed=None if executed is None else rm.from_ros_joint_trajectory(executed),
        vacuum=[
            VacuumEvent(t=float(t), on=bool(on), sealed=s)
            for t, on, s in zip(out["vacuum_t"], out["vacuum_on"], sealed, strict=True)
        ],
        tf={f: tf_all[f] for f in out["tf_frames"]},
        success=bool(out["success"]),
        reason=str(out["reason"]),
        object_id=int(out["object_id"]),
        object_name=str(out.get("object_name", "")),
        level=str(out.get("level", "")),
        scene=str(out.get("scene", "")),
        policy=str(out.get("policy", "")),
        timings={str(k): float(v) for k, v in out.get("timings", {}).items()},
        instances=None if inst_msg is None else rm.from_label_image(inst_msg),
        segmenter=str(out.get("segmenter", "")),
        details=dict(out.get("details") or {}),
        views=views,
    )


def _rebuild_views(msgs: dict[str, list[Any]], out: dict[str, Any], js) -> list[ViewFrame]:
    """The further head views of a multi-view attempt (none: [])."""
    rgbs = msgs.get(TOPIC_VIEW_RGB, [])
    if not rgbs:
        return []
    infos, depths = msgs.get(TOPIC_VIEW_INFO, []), msgs.get(TOPIC_VIEW_DEPTH, [])
    insts, segs = msgs.get(TOPIC_VIEW_INSTANCES, []), msgs.get(TOPIC_VIEW_SEG, [])
    about = ((out.get("details") or {}).get("views") or [])[1:]
    if not len(rgbs) == len(infos) == len(depths) == len(insts) == len(about) or (
        segs and len(segs) != len(rgbs)
    ):
        raise ValueError(
            f"attempt {out.get('index')}: {len(rgbs)} view images, {len(infos)} camera infos, "
            f"{len(depths)} depths, {len(insts)} instance images, {len(about)} view records"
        )
    views = []
    for k, m in enumerate(rgbs):
        stamp, frame = rm.from_header(m.header)
        obs = RobotObservation(
            rgb=rm.from_rgb_image(m),
            depth=rm.from_depth_image(depths[k]),
            K=rm.from_camera_info(infos[k])[0],
            cam_to_world=np.array(about[k]["cam_to_world"], dtype=float),
            joint_names=js.names,
            joint_positions=js.positions,
            stamp_ns=stamp,
            seg=rm.from_label_image(segs[k]) if segs else None,
            frame_id=frame,
            depth_encoding=depths[k].encoding,
        )
        head = about[k].get("head")
        views.append(
            ViewFrame(obs, rm.from_label_image(insts[k]), None if head is None else np.array(head))
        )
    return views


class _Truncated(EndOfFile):
    def __init__(self, pos: int, need: int, left: int) -> None:
        super().__init__(f"a record at byte {pos} needs {need} bytes but only {left} remain")


class _BoundedFile:
    """A binary file whose reads past the end raise :class:`_Truncated` instead of coming
    back short (and before a damaged length can make the reader allocate gigabytes)."""

    def __init__(self, f: Any, size: int) -> None:
        self._f, self._size = f, size

    def read(self, n: int = -1) -> bytes:
        pos = self._f.tell()
        left = self._size - pos
        if n < 0:
            n = left
        if n > left:
            raise _Truncated(pos, n, left)
        return self._f.read(n)


def check_trial_path(p: str | Path) -> None:
    """Raise :class:`TrialLogError` naming ``p`` unless it is an existing MCAP file (cheap:
    reads 8 bytes; for checking every input before reading any)."""
    _check_mcap(Path(p))


def _check_mcap(p: Path) -> None:
    if not p.exists():
        raise TrialLogError(f"trial log {p} does not exist: check the path (and the run's --log)")
    if not p.is_file():
        raise TrialLogError(f"trial log {p} is not a file: pass the .mcap file itself")
    try:
        with open(p, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as e:
        raise TrialLogError(f"cannot read trial log {p}: {e.strerror or e}") from None
    if head != MCAP_MAGIC:
        raise TrialLogError(
            f"{p} is not an MCAP file (no MCAP magic at the start): pass a log written by "
            "deploy.log.trial_log.TrialLogger"
        )


def read_trials(path: str | Path, outcomes_only: bool = False) -> TrialFile:
    """Every complete attempt of a trial log (one whose ``/attempt/outcome`` was read).

    A truncated or corrupt file does not raise: the attempts before the damage come back
    with ``intact=False`` and ``error`` saying what happened. A missing or non-MCAP path
    raises :class:`TrialLogError`. ``outcomes_only``: decode only the outcome of each
    attempt (``TrialFile.outcomes``; ``attempts`` stays empty): what a report needs, at a
    fraction of the cost of decoding images and clouds. CRCs are checked either way.
    """
    p = Path(path)
    _check_mcap(p)
    metadata: dict[str, Any] = {}
    attempts: list[AttemptRecord] = []
    outcomes: list[dict[str, Any]] = []
    topics: set[str] = set()
    problems: list[str] = []
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    pending: dict[str, list[Any]] = defaultdict(list)
    footer = False
    fatal: str | None = None
    n_outcome = 0

    def where() -> str:
        if not outcomes:
            return "before the first complete attempt"
        return f"after {len(outcomes)} complete attempt(s) (last index {outcomes[-1].get('index')})"

    with open(p, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        reader = StreamReader(_BoundedFile(f, size), validate_crcs=True, record_size_limit=None)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                    topics.add(record.topic)
                elif isinstance(record, Metadata) and record.name == "run":
                    metadata.update(decode_metadata(record.metadata))
                elif isinstance(record, Footer):
                    footer = True
                elif isinstance(record, Message):
                    ch = channels.get(record.channel_id)
                    if ch is None:
                        raise ValueError(f"message on unknown channel {record.channel_id}")
                    schema = schemas.get(ch.schema_id)
                    if schema is None or ch.topic not in TOPIC_TYPES:
                        continue  # not ours: keep the file readable with extra topics
                    if outcomes_only and ch.topic != TOPIC_OUTCOME:
                        pending[ch.topic].append(None)  # counted, not decoded
                        continue
                    pending[ch.topic].append(rm.deserialize(record.data, schema.name))
                    if ch.topic == TOPIC_OUTCOME:
                        msgs, pending = pending, defaultdict(list)
                        n_outcome += 1
                        try:
                            out = check_outcome(json.loads(rm.from_string(msgs[TOPIC_OUTCOME][-1])))
                            if not outcomes_only:
                                attempts.append(_rebuild(msgs, out))
                            outcomes.append(out)
                        except (ValueError, KeyError, TypeError) as e:
                            # JSONDecodeError is a ValueError: one bad record, the rest count
                            problems.append(
                                f"attempt skipped {where()}: {TOPIC_OUTCOME} message "
                                f"#{n_outcome} (log time {record.log_time} ns): {e}"
                            )
        except EndOfFile as e:
            if not footer:
                cut = f" ({e})" if str(e) else ""
                fatal = (
                    f"file truncated {where()}: it ends without the MCAP footer{cut}; the "
                    "writer crashed, was killed or is still writing"
                )
            else:
                fatal = "file truncated in its final magic bytes; all attempts were read"
        except Exception as e:  # a damaged file must not raise
            fatal = f"file corrupt {where()}: {type(e).__name__}: {e}"
    if fatal is not None and any(pending.values()):
        n = sum(len(v) for v in pending.values())
        fatal += f"; {n} message(s) of an unfinished attempt were dropped"
    errors = problems + ([fatal] if fatal else [])
    return TrialFile(
        metadata=metadata,
        attempts=attempts,
        intact=footer and not errors,
        error="; ".join(errors) if errors else None,
        topics=topics,
        path=str(p),
        outcomes=outcomes,
    )
