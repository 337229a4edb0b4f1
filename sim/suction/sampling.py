"""Object-aware candidate sampling (paper, Sec. IV-B): farthest point sampling on each
object's points of the fused cloud, and a Darboux frame per sample."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from sim.grasp import Grasps


def farthest_point_sampling(
    points: np.ndarray, k: int, min_spacing: float = 0.0, seed: int = 0
) -> np.ndarray:
    """Indices of up to ``k`` points by iterative FPS, stopping early once the next point
    would be closer than ``min_spacing`` (m) to the chosen set. Written here because
    open3d's FPS has neither a seed nor a spacing stop."""
    n = len(points)
    if n == 0 or k <= 0:
        return np.zeros(0, np.int64)
    rng = np.random.default_rng(seed)
    chosen = [int(rng.integers(n))]
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(min(k, n) - 1):
        nxt = int(np.argmax(dist))
        if dist[nxt] < min_spacing or dist[nxt] == 0:
            break
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(points - points[nxt], axis=1))
    return np.array(chosen, np.int64)


def darboux_frames(
    points: np.ndarray,
    normals: np.ndarray,
    centres: np.ndarray,
    centre_normals: np.ndarray,
    radius: float,
) -> np.ndarray:
    """(M,3,3) frames [approach, major, minor] at ``centres``.

    N = sum n n^T over the normals within ``radius``; its eigenvectors in decreasing order
    are (v1, v2, v3). approach = -v1, with v1 flipped to agree with the centre's outward
    normal, so the approach points into the surface; major = v2; minor completes a
    right-handed frame."""
    tree = cKDTree(points)
    nbrs = tree.query_ball_point(centres, r=radius)
    mats = np.zeros((len(centres), 3, 3))
    for i, idx in enumerate(nbrs):  # neighbourhood sizes differ: one small matrix product each
        n = normals[idx] if len(idx) else centre_normals[i : i + 1]
        mats[i] = n.T @ n
    w, v = np.linalg.eigh(mats)  # ascending eigenvalues
    v1, v2 = v[:, :, 2], v[:, :, 1]
    flip = np.sum(v1 * centre_normals, axis=1) < 0
    v1[flip] *= -1
    approach = -v1
    minor = np.cross(approach, v2)
    return np.stack([approach, v2, minor], axis=2)


def sample_candidates(
    cloud, radius: float, per_object: int = 64, spacing: float | None = None, seed: int = 0
) -> Grasps:
    """Candidates on every object (seg > 0) of ``cloud``: FPS with spacing tied to the cup
    radius (default: half of it), a Darboux frame from the object's own normals."""
    spacing = radius / 2 if spacing is None else spacing
    parts = []
    for oid in np.unique(cloud.seg):
        if oid <= 0:
            continue
        sel = np.nonzero(cloud.seg == oid)[0]
        pts, nrm = cloud.points[sel].astype(np.float64), cloud.normals[sel].astype(np.float64)
        idx = farthest_point_sampling(pts, per_object, spacing, seed=seed + int(oid))
        if len(idx) == 0:
            continue
        rot = darboux_frames(pts, nrm, pts[idx], nrm[idx], radius)
        parts.append(Grasps(np.full(len(idx), oid), pts[idx], rot))
    return Grasps.concat(parts)
