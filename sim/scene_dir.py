"""Generate a scene end to end and write / read the scene directory of DESIGN.md.

A scene directory is written under a temporary name and renamed when complete, so an
interrupted run never leaves a half-written scene and a rerun can skip finished ones.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from sim.camera import (
    CARMINE_109,
    CameraIntrinsics,
    CameraSampling,
    Renderer,
    View,
    add_depth_noise,
    sample_cameras,
)
from sim.cloud import Cloud, boxes_2d, fuse
from sim.clutter import ClutterConfig, ClutterScene, generate_clutter
from sim.errors import SceneDirError
from sim.objects.library import ObjectSpec, load_library
from sim.transforms import matrix_to_quat_wxyz

FORMAT_VERSION = 1


@dataclass
class SceneGenConfig:
    """Everything that defines a generated scene; recorded in scene.json."""

    clutter: ClutterConfig = field(default_factory=ClutterConfig)
    objects: str = "procedural"  #: "procedural", "pybullet" or a folder of meshes
    library_seed: int = 0  #: fixes the procedural library (and user-mesh scales)
    per_category: int = 3  #: procedural instances per category
    size_range: tuple[float, float] = (0.05, 0.15)  #: m, largest extent of user meshes
    views: int = 32  #: rendered views fused into the cloud (the paper used 800)
    save_views: int | None = None  #: views written to disk (None: all)
    camera: CameraIntrinsics = CARMINE_109
    sampling: CameraSampling = field(default_factory=CameraSampling)
    voxel: float = 0.002  #: m, fused-cloud resolution
    depth_noise: bool = False  #: add Carmine-like noise to the saved view depths
    crop_half: float = 0.35  #: m, half-width of the region kept in clouds


@dataclass
class GeneratedScene:
    """In-memory result of :func:`generate_scene`."""

    config: SceneGenConfig
    clutter: ClutterScene
    views: list[View]
    cloud: Cloud
    timings: dict[str, float]


def crop_box(cfg: SceneGenConfig) -> np.ndarray:
    h = cfg.crop_half
    return np.array([[-h, -h, -0.01], [h, h, 1.0]])


def generate_scene(cfg: SceneGenConfig, library: list[ObjectSpec] | None = None) -> GeneratedScene:
    """Settle a cluttered scene, render ``cfg.views`` views and fuse the cloud."""
    t0 = time.perf_counter()
    if library is None:
        library = load_library(
            cfg.objects,
            seed=cfg.library_seed,
            per_category=cfg.per_category,
            size_range=cfg.size_range,
        )
    t_lib = time.perf_counter()
    clutter = generate_clutter(library, cfg.clutter)
    t_settle = time.perf_counter()
    rng = np.random.default_rng([cfg.clutter.seed, 1])
    cams = sample_cameras(cfg.views, rng, cfg.camera, cfg.sampling)
    renderer = Renderer(clutter.scene, cfg.camera, cfg.sampling.near, cfg.sampling.far)
    id_map = clutter.by_entity_id()
    views = [renderer.render(intr, pose, id_map) for intr, pose in cams]
    t_render = time.perf_counter()
    cloud = fuse(views, cfg.voxel, crop_box(cfg))
    t_fuse = time.perf_counter()
    if cfg.depth_noise:
        noise_rng = np.random.default_rng([cfg.clutter.seed, 2])
        for v in views:
            v.depth = add_depth_noise(v.depth, noise_rng)
    timings = dict(
        library=t_lib - t0,
        settle=t_settle - t_lib,
        render=t_render - t_settle,
        fuse=t_fuse - t_render,
    )
    return GeneratedScene(cfg, clutter, views, cloud, timings)


def scene_name(seed: int) -> str:
    return f"scene_{seed:06d}"


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o))


def _object_record(o) -> dict:
    obb = o.spec.mesh.bounding_box_oriented
    t_obj = o.pose_matrix()
    box_in_world = t_obj @ np.asarray(obb.primitive.transform)
    return dict(
        id=o.id,
        name=o.spec.name,
        category=o.spec.category,
        level=o.spec.level,
        color=o.spec.color,
        mesh=f"meshes/{o.spec.key}.ply",
        mesh_key=o.spec.key,
        source=o.spec.source,
        scale=1.0,
        mass=o.mass,
        density=o.density,
        friction=o.friction,
        pose_wxyz_xyz=[*map(float, o.quat_wxyz), *map(float, o.position)],
        obb=dict(
            center=box_in_world[:3, 3].tolist(),
            extents=np.asarray(obb.primitive.extents).tolist(),
            quat_wxyz=matrix_to_quat_wxyz(box_in_world[:3, :3]).tolist(),
        ),
    )


def write_scene(
    gen: GeneratedScene,
    out_dir: str | Path,
    annotation=None,
    cup=None,
    extra_meta: dict | None = None,
) -> Path:
    """Write ``gen`` (and its :class:`sim.annotate.Annotation`, if given) to
    ``out_dir/scene_<seed>`` atomically; returns the final path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    final = out_dir / scene_name(gen.config.clutter.seed)
    tmp = out_dir / f".{final.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "views").mkdir(parents=True)
    (tmp / "meshes").mkdir()
    for o in gen.clutter.objects:
        mesh_path = tmp / "meshes" / f"{o.spec.key}.ply"
        if not mesh_path.exists():
            o.spec.mesh.export(mesh_path)
    n_save = (
        len(gen.views)
        if gen.config.save_views is None
        else min(gen.config.save_views, len(gen.views))
    )
    for i, v in enumerate(gen.views[:n_save]):
        np.savez_compressed(
            tmp / "views" / f"{i:03d}.npz",
            rgb=v.rgb,
            depth=v.depth,
            seg=v.seg,
            normals=v.normals.astype(np.float16),
            K=v.K,
            cam_to_world=v.cam_to_world,
            boxes=boxes_2d(v.seg),
        )
    np.savez_compressed(tmp / "cloud.npz", **gen.cloud.to_npz_dict())
    if annotation is not None:
        np.savez_compressed(tmp / "grasps.npz", **annotation.arrays)
        np.savez_compressed(tmp / "labels.npz", score=annotation.labels)
    cfg = asdict(gen.config)
    meta = dict(
        version=FORMAT_VERSION,
        seed=gen.config.clutter.seed,
        objects=[_object_record(o) for o in gen.clutter.objects],
        removed=gen.clutter.removed,
        bin=asdict(gen.config.clutter.bin) if gen.config.clutter.use_bin else None,
        at_rest=gen.clutter.at_rest,
        settle_time_s=gen.clutter.settle_time,
        num_views_rendered=len(gen.views),
        num_views_saved=n_save,
        cloud_points=len(gen.cloud),
        generator=cfg,
        timings_s=gen.timings,
        cup=None if cup is None else cup.to_dict(),
        annotation_timings_s=None if annotation is None else annotation.timings,
        **(extra_meta or {}),
    )
    (tmp / "scene.json").write_text(json.dumps(meta, indent=1, default=_json_default))
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    return final


@dataclass
class SceneRecord:
    """A scene directory opened for reading."""

    path: Path
    meta: dict

    @property
    def objects(self) -> list[dict]:
        return self.meta["objects"]

    def view_paths(self) -> list[Path]:
        return sorted((self.path / "views").glob("*.npz"))

    def view(self, i: int) -> View:
        with np.load(self.view_paths()[i]) as z:
            return View(
                z["rgb"],
                z["depth"],
                z["seg"],
                z["normals"].astype(np.float32),
                z["K"],
                z["cam_to_world"],
            )

    def grasps(self) -> dict[str, np.ndarray]:
        """Per-candidate arrays of grasps.npz (see docs/dataset.md)."""
        p = self.path / "grasps.npz"
        if not p.is_file():
            raise SceneDirError(f"{self.path}: no grasps.npz; annotate it with `sim dataset`")
        with np.load(p) as z:
            return {k: z[k] for k in z.files}

    def labels(self) -> np.ndarray:
        with np.load(self.path / "labels.npz") as z:
            return z["score"]

    def cloud(self) -> Cloud:
        with np.load(self.path / "cloud.npz") as z:
            return Cloud.from_npz(z)

    def mesh(self, obj: dict):
        import trimesh

        return trimesh.load(self.path / obj["mesh"], force="mesh", process=False)


def read_scene(path: str | Path) -> SceneRecord:
    """Open a scene directory, checking that it is complete and of a known version."""
    path = Path(path)
    meta_path = path / "scene.json"
    if not meta_path.is_file():
        raise SceneDirError(
            f"{path}: not a scene directory (no scene.json); make one with `sim scene`"
        )
    meta = json.loads(meta_path.read_text())
    if meta.get("version") != FORMAT_VERSION:
        raise SceneDirError(
            f"{path}: scene format version {meta.get('version')} is not {FORMAT_VERSION}; regenerate it"
        )
    if not (path / "cloud.npz").is_file():
        raise SceneDirError(f"{path}: cloud.npz is missing; regenerate the scene")
    return SceneRecord(path, meta)
