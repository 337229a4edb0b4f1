"""MCAP trial logs: round trip, what the ecosystem's readers see (a golden file read by
``mcap``, ``mcap_ros2`` and ``rosbags``), one clock, truncation and corruption.

The golden log ``tests/data/trial_log_golden.mcap`` is written by :func:`write_golden` from
synthetic attempts; after an intended change of the log layout rewrite it with
``.venv/bin/python tests/deploy/test_trial_log.py``.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation

from deploy.log import trial_log
from deploy.log.trial_log import (
    FOXGLOVE_LAYOUT,
    TOPIC_DEPTH,
    TOPIC_DEPTH_INFO,
    TOPIC_EXECUTED,
    TOPIC_INFO,
    TOPIC_INSTANCES,
    TOPIC_JOINTS,
    TOPIC_OUTCOME,
    TOPIC_PLAN,
    TOPIC_RGB,
    TOPIC_SEG,
    TOPIC_TYPES,
    TrialLogError,
    TrialLogger,
    read_trials,
)
from deploy.ros import messages as rm
from deploy.types import AttemptRecord, JointTrajectory, RobotObservation, VacuumEvent, ViewFrame
from sim.errors import SimError

H, W, N, K = 24, 32, 100, 5
T0 = 1_750_000_000_000_000_000
GOLDEN = Path(__file__).resolve().parents[1] / "data" / "trial_log_golden.mcap"
DAY_NS = 86_400 * 1_000_000_000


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
    views, details = [], {}
    if full:  # a second head view (deploy.views), at its own stamp and camera pose
        cam2 = cam.copy()
        cam2[:3, 3] += [0.0, 0.06, 0.0]
        view = RobotObservation(
            rgb=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
            depth=rng.uniform(0.4, 2.0, (H, W)).astype(np.float32),
            K=obs.K,
            cam_to_world=cam2,
            joint_names=obs.joint_names,
            joint_positions=obs.joint_positions,
            stamp_ns=stamp + 900_000_000,
            seg=rng.integers(0, 5, (H, W)).astype(np.int32),
        )
        views = [ViewFrame(view, rng.integers(0, 7, (H, W)).astype(np.int32), np.array([0.3, 0.9]))]
        details = dict(
            views=[
                dict(view=0, head=[0.0, 0.9], cam_to_world=cam.tolist()),
                dict(view=1, head=[0.3, 0.9], cam_to_world=cam2.tolist()),
            ]
        )
    return AttemptRecord(
        views=views,
        details=details,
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
    if oa.depth_encoding == "16UC1":  # whole millimetres
        np.testing.assert_allclose(oa.depth, ob.depth, atol=0.5e-3 + 1e-6)
    else:
        assert np.array_equal(oa.depth, ob.depth)
    assert ob.depth.dtype == np.float32 and ob.depth_encoding == oa.depth_encoding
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
    # the log keeps one sample per time (a repeated one is dropped when written)
    for x, y in ((a.planned, b.planned), (a.executed, b.executed)):
        assert_traj_equal(None if x is None else rm.drop_repeated_times(x), y)
    assert a.vacuum == b.vacuum
    assert a.details == b.details and len(a.views) == len(b.views)
    for va, vb in zip(a.views, b.views, strict=True):
        assert np.array_equal(va.instances, vb.instances) and np.array_equal(va.head, vb.head)
        oa, ob = va.observation, vb.observation
        assert np.array_equal(oa.rgb, ob.rgb) and np.array_equal(oa.depth, ob.depth)
        assert np.array_equal(oa.seg, ob.seg) and np.array_equal(oa.K, ob.K)
        np.testing.assert_array_equal(oa.cam_to_world, ob.cam_to_world)
        assert oa.stamp_ns == ob.stamp_ns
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


# ----------------------------------------------------------------------------- golden log

SIM_START_NS = 300_000_000  #: the twin's clock: simulated seconds since it was built
WALL_NS = 1_781_000_000_000_000_000  #: the loop's wall clock (2026), another clock


#: the Fetch's planned joints, as the twin observes and executes them
FETCH_JOINTS = [
    "torso_lift_joint",
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "upperarm_roll_joint",
    "elbow_flex_joint",
    "forearm_roll_joint",
    "wrist_flex_joint",
    "wrist_roll_joint",
]


def golden_records() -> list[AttemptRecord]:
    """Three attempts as the twin logs them: observations stamped by its simulated clock
    (from 0.3 s), ``AttemptRecord.stamp_ns`` by the loop's wall clock (2026): a log placing
    messages by the latter as well would span 56 years. A success with ids beyond 8 bits,
    an attempt that did not move (16UC1 depth, no masks), and a failed one whose
    trajectories repeat their joint samples (a plan chained from two segments, an executed
    trajectory as one was logged before the concat fix). Made by arithmetic, not by a random
    generator whose streams may change between numpy versions: the golden log stays theirs.
    """
    n = len(FETCH_JOINTS)
    K_cam = np.array([[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]])
    cam = np.eye(4)
    cam[:3, :3] = Rotation.from_euler("xyz", [-120, 0, -90], degrees=True).as_matrix()
    cam[:3, 3] = [0.1, 0.0, 1.1]
    k = np.arange(N)
    points = np.stack([(k % 10) * 0.02, (k // 10) * 0.02, (k % 3) * 0.01], 1).astype(np.float32)
    rot = Rotation.from_euler("zyx", [[20 * j, 30, 10 * j] for j in range(K)], degrees=True)

    def seg_traj(q0: np.ndarray, q1: np.ndarray, duration: float, m: int) -> JointTrajectory:
        s = np.linspace(0.0, 1.0, m)[:, None]
        v = np.repeat((q1 - q0)[None] / duration, m, axis=0)
        return JointTrajectory(
            list(FETCH_JOINTS), s[:, 0] * duration, q0 + s * (q1 - q0), v, np.zeros((m, n))
        )

    q_home = np.linspace(-0.4, 0.4, n)
    recs = []
    for i, moved in enumerate((True, False, True)):
        px = np.arange(H * W)
        obs = RobotObservation(
            rgb=(np.arange(H * W * 3) * (7 + i) % 256).astype(np.uint8).reshape(H, W, 3),
            depth=(0.4 + (px % 97) * 0.015).astype(np.float32).reshape(H, W),
            K=K_cam,
            cam_to_world=cam,
            joint_names=list(FETCH_JOINTS),
            joint_positions=q_home + 0.01 * i,
            stamp_ns=SIM_START_NS + i * 12_000_000_000,  # 12 simulated seconds an attempt
            seg=((px + i) % 5).astype(np.int32).reshape(H, W) if moved else None,
            depth_encoding="32FC1" if moved else "16UC1",  # 16UC1: the Carmine's mm
        )
        q_pick = q_home + np.linspace(0.2, -0.3, n) + 0.05 * i
        recs.append(
            AttemptRecord(
                index=i,
                stamp_ns=WALL_NS + i * 31_000_000_000,
                observation=obs,
                cloud_points=points + np.float32(0.001 * i),
                cloud_rgb=(np.arange(N * 3) * 11 % 256).astype(np.uint8).reshape(N, 3)
                if moved
                else None,
                candidate_positions=points[:K].astype(float) + [0.0, 0.0, 0.05],
                candidate_rotations=rot.as_matrix(),
                candidate_scores=np.array([0.9, 0.7, 0.5, 0.3, 0.1], np.float32),
                candidate_objects=np.array([3, 1, 4, 1, 5]),
                chosen=1 if moved else -1,
                planned=seg_traj(q_home, q_pick, 1.5, 7) if moved else None,
                executed=seg_traj(q_home + 0.01, q_pick - 0.01, 1.5, 9) if moved else None,
                vacuum=[
                    VacuumEvent(0.8, True, False),
                    VacuumEvent(1.25, True, True),
                    VacuumEvent(3.1, False, False),
                ]
                if moved
                else [],
                tf={"base_link": np.eye(4), "gripper_link": cam.copy()},
                success=i == 0,
                reason="ok" if i == 0 else ("no grasp" if not moved else "no seal"),
                object_id=1 if moved else -1,
                object_name=f"obj_{i}",
                level="2",
                scene=f"scene_{i:04d}",
                policy="analytic",
                timings={"observe": 0.05, "plan": 0.25 + i},
                instances=((px * 3 + i) % 7).astype(np.int32).reshape(H, W) if moved else None,
                segmenter="geometric" if moved else "",
            )
        )
    recs[0].observation.seg[0, :3] = [300, 1000, 65535]  # exact over 16 bits
    recs[0].instances[1, :2] = [256, 4097]
    q = np.stack([q_home, q_home + 0.3, q_home - 0.2])
    recs[2].planned = JointTrajectory.concat(
        [seg_traj(q[0], q[1], 0.8, 5), seg_traj(q[1], q[2], 0.6, 4)]
    )
    recs[2].executed.times = np.array([0.0, 0.2, 0.4, 0.6, 0.6, 0.8, 1.0, 1.2, 1.5])  # joined
    # the failed attempt took a second head view (deploy.views): its own frame, camera pose
    # and stamp, its instances under the first view's ids
    o = recs[2].observation
    cam2 = cam.copy()
    cam2[:3, :3] = Rotation.from_euler("xyz", [-120, 0, -70], degrees=True).as_matrix()
    cam2[:3, 3] = [0.1, 0.05, 1.1]
    px = np.arange(H * W)
    view = RobotObservation(
        rgb=(np.arange(H * W * 3) * 5 % 256).astype(np.uint8).reshape(H, W, 3),
        depth=(0.5 + (px % 89) * 0.01).astype(np.float32).reshape(H, W),
        K=K_cam,
        cam_to_world=cam2,
        joint_names=o.joint_names,
        joint_positions=o.joint_positions,
        stamp_ns=o.stamp_ns + 1_500_000_000,
        seg=(px % 3).astype(np.int32).reshape(H, W),
        depth_encoding="32FC1",
    )
    recs[2].views = [
        ViewFrame(view, ((px * 5) % 6).astype(np.int32).reshape(H, W), np.array([0.35, 1.0]))
    ]
    recs[2].details = dict(
        views=[
            dict(view=0, head=[0.0, 0.92], cam_to_world=cam.tolist()),
            dict(view=1, head=[0.35, 1.0], cam_to_world=cam2.tolist()),
        ]
    )
    return recs


def write_golden(path: Path) -> None:
    """(Re)write the golden log from :func:`golden_records`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with TrialLogger(path, dict(META, robot="sim"), overwrite=True, fsync=False) as log:
        for r in golden_records():
            log.write(r)


def mcap_messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    """(topic, log time, publish time, CDR bytes) of every message, in file order."""
    with open(path, "rb") as f:
        return [
            (ch.topic, m.log_time, m.publish_time, bytes(m.data))
            for _, ch, m in make_reader(f).iter_messages(log_time_order=False)
        ]


def decoded(path: Path) -> list[tuple[str, int, object]]:
    """(topic, log time, message decoded by mcap_ros2, as Foxglove decodes it)."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [
            (ch.topic, m.log_time, msg)
            for _, ch, m, msg in reader.iter_decoded_messages(log_time_order=False)
        ]


def header_stamps(msg: object) -> list[int]:
    """Every header stamp (ns) in a decoded message: its own and those of TF's transforms."""
    out = []
    if hasattr(msg, "header"):
        s = msg.header.stamp
        out.append(s.sec * 1_000_000_000 + s.nanosec)
    for t in getattr(msg, "transforms", []):
        out += header_stamps(t)
    return out


def by_attempt(msgs: list) -> list[list]:
    """File-order messages (topic first) cut after each outcome."""
    out: list[list] = [[]]
    for m in msgs:
        out[-1].append(m)
        if m[0] == TOPIC_OUTCOME:
            out.append([])
    assert out.pop() == []
    return out


def test_golden_log_is_small_and_what_the_code_writes(tmp_path):
    """The checked-in log pins the layout: a fresh log of the same attempts has the same
    messages, byte for byte, at the same times (only the run id and versions differ)."""
    assert GOLDEN.is_file(), f"run {Path(__file__).name} as a script to write {GOLDEN}"
    assert GOLDEN.stat().st_size < 200_000
    fresh = tmp_path / "fresh.mcap"
    write_golden(fresh)
    assert mcap_messages(fresh) == mcap_messages(GOLDEN)


def test_golden_log_reads_back_the_attempts():
    tf = read_trials(GOLDEN)
    assert tf.intact and tf.error is None and tf.metadata["format"] == trial_log.FORMAT
    assert tf.metadata["clock"] == "robot"
    recs = golden_records()
    assert len(tf.attempts) == len(recs)
    for a, b in zip(recs, tf.attempts, strict=True):
        assert_records_equal(a, b)


def test_golden_log_every_message_decodes_with_mcap_mcap_ros2_and_rosbags():
    with open(GOLDEN, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    n = summary.statistics.message_count
    by_id = {c.id: c for c in summary.channels.values()}
    assert {c.topic for c in by_id.values()} == set(TOPIC_TYPES)
    for c in by_id.values():
        schema = summary.schemas[c.schema_id]
        assert (schema.name, schema.encoding, c.message_encoding) == (
            TOPIC_TYPES[c.topic],
            "ros2msg",
            "cdr",
        )
    # Foxglove's decoder, from the schema text in the file
    dec = decoded(GOLDEN)
    assert len(dec) == n and all(msg is not None for _, _, msg in dec)
    # rosbags, opening the bare .mcap with the definitions it carries
    with AnyReader([GOLDEN]) as ar:
        assert {c.topic: c.msgtype for c in ar.connections} == TOPIC_TYPES
        got = [(c.topic, t, ar.deserialize(raw, c.msgtype)) for c, t, raw in ar.messages()]
    assert len(got) == n
    assert sorted((t, topic) for topic, t, _ in got) == sorted((t, topic) for topic, t, _ in dec)
    outcomes = [json.loads(m.data) for topic, _, m in got if topic == TOPIC_OUTCOME]
    assert [o["index"] for o in outcomes] == [0, 1, 2]


def test_golden_log_has_one_clock_the_robots():
    """Every log time, publish time and header stamp on the observations' clock: within the
    run (12 simulated s per attempt), none on the loop's wall clock 56 years away."""
    msgs = mcap_messages(GOLDEN)
    dec = decoded(GOLDEN)
    times = [t for _, t, _, _ in msgs] + [p for _, _, p, _ in msgs]
    stamps = [s for _, _, m in dec for s in header_stamps(m)]
    assert len(stamps) > len(dec) // 2  # most messages carry a header
    lo, hi = min(times + stamps), max(times + stamps)
    assert lo == SIM_START_NS and hi - lo < DAY_NS
    assert hi < SIM_START_NS + 3 * 12_000_000_000  # inside the three attempts
    recs = golden_records()
    for rec, att in zip(recs, by_attempt(dec), strict=True):
        t_obs = rec.observation.stamp_ns
        # the frame's messages are stamped with it, nothing of the attempt is earlier
        for topic, t, m in att:
            if topic in (TOPIC_RGB, TOPIC_DEPTH, TOPIC_INFO, TOPIC_DEPTH_INFO, TOPIC_SEG):
                assert t == t_obs and header_stamps(m) == [t_obs], topic
            assert t >= t_obs and all(s >= t_obs for s in header_stamps(m)), topic
        # the outcome is the last and latest; the attempts follow one another
        assert att[-1][0] == TOPIC_OUTCOME and att[-1][1] == max(t for _, t, _ in att)
        assert att[-1][1] < t_obs + 12_000_000_000
        if rec.vacuum:
            vac = [t for topic, t, _ in att if topic == "/vacuum/state"]
            assert vac == [t_obs + round(ev.t * 1e9) for ev in rec.vacuum]


def test_golden_log_trajectories_strictly_increase():
    dec = decoded(GOLDEN)
    trajs = [(topic, m) for topic, _, m in dec if topic in (TOPIC_PLAN, TOPIC_EXECUTED)]
    assert len(trajs) == 4  # attempts 0 and 2
    for topic, m in trajs:
        ns = [p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec for p in m.points]
        assert ns[0] == 0 and all(b > a for a, b in zip(ns, ns[1:], strict=False)), topic
    recs = golden_records()
    plan2 = trajs[2][1]  # attempt 2 chained two segments: the joint sample appears once
    assert len(plan2.points) == len(recs[2].planned) == 5 + 4 - 1
    ex2 = trajs[3][1]
    assert len(ex2.points) == len(recs[2].executed) - 1
    # the measured states are also on /joint_states, one per executed sample, after the
    # frame's: plots and robot models follow the execution
    att2 = by_attempt(dec)[2]
    js = [(t, m) for topic, t, m in att2 if topic == TOPIC_JOINTS]
    assert len(js) == 1 + len(ex2.points)
    t_obs = recs[2].observation.stamp_ns
    assert js[0][0] == t_obs and list(js[0][1].name) == recs[2].observation.joint_names
    for (t, m), p in zip(js[1:], ex2.points, strict=True):
        dt = p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec
        assert t == t_obs + dt and list(m.position) == list(p.positions)


def test_golden_log_camera_info_beside_rgb_and_depth():
    att = by_attempt(decoded(GOLDEN))
    for rec, msgs in zip(golden_records(), att, strict=True):
        topics = [t for t, _, _ in msgs]
        for image, info in ((TOPIC_RGB, TOPIC_INFO), (TOPIC_DEPTH, TOPIC_DEPTH_INFO)):
            assert info.rsplit("/", 1)[0] == image.rsplit("/", 1)[0]  # same namespace
            (img,) = [m for t, _, m in msgs if t == image]
            (ci,) = [m for t, _, m in msgs if t == info]
            assert (ci.width, ci.height) == (img.width, img.height)
            assert ci.header.frame_id == img.header.frame_id == rec.observation.frame_id
            np.testing.assert_array_equal(np.reshape(ci.k, (3, 3)), rec.observation.K)
        assert topics.count(TOPIC_INFO) == topics.count(TOPIC_DEPTH_INFO) == 1


def test_golden_log_label_images_are_exact_mono16():
    """Seg and instance ids as Foxglove and rosbags see them: mono16, every id exact."""
    recs = golden_records()
    want = {
        (0, TOPIC_SEG): recs[0].observation.seg,
        (0, TOPIC_INSTANCES): recs[0].instances,
        (2, TOPIC_SEG): recs[2].observation.seg,
        (2, TOPIC_INSTANCES): recs[2].instances,
    }
    assert int(recs[0].observation.seg.max()) == 65535
    with AnyReader([GOLDEN]) as ar:
        images = [
            (c.topic, ar.deserialize(raw, c.msgtype))
            for c, _, raw in ar.messages()
            if c.topic in (TOPIC_SEG, TOPIC_INSTANCES)
        ]
    from_fox = [(t, m) for t, _, m in decoded(GOLDEN) if t in (TOPIC_SEG, TOPIC_INSTANCES)]
    index = {TOPIC_SEG: [0, 2], TOPIC_INSTANCES: [0, 2]}  # attempt 1 had no masks
    for msgs in (images, from_fox):
        seen = {TOPIC_SEG: 0, TOPIC_INSTANCES: 0}
        for topic, m in msgs:
            i = index[topic][seen[topic]]
            seen[topic] += 1
            assert m.encoding == "mono16" and m.step == m.width * 2 and not m.is_bigendian
            ids = np.frombuffer(bytes(m.data), "<u2").reshape(m.height, m.width)
            assert np.array_equal(ids, want[(i, topic)]), (i, topic)
        assert seen == {TOPIC_SEG: 2, TOPIC_INSTANCES: 2}


# ----------------------------------------------------------------------------- foxglove


def test_foxglove_layout_shows_the_logs_topics():
    """Every panel of the layout is placed, and shows a topic the log has with the type the
    panel takes; the plotted fields exist in the logged messages."""
    lay = json.loads(FOXGLOVE_LAYOUT.read_text())
    panels = lay["configById"]

    def leaves(node):
        if isinstance(node, str):
            return [node]
        assert node["direction"] in ("row", "column")
        return leaves(node["first"]) + leaves(node["second"])

    placed = leaves(lay["layout"])
    assert sorted(placed) == sorted(panels)
    kinds = {p.split("!")[0] for p in panels}
    assert kinds == {"3D", "Image", "Plot"}
    three_d = [c for p, c in panels.items() if p.startswith("3D!")]
    assert len(three_d) == 1 and three_d[0]["followTf"] == trial_log.WORLD
    assert set(three_d[0]["topics"]) == {"/cloud", "/grasp/candidates", "/grasp/chosen"}
    for topic in three_d[0]["topics"]:
        assert topic in TOPIC_TYPES
    images = [c["imageMode"] for p, c in panels.items() if p.startswith("Image!")]
    assert {m["imageTopic"] for m in images} == {
        TOPIC_RGB,
        TOPIC_DEPTH,
        TOPIC_SEG,
        TOPIC_INSTANCES,
        trial_log.TOPIC_VIEW_RGB,
    }
    for m in images:
        assert TOPIC_TYPES[m["imageTopic"]] == "sensor_msgs/msg/Image"
        assert TOPIC_TYPES[m["calibrationTopic"]] == "sensor_msgs/msg/CameraInfo"
    # plotted paths: /topic.field or /topic.field[i], checked against the golden log
    last: dict[str, object] = {}
    for topic, _, m in decoded(GOLDEN):
        last[topic] = m
    paths = [s["value"] for p, c in panels.items() if p.startswith("Plot!") for s in c["paths"]]
    assert "/vacuum/state.data" in paths and any(p.startswith(TOPIC_JOINTS) for p in paths)
    for path in paths:
        topic, field, index = re.fullmatch(r"(/[\w/]+)\.(\w+)(?:\[(\d+)\])?", path).groups()
        value = getattr(last[topic], field)
        if index is not None:
            assert int(index) < len(value), path
    # one series per planned joint of the Fetch, labelled with its name, in its order
    from deploy.robot.fetch_model import ARM_JOINTS

    assert FETCH_JOINTS == ARM_JOINTS
    series = [s for p, c in panels.items() if p.startswith("Plot!") for s in c["paths"]]
    joints = [s for s in series if s["value"].startswith(TOPIC_JOINTS)]
    assert [s["value"] for s in joints] == [
        f"{TOPIC_JOINTS}.position[{i}]" for i in range(len(ARM_JOINTS))
    ]
    assert [s["label"].split()[0] for s in joints] == ARM_JOINTS


# ----------------------------------------------------------------------------- round trip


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
    path, recs = log3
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
    # one joint state per frame, one per executed sample
    n_ex = sum(len(r.executed) for r in recs if r.executed is not None)
    assert counts[by_topic[TOPIC_JOINTS].id] == 3 + n_ex


def test_decodes_with_mcap_ros2_like_foxglove(log3):
    path, recs = log3
    seen: dict[str, list] = {}
    for topic, t, msg in decoded(path):
        seen.setdefault(topic, []).append((t, msg))
    # each attempt's messages are stamped within it, the outcome last and latest
    for rec, msgs in zip(recs, by_attempt(decoded(path)), strict=True):
        assert msgs[-1][0] == TOPIC_OUTCOME
        end = msgs[-1][1]
        t_obs = rec.observation.stamp_ns
        assert all(t_obs <= t < end for _, t, _ in msgs[:-1])
        assert end <= t_obs + 10_000_000_000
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


def test_concat_keeps_the_joint_sample_once():
    """Chained segments (each from t = 0, starting where the previous one ended) make one
    trajectory whose times increase strictly, as a joint_trajectory_controller takes it."""
    names = ["a", "b"]
    q = np.array([[0.0, 0.0], [0.5, -0.2], [0.9, 0.1]])

    def seg(q0, q1, d, n):
        s = np.linspace(0, 1, n)[:, None]
        return JointTrajectory(names, s[:, 0] * d, q0 + s * (q1 - q0), np.ones((n, 2)), s + q0)

    parts = [seg(q[0], q[1], 1.0, 4), seg(q[1], q[2], 0.5, 3), seg(q[2], q[2], 0.0, 1)]
    out = JointTrajectory.concat(parts)
    np.testing.assert_allclose(out.times, [0.0, 1 / 3, 2 / 3, 1.0, 1.25, 1.5])
    assert np.all(np.diff(out.times) > 0) and out.duration == 1.5
    # the joint sample comes from the earlier segment; the rest follow in order
    assert np.array_equal(out.positions[3], parts[0].positions[-1])
    assert np.array_equal(out.positions[4:], parts[1].positions[1:])
    assert np.array_equal(out.accelerations[4:], parts[1].accelerations[1:])
    assert out.velocities.shape == (6, 2)
    # segments that do not start at 0 keep all their samples
    late = JointTrajectory(names, np.array([0.5, 1.0]), q[:2], q[:2], q[:2])
    both = JointTrajectory.concat([parts[0], late])
    assert len(both) == 4 + 2 and both.times[-2:].tolist() == [1.5, 2.0]
    swapped = JointTrajectory(["b", "a"], late.times, late.positions, q[:2], q[:2])
    with pytest.raises(ValueError, match="different joints"):
        JointTrajectory.concat([parts[0], swapped])
    with pytest.raises(ValueError, match="no segments"):
        JointTrajectory.concat([])


def test_old_logs_still_read(tmp_path, monkeypatch):
    """A log of format /1: label images 32SC1, one /joint_states per attempt, no depth
    camera info, the cloud logged on the loop's clock; it reads back the attempts it holds."""
    real = trial_log.attempt_messages

    def old_layout(rec):
        out = []
        for topic, msg, t in real(rec):
            if topic == TOPIC_DEPTH_INFO or (
                topic == TOPIC_JOINTS and any(o[0] == topic for o in out)
            ):
                continue
            if topic in (TOPIC_SEG, TOPIC_INSTANCES):
                ids = rm.from_label_image(msg).astype("<i4")
                msg.encoding, msg.step = "32SC1", msg.width * 4
                msg.data = ids.view(np.uint8).reshape(-1)
            out.append((topic, msg, rec.stamp_ns if topic == "/cloud" else t))
        return out

    monkeypatch.setattr(trial_log, "attempt_messages", old_layout)
    path = tmp_path / "old.mcap"
    recs = [make_record(0), make_record(1, full=False)]
    with TrialLogger(path, dict(META, format="sim-suction-trials/1")) as log:
        for r in recs:
            log.write(r)
    monkeypatch.undo()
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        msgs = [(ch.topic, m) for _, ch, _, m in reader.iter_decoded_messages()]
    assert {m.encoding for t, m in msgs if t in (TOPIC_SEG, TOPIC_INSTANCES)} == {"32SC1"}
    assert sum(t == TOPIC_JOINTS for t, _ in msgs) == 2
    assert TOPIC_DEPTH_INFO not in {t for t, _ in msgs}
    tf = read_trials(path)
    assert tf.intact and tf.not_trial_reason() is None
    assert tf.metadata["format"] == "sim-suction-trials/1"
    for a, b in zip(recs, tf.attempts, strict=True):
        assert_records_equal(a, b)
    newer = tmp_path / "newer.mcap"
    with TrialLogger(newer, dict(META, format="sim-suction-trials/9")):
        pass
    why = read_trials(newer).not_trial_reason()
    assert "sim-suction-trials/9" in why and "sim-suction-trials/1" in why


# ----------------------------------------------------------------------------- damage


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


if __name__ == "__main__":
    write_golden(GOLDEN)
    print(f"wrote {GOLDEN} ({GOLDEN.stat().st_size} bytes)", file=sys.stderr)
