from __future__ import annotations

import numpy as np
import pytest
import trimesh

from sim.camera import View
from sim.suction.geometry import SceneGeometry
from sim.transforms import look_at


def raycast_view(meshes: dict[int, trimesh.Trimesh], eye, target, w=320, h=240, f=285.0) -> View:
    """A noise-free organised view by ray casting exact meshes (no renderer needed)."""
    geom = SceneGeometry(meshes)
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    c2w = look_at(np.asarray(eye, float), np.asarray(target, float))
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    d_cam = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones_like(u)], -1).reshape(-1, 3)
    d_world = d_cam @ c2w[:3, :3].T
    d_unit = d_world / np.linalg.norm(d_world, axis=1, keepdims=True)
    hits = geom.cast(np.broadcast_to(c2w[:3, 3], d_unit.shape), d_unit)
    t = np.where(np.isfinite(hits.t), hits.t, 0.0)
    depth = (t * (d_unit @ c2w[:3, 2])).reshape(h, w).astype(np.float32)
    n = hits.normals.astype(np.float64)
    n[np.sum(n * d_unit, axis=1) > 0] *= -1  # facing the camera
    seg = np.where(np.isfinite(hits.t), np.maximum(hits.ids, 0), 0).reshape(h, w).astype(np.int32)
    rgb = np.full((h, w, 3), 128, np.uint8)
    return View(rgb, depth, seg, n.reshape(h, w, 3).astype(np.float32), K, c2w)


def box(ext, centre):
    b = trimesh.creation.box(extents=ext)
    b.apply_translation(centre)
    return b


@pytest.fixture(scope="session")
def box_and_sphere():
    """A 10 x 10 x 5 cm box at the origin and a 3 cm sphere beside it, seen obliquely."""
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.03)
    sphere.apply_translation([0.12, 0.0, 0.03])
    meshes = {1: box([0.1, 0.1, 0.05], [0, 0, 0.025]), 2: sphere}
    return meshes, raycast_view(meshes, eye=[0.45, -0.25, 0.45], target=[0.06, 0.0, 0.0])


@pytest.fixture(scope="session")
def annotated_scene(tmp_path_factory):
    """A settled, annotated 6-object scene directory with 2 saved views."""
    import warnings

    from sim.annotate import AnnotateConfig, annotate
    from sim.clutter import ClutterConfig
    from sim.scene_dir import SceneGenConfig, generate_scene, write_scene
    from sim.suction.cup import load_cup

    warnings.filterwarnings("ignore")
    cfg = SceneGenConfig(
        clutter=ClutterConfig(seed=11, num_objects=6, level="1"),
        views=4,
        save_views=2,
        per_category=1,
    )
    gen = generate_scene(cfg)
    cup = load_cup()
    ann = annotate(gen, cup, AnnotateConfig(per_object=16))
    return write_scene(gen, tmp_path_factory.mktemp("policy_scenes"), annotation=ann, cup=cup)
