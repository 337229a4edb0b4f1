"""Conversions of deploy.ros.messages, each round-tripped through CDR bytes of the Jazzy types."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from deploy.ros import messages as rm
from deploy.types import JointTrajectory


def cdr(msg):
    """msg -> CDR bytes -> a new message of the same Jazzy type."""
    data = rm.serialize(msg)
    assert data[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation header
    return rm.deserialize(data, msg.__msgtype__)


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def test_time_and_header_round_trip():
    for ns in (0, 1, 1_700_000_000_123_456_789, -1_500_000_000):
        t = cdr(rm.to_time(ns))
        assert 0 <= t.nanosec < 1_000_000_000
        assert rm.from_time(t) == ns
    h = cdr(rm.to_header(1_234_567_890_123, "head_camera_rgb_optical_frame"))
    assert (h.stamp.sec, h.stamp.nanosec) == (1234, 567_890_123)
    assert rm.from_header(h) == (1_234_567_890_123, "head_camera_rgb_optical_frame")
    with pytest.raises(ValueError, match="int32"):
        rm.to_time(2**31 * 1_000_000_000)


def test_bool_string_float_array_round_trip():
    assert rm.from_bool(cdr(rm.to_bool(True))) is True
    assert rm.from_bool(cdr(rm.to_bool(False))) is False
    text = '{"a": 1, "ü": "ok"}'
    assert rm.from_string(cdr(rm.to_string(text))) == text
    v = np.array([0.9, 0.5, -1.25], np.float32)
    out = rm.from_float32_array(cdr(rm.to_float32_array(v, "rank")))
    assert out.dtype == np.float32 and np.array_equal(out, v)
    with pytest.raises(ValueError, match="1-D"):
        rm.to_float32_array(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="str"):
        rm.to_string(3)


def test_rgb_image_round_trip_and_layout(rng):
    rgb = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
    msg = cdr(rm.to_rgb_image(rgb, 5, "cam"))
    assert (msg.encoding, msg.height, msg.width, msg.step) == ("rgb8", 24, 32, 96)
    assert msg.data[:3].tolist() == rgb[0, 0].tolist()  # row-major, R first
    out = rm.from_rgb_image(msg)
    assert out.dtype == np.uint8 and np.array_equal(out, rgb)
    assert out.flags.writeable  # a copy, not a view into the CDR buffer


def test_bgr8_and_padded_rows_decode(rng):
    rgb = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)
    padded = np.zeros((4, 5 * 3 + 1), np.uint8)  # one byte of padding per row
    padded[:, :15] = rgb[..., ::-1].reshape(4, 15)
    msg = rm.to_rgb_image(rgb, 0, "cam")
    msg.encoding, msg.step, msg.data = "bgr8", 16, padded.reshape(-1)
    assert np.array_equal(rm.from_rgb_image(cdr(msg)), rgb)


def test_depth_32fc1_round_trip(rng):
    depth = rng.uniform(0.3, 3.0, (24, 32)).astype(np.float32)
    depth[0, 0] = 0.0  # no return
    msg = cdr(rm.to_depth_image(depth, 9, "cam"))
    assert msg.encoding == "32FC1" and msg.step == 32 * 4
    out = rm.from_depth_image(msg)
    assert out.dtype == np.float32 and np.array_equal(out, depth)


def test_depth_16uc1_millimetres_decode_to_metres():
    mm = np.array([[0, 1000, 1234], [65535, 500, 1]], dtype="<u2")
    msg = rm.to_depth_image(np.zeros((2, 3)), 0, "cam")
    msg.encoding, msg.step, msg.data = "16UC1", 6, mm.view(np.uint8).reshape(-1)
    out = rm.from_depth_image(cdr(msg))
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, mm / 1000.0, rtol=1e-6)
    assert out[0, 1] == pytest.approx(1.0) and out[0, 0] == 0.0
    # our own 16UC1 encoder stores whole millimetres
    back = rm.from_depth_image(cdr(rm.to_depth_image(out, 0, "cam", encoding="16UC1")))
    np.testing.assert_allclose(back, out, atol=5e-4)
    # big-endian 16UC1 (some drivers) decodes the same
    msg.is_bigendian, msg.data = 1, mm.astype(">u2").view(np.uint8).reshape(-1)
    np.testing.assert_allclose(rm.from_depth_image(cdr(msg)), mm / 1000.0, rtol=1e-6)


def test_depth_nan_becomes_zero():
    d = np.array([[1.0, np.nan], [np.inf, 2.0]], np.float32)
    out = rm.from_depth_image(cdr(rm.to_depth_image(d, 0, "cam")))
    assert out.tolist() == [[1.0, 0.0], [0.0, 2.0]]


def test_label_image_round_trip(rng):
    seg = rng.integers(0, 40, (6, 7)).astype(np.int32)
    seg[0, 0] = 65535  # ids are exact over the whole mono16 range
    msg = rm.to_label_image(seg, 0, "cam")
    assert msg.encoding == "mono16"  # an encoding Foxglove displays
    assert np.array_equal(rm.from_label_image(cdr(msg)), seg)
    for bad in (-1, 65536):
        seg[0, 0] = bad
        with pytest.raises(ValueError, match="0..65535"):
            rm.to_label_image(seg, 0, "cam")


def test_label_image_of_old_logs_32sc1_decodes(rng):
    """Logs before mono16 stored ids as 32SC1 (which Foxglove cannot show): still read."""
    seg = rng.integers(0, 70_000, (6, 7)).astype(np.int32)  # 32SC1 held ids beyond 16 bits
    for order, big in (("<i4", 0), (">i4", 1)):
        msg = rm.to_label_image(np.zeros((6, 7), np.int32), 0, "cam")
        msg.encoding, msg.is_bigendian, msg.step = "32SC1", big, 7 * 4
        msg.data = seg.astype(order).view(np.uint8).reshape(-1)
        out = rm.from_label_image(cdr(msg))
        assert out.dtype == np.int32 and np.array_equal(out, seg), order
    msg.encoding = "8UC1"
    with pytest.raises(ValueError, match="8UC1.*mono16"):
        rm.from_label_image(msg)


@pytest.mark.parametrize(
    "encoding,decoder", [("mono8", "rgb"), ("rgba8", "rgb"), ("16UC1", "rgb"), ("rgb8", "depth")]
)
def test_bad_image_encodings_raise(encoding, decoder):
    msg = rm.to_rgb_image(np.zeros((2, 2, 3), np.uint8), 0, "cam")
    msg.encoding = encoding
    fn = rm.from_rgb_image if decoder == "rgb" else rm.from_depth_image
    with pytest.raises(ValueError, match=encoding):
        fn(cdr(msg))


def test_bad_image_shapes_and_sizes_raise():
    with pytest.raises(ValueError, match=r"\(H,W,3\)"):
        rm.to_rgb_image(np.zeros((4, 4), np.uint8), 0, "cam")
    with pytest.raises(ValueError, match="uint8"):
        rm.to_rgb_image(np.zeros((4, 4, 3), np.float32), 0, "cam")
    with pytest.raises(ValueError, match=r"\(H,W\)"):
        rm.to_depth_image(np.zeros((4, 4, 1)), 0, "cam")
    with pytest.raises(ValueError, match="not supported"):
        rm.to_depth_image(np.zeros((4, 4)), 0, "cam", encoding="32FC3")
    msg = rm.to_rgb_image(np.zeros((4, 4, 3), np.uint8), 0, "cam")
    msg.data = msg.data[:-5]
    with pytest.raises(ValueError, match="needs 48"):
        rm.from_rgb_image(msg)
    with pytest.raises(ValueError, match="expected a sensor_msgs/msg/Image"):
        rm.from_rgb_image(rm.to_bool(True))


def test_camera_info_round_trip():
    K = np.array([[554.25, 0, 320.5], [0, 554.25, 240.5], [0, 0, 1]])
    msg = cdr(rm.to_camera_info(K, 640, 480, 77, "cam"))
    assert msg.distortion_model == "plumb_bob" and np.all(np.asarray(msg.d) == 0)
    assert len(msg.d) == 5
    np.testing.assert_array_equal(np.asarray(msg.p).reshape(3, 4)[:, :3], K)
    np.testing.assert_array_equal(np.asarray(msg.r).reshape(3, 3), np.eye(3))
    K2, w, h = rm.from_camera_info(msg)
    assert (w, h) == (640, 480) and np.array_equal(K2, K)
    with pytest.raises(ValueError, match=r"\(3,3\)"):
        rm.to_camera_info(np.eye(4), 640, 480, 0, "cam")
    msg.k = np.zeros(9)
    with pytest.raises(ValueError, match="not calibrated"):
        rm.from_camera_info(msg)


def test_joint_state_round_trip_and_select():
    names = ["torso_lift_joint", "shoulder_pan_joint", "wrist_roll_joint"]
    q = np.array([0.2, -1.0, 3.0])
    msg = cdr(rm.to_joint_state(names, q, 11, velocities=[0.1, 0.2, 0.3]))
    s = rm.from_joint_state(msg)
    assert s.names == names and np.array_equal(s.positions, q)
    assert np.array_equal(s.velocities, [0.1, 0.2, 0.3]) and s.efforts.size == 0
    assert s.stamp_ns == 11
    assert s.select(["wrist_roll_joint", "torso_lift_joint"]).tolist() == [3.0, 0.2]
    with pytest.raises(ValueError, match="lacks joints"):
        s.select(["elbow_flex_joint"])
    with pytest.raises(ValueError, match="3 joint names but 2"):
        rm.to_joint_state(names, q[:2], 0)


def test_point_cloud2_round_trip_with_packed_rgb(rng):
    pts = rng.uniform(-1, 1, (100, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (100, 3), dtype=np.uint8)
    msg = cdr(rm.to_point_cloud2(pts, rgb, 3, "world"))
    assert [f.name for f in msg.fields] == ["x", "y", "z", "rgb"]
    assert all(f.datatype == 7 and f.count == 1 for f in msg.fields)  # FLOAT32
    assert (msg.point_step, msg.row_step, msg.height, msg.width) == (16, 1600, 1, 100)
    assert msg.header.frame_id == "world"
    # ROS packing: the float's bits are 0x00RRGGBB
    bits = np.asarray(msg.data[12:16]).view("<u4")[0]
    assert bits == (int(rgb[0, 0]) << 16) | (int(rgb[0, 1]) << 8) | int(rgb[0, 2])
    p2, c2 = rm.from_point_cloud2(msg)
    assert p2.dtype == np.float32 and np.array_equal(p2, pts) and np.array_equal(c2, rgb)


def test_point_cloud2_without_colour_and_empty():
    pts = np.array([[0.1, 0.2, 0.3]], np.float32)
    p, c = rm.from_point_cloud2(cdr(rm.to_point_cloud2(pts, None, 0)))
    assert c is None and np.array_equal(p, pts)
    p, c = rm.from_point_cloud2(cdr(rm.to_point_cloud2(np.zeros((0, 3)), None, 0)))
    assert p.shape == (0, 3)
    with pytest.raises(ValueError, match=r"\(N,3\)"):
        rm.to_point_cloud2(np.zeros((5, 2)), None, 0)
    with pytest.raises(ValueError, match="colours"):
        rm.to_point_cloud2(np.zeros((5, 3)), np.zeros((4, 3), np.uint8), 0)


def test_point_cloud2_foreign_layout_decodes():
    """An organised cloud with padding and uint32 rgb, as some drivers publish."""
    dt = np.dtype(
        {
            "names": ["x", "y", "z", "rgb"],
            "formats": ["<f4"] * 3 + ["<u4"],
            "offsets": [0, 4, 8, 16],
            "itemsize": 32,
        }
    )
    rec = np.zeros((2, 3), dt)
    rec["x"], rec["y"], rec["z"] = 1.0, 2.0, np.arange(6).reshape(2, 3)
    rec["rgb"] = 0x00FF8001
    msg = rm.to_point_cloud2(np.zeros((1, 3)), None, 0)
    msg.height, msg.width, msg.point_step, msg.row_step = 2, 3, 32, 96
    msg.fields = [
        rm.PointField(name=n, offset=o, datatype=d, count=1)
        for n, o, d in (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("rgb", 16, 6))
    ]
    msg.data = rec.view(np.uint8).reshape(-1)
    p, c = rm.from_point_cloud2(cdr(msg))
    assert p[:, 2].tolist() == [0, 1, 2, 3, 4, 5]
    assert c.tolist() == [[255, 128, 1]] * 6
    msg.fields = msg.fields[:2]
    with pytest.raises(ValueError, match="lacks fields"):
        rm.from_point_cloud2(msg)


def test_joint_trajectory_round_trip(rng):
    t = np.array([0.0, 0.1, 0.35, 1.123456789])
    traj = JointTrajectory(
        ["a", "b"], t, rng.normal(size=(4, 2)), rng.normal(size=(4, 2)), rng.normal(size=(4, 2))
    )
    msg = cdr(rm.to_ros_joint_trajectory(traj, 0))
    assert msg.points[3].time_from_start.sec == 1
    assert msg.points[3].time_from_start.nanosec == 123456789
    out = rm.from_ros_joint_trajectory(msg)
    assert out.joint_names == ["a", "b"]
    np.testing.assert_allclose(out.times, t, atol=1e-9)
    for k in ("positions", "velocities", "accelerations"):
        assert np.array_equal(getattr(out, k), getattr(traj, k))
    # a controller-style trajectory without velocities decodes with zeros
    for p in msg.points:
        p.velocities, p.accelerations = np.zeros(0), np.zeros(0)
    out = rm.from_ros_joint_trajectory(cdr(msg))
    assert np.all(out.velocities == 0) and np.array_equal(out.positions, traj.positions)
    bad = JointTrajectory(["a", "b"], t, np.zeros((4, 3)), np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="positions"):
        rm.to_ros_joint_trajectory(bad)


def test_drop_repeated_times_makes_time_from_start_strictly_increasing(rng):
    # a joined trajectory repeats its joint sample; 1e-10 s apart is the same Duration (ns)
    t = np.array([0.0, 0.5, 0.5, 1.0, 1.0 + 1e-10, 1.5])
    q = rng.normal(size=(6, 2))
    traj = JointTrajectory(["a", "b"], t, q, q + 1, q + 2)
    out = rm.drop_repeated_times(traj)
    assert out.times.tolist() == [0.0, 0.5, 1.0, 1.5]
    assert np.array_equal(out.positions, q[[0, 1, 3, 5]])  # the first at each time is kept
    assert np.array_equal(out.velocities, q[[0, 1, 3, 5]] + 1)
    assert np.array_equal(out.accelerations, q[[0, 1, 3, 5]] + 2)
    msg = cdr(rm.to_ros_joint_trajectory(out))
    ns = [rm.from_time(p.time_from_start) for p in msg.points]
    assert all(b > a for a, b in zip(ns, ns[1:], strict=False))
    assert rm.drop_repeated_times(out) is out  # nothing to drop: the same trajectory
    back = JointTrajectory(["a", "b"], t[::-1].copy(), q, q, q)
    with pytest.raises(ValueError, match="decrease"):
        rm.drop_repeated_times(back)
    empty = JointTrajectory(
        ["a"], np.zeros(0), np.zeros((0, 1)), np.zeros((0, 1)), np.zeros((0, 1))
    )
    assert len(rm.drop_repeated_times(empty)) == 0


def test_quaternion_order_90_deg_about_z():
    r = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    msg = cdr(rm.to_pose(np.array([1.0, 2.0, 3.0]), r))
    q = msg.orientation
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)
    assert (msg.position.x, msg.position.y, msg.position.z) == (1.0, 2.0, 3.0)
    t = rm.from_pose(msg)
    np.testing.assert_allclose(t[:3, :3], r, atol=1e-12)
    np.testing.assert_allclose(t[:3, 0], [0, 1, 0], atol=1e-12)  # x axis turned onto y


def test_pose_stamped_and_array_round_trip():
    rots = Rotation.random(6, random_state=3).as_matrix()
    pos = np.arange(18, dtype=float).reshape(6, 3) / 10
    t4 = np.eye(4)
    t4[:3, :3], t4[:3, 3] = rots[0], pos[0]
    m, stamp, frame = rm.from_pose_stamped(cdr(rm.to_pose_stamped(t4, 42, "world")))
    assert (stamp, frame) == (42, "world")
    np.testing.assert_allclose(m, t4, atol=1e-12)
    m2, _, _ = rm.from_pose_stamped(cdr(rm.to_pose_stamped(pos[0], 0, "w", rotation=rots[0])))
    np.testing.assert_allclose(m2, t4, atol=1e-12)
    msg = cdr(rm.to_pose_array(pos, rots, 5, "world"))
    assert len(msg.poses) == 6 and msg.header.frame_id == "world"
    p2, r2 = rm.from_pose_array(msg)
    np.testing.assert_allclose(p2, pos, atol=1e-12)
    np.testing.assert_allclose(r2, rots, atol=1e-12)
    p0, r0 = rm.from_pose_array(cdr(rm.to_pose_array(np.zeros((0, 3)), np.zeros((0, 3, 3)), 0)))
    assert p0.shape == (0, 3) and r0.shape == (0, 3, 3)


def test_bad_poses_raise():
    with pytest.raises(ValueError, match="not a rotation"):
        rm.to_pose(np.zeros(3), np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="4x4"):
        rm.to_pose(np.eye(3))
    with pytest.raises(ValueError, match=r"\(K,3\)"):
        rm.to_pose_array(np.zeros((2, 3)), np.zeros((3, 3, 3)), 0)
    msg = rm.to_pose(np.eye(4))
    msg.orientation.w = 0.0
    with pytest.raises(ValueError, match="no direction"):
        rm.from_pose(msg)


def test_tf_message_round_trip():
    frames = {
        "base_link": np.eye(4),
        "head_camera_rgb_optical_frame": np.array(
            [[0, 0, 1, 0.1], [-1, 0, 0, 0.0], [0, -1, 0, 1.2], [0, 0, 0, 1.0]]
        ),
    }
    msg = cdr(rm.to_tf_message(frames, 7, "world"))
    assert [t.header.frame_id for t in msg.transforms] == ["world", "world"]
    assert [t.child_frame_id for t in msg.transforms] == list(frames)
    out = rm.from_tf_message(msg)
    assert set(out) == set(frames)
    for k in frames:
        np.testing.assert_allclose(out[k], frames[k], atol=1e-12)
    assert rm.from_tf_message(msg, parent="map") == {}
    with pytest.raises(ValueError, match="own child"):
        rm.to_tf_message({"world": np.eye(4)}, 0, "world")


def test_msgdef_text_is_full_jazzy_definition():
    text = rm.msgdef_text("sensor_msgs/msg/PointCloud2")
    assert text.startswith("std_msgs/Header header")
    assert "MSG: sensor_msgs/PointField" in text and "uint8 FLOAT32=7" in text
    assert "MSG: builtin_interfaces/Time" in text
    with pytest.raises(ValueError, match="not a ROS 2 Jazzy"):
        rm.msgdef_text("nope/msg/Nothing")


def test_observation_from_msgs_checks_sizes(rng):
    rgb = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 2, (24, 32)).astype(np.float32)
    K = np.array([[30.0, 0, 16], [0, 30, 12], [0, 0, 1]])
    js = rm.to_joint_state(["b", "a"], [2.0, 1.0], 5)
    obs = rm.observation_from_msgs(
        cdr(rm.to_rgb_image(rgb, 100, "cam")),
        cdr(rm.to_depth_image(depth, 101, "cam")),
        cdr(rm.to_camera_info(K, 32, 24, 100, "cam")),
        np.eye(4),
        cdr(js),
        ["a", "b"],
    )
    assert obs.stamp_ns == 100 and obs.frame_id == "cam"
    assert obs.joint_positions.tolist() == [1.0, 2.0]
    assert np.array_equal(obs.rgb, rgb) and np.array_equal(obs.depth, depth)
    with pytest.raises(ValueError, match="disagree"):
        rm.observation_from_msgs(
            rm.to_rgb_image(rgb, 0, "cam"),
            rm.to_depth_image(depth[:10], 0, "cam"),
            rm.to_camera_info(K, 32, 24, 0, "cam"),
            np.eye(4),
            js,
        )
