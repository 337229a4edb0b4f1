"""One description of the suction Fetch: what it says, that the URDF agrees, that every
robot refuses the same trajectories, and that a bad file is a clear error."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml

from deploy.planning.limits import LimitError, check_trajectory
from deploy.robot.description import (
    DEFAULT_DESCRIPTION,
    DescriptionError,
    load_description,
    parse_description,
)
from deploy.robot.fetch_model import ARM_JOINTS, FETCH, suction_fetch
from deploy.robot.workspace import Workspace, WorkspaceError, load_workspace
from deploy.types import JointTrajectory
from sim.suction.cup import load_cup


def test_the_description_agrees_with_the_urdf():
    urdf = suction_fetch(load_cup()).urdf
    joints = {j.get("name"): j for j in ET.parse(urdf).getroot().iter("joint")}
    links = {ln.get("name") for ln in ET.parse(urdf).getroot().iter("link")}
    for name in FETCH.arm_joints + FETCH.head_joints:
        spec, j = FETCH.joints[name], joints[name]
        lim = j.find("limit")
        assert float(lim.get("velocity")) == pytest.approx(spec.velocity), name
        if j.get("type") == "continuous":
            assert spec.continuous, name
        else:
            assert float(lim.get("lower")) == pytest.approx(spec.lower), name
            assert float(lim.get("upper")) == pytest.approx(spec.upper), name
    fr = FETCH.frames
    assert {fr.base, fr.camera, fr.camera_mount, fr.tool, fr.cup, fr.tip} <= links
    assert set(FETCH.collision_spheres) <= links


def test_limits_apply_the_torso_floor_and_the_velocity_scale():
    lim = FETCH.limits()
    assert lim.names == tuple(ARM_JOINTS)
    assert lim.lower[0] == FETCH.torso_floor == 0.2  # not the URDF's 0
    np.testing.assert_allclose(lim.velocity, lim.hard_velocity * FETCH.velocity_scale)
    roll = ARM_JOINTS.index("forearm_roll_joint")
    assert lim.continuous[roll] and lim.upper[roll] == pytest.approx(np.pi + 0.25)
    head = FETCH.limits(FETCH.head_joints)
    assert head.names == FETCH.head_joints and not head.continuous.any()


def _traj(q0, q1, T=4.0, n=121):
    """A smooth (quintic) move from q0 to q1 in T s."""
    t = np.linspace(0.0, T, n)
    s = t / T
    h = 10 * s**3 - 15 * s**4 + 6 * s**5
    dh = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
    ddh = (60 * s - 180 * s**2 + 120 * s**3) / T**2
    d = np.asarray(q1) - np.asarray(q0)
    return JointTrajectory(
        list(ARM_JOINTS), t, q0 + h[:, None] * d, dh[:, None] * d, ddh[:, None] * d
    )


def test_the_one_check_refuses_a_bad_start_repeated_times_and_the_torso_floor():
    lim = FETCH.limits()
    q0 = np.array(FETCH.tuck)
    q1 = q0 + np.r_[-0.05, np.full(7, 0.1)]
    ok = _traj(q0, q1)
    check_trajectory(ok, lim, start=q0)
    with pytest.raises(LimitError, match="starts 0.1000 from the current torso"):
        check_trajectory(ok, lim, start=q0 - np.r_[0.1, np.zeros(7)])
    stuck = _traj(q0, q1)
    stuck.times[5] = stuck.times[4]
    with pytest.raises(LimitError, match="strictly increase"):
        check_trajectory(stuck, lim)
    low = q0.copy()
    low[0] = 0.1  # above the URDF's 0 but below the floor
    with pytest.raises(LimitError, match="torso_lift_joint position below"):
        check_trajectory(_traj(low, low), lim)


def test_a_bad_description_names_its_key(tmp_path):
    data = yaml.safe_load(DEFAULT_DESCRIPTION.read_text())
    assert parse_description(data, "x").arm_joints == FETCH.arm_joints
    bad = dict(data, joints={k: v for k, v in data["joints"].items() if k != "wrist_roll_joint"})
    with pytest.raises(
        DescriptionError, match="no limits under joints for \\['wrist_roll_joint'\\]"
    ):
        parse_description(bad, "x")
    j = dict(data["joints"])
    j["torso_lift_joint"] = dict(j["torso_lift_joint"], jerk=-1)
    with pytest.raises(DescriptionError, match="joints.torso_lift_joint.jerk must be > 0"):
        parse_description(dict(data, joints=j), "x")
    with pytest.raises(DescriptionError, match="tuck has 3 values"):
        parse_description(dict(data, tuck=[0, 0, 0]), "x")
    sph = dict(data["collision_spheres"], wrist_roll_link=[[0.0, 0.0, 0.045]])
    with pytest.raises(
        DescriptionError,
        match=r"collision_spheres.wrist_roll_link\[0\] must be \[x, y, z, radius\]",
    ):
        parse_description(dict(data, collision_spheres=sph), "x")
    sph = dict(data["collision_spheres"], wrist_roll_link=[[0.0, 0.0, 0.0, 0.0]])
    with pytest.raises(DescriptionError, match=r"wrist_roll_link\[0\] radius must be > 0"):
        parse_description(dict(data, collision_spheres=sph), "x")
    with pytest.raises(
        DescriptionError, match=r"self_collision_ignore\[0\] must be two links of collision_spheres"
    ):
        parse_description(dict(data, self_collision_ignore=[["forearm_roll_link", "head"]]), "x")
    with pytest.raises(DescriptionError, match="cannot read"):
        load_description(tmp_path / "missing.yaml")


def test_the_shipped_workspace_is_the_twins_default_layout(tmp_path):
    ws = load_workspace()
    twin = Workspace()
    assert ws.base_xyz == twin.base_xyz and ws.table_half == twin.table_half
    assert len(ws.home) == len(ARM_JOINTS)
    np.testing.assert_allclose(ws.base_pose[:3, 3], [-0.58, 0.0, -0.72])
    assert Workspace.from_dict(ws.to_dict()) == ws
    (tmp_path / "w.yaml").write_text("table_half: -1\nhome: [0]\n")
    with pytest.raises(WorkspaceError, match="table_half must be a number > 0"):
        load_workspace(tmp_path / "w.yaml")
    (tmp_path / "w.yaml").write_text("tabel_half: 0.4\n")
    with pytest.raises(WorkspaceError, match="unknown keys \\['tabel_half'\\]"):
        load_workspace(tmp_path / "w.yaml")
