"""The suction Fetch described once, as data (``deploy/assets/fetch_suction.yaml``).

Everything that knows about the robot reads this one description: the kinematics (frames,
planned joints), the limits and the one trajectory check (:func:`deploy.planning.limits.
check_trajectory`, called by every robot's ``execute``), the planner (collision spheres,
velocity scale), the twin (tuck pose, joints) and the ROS 2 adapter (controller joints,
start tolerance). A different robot or end effector is a different YAML file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sim.errors import ConfigError

DEFAULT_DESCRIPTION = Path(__file__).resolve().parents[1] / "assets" / "fetch_suction.yaml"


class DescriptionError(ConfigError):
    """A robot description file that is missing, malformed or inconsistent."""


@dataclass(frozen=True)
class JointSpec:
    """One joint's limits: position (None: continuous), velocity, acceleration, jerk (rad or
    m, per s, s^2, s^3)."""

    name: str
    lower: float | None
    upper: float | None
    velocity: float
    acceleration: float
    jerk: float

    @property
    def continuous(self) -> bool:
        return self.lower is None


@dataclass(frozen=True)
class Frames:
    base: str  #: the robot's root link (a real Fetch's world frame)
    camera: str  #: the head camera's optical frame (OpenCV axes)
    camera_mount: str  #: the moving link the camera is fixed to (what calibration solves for)
    tool: str  #: the suction tool link
    cup: str  #: the bellows link
    tip: str  #: the cup lip; +x is the approach direction


@dataclass(frozen=True)
class BodyLink:
    """A link of the robot's body the arm must clear: its collision mesh, carried by
    ``parent`` (a link of the planned chain; itself when empty) with the joints between
    them at each of the positions listed (a link moved by joints the planner does not plan
    takes the union over them)."""

    parent: str = ""
    joints: tuple[tuple[str, tuple[float, ...]], ...] = ()  #: (joint name, positions)


@dataclass(frozen=True)
class RobotDescription:
    """The robot (see the module doc); load it with :func:`load_description`."""

    name: str
    frames: Frames
    arm_joints: tuple[str, ...]  #: the planned joints, in trajectory order
    head_joints: tuple[str, ...]
    joints: dict[str, JointSpec]
    torso_floor: float  #: m, the lowest torso position the planner and the check allow
    velocity_scale: float  #: fraction of the velocity limits used for planning
    continuous_slack: float  #: rad a continuous joint may be beyond +-pi in a trajectory
    start_tolerance: float  #: a trajectory's first point may be this far from the state
    tuck: tuple[float, ...]  #: arm joints folded beside the body
    #: link -> its collision spheres, each (x, y, z, radius) in the link's frame, m
    collision_spheres: dict[str, tuple[tuple[float, float, float, float], ...]]
    #: m the links' collision meshes may lie outside their spheres (the fit's tolerance)
    sphere_tol: float
    #: link -> how its collision mesh is placed for the arm's body check
    body_links: dict[str, BodyLink] = field(default_factory=dict)
    #: pairs of arm links two apart whose spheres are not checked against each other:
    #: their meshes cannot meet within the joint limits, though their spheres can
    self_collision_ignore: tuple[tuple[str, str], ...] = ()
    source: str = ""  #: the file it was read from

    def limits(self, names: tuple[str, ...] | list[str] | None = None):
        """:class:`deploy.planning.limits.RobotLimits` of ``names`` (default: the arm joints), the
        torso floor applied."""
        from deploy.planning.limits import RobotLimits

        names = tuple(self.arm_joints if names is None else names)
        unknown = [n for n in names if n not in self.joints]
        if unknown:
            raise DescriptionError(f"{self.source}: no joint {unknown} in the description")
        js = [self.joints[n] for n in names]
        cont = np.array([j.continuous for j in js])
        pi = np.pi + self.continuous_slack
        lo = np.array([-pi if j.continuous else j.lower for j in js], float)
        hi = np.array([pi if j.continuous else j.upper for j in js], float)
        if "torso_lift_joint" in names:
            k = names.index("torso_lift_joint")
            lo[k] = max(lo[k], self.torso_floor)
        vel = np.array([j.velocity for j in js])
        return RobotLimits(
            names,
            lo,
            hi,
            vel * self.velocity_scale,
            np.array([j.acceleration for j in js]),
            np.array([j.jerk for j in js]),
            vel,
            cont,
            self.start_tolerance,
        )


def _number(where: str, value: Any, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
        raise DescriptionError(f"{where} must be a number, got {value!r}")
    if positive and value <= 0:
        raise DescriptionError(f"{where} must be > 0, got {value!r}")
    return float(value)


def _section(data: dict, key: str, src: str) -> Any:
    if key not in data:
        raise DescriptionError(f"{src}: missing key '{key}' (see {DEFAULT_DESCRIPTION.name})")
    return data[key]


def parse_description(data: Any, source: str = "<description>") -> RobotDescription:
    """A :class:`RobotDescription` from the YAML's mapping; every problem is a
    :class:`DescriptionError` naming the key."""
    if not isinstance(data, dict):
        raise DescriptionError(f"{source}: a robot description must be a mapping of keys")
    fr = _section(data, "frames", source)
    if not isinstance(fr, dict):
        raise DescriptionError(f"{source}: frames must be a mapping")
    try:
        frames = Frames(**{k: str(v) for k, v in fr.items()})
    except TypeError as e:
        raise DescriptionError(
            f"{source}: frames needs exactly base, camera, camera_mount, tool, cup, tip"
        ) from e
    joints: dict[str, JointSpec] = {}
    raw = _section(data, "joints", source)
    if not isinstance(raw, dict):
        raise DescriptionError(f"{source}: joints must be a mapping joint -> limits")
    for name, lim in raw.items():
        where = f"{source}: joints.{name}"
        need = {"lower", "upper", "velocity", "acceleration", "jerk"}
        if not isinstance(lim, dict) or set(lim) != need:
            raise DescriptionError(
                f"{where} needs exactly {sorted(need)} (lower/upper null: continuous)"
            )
        lo, hi = lim["lower"], lim["upper"]
        if (lo is None) != (hi is None):
            raise DescriptionError(
                f"{where}: lower and upper are both null (continuous) or both set"
            )
        if lo is not None:
            lo, hi = _number(f"{where}.lower", lo, False), _number(f"{where}.upper", hi, False)
            if lo >= hi:
                raise DescriptionError(f"{where}: lower {lo} must be below upper {hi}")
        joints[str(name)] = JointSpec(
            str(name),
            lo,
            hi,
            *(_number(f"{where}.{k}", lim[k]) for k in ("velocity", "acceleration", "jerk")),
        )
    arm = tuple(str(j) for j in _section(data, "arm_joints", source))
    head = tuple(str(j) for j in _section(data, "head_joints", source))
    missing = [j for j in arm + head if j not in joints]
    if missing:
        raise DescriptionError(f"{source}: no limits under joints for {missing}")
    tuck = tuple(_number(f"{source}: tuck", v, False) for v in _section(data, "tuck", source))
    if len(tuck) != len(arm):
        raise DescriptionError(f"{source}: tuck has {len(tuck)} values for {len(arm)} arm joints")
    spheres = {}
    for link, rows in (_section(data, "collision_spheres", source) or {}).items():
        where = f"{source}: collision_spheres.{link}"
        if not isinstance(rows, list) or not rows:
            raise DescriptionError(f"{where} needs a list of spheres [x, y, z, radius]")
        sph = []
        for i, row in enumerate(rows):
            if not isinstance(row, list) or len(row) != 4:
                raise DescriptionError(f"{where}[{i}] must be [x, y, z, radius] (m), got {row!r}")
            *xyz, r = row
            sph.append(
                (
                    *(_number(f"{where}[{i}]", v, False) for v in xyz),
                    _number(f"{where}[{i}] radius", r),
                )
            )
        spheres[str(link)] = tuple(sph)
    body = {
        str(link): _body_link(f"{source}: body_links.{link}", v)
        for link, v in (data.get("body_links") or {}).items()
    }
    pairs = []
    for i, pair in enumerate(data.get("self_collision_ignore") or []):
        if not isinstance(pair, list) or len(pair) != 2 or not set(pair) <= set(spheres):
            raise DescriptionError(
                f"{source}: self_collision_ignore[{i}] must be two links of collision_spheres, "
                f"got {pair!r}"
            )
        pairs.append((str(pair[0]), str(pair[1])))
    floor = _number(f"{source}: torso_floor", _section(data, "torso_floor", source), False)
    desc = RobotDescription(
        str(data.get("name", Path(source).stem)),
        frames,
        arm,
        head,
        joints,
        floor,
        _number(f"{source}: velocity_scale", _section(data, "velocity_scale", source)),
        _number(f"{source}: continuous_slack", _section(data, "continuous_slack", source), False),
        _number(f"{source}: start_tolerance", _section(data, "start_tolerance", source)),
        tuck,
        spheres,
        _number(f"{source}: sphere_tol", _section(data, "sphere_tol", source)),
        body,
        tuple(pairs),
        source,
    )
    lim = desc.limits()
    if np.any((np.array(tuck) < lim.lower) | (np.array(tuck) > lim.upper)):
        raise DescriptionError(f"{source}: tuck {list(tuck)} is outside the arm's limits")
    return desc


@lru_cache(maxsize=8)
def _load(path: str) -> RobotDescription:
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as e:
        raise DescriptionError(f"cannot read the robot description {p}: {e}") from e
    except yaml.YAMLError as e:
        raise DescriptionError(f"robot description {p} is not valid YAML: {e}") from e
    return parse_description(data, str(p))


def _body_link(where: str, v) -> BodyLink:
    if not isinstance(v, dict) or not set(v) <= {"parent", "joints"}:
        raise DescriptionError(f"{where}: a mapping of parent (a chain link) and joints")
    joints = v.get("joints") or {}
    if not isinstance(joints, dict) or not all(isinstance(x, list) and x for x in joints.values()):
        raise DescriptionError(f"{where}.joints: joint name -> [positions]")
    return BodyLink(
        str(v.get("parent") or ""),
        tuple(
            (str(k), tuple(_number(f"{where}.joints.{k}", x, False) for x in xs))
            for k, xs in joints.items()
        ),
    )


def load_description(path: str | Path | None = None) -> RobotDescription:
    """The robot description at ``path`` (default: the shipped suction Fetch), read once."""
    return _load(str(Path(path or DEFAULT_DESCRIPTION).resolve()))
