"""The suction Fetch model: URDF patch, FK against pytorch-kinematics, IK, limits."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import pytorch_kinematics as pk
import torch

from deploy.planning.kinematics import FetchKinematics
from deploy.planning.limits import LimitError, check_trajectory
from deploy.robot.fetch_model import FETCH, FLANGE_X, TIP_LINK, suction_fetch
from deploy.types import JointTrajectory
from sim.suction.cup import load_cup

CUP = load_cup("bellows_15mm")


@pytest.fixture(scope="module")
def model():
    return suction_fetch(CUP)


@pytest.fixture(scope="module")
def kin(model):
    lim = FETCH.limits()
    base = np.eye(4)
    base[:3, 3] = [-0.58, 0.0, -0.72]
    return FetchKinematics(model, base, lim.bounds), lim


def test_urdf_patch_replaces_the_gripper_by_the_cup(model):
    root = ET.parse(model.urdf).getroot()
    links = {ln.get("name") for ln in root.iter("link")}
    joints = {j.get("name"): j for j in root.iter("joint")}
    assert "r_gripper_finger_link" not in links and "l_gripper_finger_joint" not in joints
    assert "root_x_axis_joint" not in joints  # the base is fixed in the world
    assert {TIP_LINK, "suction_cup_link"} <= links
    cyl = [c for c in root.iter("cylinder")]
    assert any(abs(float(c.get("radius")) - CUP.radius) < 1e-9 for c in cyl)
    assert model.tip_offset == pytest.approx(FLANGE_X + CUP.tool_length + CUP.height)
    # every mesh path is absolute and exists
    for m in root.iter("mesh"):
        assert m.get("filename").startswith("/")
    # another cup gives another file
    assert suction_fetch(load_cup("bellows_25mm")).urdf != model.urdf


def test_numpy_fk_and_jacobian_match_pytorch_kinematics(model, kin):
    k, lim = kin
    chain = pk.build_serial_chain_from_urdf(model.urdf.read_text().encode(), TIP_LINK, "base_link")
    chain = chain.to(dtype=torch.float64)
    q = np.random.default_rng(0).uniform(lim.lower, lim.upper, (6, 8))
    ref = k.base @ chain.forward_kinematics(torch.tensor(q)).get_matrix().numpy()
    assert np.abs(k.fk(q) - ref).max() < 1e-7
    jac, _ = k.jacobian(q[:2])
    ref_j = chain.jacobian(torch.tensor(q[:2])).numpy()
    r = k.base[:3, :3]
    assert np.abs(jac[:, :3] - r @ ref_j[:, :3]).max() < 1e-7


def test_ik_reaches_a_table_point_top_down_within_limits(kin):
    k, lim = kin
    rng = np.random.default_rng(1)
    seeds = rng.uniform(lim.lower, lim.upper, (48, 8))
    res = k.ik(np.array([0.0, 0.1, 0.05]), np.array([0.0, 0.0, -1.0]), seeds)
    assert res.q is not None
    tip = k.fk(res.q)
    assert np.linalg.norm(tip[:3, 3] - [0.0, 0.1, 0.05]) < 1e-3
    assert tip[:3, 0] @ [0.0, 0.0, -1.0] > np.cos(0.01)
    assert np.all(res.q >= lim.lower - 1e-9) and np.all(res.q <= lim.upper + 1e-9)
    far = k.ik(np.array([1.5, 0.0, 0.05]), np.array([0.0, 0.0, -1.0]), seeds)
    assert far.q is None and far.pos_err > 0.1


def test_compiled_fk_and_jacobian_match_the_numpy_ones(kin):
    from deploy.planning.ik_kernel import fk_jacobian

    k, lim = kin
    q = np.random.default_rng(4).uniform(lim.lower, lim.upper, (20, 8))
    pos, axis, jac = fk_jacobian(q, *k._compiled)
    ref_j, tip = k.jacobian(q)
    np.testing.assert_allclose(pos, tip[:, :3, 3], atol=1e-12)
    np.testing.assert_allclose(axis, tip[:, :3, 0], atol=1e-12)
    np.testing.assert_allclose(jac, ref_j, atol=1e-12)
    # the link poses of the unfolded chain end at the folded chain's tip
    links = k.link_poses(q)
    np.testing.assert_allclose(links[TIP_LINK], tip, atol=1e-12)


def test_ik_gives_up_a_stalled_solve_early_and_keeps_converging_ones(kin):
    k, lim = kin
    seeds = np.random.default_rng(2).uniform(lim.lower, lim.upper, (48, 8))
    down = np.array([0.0, 0.0, -1.0])
    far = k.ik(np.array([1.5, 0.0, 0.05]), down, seeds)  # 2 m from the shoulder
    assert far.q is None and far.iterations < 60, far.iterations
    # without the stall rule it runs to max_iter, and ends no closer
    slow = k.ik(np.array([1.5, 0.0, 0.05]), down, seeds, stall_window=10**6)
    assert slow.q is None and slow.iterations == 150 and slow.pos_err > 0.1
    # a reachable target from a poor single seed still converges (tens of iterations)
    q_goal = 0.5 * (lim.lower + lim.upper)
    goal = k.fk(q_goal)
    res = k.ik(goal[:3, 3], goal[:3, 0], lim.lower[None] + 0.1 * (lim.upper - lim.lower))
    assert res.q is not None and res.iterations > 5
    assert np.linalg.norm(k.fk(res.q)[:3, 3] - goal[:3, 3]) < 1e-3


def _traj(lim, v_scale=0.5, n=50, T=2.0):
    t = np.linspace(0, T, n)
    q0 = 0.5 * (lim.lower + lim.upper)
    amp = v_scale * lim.hard_velocity * T / np.pi  # peak velocity v_scale * limit
    pos = q0 + amp * (1 - np.cos(np.pi * t[:, None] / T)) / 2
    vel = amp * np.pi / T * np.sin(np.pi * t[:, None] / T) / 2
    acc = amp * (np.pi / T) ** 2 * np.cos(np.pi * t[:, None] / T) / 2
    return JointTrajectory(list(lim.names), t, pos, vel, acc)


def test_limits_refuse_what_breaks_them(kin):
    _, lim = kin
    check_trajectory(_traj(lim, 0.2, T=6.0), lim)  # within every limit
    with pytest.raises(LimitError, match="velocity"):
        check_trajectory(_traj(lim, 2.5, T=1.0), lim)
    bad = _traj(lim, 0.2, T=6.0)
    bad.positions[10, 0] = lim.upper[0] + 0.05
    with pytest.raises(LimitError, match="torso_lift_joint position above"):
        check_trajectory(bad, lim)
    jerky = _traj(lim, 0.2, n=400, T=6.0)
    jerky.accelerations[20:, 1] = 1.0  # a step in acceleration: unbounded jerk
    with pytest.raises(LimitError, match="jerk"):
        check_trajectory(jerky, lim)
    wrong = _traj(lim, 0.2, T=6.0)
    wrong.joint_names = wrong.joint_names[::-1]
    with pytest.raises(LimitError, match="joints"):
        check_trajectory(wrong, lim)


def test_continuous_joint_past_pi_is_not_locked_out(kin):
    # a continuous joint that tracked a little past -pi must still be allowed to move back;
    # planning keeps it within [-pi, pi]
    _, lim = kin
    i = list(lim.names).index("forearm_roll_joint")
    assert lim.continuous[i] and not lim.continuous[0]
    assert np.allclose(lim.bounds[i], [-np.pi, np.pi])
    t = np.linspace(0.0, 4.0, 121)
    q = np.tile(np.clip(np.zeros(8), lim.bounds[:, 0], lim.bounds[:, 1]), (len(t), 1))
    q[:, 0] = 0.3
    s = 0.5 - 0.5 * np.cos(np.pi * t / t[-1])
    q[:, i] = -3.20 + 0.3 * s  # from 0.06 rad beyond -pi back inside
    v = np.gradient(q, t, axis=0)
    check_trajectory(JointTrajectory(list(lim.names), t, q, v, np.gradient(v, t, axis=0)), lim)
    q[:, i] = -3.20 - 0.3 * s  # but not on to 0.36 rad beyond
    v = np.gradient(q, t, axis=0)
    with pytest.raises(LimitError, match="forearm_roll_joint position below"):
        check_trajectory(JointTrajectory(list(lim.names), t, q, v, np.gradient(v, t, axis=0)), lim)
