"""Pure conversions between the deploy types and ROS 2 Jazzy messages.

Messages are the ``rosbags`` typestore classes of ROS 2 Jazzy (:data:`TYPESTORE`); they have
the same fields as rclpy's, so :mod:`deploy.ros.ros2_fetch` copies rclpy messages to and from
these before calling anything here. Every ``to_*`` function has a ``from_*`` inverse, and the
pair round-trips through CDR bytes (:func:`serialize` / :func:`deserialize`).

Conventions at this boundary: SI units (metres, seconds), stamps as integer nanoseconds,
quaternions ``wxyz`` on our side and ``xyzw`` in the messages, poses as 4x4 matrices, grasp
rotations as 3x3 matrices whose columns are [approach, major, minor]. Bad input (wrong
encoding, wrong shape, a matrix that is no rotation) raises :class:`ValueError` saying what
was wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from deploy.types import JointTrajectory, RobotObservation
from sim.transforms import matrix_to_quat_wxyz, quat_wxyz_to_matrix

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
"""The ROS 2 Jazzy typestore every message here comes from."""

_T = TYPESTORE.types
Time = _T["builtin_interfaces/msg/Time"]
Duration = _T["builtin_interfaces/msg/Duration"]
Header = _T["std_msgs/msg/Header"]
Bool = _T["std_msgs/msg/Bool"]
String = _T["std_msgs/msg/String"]
Float32MultiArray = _T["std_msgs/msg/Float32MultiArray"]
MultiArrayLayout = _T["std_msgs/msg/MultiArrayLayout"]
MultiArrayDimension = _T["std_msgs/msg/MultiArrayDimension"]
Image = _T["sensor_msgs/msg/Image"]
CameraInfo = _T["sensor_msgs/msg/CameraInfo"]
RegionOfInterest = _T["sensor_msgs/msg/RegionOfInterest"]
JointState = _T["sensor_msgs/msg/JointState"]
PointCloud2 = _T["sensor_msgs/msg/PointCloud2"]
PointField = _T["sensor_msgs/msg/PointField"]
RosJointTrajectory = _T["trajectory_msgs/msg/JointTrajectory"]
JointTrajectoryPoint = _T["trajectory_msgs/msg/JointTrajectoryPoint"]
Point = _T["geometry_msgs/msg/Point"]
Quaternion = _T["geometry_msgs/msg/Quaternion"]
Vector3 = _T["geometry_msgs/msg/Vector3"]
Pose = _T["geometry_msgs/msg/Pose"]
PoseStamped = _T["geometry_msgs/msg/PoseStamped"]
PoseArray = _T["geometry_msgs/msg/PoseArray"]
Transform = _T["geometry_msgs/msg/Transform"]
TransformStamped = _T["geometry_msgs/msg/TransformStamped"]
TFMessage = _T["tf2_msgs/msg/TFMessage"]

_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1
_ROT_TOL = 1e-3  #: max deviation of R^T R from I and of det R from 1 accepted as a rotation


# ----------------------------------------------------------------------------- serialisation


def serialize(msg: Any, typename: str | None = None) -> bytes:
    """CDR bytes (little endian, with the 4-byte encapsulation header) of a message."""
    typename = typename or msg.__msgtype__
    return bytes(TYPESTORE.serialize_cdr(msg, typename))


def deserialize(data: bytes | memoryview, typename: str) -> Any:
    """A message from CDR bytes."""
    return TYPESTORE.deserialize_cdr(data, typename)


@cache
def msgdef_text(typename: str) -> str:
    """The full ROS 2 message definition of ``typename`` (``pkg/msg/Name``), with every
    nested type after ``====`` separators, as MCAP ``ros2msg`` schemas carry it."""
    if typename not in TYPESTORE.types:
        raise ValueError(f"{typename!r} is not a ROS 2 Jazzy message type known to rosbags")
    return TYPESTORE.generate_msgdef(typename, ros_version=2)[0]


def _check_type(msg: Any, typename: str) -> None:
    got = getattr(msg, "__msgtype__", None)
    if got is not None and got != typename:
        raise ValueError(f"expected a {typename} message, got {got}")


# ----------------------------------------------------------------------------- time, header


def to_time(stamp_ns: int) -> Any:
    """builtin_interfaces/Time from integer nanoseconds (sec may be negative, nanosec >= 0)."""
    stamp_ns = int(stamp_ns)
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    if not _INT32_MIN <= sec <= _INT32_MAX:
        raise ValueError(f"stamp {stamp_ns} ns does not fit builtin_interfaces/Time (int32 s)")
    return Time(sec=sec, nanosec=nanosec)


def from_time(msg: Any) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time (or Duration)."""
    return int(msg.sec) * 1_000_000_000 + int(msg.nanosec)


def to_duration(seconds: float) -> Any:
    """builtin_interfaces/Duration from seconds (rounded to the nearest ns)."""
    ns = int(round(float(seconds) * 1e9))
    sec, nanosec = divmod(ns, 1_000_000_000)
    if not _INT32_MIN <= sec <= _INT32_MAX:
        raise ValueError(f"duration {seconds} s does not fit builtin_interfaces/Duration")
    return Duration(sec=sec, nanosec=nanosec)


def from_duration(msg: Any) -> float:
    """Seconds of a builtin_interfaces/Duration."""
    return from_time(msg) / 1e9


def to_header(stamp_ns: int, frame_id: str = "") -> Any:
    """std_msgs/Header stamped at ``stamp_ns`` in ``frame_id``."""
    return Header(stamp=to_time(stamp_ns), frame_id=str(frame_id))


def from_header(msg: Any) -> tuple[int, str]:
    """(stamp ns, frame_id) of a std_msgs/Header."""
    _check_type(msg, "std_msgs/msg/Header")
    return from_time(msg.stamp), str(msg.frame_id)


# ----------------------------------------------------------------------------- std_msgs


def to_bool(value: bool) -> Any:
    """std_msgs/Bool."""
    return Bool(data=bool(value))


def from_bool(msg: Any) -> bool:
    _check_type(msg, "std_msgs/msg/Bool")
    return bool(msg.data)


def to_string(text: str) -> Any:
    """std_msgs/String."""
    if not isinstance(text, str):
        raise ValueError(f"std_msgs/String needs a str, got {type(text).__name__}")
    return String(data=text)


def from_string(msg: Any) -> str:
    _check_type(msg, "std_msgs/msg/String")
    return str(msg.data)


def to_float32_array(values: np.ndarray, label: str = "") -> Any:
    """std_msgs/Float32MultiArray of a 1-D array (one dimension named ``label``)."""
    v = np.asarray(values, dtype=np.float32)
    if v.ndim != 1:
        raise ValueError(f"Float32MultiArray here takes a 1-D array, got shape {v.shape}")
    dim = MultiArrayDimension(label=label, size=len(v), stride=len(v))
    return Float32MultiArray(layout=MultiArrayLayout(dim=[dim], data_offset=0), data=v.copy())


def from_float32_array(msg: Any) -> np.ndarray:
    """The float32 values of a std_msgs/Float32MultiArray (1-D copy, data_offset applied)."""
    _check_type(msg, "std_msgs/msg/Float32MultiArray")
    return np.array(msg.data, dtype=np.float32)[int(msg.layout.data_offset) :]


# ----------------------------------------------------------------------------- images

_RGB_ENCODINGS = {"rgb8": False, "bgr8": True}  # encoding -> channels reversed
_DEPTH_ENCODINGS = {"32FC1": np.dtype("<f4"), "16UC1": np.dtype("<u2")}


def _image(data: np.ndarray, encoding: str, stamp_ns: int, frame_id: str) -> Any:
    h, w = data.shape[:2]
    flat = np.ascontiguousarray(data).view(np.uint8).reshape(-1)
    return Image(
        header=to_header(stamp_ns, frame_id),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=flat.size // h if h else 0,
        data=flat.copy(),
    )


def _image_rows(msg: Any, bytes_per_pixel: int) -> np.ndarray:
    """The (H, W*bpp) uint8 pixel bytes of an Image, row padding (step) removed."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * bytes_per_pixel
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if step < row:
        raise ValueError(f"Image step {step} is smaller than width*bytes per pixel = {row}")
    if data.size < h * step:
        raise ValueError(
            f"Image data has {data.size} bytes, {msg.encoding} {w}x{h} with step {step} "
            f"needs {h * step}"
        )
    return data[: h * step].reshape(h, step)[:, :row]


def to_rgb_image(rgb: np.ndarray, stamp_ns: int, frame_id: str) -> Any:
    """sensor_msgs/Image ``rgb8`` from a uint8 (H,W,3) array."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"colour image must be (H,W,3), got shape {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise ValueError(f"colour image must be uint8, got {rgb.dtype}")
    return _image(rgb, "rgb8", stamp_ns, frame_id)


def from_rgb_image(msg: Any) -> np.ndarray:
    """uint8 (H,W,3) RGB from a sensor_msgs/Image in ``rgb8`` or ``bgr8``."""
    _check_type(msg, "sensor_msgs/msg/Image")
    if msg.encoding not in _RGB_ENCODINGS:
        raise ValueError(
            f"colour image encoding {msg.encoding!r} is not supported: use rgb8 or bgr8"
        )
    px = _image_rows(msg, 3).reshape(int(msg.height), int(msg.width), 3)
    return np.array(px[..., ::-1] if _RGB_ENCODINGS[msg.encoding] else px, order="C")


def to_depth_image(depth: np.ndarray, stamp_ns: int, frame_id: str, encoding: str = "32FC1") -> Any:
    """sensor_msgs/Image of a float (H,W) depth map in metres (0 = no return).

    ``32FC1`` stores metres; ``16UC1`` stores whole millimetres, as OpenNI drivers publish.
    """
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ValueError(f"depth image must be (H,W), got shape {d.shape}")
    if encoding == "32FC1":
        return _image(d.astype("<f4"), encoding, stamp_ns, frame_id)
    if encoding == "16UC1":
        mm = np.round(np.where(np.isfinite(d), d, 0.0).astype(float) * 1000.0)
        if mm.size and (mm.min() < 0 or mm.max() > 65535):
            raise ValueError("depth outside 0..65.535 m cannot be stored as 16UC1 millimetres")
        return _image(mm.astype("<u2"), encoding, stamp_ns, frame_id)
    raise ValueError(f"depth encoding {encoding!r} is not supported: use 32FC1 or 16UC1")


def from_depth_image(msg: Any) -> np.ndarray:
    """float32 (H,W) depth in metres from ``32FC1`` (m) or ``16UC1`` (mm) images.

    Non-finite depths (NaN, inf: drivers' "no return") become 0, the convention of
    :class:`~deploy.types.RobotObservation`.
    """
    _check_type(msg, "sensor_msgs/msg/Image")
    dtype = _DEPTH_ENCODINGS.get(msg.encoding)
    if dtype is None:
        raise ValueError(
            f"depth image encoding {msg.encoding!r} is not supported: use 32FC1 (metres) "
            "or 16UC1 (millimetres)"
        )
    if msg.is_bigendian:
        dtype = dtype.newbyteorder(">")
    rows = np.ascontiguousarray(_image_rows(msg, dtype.itemsize))
    d = rows.view(dtype).reshape(int(msg.height), int(msg.width)).astype(np.float32)
    if msg.encoding == "16UC1":
        d = d / np.float32(1000.0)
    return np.where(np.isfinite(d), d, np.float32(0.0)).astype(np.float32)


def to_label_image(seg: np.ndarray, stamp_ns: int, frame_id: str) -> Any:
    """sensor_msgs/Image ``mono16`` of an integer (H,W) id map (0..65535, exact): an
    encoding Foxglove displays, unlike 32SC1."""
    s = np.asarray(seg)
    if s.ndim != 2 or not np.issubdtype(s.dtype, np.integer):
        raise ValueError(f"label image must be an integer (H,W) array, got {s.dtype} {s.shape}")
    if s.size and (s.min() < 0 or s.max() > 65535):
        raise ValueError(f"label ids must be in 0..65535 for mono16, got {s.min()}..{s.max()}")
    return _image(s.astype("<u2"), "mono16", stamp_ns, frame_id)


def from_label_image(msg: Any) -> np.ndarray:
    """int32 (H,W) from a ``mono16`` (or, in older logs, ``32SC1``) sensor_msgs/Image."""
    _check_type(msg, "sensor_msgs/msg/Image")
    if msg.encoding == "mono16":
        dtype = np.dtype(">u2" if msg.is_bigendian else "<u2")
    elif msg.encoding == "32SC1":
        dtype = np.dtype(">i4" if msg.is_bigendian else "<i4")
    else:
        raise ValueError(f"label image encoding {msg.encoding!r} is not supported: use mono16")
    rows = np.ascontiguousarray(_image_rows(msg, dtype.itemsize))
    return rows.view(dtype).reshape(int(msg.height), int(msg.width)).astype(np.int32)


# ----------------------------------------------------------------------------- camera info


def to_camera_info(K: np.ndarray, width: int, height: int, stamp_ns: int, frame_id: str) -> Any:
    """sensor_msgs/CameraInfo of an undistorted pinhole camera (plumb_bob, zero distortion,
    R = I, P = [K | 0])."""
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise ValueError(f"intrinsics K must be (3,3), got shape {K.shape}")
    if int(width) <= 0 or int(height) <= 0:
        raise ValueError(f"camera size must be positive, got {width}x{height}")
    P = np.zeros((3, 4))
    P[:, :3] = K
    return CameraInfo(
        header=to_header(stamp_ns, frame_id),
        height=int(height),
        width=int(width),
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=K.reshape(9).copy(),
        r=np.eye(3).reshape(9),
        p=P.reshape(12),
        binning_x=0,
        binning_y=0,
        roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def from_camera_info(msg: Any) -> tuple[np.ndarray, int, int]:
    """(K (3,3), width, height) of a sensor_msgs/CameraInfo."""
    _check_type(msg, "sensor_msgs/msg/CameraInfo")
    k = np.array(msg.k, dtype=float)
    if k.size != 9:
        raise ValueError(f"CameraInfo.k must have 9 values, got {k.size}")
    K = k.reshape(3, 3)
    if K[2, 2] == 0:
        raise ValueError("CameraInfo.k is all zeros or not a pinhole matrix: camera not calibrated")
    return K, int(msg.width), int(msg.height)


# ----------------------------------------------------------------------------- joint state


@dataclass
class JointStateSample:
    """The content of a sensor_msgs/JointState (rad or m, rad/s or m/s, N·m or N)."""

    names: list[str]
    positions: np.ndarray
    velocities: np.ndarray  #: empty when not reported
    efforts: np.ndarray  #: empty when not reported
    stamp_ns: int = 0
    frame_id: str = ""

    def select(self, names: list[str]) -> np.ndarray:
        """Positions of ``names`` in that order (a joint state may list joints in any order)."""
        index = {n: i for i, n in enumerate(self.names)}
        missing = [n for n in names if n not in index]
        if missing:
            raise ValueError(f"joint state lacks joints {missing}; it has {self.names}")
        return self.positions[[index[n] for n in names]].copy()


def to_joint_state(
    names: list[str],
    positions: np.ndarray,
    stamp_ns: int,
    velocities: np.ndarray | None = None,
    efforts: np.ndarray | None = None,
    frame_id: str = "",
) -> Any:
    """sensor_msgs/JointState."""
    pos = np.asarray(positions, dtype=float).reshape(-1)
    if len(names) != len(pos):
        raise ValueError(f"{len(names)} joint names but {len(pos)} positions")
    arrays = []
    for label, a in (("velocities", velocities), ("efforts", efforts)):
        a = np.zeros(0) if a is None else np.asarray(a, dtype=float).reshape(-1)
        if a.size not in (0, len(names)):
            raise ValueError(f"{len(names)} joint names but {a.size} {label}")
        arrays.append(a.copy())
    return JointState(
        header=to_header(stamp_ns, frame_id),
        name=[str(n) for n in names],
        position=pos.copy(),
        velocity=arrays[0],
        effort=arrays[1],
    )


def from_joint_state(msg: Any) -> JointStateSample:
    _check_type(msg, "sensor_msgs/msg/JointState")
    names = [str(n) for n in msg.name]
    pos = np.array(msg.position, dtype=float)
    if len(pos) != len(names):
        raise ValueError(f"JointState has {len(names)} names but {len(pos)} positions")
    stamp, frame = from_header(msg.header)
    return JointStateSample(
        names,
        pos,
        np.array(msg.velocity, dtype=float),
        np.array(msg.effort, dtype=float),
        stamp,
        frame,
    )


# ----------------------------------------------------------------------------- point cloud

_PF_DTYPES = {
    1: np.dtype("i1"),
    2: np.dtype("u1"),
    3: np.dtype("<i2"),
    4: np.dtype("<u2"),
    5: np.dtype("<i4"),
    6: np.dtype("<u4"),
    7: np.dtype("<f4"),
    8: np.dtype("<f8"),
}


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """uint8 (N,3) colours to float32 (N,) holding 0x00RRGGBB bits, as PCL and ROS pack them."""
    c = np.asarray(rgb, dtype=np.uint32)
    packed = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    return packed.astype("<u4").view("<f4")


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pack_rgb` (accepts the float32 or the uint32 view)."""
    u = np.ascontiguousarray(packed).view("<u4") if packed.dtype.itemsize == 4 else packed
    u = u.astype(np.uint32)
    return np.stack([(u >> 16) & 255, (u >> 8) & 255, u & 255], axis=1).astype(np.uint8)


def to_point_cloud2(
    points: np.ndarray, rgb: np.ndarray | None, stamp_ns: int, frame_id: str = "world"
) -> Any:
    """sensor_msgs/PointCloud2 (unorganised, height 1) with float32 x, y, z (m) and, when
    ``rgb`` is given, a packed float32 ``rgb`` field."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N,3), got shape {pts.shape}")
    n = len(pts)
    names = ["x", "y", "z"]
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != (n, 3):
            raise ValueError(f"colours must be (N,3) = ({n},3) like the points, got {rgb.shape}")
        if rgb.dtype != np.uint8:
            raise ValueError(f"colours must be uint8, got {rgb.dtype}")
        names.append("rgb")
    dtype = np.dtype({"names": names, "formats": ["<f4"] * len(names)})
    rec = np.zeros(n, dtype=dtype)
    rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if rgb is not None:
        rec["rgb"] = pack_rgb(rgb)
    fields = [
        PointField(name=nm, offset=4 * i, datatype=PointField.FLOAT32, count=1)
        for i, nm in enumerate(names)
    ]
    return PointCloud2(
        header=to_header(stamp_ns, frame_id),
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=dtype.itemsize,
        row_step=dtype.itemsize * n,
        data=rec.view(np.uint8).reshape(-1).copy(),
        is_dense=bool(np.isfinite(pts).all()),
    )


def from_point_cloud2(msg: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """(points float32 (N,3) m, colours uint8 (N,3) or None) of a sensor_msgs/PointCloud2.

    Organised clouds (height > 1) are flattened row by row; no points are dropped, so
    NaN points of organised clouds stay NaN. Colour comes from an ``rgb`` or ``rgba``
    field (packed float32 or uint32).
    """
    _check_type(msg, "sensor_msgs/msg/PointCloud2")
    if msg.is_bigendian:
        raise ValueError("big-endian PointCloud2 is not supported")
    fields = {f.name: f for f in msg.fields}
    missing = [c for c in "xyz" if c not in fields]
    if missing:
        raise ValueError(f"PointCloud2 lacks fields {missing}; it has {sorted(fields)}")
    n = int(msg.width) * int(msg.height)
    step, row_step = int(msg.point_step), int(msg.row_step)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if n and data.size < (int(msg.height) - 1) * row_step + int(msg.width) * step:
        raise ValueError(f"PointCloud2 data has {data.size} bytes, too few for {n} points")
    if n:
        rows = data[: int(msg.height) * row_step].reshape(int(msg.height), row_step)
        buf = np.ascontiguousarray(rows[:, : int(msg.width) * step]).reshape(n, step)
    else:
        buf = np.zeros((0, max(step, 1)), np.uint8)

    def column(name: str) -> np.ndarray:
        f = fields[name]
        dt = _PF_DTYPES.get(int(f.datatype))
        if dt is None:
            raise ValueError(f"PointCloud2 field {name!r} has unknown datatype {f.datatype}")
        off = int(f.offset)
        if off + dt.itemsize > step:
            raise ValueError(f"PointCloud2 field {name!r} lies outside point_step {step}")
        return np.ascontiguousarray(buf[:, off : off + dt.itemsize]).view(dt).reshape(n)

    pts = np.stack([column(c).astype(np.float32) for c in "xyz"], axis=1).reshape(n, 3)
    colour = None
    for name in ("rgb", "rgba"):
        if name in fields:
            col = column(name)
            if col.dtype.itemsize != 4:
                raise ValueError(f"PointCloud2 field {name!r} must be a 4-byte packed colour")
            colour = unpack_rgb(col)
            break
    return pts, colour


# ----------------------------------------------------------------------------- trajectories


def drop_repeated_times(traj: JointTrajectory) -> JointTrajectory:
    """``traj`` without the samples whose time, to the nanosecond a Duration holds, is not
    later than the sample kept before them (the first sample at each time is kept).

    A joint_trajectory_controller rejects a trajectory whose ``time_from_start`` does not
    increase strictly; a sample repeated at the same time (e.g. where segments were joined)
    carries nothing a controller could follow. Decreasing times are an error, not a
    repetition: ValueError.
    """
    ns = np.round(np.asarray(traj.times, dtype=float) * 1e9).astype(np.int64)
    if len(ns) > 1 and np.any(np.diff(ns) < 0):
        raise ValueError("trajectory times must not decrease")
    keep = np.ones(len(ns), dtype=bool)
    # times do not decrease: a sample later than its predecessor is later than all kept ones
    keep[1:] = np.diff(ns) > 0
    if keep.all():
        return traj
    return JointTrajectory(
        list(traj.joint_names),
        np.asarray(traj.times)[keep],
        np.asarray(traj.positions)[keep],
        np.asarray(traj.velocities)[keep],
        np.asarray(traj.accelerations)[keep],
    )


def to_ros_joint_trajectory(traj: JointTrajectory, stamp_ns: int = 0, frame_id: str = "") -> Any:
    """trajectory_msgs/JointTrajectory (a zero stamp means "start now" to controllers).

    Times are copied as they are (they must not decrease); pass the trajectory through
    :func:`drop_repeated_times` first where a controller or a log needs them strictly
    increasing."""
    n, t = len(traj.joint_names), len(traj.times)
    for label in ("positions", "velocities", "accelerations"):
        a = np.asarray(getattr(traj, label))
        if a.shape != (t, n):
            raise ValueError(f"trajectory {label} must be (T,n) = ({t},{n}), got {a.shape}")
    times = np.asarray(traj.times, dtype=float)
    if t > 1 and np.any(np.diff(times) < 0):
        raise ValueError("trajectory times must not decrease")
    points = [
        JointTrajectoryPoint(
            positions=np.asarray(traj.positions[i], dtype=float).copy(),
            velocities=np.asarray(traj.velocities[i], dtype=float).copy(),
            accelerations=np.asarray(traj.accelerations[i], dtype=float).copy(),
            effort=np.zeros(0),
            time_from_start=to_duration(times[i]),
        )
        for i in range(t)
    ]
    return RosJointTrajectory(
        header=to_header(stamp_ns, frame_id),
        joint_names=[str(j) for j in traj.joint_names],
        points=points,
    )


def from_ros_joint_trajectory(msg: Any) -> JointTrajectory:
    """Our JointTrajectory from trajectory_msgs/JointTrajectory; missing velocities or
    accelerations (empty in a point) become zeros."""
    _check_type(msg, "trajectory_msgs/msg/JointTrajectory")
    names = [str(j) for j in msg.joint_names]
    n, t = len(names), len(msg.points)
    out = {k: np.zeros((t, n)) for k in ("positions", "velocities", "accelerations")}
    times = np.zeros(t)
    for i, p in enumerate(msg.points):
        times[i] = from_duration(p.time_from_start)
        for key, field in (
            ("positions", "positions"),
            ("velocities", "velocities"),
            ("accelerations", "accelerations"),
        ):
            v = np.asarray(getattr(p, field), dtype=float)
            if v.size == n:
                out[key][i] = v
            elif v.size != 0 or key == "positions":
                raise ValueError(f"trajectory point {i} has {v.size} {field} for {n} joints")
    return JointTrajectory(names, times, out["positions"], out["velocities"], out["accelerations"])


# ----------------------------------------------------------------------------- poses


def _as_rotation(r: np.ndarray) -> np.ndarray:
    r = np.asarray(r, dtype=float)
    if r.shape != (3, 3):
        raise ValueError(f"rotation must be (3,3), got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("rotation has non-finite entries")
    if np.abs(r.T @ r - np.eye(3)).max() > _ROT_TOL or abs(np.linalg.det(r) - 1) > _ROT_TOL:
        raise ValueError("matrix is not a rotation (not orthonormal with det +1)")
    return r


def _as_pose_matrix(pose: np.ndarray, rotation: np.ndarray | None) -> np.ndarray:
    """4x4 from a 4x4 or from a position (3,) plus a 3x3 rotation."""
    p = np.asarray(pose, dtype=float)
    t = np.eye(4)
    if rotation is None:
        if p.shape != (4, 4):
            raise ValueError(
                f"pose must be a 4x4 matrix (or a position plus rotation), got {p.shape}"
            )
        if not np.allclose(p[3], [0, 0, 0, 1]):
            raise ValueError("pose matrix's last row must be [0, 0, 0, 1]")
        t[:3, :3] = _as_rotation(p[:3, :3])
        t[:3, 3] = p[:3, 3]
        return t
    if p.shape != (3,):
        raise ValueError(f"position must be (3,), got shape {p.shape}")
    t[:3, :3] = _as_rotation(rotation)
    t[:3, 3] = p
    return t


def quat_xyzw_from_matrix(r: np.ndarray) -> np.ndarray:
    """ROS-order (x, y, z, w) quaternion of a rotation matrix, w >= 0."""
    return matrix_to_quat_wxyz(_as_rotation(r))[[1, 2, 3, 0]]


def matrix_from_quat_xyzw(q: Any) -> np.ndarray:
    """3x3 rotation from a geometry_msgs/Quaternion (or x, y, z, w values); normalises."""
    xyzw = np.array([q.x, q.y, q.z, q.w] if hasattr(q, "w") else q, dtype=float)
    norm = np.linalg.norm(xyzw)
    if not np.isfinite(norm) or norm < 1e-6:
        raise ValueError(f"quaternion {xyzw.tolist()} (xyzw) has no direction: not a rotation")
    return quat_wxyz_to_matrix((xyzw / norm)[[3, 0, 1, 2]])


def to_pose(pose: np.ndarray, rotation: np.ndarray | None = None) -> Any:
    """geometry_msgs/Pose from a 4x4, or from a position (3,) and a 3x3 rotation."""
    t = _as_pose_matrix(pose, rotation)
    x, y, z, w = quat_xyzw_from_matrix(t[:3, :3])
    return Pose(
        position=Point(x=float(t[0, 3]), y=float(t[1, 3]), z=float(t[2, 3])),
        orientation=Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)),
    )


def from_pose(msg: Any) -> np.ndarray:
    """4x4 from a geometry_msgs/Pose."""
    _check_type(msg, "geometry_msgs/msg/Pose")
    t = np.eye(4)
    t[:3, :3] = matrix_from_quat_xyzw(msg.orientation)
    t[:3, 3] = [msg.position.x, msg.position.y, msg.position.z]
    return t


def to_pose_stamped(
    pose: np.ndarray, stamp_ns: int, frame_id: str, rotation: np.ndarray | None = None
) -> Any:
    """geometry_msgs/PoseStamped (pose as in :func:`to_pose`)."""
    return PoseStamped(header=to_header(stamp_ns, frame_id), pose=to_pose(pose, rotation))


def from_pose_stamped(msg: Any) -> tuple[np.ndarray, int, str]:
    """(4x4, stamp ns, frame_id) of a geometry_msgs/PoseStamped."""
    _check_type(msg, "geometry_msgs/msg/PoseStamped")
    stamp, frame = from_header(msg.header)
    return from_pose(msg.pose), stamp, frame


def to_pose_array(
    positions: np.ndarray, rotations: np.ndarray, stamp_ns: int, frame_id: str = "world"
) -> Any:
    """geometry_msgs/PoseArray from (K,3) positions and (K,3,3) rotations, in order."""
    pos = np.asarray(positions, dtype=float)
    rot = np.asarray(rotations, dtype=float)
    if pos.size == 0 and rot.size == 0:
        pos, rot = np.zeros((0, 3)), np.zeros((0, 3, 3))
    if pos.ndim != 2 or pos.shape[1] != 3 or rot.shape != (len(pos), 3, 3):
        raise ValueError(
            f"poses need (K,3) positions and (K,3,3) rotations, got {pos.shape} and {rot.shape}"
        )
    return PoseArray(
        header=to_header(stamp_ns, frame_id),
        poses=[to_pose(p, r) for p, r in zip(pos, rot, strict=True)],
    )


def from_pose_array(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    """((K,3) positions, (K,3,3) rotations) of a geometry_msgs/PoseArray."""
    _check_type(msg, "geometry_msgs/msg/PoseArray")
    mats = [from_pose(p) for p in msg.poses]
    if not mats:
        return np.zeros((0, 3)), np.zeros((0, 3, 3))
    m = np.stack(mats)
    return m[:, :3, 3].copy(), m[:, :3, :3].copy()


# ----------------------------------------------------------------------------- tf


def to_transform_stamped(pose: np.ndarray, child: str, parent: str, stamp_ns: int) -> Any:
    """geometry_msgs/TransformStamped: ``pose`` (4x4) of ``child`` in ``parent``."""
    t = _as_pose_matrix(pose, None)
    x, y, z, w = quat_xyzw_from_matrix(t[:3, :3])
    return TransformStamped(
        header=to_header(stamp_ns, parent),
        child_frame_id=str(child),
        transform=Transform(
            translation=Vector3(x=float(t[0, 3]), y=float(t[1, 3]), z=float(t[2, 3])),
            rotation=Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)),
        ),
    )


def from_transform_stamped(msg: Any) -> tuple[np.ndarray, str, str, int]:
    """(4x4 pose of child in parent, child, parent, stamp ns) of a TransformStamped."""
    _check_type(msg, "geometry_msgs/msg/TransformStamped")
    t = np.eye(4)
    t[:3, :3] = matrix_from_quat_xyzw(msg.transform.rotation)
    tr = msg.transform.translation
    t[:3, 3] = [tr.x, tr.y, tr.z]
    stamp, parent = from_header(msg.header)
    return t, str(msg.child_frame_id), parent, stamp


def to_tf_message(frames: dict[str, np.ndarray], stamp_ns: int, parent: str = "world") -> Any:
    """tf2_msgs/TFMessage: each frame's 4x4 pose in ``parent``."""
    bad = [k for k in frames if k == parent]
    if bad:
        raise ValueError(f"frame {parent!r} cannot be its own child in a TFMessage")
    return TFMessage(
        transforms=[to_transform_stamped(m, k, parent, stamp_ns) for k, m in frames.items()]
    )


def from_tf_message(msg: Any, parent: str | None = None) -> dict[str, np.ndarray]:
    """child frame -> 4x4 pose in its parent; with ``parent`` only that parent's children."""
    _check_type(msg, "tf2_msgs/msg/TFMessage")
    out: dict[str, np.ndarray] = {}
    for ts in msg.transforms:
        m, child, par, _ = from_transform_stamped(ts)
        if parent is None or par == parent:
            out[child] = m
    return out


# ----------------------------------------------------------------------------- observation


def observation_from_msgs(
    rgb_msg: Any,
    depth_msg: Any,
    info_msg: Any,
    cam_to_world: np.ndarray,
    joint_msg: Any,
    joint_names: list[str] | None = None,
) -> RobotObservation:
    """A RobotObservation from the head camera's messages, the camera pose (4x4, world frame,
    OpenCV axes, e.g. from TF to the optical frame) and a joint state.

    Checks that colour, depth and camera info agree in size; the stamp is the colour image's.
    With ``joint_names`` only those joints are kept, in that order.
    """
    rgb = from_rgb_image(rgb_msg)
    depth = from_depth_image(depth_msg)
    K, w, h = from_camera_info(info_msg)
    if rgb.shape[:2] != depth.shape or rgb.shape[:2] != (h, w):
        raise ValueError(
            f"colour {rgb.shape[1]}x{rgb.shape[0]}, depth {depth.shape[1]}x{depth.shape[0]} "
            f"and camera info {w}x{h} disagree: subscribe to the registered depth topic"
        )
    js = from_joint_state(joint_msg)
    names = list(joint_names) if joint_names is not None else js.names
    stamp, frame = from_header(rgb_msg.header)
    return RobotObservation(
        rgb=rgb,
        depth=depth,
        K=K,
        cam_to_world=_as_pose_matrix(cam_to_world, None),
        joint_names=names,
        joint_positions=js.select(names),
        stamp_ns=stamp,
        frame_id=frame,
        depth_encoding=depth_msg.encoding,
    )
