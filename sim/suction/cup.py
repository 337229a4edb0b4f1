"""The suction cup, one dataclass loaded from YAML; recorded with every dataset and attempt."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from importlib import resources
from pathlib import Path

import yaml

from sim.errors import SimError

PRESETS = ("bellows_15mm", "bellows_25mm")


@dataclass(frozen=True)
class CupSpec:
    """A bellows suction cup. Lengths in m, forces in N, torques in N m, angles in rad."""

    name: str = "bellows_15mm"
    radius: float = 0.015  #: lip radius; also the label ball-query radius
    rings: int = 15  #: Sim-Suction seal model rings (paper: 15)
    vertices: int = 64  #: vertices per ring (paper: 64)
    deformation_threshold: float = 0.10  #: max relative ring-edge change (paper: 10 %)
    standoff: float = 0.015  #: ring plane offset from the surface where seal rays start
    height: float = 0.02  #: bellows length from lip to the rigid tool
    force_limit: float = 20.0  #: pull at which the seal breaks (paper: 20 N for 1.5 cm)
    torque_limit: float = 0.6  #: moment at which the seal breaks
    bend_angle: float = 0.1309  #: bellows swing limit (pi/24)
    stiffness: float = 1.0e4  #: D6 drive stiffness, linear axes (N/m)
    damping: float = 1.0e3  #: D6 drive damping (N s/m)
    tool_length: float = 0.12  #: rigid tool behind the cup, checked for collision
    tool_radius: float = 0.02  #: radius of that tool
    dexnet_cone_height: float = 0.02  #: apex height of the DexNet 3.0 pyramid

    def __post_init__(self):
        for f in (
            "radius",
            "standoff",
            "height",
            "force_limit",
            "stiffness",
            "tool_length",
            "tool_radius",
        ):
            if not getattr(self, f) > 0:
                raise SimError(
                    f"cup {self.name}: {f} must be positive (SI units), got {getattr(self, f)}"
                )
        if self.radius > 0.2:
            raise SimError(
                f"cup {self.name}: radius {self.radius} m is absurd; radii are in metres (0.015 = 1.5 cm)"
            )
        if self.rings < 1 or self.vertices < 3:
            raise SimError(f"cup {self.name}: needs at least 1 ring of 3 vertices")

    def to_dict(self) -> dict:
        return asdict(self)


def load_cup(name_or_path: str | Path = "bellows_15mm") -> CupSpec:
    """A shipped preset (``bellows_15mm``, ``bellows_25mm``) or a YAML file."""
    text: str
    if str(name_or_path) in PRESETS:
        text = (resources.files("sim") / "assets" / "cups" / f"{name_or_path}.yaml").read_text()
    else:
        p = Path(name_or_path)
        if not p.is_file():
            raise SimError(
                f"cup {name_or_path!r}: not a preset ({', '.join(PRESETS)}) nor a YAML file"
            )
        text = p.read_text()
    data = yaml.safe_load(text) or {}
    known = {f.name for f in fields(CupSpec)}
    unknown = set(data) - known
    if unknown:
        raise SimError(
            f"cup {name_or_path}: unknown keys {sorted(unknown)}; known: {sorted(known)}"
        )
    return CupSpec(**data)
