"""Where the robot works: the pick loop's world frame and what lies in it.

The loop, the planner and the logs work in the *table frame*: origin at the centre of the
table top, z up, x away from the robot. A :class:`Workspace` places the robot's base in it
and says where the table, the drop box and the arm's rest pose are. The twin builds its
own from its scene (:attr:`deploy.robot.twin.SimFetch.workspace`); a real robot reads one
from YAML (:func:`load_workspace`; the shipped ``deploy/assets/workspace.yaml`` is the
twin's default layout: a Fetch 0.58 m behind the centre of a 0.8 m square table whose top
is 0.72 m above the floor), and the ROS 2 adapter turns base-frame transforms into it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sim.errors import ConfigError
from sim.transforms import pose_to_matrix

DEFAULT_WORKSPACE = Path(__file__).resolve().parents[1] / "assets" / "workspace.yaml"


class WorkspaceError(ConfigError):
    """A workspace file that is missing, malformed or inconsistent."""


@dataclass(frozen=True)
class Workspace:
    """The table frame (see the module doc); lengths in m, the base pose as xyz + wxyz."""

    base_xyz: tuple[float, float, float] = (-0.58, 0.0, -0.72)  #: base_link in the table frame
    base_quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    table_half: float = 0.40  #: half size of the square table top
    height: float = 0.6  #: m above the table top still in the workspace (the crop box's top)
    drop_xyz: tuple[float, float, float] = (-0.25, -0.58, 0.25)  #: release point over the box
    #: the arm's rest pose (torso + arm joints): beside the table, out of the camera's view
    home: tuple[float, ...] = ()
    #: an arm pose (torso + arm joints) out of the depth camera's view *and* its projector's
    #: light, where the arm goes to look again when no view from the rest pose shows
    #: anything plannable (``ViewConfig.aside``); () for none. An arm near the head shades
    #: the table from a structured-light projector: the twin's rest pose blanks 7 % of the
    #: workspace square in the first view (docs/deploy.md)
    aside: tuple[float, ...] = ()
    #: a bin the objects lie in, as centre x, y, inner size x, y, wall height and wall
    #: thickness (m, table frame, on the table top); () for none. Its walls are not targets
    #: and a nudge pushes within it (deploy.pick, deploy.nudge). Its floor is taken to be
    #: as thick as its walls
    bin: tuple[float, ...] = ()
    #: m above the table top, or the bin's floor, that is still that surface: the depth
    #: noise plus the calibration's error there. In the twin (calibrated Carmine, mix bins)
    #: the floor's observed points lie within 0.7 mm of their median (5-95 %), and a dish's
    #: inside bottom lies 6 mm above the floor
    support_band: float = 0.004

    def __post_init__(self):
        if self.bin and len(self.bin) != 6:
            raise WorkspaceError(
                f"bin {list(self.bin)}: give [centre x, centre y, inner x, inner y, height, "
                "wall] in m, or [] for no bin"
            )
        if self.bin and not all(v > 0 for v in self.bin[2:]):
            raise WorkspaceError(f"bin {list(self.bin)}: its sizes must be > 0")
        if not self.support_band > 0:
            raise WorkspaceError(
                f"support_band {self.support_band}: the m above the table or the bin's floor "
                "that is still that surface, > 0 (a few mm: the depth noise and calibration)"
            )
        if self.aside and self.home and len(self.aside) != len(self.home):
            raise WorkspaceError(
                f"aside {list(self.aside)}: one value per joint of home ({len(self.home)}), "
                "or [] for none"
            )

    @property
    def inside(self) -> np.ndarray:
        """(2, 3) where objects lie: the bin's inside, or the crop box without a bin."""
        if not self.bin:
            return self.crop
        cx, cy, ix, iy, h, _ = self.bin
        return np.array([[cx - ix / 2, cy - iy / 2, -0.01], [cx + ix / 2, cy + iy / 2, h]])

    def on_bin_walls(self, points: np.ndarray, margin: float = 0.012) -> np.ndarray:
        """(N,) bool: points within ``margin`` of the bin's walls (none without a bin)."""
        p = np.asarray(points, float).reshape(-1, 3)
        if not self.bin:
            return np.zeros(len(p), bool)
        cx, cy, ix, iy, h, wall = self.bin
        dx, dy = np.abs(p[:, 0] - cx), np.abs(p[:, 1] - cy)
        in_x = (
            (dx > ix / 2 - margin) & (dx < ix / 2 + wall + margin) & (dy < iy / 2 + wall + margin)
        )
        in_y = (
            (dy > iy / 2 - margin) & (dy < iy / 2 + wall + margin) & (dx < ix / 2 + wall + margin)
        )
        return (in_x | in_y) & (p[:, 2] < h + margin)

    def on_floor(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: points within ``support_band`` of the surface objects lie on: the
        bin's floor inside its walls, and the table top (around the bin, if any)."""
        p = np.asarray(points, float).reshape(-1, 3)
        h = self.table_half
        out = (np.abs(p[:, 0]) < h) & (np.abs(p[:, 1]) < h) & (p[:, 2] < self.support_band)
        if self.bin:
            cx, cy, ix, iy, _, wall = self.bin
            dx, dy = np.abs(p[:, 0] - cx), np.abs(p[:, 1] - cy)
            inside = (dx < ix / 2) & (dy < iy / 2)
            under = (dx < ix / 2 + wall) & (dy < iy / 2 + wall)  # the bin and its walls
            out = (out & ~under) | (inside & (p[:, 2] < wall + self.support_band))
        return out

    @property
    def base_pose(self) -> np.ndarray:
        """(4, 4) base_link in the table frame."""
        return pose_to_matrix(np.array(self.base_quat_wxyz), np.array(self.base_xyz))

    @property
    def crop(self) -> np.ndarray:
        """(2, 3) the box the loop observes: the table top and ``height`` above it."""
        h = self.table_half
        return np.array([[-h, -h, -0.01], [h, h, self.height]])

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<workspace>") -> Workspace:
        """From :meth:`to_dict` or a YAML mapping; :class:`WorkspaceError` names a bad key."""
        if not isinstance(data, dict):
            raise WorkspaceError(f"{source}: a workspace must be a mapping of keys")
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise WorkspaceError(
                f"{source}: unknown keys {unknown}; known keys are {sorted(known)}"
            )
        sizes = dict(base_xyz=3, base_quat_wxyz=4, drop_xyz=3)
        if data.get("bin"):
            sizes["bin"] = 6
        values: dict[str, Any] = {}
        for key, value in data.items():
            try:
                if key in ("table_half", "height", "support_band"):
                    values[key] = float(value)
                    if not values[key] > 0:
                        raise ValueError
                else:
                    values[key] = tuple(float(v) for v in value)
                    if key in sizes and len(values[key]) != sizes[key]:
                        raise ValueError
            except (TypeError, ValueError):
                one = key in ("table_half", "height", "support_band")
                want = "a number > 0" if one else "a list of numbers"
                n = f" of {sizes[key]}" if key in sizes else ""
                raise WorkspaceError(f"{source}: {key} must be {want}{n}, got {value!r}") from None
        ws = cls(**values)
        q = np.array(ws.base_quat_wxyz)
        if abs(np.linalg.norm(q) - 1.0) > 1e-3:
            raise WorkspaceError(f"{source}: base_quat_wxyz {list(q)} is not a unit quaternion")
        return ws


def load_workspace(path: str | Path | None = None) -> Workspace:
    """The workspace at ``path`` (default: the shipped ``workspace.yaml``)."""
    p = Path(path or DEFAULT_WORKSPACE)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as e:
        raise WorkspaceError(f"cannot read the workspace {p}: {e}; check the path") from e
    except yaml.YAMLError as e:
        raise WorkspaceError(f"workspace {p} is not valid YAML: {e}") from e
    ws = Workspace.from_dict(data or {}, str(p))
    if not ws.home:
        raise WorkspaceError(f"{p}: give the arm's rest pose as home: [8 joint positions]")
    return ws
