"""Pose conventions: quaternions are ``wxyz`` (SAPIEN's order), poses are 4x4 matrices in metres."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """(...,4) wxyz quaternion(s) to (...,3,3) rotation matrices."""
    q = np.asarray(q, dtype=float)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]]).as_matrix()


def matrix_to_quat_wxyz(r: np.ndarray) -> np.ndarray:
    """(...,3,3) rotation matrices to (...,4) wxyz quaternions with w >= 0."""
    q = Rotation.from_matrix(np.asarray(r, dtype=float)).as_quat()[..., [3, 0, 1, 2]]
    return np.where(q[..., :1] < 0, -q, q)


def pose_to_matrix(q_wxyz: np.ndarray, p: np.ndarray) -> np.ndarray:
    """wxyz quaternion and position (m) to a 4x4 homogeneous transform."""
    t = np.eye(4)
    t[:3, :3] = quat_wxyz_to_matrix(q_wxyz)
    t[:3, 3] = p
    return t


def transform_points(t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N,3) points."""
    return pts @ t[:3, :3].T + t[:3, 3]


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world transform in the OpenCV convention (x right, y down, z forward)."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, float)
    if abs(np.dot(z, up)) > 0.999:  # looking straight down: any horizontal up works
        up = np.array([0.0, 1.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, z, eye
    return t


# SAPIEN cameras look along +x of their entity with y left and z up; OpenCV looks along +z
# with x right and y down. cv_to_sapien maps OpenCV camera axes into the SAPIEN camera frame.
CV_TO_SAPIEN = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
