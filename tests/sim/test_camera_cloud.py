from __future__ import annotations

import numpy as np
import pytest
import trimesh

from sim.camera import CARMINE_109, sample_cameras
from sim.cloud import backproject, check_metres, view_cloud
from sim.errors import UnitsError
from sim.transforms import transform_points


def _posed_meshes(gen):
    return {
        o.id: trimesh.Trimesh(
            transform_points(o.pose_matrix(), o.spec.mesh.vertices), o.spec.mesh.faces
        )
        for o in gen.clutter.objects
    }


def _distances(meshes, pts):
    """(N, K) distance of each point to each object's surface, plus to the ground plane."""
    cols = [np.abs(pts[:, 2])]
    for k in sorted(meshes):
        _, d, _ = trimesh.proximity.closest_point(meshes[k], pts)
        cols.append(d)
    return np.stack(cols, axis=1)


def test_intrinsics_sampled_around_carmine():
    cams = sample_cameras(20, np.random.default_rng(0))
    fx = np.array([c[0].fx for c in cams])
    assert np.all(np.abs(fx / CARMINE_109.fx - 1) <= 0.03 + 1e-9)
    assert len({round(f, 3) for f in fx}) > 10  # really sampled
    for _intr, pose in cams:
        assert np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-9)
        assert pose[2, 3] > 0.3  # above the table, looking down
        assert pose[2, 2] < 0  # optical axis points down


def test_depth_backprojects_onto_mesh_surfaces_within_1mm(small_scene):
    meshes = _posed_meshes(small_scene)
    rng = np.random.default_rng(0)
    for view in small_scene.views[:3]:
        pts, valid = backproject(view.depth, view.K, view.cam_to_world)
        seg = view.seg.reshape(-1)
        obj = np.nonzero(valid & (seg > 0))[0]
        assert len(obj) > 1000
        pick = rng.choice(obj, size=min(1500, len(obj)), replace=False)
        for k in np.unique(seg[pick]):
            sel = pick[seg[pick] == k]
            _, d, _ = trimesh.proximity.closest_point(meshes[int(k)], pts[sel])
            assert np.percentile(d, 99) < 1e-3, (k, np.percentile(d, 99))
            assert np.median(d) < 2e-4
        ground = np.nonzero(valid & (seg == 0))[0]
        assert np.abs(pts[ground, 2]).max() < 1e-3  # the background here is the ground plane


def test_normals_unit_and_facing_their_camera(small_scene):
    for i, view in enumerate(small_scene.views):
        c = view_cloud(view, i)
        assert np.allclose(np.linalg.norm(c.normals, axis=1), 1, atol=1e-3)
        to_cam = view.cam_to_world[:3, 3] - c.points
        assert np.all(np.sum(c.normals * to_cam, axis=1) > 0)
    cloud = small_scene.cloud
    cams = np.stack([v.cam_to_world[:3, 3] for v in small_scene.views])
    assert np.all(np.sum(cloud.normals * (cams[cloud.view] - cloud.points), axis=1) > 0)
    # ground normals are +z: the renderer's normals are in the world frame
    g = cloud.seg == 0
    assert np.mean(cloud.normals[g, 2] > 0.999) > 0.99


def test_every_visible_object_gets_its_id_in_the_fused_cloud(small_scene):
    meshes = _posed_meshes(small_scene)
    cloud = small_scene.cloud
    rng = np.random.default_rng(1)
    pick = rng.choice(len(cloud), size=4000, replace=False)
    d = _distances(meshes, cloud.points[pick].astype(np.float64))
    nearest = np.argmin(d, axis=1)  # 0 = ground, k = object k
    clear = np.sort(d, axis=1)[:, 1] > 2e-3  # unambiguous: the runner-up is >= 2 mm away
    agree = np.mean(nearest[clear] == cloud.seg[pick][clear])
    assert agree > 0.995, agree
    seen_in_views = set(np.unique(np.concatenate([v.seg.ravel() for v in small_scene.views]))) - {0}
    assert seen_in_views <= set(np.unique(cloud.seg))


def test_centimetre_clouds_are_refused():
    pts = np.random.default_rng(0).uniform(-30, 30, size=(100, 3))
    with pytest.raises(UnitsError, match="centimetres"):
        check_metres(pts)
    check_metres(pts / 100)
