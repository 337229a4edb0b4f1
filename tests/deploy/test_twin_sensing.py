"""The twin's head camera as a real Fetch has it: Carmine depth and a calibration error."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from deploy.robot.twin import CalibrationError
from sim.camera import CARMINE_109
from sim.cloud import backproject


def test_default_twin_delivers_carmine_millimetres_and_a_believed_pose(twin):
    assert twin.cfg.depth_model == "carmine"
    obs = twin.observe()
    d = obs.depth[obs.depth > 0]
    np.testing.assert_allclose(d * 1000, np.round(d * 1000), atol=2e-3)  # whole mm
    assert obs.depth_encoding == "16UC1"
    assert (obs.depth == 0).mean() > 0.001  # shadows, grazing angles: some pixels return nothing
    true_pose = twin.camera_pose()
    believed, intr = twin.believed_camera()
    np.testing.assert_array_equal(obs.cam_to_world, believed)
    np.testing.assert_array_equal(obs.K, intr.K)
    assert np.linalg.norm(believed[:3, 3] - true_pose[:3, 3]) == pytest.approx(0.004, abs=1e-6)
    # a second frame is a new noise draw, not a copy
    assert not np.array_equal(twin.observe().depth, obs.depth)


@pytest.mark.parametrize("translation, rotation_deg", [(0.004, 0.0), (0.0, 0.3), (0.003, 0.5)])
def test_calibration_error_moves_the_observed_cloud_by_the_configured_amount(
    translation, rotation_deg
):
    err = CalibrationError(translation, rotation_deg, 0.0, 0.0, seed=5)
    true = np.eye(4)
    true[:3, :3] = Rotation.from_euler("xyz", [2.4, 0.1, -0.7]).as_matrix()
    true[:3, 3] = [-0.5, 0.1, 0.55]
    believed, intr = err.believed(true, CARMINE_109)
    assert np.linalg.norm(believed[:3, 3] - true[:3, 3]) == pytest.approx(translation, abs=1e-12)
    angle = Rotation.from_matrix(true[:3, :3].T @ believed[:3, :3]).magnitude()
    assert np.degrees(angle) == pytest.approx(rotation_deg, abs=1e-9)
    depth = np.full((48, 64), 0.9, np.float32)
    k = np.array([[57.0, 0, 31.5], [0, 57.0, 23.5], [0, 0, 1]])
    p_true, _ = backproject(depth, k, true)
    p_bel, _ = backproject(depth, k, believed)
    moved = np.linalg.norm(p_bel - p_true, axis=1)
    # a point at range r moves by the translation plus at most r * angle
    r = np.linalg.norm(p_true - true[:3, 3], axis=1)
    assert moved.max() <= translation + r.max() * angle + 1e-6
    if rotation_deg > 0:  # the rotation axis is not along every ray: points do move
        assert moved.max() > translation + 0.5 * r.min() * angle
    else:
        np.testing.assert_allclose(moved, translation, atol=1e-6)


def test_intrinsics_error_is_the_configured_size():
    err = CalibrationError(0.0, 0.0, 0.01, 2.0, seed=1)
    _, intr = err.believed(np.eye(4), CARMINE_109)
    assert abs(intr.fx / CARMINE_109.fx - 1) == pytest.approx(0.01)
    assert intr.fx / CARMINE_109.fx == pytest.approx(intr.fy / CARMINE_109.fy)
    dpp = np.hypot(intr.cx - CARMINE_109.cx, intr.cy - CARMINE_109.cy)
    assert dpp == pytest.approx(2.0)


def test_no_error_is_the_truth_and_seeds_are_reproducible():
    pose = np.eye(4)
    pose[:3, 3] = [0.1, 0.2, 0.3]
    p, k = CalibrationError.none().believed(pose, CARMINE_109)
    np.testing.assert_array_equal(p, pose)
    assert k == CARMINE_109
    a = CalibrationError(seed=3).believed(pose, CARMINE_109)[0]
    b = CalibrationError(seed=3).believed(pose, CARMINE_109)[0]
    c = CalibrationError(seed=4).believed(pose, CARMINE_109)[0]
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def _workspace_hidden(tw, half: float = 0.25) -> float:
    """Share of the table's workspace square (|x|, |y| <= half, on the top) in the twin's
    frame now whose pixel does not return the table's depth: no return (the projector's
    shadow, out of range) or something nearer in front of it (the arm)."""
    ob = tw.observe()
    g = np.stack(np.meshgrid(*[np.linspace(-half, half, 81)] * 2), -1).reshape(-1, 2)
    pts = np.c_[g, np.zeros(len(g))]
    cam = ob.cam_to_world
    pc = (pts - cam[:3, 3]) @ cam[:3, :3]
    uv = (ob.K @ pc.T).T
    uv = uv[:, :2] / uv[:, 2:3]
    h, w = ob.depth.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    assert inside.mean() > 0.6  # most of the square is in the camera's view
    u = uv[inside].astype(int)
    d = ob.depth[u[:, 1], u[:, 0]].astype(float)
    return float(((d <= 0) | (d < pc[inside, 2] - 0.02)).mean())


def test_the_arm_near_the_head_shades_the_table_from_the_projector():
    """The Carmine's projector sits 7.5 cm right of its camera, so an arm near the head
    throws a wide shadow across the table where the camera itself sees the table: at the
    twin's rest pose (tip at (-0.45, -0.35, 0.35)) the first view loses the table's near
    right corner (7 % of the workspace square) and the view turned right 45 %; with the
    arm rested 10 cm further right (-0.5, -0.45, 0.35) the first and the left view lose
    none and the right one about a tenth. With exact depth the shadow is gone (the arm
    itself hides little of the first view)."""
    from deploy.robot.twin import SimFetch, TwinConfig
    from deploy.views import ViewConfig

    left, right = ViewConfig().offsets
    assert left[0] > 0 > right[0]  # pan: + turns left, away from the arm's side (-y)

    def hidden(**kw):
        tw = SimFetch(TwinConfig(num_objects=0, calibration=CalibrationError.none(), **kw))
        try:
            h0, out = tw.head_positions(), []
            for off in [(0.0, 0.0), left, right]:
                assert tw.point_head(h0 + np.asarray(off)).completed
                out.append(_workspace_hidden(tw))
            return out
        finally:
            tw.close()

    first, to_left, to_right = hidden()
    assert first > 0.05 and to_left < 0.002 and to_right > 0.3, (first, to_left, to_right)
    aside = hidden(home_xyz=(-0.5, -0.45, 0.35))
    assert aside[0] < 0.002 and aside[1] < 0.002 and aside[2] < 0.15, aside
    assert hidden(depth_model="ideal")[0] < 0.01
