"""What a calibration command needs of a robot, and how ``--robot NAME`` finds one.

``calibration`` never imports ``deploy`` (the dependency runs the other way): a package
that drives robots registers a *rig* factory under the entry-point group
``sim_suction.calibration_rigs`` (``deploy`` registers ``sim``, the twin, and ``ros2``, a
Fetch on a ROS 2 graph, in ``pyproject.toml``). A rig moves the robot and its targets and
returns images with the robot's exact joint-space knowledge; the solvers here turn them
into a calibration.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, Protocol

import numpy as np

from calibration.errors import CalibrationInputError

RIG_GROUP = "sim_suction.calibration_rigs"


@dataclass(frozen=True)
class RigFrame:
    """One image for a calibration, with what the robot knew when it took it."""

    name: str  #: e.g. "view 03" or "pose 07"
    rgb: np.ndarray  #: (H,W,3) uint8
    depth: np.ndarray | None  #: (H,W) float32 m, 0 = no return; None when not sensed
    base_T_tip: np.ndarray  #: (4,4) the cup tip in the robot base frame (forward kinematics)
    base_T_mount: np.ndarray  #: (4,4) the camera's mount link in the base frame


@dataclass(frozen=True)
class RigTruth:
    """What only a simulated robot knows, to score a calibration against (never used by
    the solvers)."""

    K: np.ndarray  #: (3,3) the camera's true intrinsics
    mount_T_camera: np.ndarray  #: (4,4) the camera's true pose on its mount link
    believed_K: np.ndarray  #: (3,3) what the robot believed before calibrating
    believed_mount_T_camera: np.ndarray  #: (4,4) likewise


class CalibrationRig(Protocol):
    """A robot (twin or real) as a calibration command drives it."""

    robot: str  #: the robot description's name (written into the calibration file)
    source: str  #: where the images come from, for the file ("twin seed 3", "ros2")
    camera_frame: str  #: the head camera's optical frame
    camera_mount: str  #: the moving link the camera is fixed to
    image_size: tuple[int, int]  #: (width, height) of the camera's images
    believed_K: np.ndarray  #: the intrinsics the robot uses now (camera info / nominal)

    def board_views(self, board: Any, n: int, seed: int) -> Iterator[RigFrame]:
        """``n`` views of ``board`` held in front of the head camera in varied poses (the
        twin moves it; on a real robot a person does, and the rig waits for new poses)."""
        ...

    def plate_poses(self, plate: Any, n: int, seed: int) -> Iterator[RigFrame]:
        """The arm shows ``plate`` (held on the cup) to the head camera at ``n`` planned,
        collision-checked poses; the head stays still. The rig stops with
        :class:`~calibration.errors.CalibrationInputError` when it cannot plan enough."""
        ...

    def truth(self) -> RigTruth | None:
        """The twin's truth, for reports and tests; None on a real robot."""
        ...

    def close(self) -> None: ...


def rig_names() -> list[str]:
    return sorted(ep.name for ep in entry_points(group=RIG_GROUP))


def open_rig(name: str, **options: Any) -> CalibrationRig:
    """The rig registered as ``name`` (``sim``, ``ros2``), built with ``options``."""
    found = [ep for ep in entry_points(group=RIG_GROUP) if ep.name == name]
    if not found:
        known = ", ".join(rig_names()) or "none"
        raise CalibrationInputError(
            f"--robot {name!r}: no such calibration rig (installed: {known}); "
            "`pip install -e .` registers the twin (sim) and ROS 2 (ros2) rigs of deploy"
        )
    return found[0].load()(**options)
