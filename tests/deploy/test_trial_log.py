"""MCAP trial logs: round trip, ROS 2 compatibility, truncation and corruption."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from deploy import ros_msgs as rm
from deploy.trial_log import (
    TOPIC_OUTCOME,
    TOPIC_TYPES,
    TrialLogError,
    TrialLogger,
    read_trials,
)
from deploy.types import AttemptRecord, JointTrajectory, RobotObservation, VacuumEvent
from sim.errors import SimError

H, W, N, K = 24, 32, 100, 5
T0 = 1_750_000_000_000_000_000


def make_record(i: int, full: bool = True) -> AttemptRecord:
    rng = np.random.default_rng(100 + i)
    stamp = T0 + i * 20_000_000_000
    cam = np.eye(4)
    cam[:3, :3] = Rotation.from_euler("xyz", [-120, 0, -90], degrees=True).as_matrix()
    cam[:3, 3] = [0.1, 0.0, 1.1 + 0.01 * i]
    obs = RobotObservation(
        rgb=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
        depth=rng.uniform(0.4, 2.0, (H, W)).astype(np.float32),
        K=np.array([[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]),
        cam_to_world=cam,
        joint_names=["torso_lift_joint", "shoulder_pan_joint", "head_tilt_joint"],
        joint_positions=rng.uniform(-1, 1, 3),
        stamp_ns=stamp + 1_000_000,
        seg=rng.integers(0, 5, (H, W)).astype(np.int32) if full else None,
    )

    def traj(n: int) -> JointTrajectory:
        return JointTrajectory(
            ["torso_lift_joint", "shoulder_pan_joint"],
            np.linspace(0.0, 1.5, n),
            rng.normal(size=(n, 2)),
            rng.normal(size=(n, 2)),
            rng.normal(size=(n, 2)),
        )

    chosen = 1 if full else -1
    return AttemptRecord(
        index=i,
        stamp_ns=stamp,
        observation=obs,
        cloud_points=rng.uniform(-1, 1, (N, 3)).astype(np.float32),
        cloud_rgb=rng.integers(0, 256, (N, 3), dtype=np.uint8) if full else None,
        candidate_positions=rng.uniform(-1, 1, (K, 3)),
        candidate_rotations=Rotation.random(K, random_state=i).as_matrix(),
        candidate_scores=np.sort(rng.random(K))[::-1].astype(np.float32),
        candidate_objects=np.array([3, 1, 4, 1, 5]),
        chosen=chosen,
        planned=traj(7) if full else None,
        executed=traj(9) if full else None,
        vacuum=[
            VacuumEvent(0.8, True, False),
            VacuumEvent(1.25, True, True),
            VacuumEvent(3.1, False, False),
        ]
        if full
        else [],
        tf={"base_link": np.eye(4), "gripper_link": cam.copy()},
        success=full and i % 2 == 0,
        reason="ok" if full and i % 2 == 0 else "no seal",
        object_id=1 if full else -1,
        object_name=f"obj_{i}",
        level="2",
        scene=f"scene_{i:04d}",
        policy="analytic",
        timings={"observe": 0.05, "plan": 0.25 + i},
        instances=rng.integers(0, 7, (H, W)).astype(np.int32) if full else None,
        segmenter="geometric" if full else "",
    )


def assert_traj_equal(a: JointTrajectory | None, b: JointTrajectory | None) -> None:
    if a is None or b is None:
        assert a is None and b is None
        return
    assert a.joint_names == b.joint_names
    np.testing.assert_allclose(a.times, b.times, atol=1e-9)
    for k in ("positions", "velocities", "accelerations"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k


def assert_records_equal(a: AttemptRecord, b: AttemptRecord) -> None:
    for k in ("index", "stamp_ns", "chosen", "success", "reason", "object_id", "object_name"):
        assert getattr(a, k) == getattr(b, k), k
    assert (a.level, a.scene, a.policy, a.timings) == (b.level, b.scene, b.policy, b.timings)
    oa, ob = a.observation, b.observation
    assert np.array_equal(oa.rgb, ob.rgb) and oa.rgb.dtype == ob.rgb.dtype
    assert np.array_equal(oa.depth, ob.depth) and ob.depth.dtype == np.float32
    assert np.array_equal(oa.K, ob.K)
    np.testing.assert_array_equal(oa.cam_to_world, ob.cam_to_world)
    assert oa.joint_names == ob.joint_names
    assert np.array_equal(oa.joint_positions, ob.joint_positions)
    assert (oa.stamp_ns, oa.frame_id) == (ob.stamp_ns, ob.frame_id)
    if oa.seg is None:
        assert ob.seg is None
    else:
        assert np.array_equal(oa.seg, ob.seg)
    assert a.segmenter == b.segmenter
    if a.instances is None:
        assert b.instances is None
    else:
        assert np.array_equal(a.instances, b.instances) and b.instances.dtype == np.int32
    assert np.array_equal(a.cloud_points, b.cloud_points) and b.cloud_points.dtype == np.float32
    if a.cloud_rgb is None:
        assert b.cloud_rgb is None
    else:
        assert np.array_equal(a.cloud_rgb, b.cloud_rgb)
    np.testing.assert_allclose(a.candidate_positions, b.candidate_positions, atol=1e-12)
    np.testing.assert_allclose(a.candidate_rotations, b.candidate_rotations, atol=1e-12)
    np.testing.assert_array_equal(np.float32(a.candidate_scores), b.candidate_scores)
    assert a.candidate_objects.tolist() == b.candidate_objects.tolist()
    assert_traj_equal(a.planned, b.planned)
    assert_traj_equal(a.executed, b.executed)
    assert a.vacuum == b.vacuum
    assert set(a.tf) == set(b.tf)
    for k in a.tf:
        np.testing.assert_allclose(a.tf[k], b.tf[k], atol=1e-12)


META = {"policy": "analytic", "level": "2", "num_objects": 6, "seed": 3, "cup": {"radius": 0.015}}


@pytest.fixture
def log3(tmp_path):
    path = tmp_path / "run.mcap"
    recs = [make_record(0), make_record(1, full=False), make_record(2)]
    with TrialLogger(path, META) as log:
        for r in recs:
            log.write(r)
        assert log.count == 3
    return path, recs


def test_round_trip_three_attempts(log3):
    path, recs = log3
    tf = read_trials(path)
    assert tf.intact and tf.error is None
    assert len(tf.attempts) == 3
    for a, b in zip(recs, tf.attempts, strict=True):
        assert_records_equal(a, b)
    for k, v in META.items():
        assert tf.metadata[k] == v  # nested values come back decoded, not as JSON text
    versions = tf.metadata["package_versions"]
    assert {"sim-suction", "sapien", "numpy"} <= set(versions)
    assert versions["numpy"] == np.__version__


def test_topics_schemas_and_encodings(log3):
    path, _ = log3
    tf = read_trials(path)
    expected = set(TOPIC_TYPES)  # attempt 0 has every optional topic
    assert tf.topics == expected
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    by_topic = {c.topic: c for c in summary.channels.values()}
    for topic, typename in TOPIC_TYPES.items():
        ch = by_topic[topic]
        schema = summary.schemas[ch.schema_id]
        assert schema.name == typename and schema.encoding == "ros2msg"
        assert ch.message_encoding == "cdr"
        assert schema.data.decode() == rm.msgdef_text(typename)  # full Jazzy definition
    cloud_def = summary.schemas[by_topic["/cloud"].schema_id].data.decode()
    assert "\nMSG: sensor_msgs/PointField\n" in cloud_def and "uint8 FLOAT32=7" in cloud_def
    assert summary.statistics.chunk_count == 3  # one chunk per attempt
    counts = summary.statistics.channel_message_counts
    assert counts[by_topic["/vacuum/state"].id] == 6  # 3 + 0 + 3 events
    assert counts[by_topic["/grasp/chosen"].id] == 2  # attempt 1 chose nothing
    assert counts[by_topic[TOPIC_OUTCOME].id] == 3


def test_decodes_with_mcap_ros2_like_foxglove(log3):
    path, recs = log3
    seen: dict[str, list] = {}
    attempts: list[list] = [[]]  # (topic, log time) per attempt, in file order
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages(
            log_time_order=False
        ):
            seen.setdefault(channel.topic, []).append((message.log_time, decoded))
            attempts[-1].append((channel.topic, message.log_time))
            if channel.topic == TOPIC_OUTCOME:
                attempts.append([])
    assert attempts.pop() == []
    # each attempt's messages are stamped within it, the outcome last and latest
    for rec, msgs in zip(recs, attempts, strict=True):
        assert msgs[-1][0] == TOPIC_OUTCOME
        end = msgs[-1][1]
        assert all(rec.stamp_ns <= t < end for _, t in msgs[:-1])
        assert end <= rec.stamp_ns + 10_000_000_000
    rgb = seen["/head_camera/rgb/image_raw"][0][1]
    assert (rgb.encoding, rgb.height, rgb.width) == ("rgb8", H, W)
    assert bytes(rgb.data) == recs[0].observation.rgb.tobytes()
    cloud = seen["/cloud"][0][1]
    assert cloud.header.frame_id == "world" and cloud.width == N
    q = seen["/grasp/candidates"][0][1].poses[0].orientation
    expect = Rotation.from_matrix(recs[0].candidate_rotations[0]).as_quat()  # xyzw
    expect = expect if expect[3] >= 0 else -expect
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], expect, atol=1e-12)
    tf_msg = seen["/tf"][0][1]
    assert {t.child_frame_id for t in tf_msg.transforms} >= {
        "base_link",
        "head_camera_rgb_optical_frame",
    }
    assert {t.header.frame_id for t in tf_msg.transforms} == {"world"}
    outcomes = [json.loads(d.data) for _, d in seen[TOPIC_OUTCOME]]
    assert [o["index"] for o in outcomes] == [0, 1, 2]
    assert outcomes[0]["vacuum_on"] == [True, True, False]
    sealed = [d.data for _, d in seen["/vacuum/state"]]
    assert sealed == [False, True, False, False, True, False]


def test_truncation_after_second_attempt_keeps_complete_attempts(log3, tmp_path):
    path, recs = log3
    data = path.read_bytes()
    with open(path, "rb") as f:
        chunks = sorted(
            make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )
    end2 = chunks[1].chunk_start_offset + chunks[1].chunk_length
    start3 = chunks[2].chunk_start_offset
    end3 = start3 + chunks[2].chunk_length
    cuts = [
        end2,
        end2 + 1,
        start3 + 9,
        (start3 + end3) // 2,
        end3 - 1,
        end3 + 3,
        len(data) - 30,
        len(data) - 1,
    ]
    for cut in cuts:
        p = tmp_path / f"cut_{cut}.mcap"
        p.write_bytes(data[:cut])
        tf = read_trials(p)  # never raises
        assert not tf.intact, cut
        assert "truncated" in tf.error, (cut, tf.error)
        assert len(tf.attempts) == (2 if cut < end3 else 3), cut
        for a, b in zip(recs, tf.attempts, strict=False):
            assert_records_equal(a, b)
        assert tf.metadata["num_objects"] == 6
    p = tmp_path / "cut_early.mcap"
    p.write_bytes(data[: chunks[0].chunk_start_offset + 50])
    tf = read_trials(p)
    assert tf.attempts == [] and not tf.intact and "before the first complete attempt" in tf.error


def test_outcomes_only_reads_the_same_outcomes(log3, tmp_path):
    path, recs = log3
    full, fast = read_trials(path), read_trials(path, outcomes_only=True)
    assert fast.attempts == [] and fast.intact and fast.metadata == full.metadata
    assert fast.outcomes == full.outcomes and len(fast.outcomes) == len(recs)
    assert [o["success"] for o in fast.outcomes] == [r.success for r in recs]
    assert [o["reason"] for o in fast.outcomes] == [r.reason for r in recs]
    data = path.read_bytes()  # a truncated log: the same complete attempts, the same error
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[: len(data) * 3 // 4])
    a, b = read_trials(p), read_trials(p, outcomes_only=True)
    assert not b.intact and b.outcomes == a.outcomes and len(a.attempts) == len(a.outcomes)
    assert "truncated" in b.error


def test_every_cut_point_is_safe(log3, tmp_path):
    path, _ = log3
    data = path.read_bytes()
    p = tmp_path / "cut.mcap"
    counts = []
    for cut in range(8, len(data), max(1, len(data) // 150)):
        p.write_bytes(data[:cut])
        tf = read_trials(p)
        assert not tf.intact and tf.error
        counts.append(len(tf.attempts))
    assert counts == sorted(counts) and counts[-1] == 3  # attempts only ever accumulate


def test_corrupt_chunk_is_reported(log3, tmp_path):
    path, recs = log3
    data = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        chunks = sorted(
            make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )
    mid = chunks[2].chunk_start_offset + chunks[2].chunk_length // 2
    data[mid] ^= 0xFF
    p = tmp_path / "corrupt.mcap"
    p.write_bytes(bytes(data))
    tf = read_trials(p)
    assert not tf.intact and "corrupt after 2 complete attempt(s)" in tf.error
    assert len(tf.attempts) == 2
    assert_records_equal(recs[1], tf.attempts[1])


def test_unfinished_log_is_readable_while_open(tmp_path):
    """A crash leaves the file without a footer: what was written is already on disk."""
    path = tmp_path / "open.mcap"
    log = TrialLogger(path, META)
    log.write(make_record(0))
    log.write(make_record(1))
    tf = read_trials(path)
    assert [a.index for a in tf.attempts] == [0, 1]
    assert not tf.intact and "without the MCAP footer" in tf.error
    log.close()
    log.close()  # idempotent
    assert read_trials(path).intact
    with pytest.raises(TrialLogError, match="closed"):
        log.write(make_record(2))


def test_bad_attempt_writes_nothing(tmp_path):
    path = tmp_path / "bad.mcap"
    bad = make_record(1)
    bad.candidate_scores = bad.candidate_scores[:2]
    with TrialLogger(path, META) as log:
        log.write(make_record(0))
        with pytest.raises(TrialLogError, match="attempt 1 cannot be logged"):
            log.write(bad)
        log.write(make_record(2))
    tf = read_trials(path)
    assert tf.intact and [a.index for a in tf.attempts] == [0, 2]


def test_open_errors(tmp_path):
    assert issubclass(TrialLogError, SimError)
    with pytest.raises(TrialLogError, match="does not exist"):
        read_trials(tmp_path / "missing.mcap")
    text = tmp_path / "notes.txt"
    text.write_text("attempt 1: ok\n" * 10)
    with pytest.raises(TrialLogError, match="not an MCAP file"):
        read_trials(text)
    with pytest.raises(TrialLogError, match="not a file"):
        read_trials(tmp_path)
    existing = tmp_path / "exists.mcap"
    existing.write_bytes(b"")
    with pytest.raises(TrialLogError, match="overwrite=True"):
        TrialLogger(existing, META)
    with TrialLogger(existing, META, overwrite=True):
        pass
    assert read_trials(existing).attempts == []
    with pytest.raises(TrialLogError, match="reserved"):
        TrialLogger(tmp_path / "x.mcap", {"_json_keys": 1})
