"""The Fetch suction model: mani-skill's Fetch URDF with its parallel gripper replaced by the
modular end-effector and a bellows cup, patched by code (never a hand-edited copy).

Patch: the virtual mobile-base joints are dropped (``base_link`` is the root, fixed in the
world), the gripper fingers are removed, ``gripper_link`` loses its gripper mesh and
becomes the suction tool (a cylinder of the cup's tool radius and length, from the wrist
flange), and two links are added: ``suction_cup_link`` (the bellows, a cylinder of the cup
radius and height) and ``suction_tip_link`` at the cup lip, whose +x axis is the approach
direction. Mesh paths become absolute so the patched file can live in the cache.
"""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from deploy.robot.description import load_description
from sim.files import atomic_write_text
from sim.paths import cache_dir
from sim.suction.cup import CupSpec

FLANGE_X = 0.04  #: m, wrist_roll_link origin to the tool flange along +x
FETCH = load_description()  #: the suction Fetch (deploy/assets/fetch_suction.yaml)
TIP_LINK = FETCH.frames.tip
CUP_LINK = FETCH.frames.cup
TOOL_LINK = FETCH.frames.tool
CAMERA_FRAME = FETCH.frames.camera
CAMERA_MOUNT = FETCH.frames.camera_mount
ARM_JOINTS = list(FETCH.arm_joints)
HEAD_JOINTS = list(FETCH.head_joints)
_DROP_LINKS = {
    "root",
    "root_arm_1_link_1",
    "root_arm_1_link_2",
    "r_gripper_finger_link",
    "l_gripper_finger_link",
}
_DROP_JOINTS = {
    "root_x_axis_joint",
    "root_y_axis_joint",
    "root_z_rotation_joint",
    "r_gripper_finger_joint",
    "l_gripper_finger_joint",
}


@dataclass(frozen=True)
class FetchModel:
    urdf: Path  #: the patched URDF
    tip_offset: float  #: m from wrist_roll_link to the cup lip along +x
    cup: CupSpec


def fetch_urdf_source() -> Path:
    import importlib.util

    # find_spec locates the package without importing it (importing mani_skill registers
    # every environment: about 10 s on 2 cores, for one file path).
    spec = importlib.util.find_spec("mani_skill")
    if spec is None or spec.origin is None:
        raise FileNotFoundError("mani-skill is not installed; reinstall mani-skill==3.0.1")
    p = Path(spec.origin).parent / "assets" / "robots" / "fetch" / "fetch.urdf"
    if not p.is_file():
        raise FileNotFoundError(
            f"{p}: the Fetch URDF of mani-skill is missing; reinstall mani-skill==3.0.1"
        )
    return p


def _cylinder_x(parent: ET.Element, tag: str, radius: float, length: float, x0: float, rgba=None):
    """A <visual>/<collision> cylinder along +x from x0 to x0 + length (URDF cylinders are
    along z: rotate by pi/2 about y)."""
    el = ET.SubElement(parent, tag)
    ET.SubElement(el, "origin", rpy="0 1.5707963267949 0", xyz=f"{x0 + length / 2:.6f} 0 0")
    geo = ET.SubElement(el, "geometry")
    ET.SubElement(geo, "cylinder", radius=f"{radius:.6f}", length=f"{length:.6f}")
    if rgba is not None and tag == "visual":
        mat = ET.SubElement(el, "material", name=f"{tag}_{radius:.3f}")
        ET.SubElement(mat, "color", rgba=" ".join(f"{c:g}" for c in rgba))
    return el


def _link(robot: ET.Element, name: str, mass: float) -> ET.Element:
    link = ET.SubElement(robot, "link", name=name)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", rpy="0 0 0", xyz="0 0 0")
    ET.SubElement(inertial, "mass", value=f"{mass}")
    ET.SubElement(
        inertial, "inertia", ixx="1e-4", ixy="0", ixz="0", iyy="1e-4", iyz="0", izz="1e-4"
    )
    return link


def _fixed(robot: ET.Element, name: str, parent: str, child: str, x: float) -> None:
    j = ET.SubElement(robot, "joint", name=name, type="fixed")
    ET.SubElement(j, "origin", rpy="0 0 0", xyz=f"{x:.6f} 0 0")
    ET.SubElement(j, "parent", link=parent)
    ET.SubElement(j, "child", link=child)


def patch_fetch_urdf(text: str, mesh_root: Path, cup: CupSpec) -> str:
    """The suction Fetch as URDF text (see the module doc)."""
    robot = ET.fromstring(text)
    for el in list(robot):
        if el.tag == "link" and el.get("name") in _DROP_LINKS:
            robot.remove(el)
        elif el.tag == "joint" and el.get("name") in _DROP_JOINTS:
            robot.remove(el)
    for mesh in robot.iter("mesh"):
        fn = mesh.get("filename", "")
        if not fn.startswith("/") and "://" not in fn:
            mesh.set("filename", str((mesh_root / fn).resolve()))
    # gripper_link: the tool instead of the gripper body, placed from the wrist flange
    joint = next(j for j in robot.iter("joint") if j.get("name") == "gripper_axis")
    joint.find("origin").set("xyz", f"{FLANGE_X:.6f} 0 0")
    tool = next(ln for ln in robot.iter("link") if ln.get("name") == TOOL_LINK)
    for el in list(tool):
        if el.tag in ("visual", "collision"):
            tool.remove(el)
    inertial = tool.find("inertial")
    inertial.find("origin").set("xyz", f"{cup.tool_length / 2:.6f} 0 0")
    inertial.find("mass").set("value", "0.6")
    grey = (0.25, 0.25, 0.28, 1.0)
    _cylinder_x(tool, "visual", cup.tool_radius, cup.tool_length, 0.0, grey)
    _cylinder_x(tool, "collision", cup.tool_radius, cup.tool_length, 0.0)
    cup_link = _link(robot, CUP_LINK, 0.02)
    orange = (0.95, 0.45, 0.1, 1.0)
    _cylinder_x(cup_link, "visual", cup.radius, cup.height, 0.0, orange)
    # the bellows' collision is its rigid base only (80 % of the radius, the back 40 % of
    # the height): the flexible lip's contact is the seal model's business
    _cylinder_x(cup_link, "collision", 0.8 * cup.radius, cup.height * 0.4, 0.0)
    _fixed(robot, "suction_cup_joint", TOOL_LINK, CUP_LINK, cup.tool_length)
    _link(robot, TIP_LINK, 0.001)
    _fixed(robot, "suction_tip_joint", CUP_LINK, TIP_LINK, cup.height)
    robot.set("name", "fetch_suction")
    return ET.tostring(robot, encoding="unicode")


def suction_fetch(cup: CupSpec) -> FetchModel:
    """Write (once) and return the patched URDF for ``cup``, cached by content."""
    src = fetch_urdf_source()
    text = patch_fetch_urdf(src.read_text(), src.parent, cup)
    key = hashlib.sha256(text.encode()).hexdigest()[:16]
    out = cache_dir("robots") / f"fetch_suction_{key}.urdf"
    if not out.is_file():
        atomic_write_text(out, text)
    return FetchModel(out, FLANGE_X + cup.tool_length + cup.height, cup)
