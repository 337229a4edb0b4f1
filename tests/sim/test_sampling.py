from __future__ import annotations

import numpy as np

from sim.cloud import Cloud
from sim.suction.sampling import darboux_frames, farthest_point_sampling, sample_candidates


def test_fps_spreads_points_and_respects_spacing():
    pts = np.random.default_rng(0).uniform(0, 0.1, size=(2000, 3))
    idx = farthest_point_sampling(pts, 50, seed=1)
    assert len(set(idx)) == 50
    sel = pts[idx]
    d = np.linalg.norm(sel[:, None] - sel[None], axis=2) + np.eye(50)
    assert d.min() > 0.01
    few = farthest_point_sampling(pts, 1000, min_spacing=0.03)
    assert len(few) < 100
    np.testing.assert_array_equal(idx, farthest_point_sampling(pts, 50, seed=1))


def test_darboux_frame_of_a_plane_points_into_the_surface():
    g = np.stack(np.meshgrid(np.linspace(0, 0.1, 40), np.linspace(0, 0.1, 40)), -1).reshape(-1, 2)
    pts = np.c_[g, np.full(len(g), 0.02)]
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    rot = darboux_frames(pts, nrm, pts[[100, 800]], nrm[[100, 800]], 0.015)
    assert np.allclose(rot[:, :, 0], [0, 0, -1])
    for r in rot:
        assert np.allclose(r.T @ r, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(r), 1)


def test_candidates_are_object_aware():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 0.1, size=(3000, 3))
    seg = np.where(pts[:, 0] < 0.05, 1, 2).astype(np.int32)
    seg[:500] = 0
    nrm = np.tile([0.0, 0.0, 1.0], (3000, 1))
    cloud = Cloud(
        pts.astype(np.float32),
        nrm.astype(np.float32),
        seg,
        np.zeros((3000, 3), np.uint8),
        np.zeros(3000, np.int16),
    )
    g = sample_candidates(cloud, radius=0.015, per_object=20)
    assert set(g.object_id) == {1, 2}
    for oid, p in zip(g.object_id, g.position, strict=True):
        assert (p[0] < 0.05) == (oid == 1)
