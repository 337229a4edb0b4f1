"""Shared types of the deploy layer: the Robot protocol and what an attempt records.

Everything here is plain data (numpy arrays, named dataclasses) in SI units and the world
frame of DESIGN.md (z up, quaternions wxyz). ROS messages and MCAP are a boundary concern
(:mod:`deploy.ros_msgs`, :mod:`deploy.trial_log`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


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

    @classmethod
    def concat(cls, parts: list[JointTrajectory]) -> JointTrajectory:
        """Segments one after the other in time (same joints)."""
        if not parts:
            raise ValueError("no segments to concatenate")
        t0, times = 0.0, []
        for p in parts:
            times.append(p.times + t0)
            t0 += p.duration
        return cls(
            list(parts[0].joint_names),
            np.concatenate(times),
            np.concatenate([p.positions for p in parts]),
            np.concatenate([p.velocities for p in parts]),
            np.concatenate([p.accelerations for p in parts]),
        )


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
    """What the pick loop needs from a robot, twin or real."""

    joint_names: list[str]  #: the planned joints (torso + arm), in trajectory order

    def observe(self) -> RobotObservation: ...

    def joint_positions(self) -> np.ndarray: ...

    def execute(self, traj: JointTrajectory) -> ExecResult: ...

    def set_vacuum(self, on: bool) -> None: ...

    def vacuum_sealed(self) -> bool: ...

    def stop(self) -> None: ...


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
