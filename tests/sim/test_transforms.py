from __future__ import annotations

import numpy as np

from sim.transforms import CV_TO_SAPIEN, look_at, matrix_to_quat_wxyz, quat_wxyz_to_matrix


def test_quaternion_round_trip_is_wxyz():
    q = np.array([np.cos(0.3), 0.0, 0.0, np.sin(0.3)])  # rotation of 0.6 rad about z
    r = quat_wxyz_to_matrix(q)
    assert np.isclose(r[0, 0], np.cos(0.6)) and np.isclose(r[1, 0], np.sin(0.6))
    assert np.allclose(matrix_to_quat_wxyz(r), q)


def test_look_at_uses_opencv_axes():
    t = look_at([0, 0, 1], [0, 0, 0], up=(0, 1, 0))
    assert np.allclose(t[:3, 2], [0, 0, -1])  # z forward, towards the target
    assert np.isclose(np.linalg.det(t[:3, :3]), 1)
    # SAPIEN camera frame: x forward, y left, z up
    assert np.allclose(CV_TO_SAPIEN @ [0, 0, 1], [1, 0, 0])
    assert np.allclose(CV_TO_SAPIEN @ [1, 0, 0], [0, -1, 0])
    assert np.allclose(CV_TO_SAPIEN @ [0, 1, 0], [0, 0, -1])
