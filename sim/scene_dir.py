"""Generate a scene end to end and write / read the scene directory of DESIGN.md.

A scene directory is written under a temporary name and renamed when complete, so an
interrupted run never leaves a half-written scene and a rerun can skip finished ones.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from sim.camera import (
    CARMINE_109,
    CameraIntrinsics,
    CameraSampling,
    Renderer,
    View,
    sample_cameras,
)
from sim.cloud import Cloud, boxes_2d, fuse
from sim.clutter import ClutterConfig, ClutterScene, generate_clutter, remove_objects
from sim.depth_model import (
    apply_depth_model,
    apply_rgb_model,
    check_depth_model,
    sensing_record,
)
from sim.errors import ConfigError, DataFileError, SceneDirError
from sim.files import atomic_write_text, json_default, load_npz
from sim.levels import LEVEL_CHOICES, level_numbers
from sim.objects.library import (
    MAX_EXTENT_M,
    MIN_EXTENT_M,
    ObjectSpec,
    check_objects_source,
    load_library,
)
from sim.transforms import matrix_to_quat_wxyz

FORMAT_VERSION = 1

#: Arrays every file of a scene directory holds (docs/dataset.md); readers refuse a file
#: that lacks one, naming it, rather than fail later with a bare KeyError.
VIEW_KEYS = ("rgb", "depth", "seg", "normals", "K", "cam_to_world")
CLOUD_KEYS = ("points", "normals", "seg", "rgb")
GRASP_KEYS = (
    "object_id",
    "position",
    "rotation",
    "q_collision",
    "q_seal",
    "q_dynamics",
    "q",
    "dexnet_seal",
)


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
    #: what the saved views' cameras deliver: "ideal" (the renderer's exact depth and
    #: colour) or "carmine" (sim.depth_model: structured-light depth, noisy colour). The
    #: fused cloud, grasps and labels always come from exact geometry.
    depth_model: str = "ideal"
    crop_half: float = 0.35  #: m, half-width of the region kept in clouds


#: Objects per scene: the paper drops 1..20; 200 already piles the 0.2 m drop area many
#: layers deep, and the one-by-one drop and settle grows with the count (10000 made no
#: visible progress in 5 minutes).
MAX_OBJECTS = 200
#: m: a fused-cloud voxel beyond this is coarser than the cup (metres, not centimetres);
#: below the minimum one scene's cloud outgrows memory
MIN_VOXEL, MAX_VOXEL = 1e-4, 0.05
#: Rendered views per scene: the paper used 800; each view holds ~7 MB in memory.
MAX_VIEWS = 1000
#: times objects hidden from every view are taken out and the scene re-rendered
MAX_UNSEEN_ROUNDS = 3


def check_scene_config(cfg: SceneGenConfig) -> None:
    """Refuse settings that cannot give a scene, naming the ``sim scene`` option; run
    before any work. Raises :class:`ConfigError` (or ``NoValidObjectsError`` for
    ``--objects``)."""
    c = cfg.clutter
    if isinstance(c.seed, bool) or not isinstance(c.seed, int | np.integer) or c.seed < 0:
        raise ConfigError(f"--seed {c.seed}: seeds are integers >= 0")
    if not 1 <= c.num_objects <= MAX_OBJECTS:
        raise ConfigError(f"--num-objects {c.num_objects}: must be in 1..{MAX_OBJECTS}")
    if level_numbers(str(c.level)) is None:
        raise ConfigError(f"--level {c.level!r}: must be {LEVEL_CHOICES}")
    if not 1 <= cfg.views <= MAX_VIEWS:
        raise ConfigError(f"--views {cfg.views}: must be in 1..{MAX_VIEWS}")
    if cfg.save_views is not None and not 0 <= cfg.save_views <= cfg.views:
        raise ConfigError(
            f"--save-views {cfg.save_views}: must be in 0..{cfg.views} (--views), or all"
        )
    if not (np.isfinite(cfg.voxel) and MIN_VOXEL <= cfg.voxel <= MAX_VOXEL):
        raise ConfigError(
            f"--voxel {cfg.voxel:g}: must be in [{MIN_VOXEL:g}, {MAX_VOXEL:g}] m (metres)"
        )
    lo, hi = cfg.size_range
    if not (np.isfinite([lo, hi]).all() and MIN_EXTENT_M <= lo <= hi <= MAX_EXTENT_M):
        raise ConfigError(
            f"--size-min {lo:g} / --size-max {hi:g}: need {MIN_EXTENT_M} <= min <= max <= "
            f"{MAX_EXTENT_M} m (the largest extent of each user mesh, in metres)"
        )
    check_depth_model(cfg.depth_model)
    check_objects_source(cfg.objects)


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
    # the workspace an object must settle in is the region the cloud keeps: an object
    # kept in scene.json is always in the cloud's box (it was not, at 0.35 < |x| < 0.5 m)
    cfg = replace(cfg, clutter=replace(cfg.clutter, workspace_half=cfg.crop_half))
    clutter = generate_clutter(library, cfg.clutter)
    t_settle = time.perf_counter()
    rng = np.random.default_rng([cfg.clutter.seed, 1])
    cams = sample_cameras(cfg.views, rng, cfg.camera, cfg.sampling)
    renderer = Renderer(clutter.scene, cfg.camera, cfg.sampling.near, cfg.sampling.far)
    render_s = fuse_s = 0.0
    for _ in range(MAX_UNSEEN_ROUNDS + 1):
        id_map = clutter.by_entity_id()
        t = time.perf_counter()
        views = [renderer.render(intr, pose, id_map) for intr, pose in cams]
        render_s += time.perf_counter() - t
        t = time.perf_counter()
        cloud = fuse(views, cfg.voxel, crop_box(cfg))
        fuse_s += time.perf_counter() - t
        unseen = {o.id for o in clutter.objects} - set(np.unique(cloud.seg).tolist())
        if not unseen:
            break
        # an object no camera sees has no points, candidates or labels: take it out (the
        # rest settle again and are rendered again), so every listed object is in the cloud
        remove_objects(clutter, unseen, "seen by no camera")
    else:
        raise SceneDirError(
            f"scene {cfg.clutter.seed}: objects still hidden from all {cfg.views} views after "
            f"{MAX_UNSEEN_ROUNDS} rounds; use more --views"
        )
    if cfg.depth_model == "carmine":  # only the views that are kept are ever seen
        n_save = len(views) if cfg.save_views is None else min(cfg.save_views, len(views))
        sense_views(views[:n_save], np.random.default_rng([cfg.clutter.seed, 2]))
    timings = dict(
        library=t_lib - t0,
        settle=t_settle - t_lib,
        render=render_s,
        fuse=fuse_s,
    )
    return GeneratedScene(cfg, clutter, views, cloud, timings)


def sense_views(views: list[View], rng: np.random.Generator) -> None:
    """Replace each rendered view's depth and colour by what a Carmine delivers
    (:mod:`sim.depth_model`), in place; normals and masks stay the renderer's (labels)."""
    for v in views:
        rot = v.cam_to_world[:3, :3]
        normals_cam = v.normals @ rot  # world -> camera: R^T n, row-wise
        v.depth = apply_depth_model(v.depth, v.K, rng, normals_cam, v.rgb)
        v.rgb = apply_rgb_model(v.rgb, rng)


def scene_name(seed: int) -> str:
    return f"scene_{seed:06d}"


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
        mass_model=o.mass_model,
        density=o.density,
        friction=o.friction,
        pose_wxyz_xyz=[*map(float, o.quat_wxyz), *map(float, o.position)],
        obb=dict(
            center=box_in_world[:3, 3].tolist(),
            extents=np.asarray(obb.primitive.extents).tolist(),
            quat_wxyz=matrix_to_quat_wxyz(box_in_world[:3, :3]).tolist(),
        ),
    )


#: ``.scene_<seed>.tmp-<pid>@<host>`` (being written) and ``.scene_<seed>.old-<pid>@<host>``
#: (the previous scene, moved aside while the new one is renamed in). Names without a host
#: come from older versions, which wrote only on the local machine.
_WORK_RE = re.compile(
    r"^\.(?P<scene>scene_[^.]+)\.(?P<kind>tmp|old)-(?P<pid>\d+)(?:@(?P<host>.+))?$"
)


def _host() -> str:
    # other machines may write into the same folder (Ray over a shared file system): a pid
    # only says whether a writer is alive on its own host
    return re.sub(r"[^A-Za-z0-9_.-]", "_", socket.gethostname()) or "localhost"


def _work_name(scene: str, kind: str) -> str:
    return f".{scene}.{kind}-{os.getpid()}@{_host()}"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, owned by another user
        return True
    return True


def recover_scenes(out_dir: str | Path, own_scene: str | None = None) -> list[str]:
    """Clean up after writers of ``out_dir`` that died (kill -9, power loss); returns what
    was done, one line per entry.

    Only entries of this host whose process is gone are touched (and this process's own
    entries of ``own_scene``, left by an exception): a live writer keeps its work. A
    half-written ``.tmp-`` folder is deleted; a scene moved aside (``.old-``) is deleted if
    its replacement made it in, else renamed back.
    """
    out_dir = Path(out_dir)
    done = []
    if not out_dir.is_dir():
        return done
    me, host = os.getpid(), _host()
    for p in sorted(out_dir.iterdir()):
        m = _WORK_RE.match(p.name)
        if m is None or (m["host"] is not None and m["host"] != host):
            continue
        pid = int(m["pid"])
        if m["scene"] != own_scene if pid == me else _pid_alive(pid):
            continue
        final = out_dir / m["scene"]
        if m["kind"] == "tmp":
            shutil.rmtree(p, ignore_errors=True)
            done.append(f"removed the unfinished {p.name}")
        elif final.exists():
            shutil.rmtree(p, ignore_errors=True)
            done.append(f"removed {p.name}, replaced by {final.name}")
        else:
            os.replace(p, final)
            done.append(f"restored {final.name} from {p.name}")
    return done


def write_scene(
    gen: GeneratedScene,
    out_dir: str | Path,
    annotation=None,
    cup=None,
    extra_meta: dict | None = None,
) -> Path:
    """Write ``gen`` (and its :class:`sim.annotate.Annotation`, if given) to
    ``out_dir/scene_<seed>`` atomically; returns the final path.

    The scene is written under a temporary name and renamed in; an existing scene is moved
    aside first and deleted last, so at every instant one complete scene exists. Leftovers
    of writers that died are cleaned up first (:func:`recover_scenes`).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    final = out_dir / scene_name(gen.config.clutter.seed)
    recover_scenes(out_dir, own_scene=final.name)
    tmp = out_dir / _work_name(final.name, "tmp")
    try:
        _write_files(gen, tmp, annotation, cup, extra_meta)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    try:
        if final.exists():
            aside = out_dir / _work_name(final.name, "old")
            os.replace(final, aside)
            os.replace(tmp, final)
            shutil.rmtree(aside)
        else:
            os.replace(tmp, final)
    except BaseException:
        # interrupted between the renames: put the old scene back now (a kill -9 here is
        # repaired by the next writer's recover_scenes)
        recover_scenes(out_dir, own_scene=final.name)
        raise
    return final


def _write_files(gen: GeneratedScene, tmp: Path, annotation, cup, extra_meta) -> None:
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
        sensing=sensing_record(gen.config.depth_model),
        timings_s=gen.timings,
        cup=None if cup is None else cup.to_dict(),
        annotation_timings_s=None if annotation is None else annotation.timings,
        **(extra_meta or {}),
    )
    # scene.json is what marks a scene readable: written last, and whole or not at all
    atomic_write_text(tmp / "scene.json", json.dumps(meta, indent=1, default=json_default))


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
        """View ``i`` of those saved; :class:`DataFileError` names a truncated file."""
        paths = self.view_paths()
        if not 0 <= i < len(paths):
            raise SceneDirError(f"{self.path}: view {i} asked, {len(paths)} saved")
        z = load_npz(paths[i], required=VIEW_KEYS)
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
        return load_npz(p, required=GRASP_KEYS)

    def labels(self) -> np.ndarray:
        """Per cloud point label (float32, 1 near a passing candidate)."""
        p = self.path / "labels.npz"
        if not p.is_file():
            raise SceneDirError(f"{self.path}: no labels.npz; annotate it with `sim dataset`")
        return load_npz(p, required=("score",))["score"]

    def cloud(self) -> Cloud:
        """The fused cloud (points in m); :class:`DataFileError` names a truncated file."""
        return Cloud.from_npz(load_npz(self.path / "cloud.npz", required=CLOUD_KEYS))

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
    try:
        meta = json.loads(meta_path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DataFileError(
            f"{meta_path}: unreadable scene.json (truncated or corrupt: {e}); regenerate the scene"
        ) from None
    if not isinstance(meta, dict):
        raise DataFileError(f"{meta_path}: not a JSON object; regenerate the scene")
    if meta.get("version") != FORMAT_VERSION:
        raise SceneDirError(
            f"{path}: scene format version {meta.get('version')} is not {FORMAT_VERSION}; regenerate it"
        )
    if not (path / "cloud.npz").is_file():
        raise SceneDirError(f"{path}: cloud.npz is missing; regenerate the scene")
    return SceneRecord(path, meta)
