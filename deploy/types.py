"""Shared types of the deploy layer: the Robot protocol and what an attempt records.

Everything here is plain data (numpy arrays, named dataclasses) in SI units and the world
frame of DESIGN.md (z up, quaternions wxyz). ROS messages and MCAP are a boundary concern
(:mod:`deploy.ros.messages`, :mod:`deploy.log.trial_log`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from deploy.robot.description import RobotDescription
    from deploy.robot.workspace import Workspace
    from sim.suction.geometry import SceneGeometry


@dataclass
class RobotObservation:
    """One head-camera frame and the joint state at that time."""

    rgb: np.ndarray  #: uint8 (H,W,3)
    depth: np.ndarray  #: float32 (H,W) metres, 0 = no return
    K: np.ndarray  #: (3,3) intrinsics, OpenCV convention
    cam_to_world: np.ndarray  #: (4,4) camera pose in the world frame (OpenCV axes)
    joint_names: list[str]
    joint_positions: np.ndarray  #: (n,) rad / m
    stamp_ns: int  #: time of the frame, ns
    seg: np.ndarray | None = None  #: int32 (H,W) instance ids (twin only; 0 background)
    frame_id: str = "head_camera_rgb_optical_frame"
    #: how the driver delivers depth: "16UC1" whole millimetres (OpenNI, the Carmine model)
    #: or "32FC1" metres (the ideal twin); logs keep the driver's encoding
    depth_encoding: str = "32FC1"
    #: the depth camera's model (sim.depth_model): "carmine" for a Fetch head camera, whose
    #: noise figures the policies use to estimate the surface; "ideal" for exact depth
    depth_model: str = "ideal"


@dataclass
class JointTrajectory:
    """A time-parametrised joint trajectory (all arrays share the first axis)."""

    joint_names: list[str]
    times: np.ndarray  #: (T,) s from the start
    positions: np.ndarray  #: (T,n)
    velocities: np.ndarray  #: (T,n)
    accelerations: np.ndarray  #: (T,n)

    @property
    def duration(self) -> float:
        return float(self.times[-1]) if len(self.times) else 0.0

    def __len__(self) -> int:
        return len(self.times)

    def reversed(self) -> JointTrajectory:
        """The same path run backwards in the same time (a planned move retraced: it
        clears what the forward one was checked against)."""
        t = self.duration - self.times[::-1]
        return JointTrajectory(
            list(self.joint_names),
            t,
            self.positions[::-1].copy(),
            -self.velocities[::-1],
            self.accelerations[::-1].copy(),
        )

    @classmethod
    def concat(cls, parts: list[JointTrajectory]) -> JointTrajectory:
        """Segments one after the other in time (same joints, in the same order).

        Each segment starts where the previous one ended in time. A segment's first sample
        at t = 0 lands on the previous segment's last sample, the state they are chained
        at: that sample is kept once, from the earlier segment. Times then increase
        strictly wherever the segments' own times do, which a ROS 2
        joint_trajectory_controller requires (it rejects a repeated ``time_from_start``).
        """
        if not parts:
            raise ValueError("no segments to concatenate")
        names = list(parts[0].joint_names)
        for p in parts[1:]:
            if list(p.joint_names) != names:
                raise ValueError(
                    f"segments have different joints ({list(p.joint_names)} after {names}): "
                    "concatenate trajectories of the same joints, in the same order"
                )
        t0, last = 0.0, None
        times, keep = [], []
        for p in parts:
            t = p.times + t0
            # samples at or before the previous segment's end repeat its last state
            first = 0 if last is None else int(np.searchsorted(t, last, side="right"))
            times.append(t[first:])
            keep.append(slice(first, None))
            if len(t) > first:
                last = t[-1]
            t0 += p.duration
        return cls(
            names,
            np.concatenate(times),
            np.concatenate([p.positions[k] for p, k in zip(parts, keep, strict=True)]),
            np.concatenate([p.velocities[k] for p, k in zip(parts, keep, strict=True)]),
            np.concatenate([p.accelerations[k] for p, k in zip(parts, keep, strict=True)]),
        )


#: the reason of an :meth:`Robot.execute` that its ``until`` monitor stopped
STOPPED = "stopped by the monitor"


def empty_trajectory(names) -> JointTrajectory:
    """A trajectory of no points over joints ``names`` (what a refused execute moved)."""
    z = np.zeros((0, len(names)))
    return JointTrajectory(list(names), np.zeros(0), z, z, z)


@dataclass
class VacuumEvent:
    t: float  #: s since the start of the attempt
    on: bool  #: vacuum commanded on
    sealed: bool  #: seal sensed (twin: the seal model and the suction joint; real: sensor)


@dataclass
class ExecResult:
    """What the robot actually did for one trajectory."""

    executed: JointTrajectory  #: measured joint states while executing
    completed: bool  #: False if stopped or refused part way
    reason: str = ""  #: why not completed


class Robot(Protocol):
    """What the pick loop uses of a robot, twin (:class:`deploy.robot.twin.SimFetch`) or real
    (:class:`deploy.ros.ros2_fetch.Ros2Fetch`), and nothing more. Poses are in the workspace's
    table frame (:mod:`deploy.robot.workspace`); times are the robot's clock."""

    joint_names: list[str]  #: the planned joints (torso + arm), in trajectory order
    description: RobotDescription  #: joints, frames, limits (deploy.robot.description)
    workspace: Workspace  #: the table frame: base pose, table, drop point, rest pose

    def observe(self) -> RobotObservation: ...

    def joint_positions(self) -> np.ndarray: ...

    def execute(self, traj: JointTrajectory, until: Callable[[], bool] | None = None) -> ExecResult:
        """Follow ``traj``; refuse it before any motion when
        :func:`deploy.planning.limits.check_trajectory` does (the one check, from the state
        now). ``until``: polled while it runs; once it returns True the robot holds where
        it is and the result is not completed (reason :data:`STOPPED`)."""
        ...

    def head_positions(self) -> np.ndarray:
        """The head's (pan, tilt), rad, now."""
        ...

    def point_head(self, q: np.ndarray) -> ExecResult:
        """Turn the head to (pan, tilt) ``q`` (rad) and hold it there, the camera still when
        this returns; refused (not completed, nothing moved) beyond the head's range."""
        ...

    def set_vacuum(self, on: bool) -> None: ...

    def vacuum_sealed(self) -> bool: ...

    def seal_strain(self) -> float | None:
        """How close the held seal is to breaking, 0 (unloaded) to 1 (breaking), or None
        where the gripper reports no such reading or nothing is held. The twin: the
        suction joint's stretch or bend over its break threshold. A real gripper: its
        vacuum level, between the sealed and the leak levels."""
        ...

    def vacuum_events(self, since: float) -> list[VacuumEvent]:
        """Commands and seal changes at or after robot time ``since`` (s, ``t`` absolute)."""
        ...

    def wait(self, seconds: float) -> None:
        """Hold still for ``seconds`` of robot time."""
        ...

    def now(self) -> float:
        """The robot's clock, s."""
        ...

    def tf(self) -> dict[str, np.ndarray]:
        """Frame name -> (4,4) pose in the table frame, now (camera, tip, base)."""
        ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


class TwinOracle(Protocol):
    """What only a twin knows: the true objects. Used to verify and report (crediting an
    attempt to the true object, checking it rose, what is left), never to pick."""

    level: str  #: clutter level of the scene ("1", "2", "3", "mix")
    scene: str  #: e.g. "seed 1000"

    def catalogue(self) -> dict[int, dict]:
        """id -> {name, color, category} of every object of the scene."""
        ...

    def object_name(self, oid: int) -> str: ...

    def object_z(self, oid: int) -> float | None:
        """The true height of object ``oid`` (None: no such object)."""
        ...

    def on_table(self) -> list[int]:
        """Objects still in the workspace."""
        ...

    def truth_masks(self) -> np.ndarray | None:
        """The renderer's instance ids of the last observed frame."""
        ...

    def mark_grasp(self, position: np.ndarray, approach: np.ndarray) -> None:
        """Show the chosen grasp (the twin's video)."""
        ...

    def weight_at(self, oid: int, contact: np.ndarray) -> tuple[float, float] | None:
        """Object ``oid``'s true mass (kg) and the horizontal distance (m) from
        ``contact`` to its centre of mass: the weight moment the seal will carry."""
        ...

    def seal_verdict(self) -> str | None:
        """Why the vacuum, since it was last switched on, holds nothing: the seal model's
        reason on the true meshes where the lip last came within 4 mm of an object, that
        it never did, or that a seal formed and broke; None while a seal holds."""
        ...

    def geometry(self) -> SceneGeometry:
        """The exact meshes of the objects at their current poses."""
        ...


@dataclass
class ViewFrame:
    """A further head view of a multi-view attempt (:mod:`deploy.views`); the first view is
    the record's ``observation``."""

    observation: RobotObservation
    #: int32 (H,W) the segmenter's instances, their ids fused with the other views'
    instances: np.ndarray
    head: np.ndarray | None = None  #: (pan, tilt) rad when it was taken


@dataclass
class AttemptRecord:
    """One pick attempt, as logged (one MCAP record per attempt)."""

    index: int  #: attempt number in the run, from 0
    stamp_ns: int  #: start of the attempt
    observation: RobotObservation
    cloud_points: np.ndarray  #: float32 (N,3) world frame, the policy's input
    cloud_rgb: np.ndarray | None  #: uint8 (N,3)
    candidate_positions: np.ndarray  #: (K,3) ranked candidate contact points
    candidate_rotations: np.ndarray  #: (K,3,3) columns approach, major, minor
    candidate_scores: np.ndarray  #: (K,)
    candidate_objects: np.ndarray  #: (K,) instance ids
    chosen: int  #: index into the candidates, -1 if none could be planned
    planned: JointTrajectory | None
    executed: JointTrajectory | None
    vacuum: list[VacuumEvent]
    tf: dict[str, np.ndarray]  #: frame name -> (4,4) pose in the world frame at the start
    success: bool
    reason: str  #: "ok" or why it failed (e.g. "no grasp", "plan failed", "no seal", "dropped")
    object_id: int  #: instance the chosen grasp was on (-1 none)
    object_name: str = ""
    level: str = ""  #: clutter level of the scene ("1", "2", "3", "mix"); "" if unknown
    scene: str = ""  #: scene name / seed
    policy: str = ""
    timings: dict[str, float] = field(default_factory=dict)  #: s per stage
    #: int32 (H,W) the segmenter's instance ids (0: none), what the policy saw; the
    #: candidates' ``candidate_objects`` are these ids
    instances: np.ndarray | None = None
    segmenter: str = ""  #: the segmenter's name (policy.segmentation)
    #: what a task other than picking records about the attempt, JSON-able (a testboard
    #: trial: the cell, the candidate, both models' verdicts; a multi-view pick: each
    #: view's head pose and camera pose under "views"); {} for a pick
    details: dict = field(default_factory=dict)
    #: the further head views the attempt took (``instances`` then hold the first view's
    #: fused ids); [] for one view
    views: list[ViewFrame] = field(default_factory=list)
