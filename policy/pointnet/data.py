"""Training crops for the PointNet++ affordance: scene directories -> (xyz, normals, labels).

Each item is one crop of one labelled scene (docs/dataset.md: ``cloud.npz`` points and
normals, ``labels.npz`` score per cloud point, and which points were tested at all: within
the cup radius of a checked candidate of ``grasps.npz``): a random centre point and its K nearest
points (the paper: 10 000), augmented by a random rotation about z, a small tilt and a
scale jitter. Every random draw comes from ``numpy.random.default_rng([seed, epoch,
index])``, so an item is a pure function of (seed, epoch, index) and a resumed run sees
the same crops in the same order. The validation split is by scene (crops of a scene never
straddle train and validation), drawn from a seed.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch.utils.data import Dataset

from sim.cloud import check_metres
from sim.errors import ConfigError, SimError
from sim.files import load_npz
from sim.scene_dir import CLOUD_KEYS, read_scene
from sim.suction.cup import CupSpec

#: rad, the largest tilt of the augmentation (the paper's scenes are seen from above)
MAX_TILT = math.radians(5.0)
SCALE_RANGE = (0.9, 1.1)  #: uniform scale jitter of a crop about its centre


class TrainDataError(ConfigError):
    """Training data that cannot be used: no scenes, unlabelled scenes, mixed cups."""


@dataclass(frozen=True)
class SceneEntry:
    """One labelled scene directory, checked (its arrays are read on first use)."""

    scene_id: str  #: ``<data dir name>/<scene dir name>``, unique in a dataset
    path: Path


@dataclass(frozen=True)
class SceneSet:
    """Labelled scenes found under the training data folders, all for one cup."""

    scenes: tuple[SceneEntry, ...]  #: sorted by ``scene_id``
    cup: CupSpec
    depth_model: str  #: the depth model every scene's views were made with
    dirs: tuple[str, ...]  #: the folders given

    @property
    def ids(self) -> list[str]:
        return [s.scene_id for s in self.scenes]


def _scene_dirs(folder: Path) -> list[Path]:
    if (folder / "scene.json").is_file():
        return [folder]
    return sorted(p for p in folder.glob("scene_*") if p.is_dir())


def find_scenes(dirs: list[str | Path] | tuple[str | Path, ...]) -> SceneSet:
    """The labelled scenes of ``dirs`` (each a dataset folder of ``scene_*`` directories or
    one scene directory). Raises :class:`TrainDataError` when none are given or found, a
    scene lacks ``labels.npz`` or its cup, or the scenes were labelled with different cups
    or depth models."""
    if not dirs:
        raise TrainDataError("no training data given; pass --data DIR (a `sim dataset` folder)")
    entries: list[SceneEntry] = []
    cup: CupSpec | None = None
    cup_from = depth_model = depth_from = None
    unlabelled: list[str] = []
    for d in dirs:
        folder = Path(d)
        if not folder.is_dir():
            raise TrainDataError(f"--data {folder}: no such folder; give a `sim dataset` folder")
        found = _scene_dirs(folder)
        if not found:
            raise TrainDataError(
                f"--data {folder}: no scene directories (scene_*/scene.json) in it; "
                "make them with `sim dataset --out DIR`"
            )
        for path in found:
            try:
                rec = read_scene(path)
            except SimError as e:
                raise TrainDataError(f"{e}") from None
            if not (path / "labels.npz").is_file():
                unlabelled.append(str(path))
                continue
            if rec.meta.get("cup") is None:
                raise TrainDataError(
                    f"{path}: scene.json records no cup, so its labels' radius is unknown; "
                    "regenerate it with `sim dataset`"
                )
            try:
                c = CupSpec(**rec.meta["cup"])
            except (TypeError, ConfigError) as e:
                raise TrainDataError(f"{path}: bad cup record in scene.json ({e})") from None
            if cup is None:
                cup, cup_from = c, path
            elif c != cup:
                raise TrainDataError(
                    f"mixed cups: {path} was labelled for cup {c.name!r} (radius {c.radius:g} m), "
                    f"{cup_from} for {cup.name!r} (radius {cup.radius:g} m); labels depend on "
                    "the cup: train on scenes of one cup only"
                )
            dm = (rec.meta.get("sensing") or {}).get("depth_model") or (
                rec.meta.get("generator") or {}
            ).get("depth_model")
            if dm is None:
                raise TrainDataError(
                    f"{path}: scene.json records no depth model (sensing.depth_model); "
                    "regenerate it with `sim dataset`"
                )
            if depth_model is None:
                depth_model, depth_from = dm, path
            elif dm != depth_model:
                raise TrainDataError(
                    f"mixed depth models: {path} is {dm!r}, {depth_from} is {depth_model!r}; "
                    "train on scenes of one depth model only"
                )
            entries.append(SceneEntry(f"{folder.resolve().name}/{path.name}", path))
    if unlabelled:
        shown = ", ".join(unlabelled[:3]) + (" ..." if len(unlabelled) > 3 else "")
        raise TrainDataError(
            f"{len(unlabelled)} scene(s) have no labels.npz ({shown}); annotate them with "
            "`sim dataset` (which labels every scene) or leave them out of --data"
        )
    ids = [e.scene_id for e in entries]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise TrainDataError(
            f"scene(s) {', '.join(dup[:3])} given twice; pass each --data folder once"
        )
    assert cup is not None and depth_model is not None
    return SceneSet(
        tuple(sorted(entries, key=lambda e: e.scene_id)),
        cup,
        depth_model,
        tuple(str(d) for d in dirs),
    )


def split_by_scene(ids: list[str], val_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """(train ids, validation ids): ``round(val_fraction * n)`` whole scenes (at least one
    when the fraction is > 0, at most n - 1) chosen by ``seed``; both lists sorted. The same
    ids, fraction and seed give the same split whatever order the ids come in."""
    if not 0.0 <= val_fraction < 1.0:
        raise ConfigError(f"validation fraction must be in [0, 1), got {val_fraction}")
    ids = sorted(ids)
    n = len(ids)
    if val_fraction == 0.0:
        return ids, []
    if n < 2:
        raise TrainDataError(
            f"{n} scene(s): a validation split by scene needs at least 2; give more scenes "
            "or a validation fraction of 0"
        )
    n_val = min(max(1, round(val_fraction * n)), n - 1)
    order = np.random.default_rng([seed, 7]).permutation(n)
    val = sorted(ids[i] for i in order[:n_val])
    held = set(val)
    return [i for i in ids if i not in held], val


@dataclass(frozen=True)
class _Loaded:
    points: np.ndarray  #: float32 (N, 3) m
    normals: np.ndarray  #: float32 (N, 3)
    labels: np.ndarray  #: float32 (N,)
    tested: np.ndarray  #: bool (N,): a candidate was checked within the cup radius
    tree: cKDTree
    tested_index: np.ndarray  #: int64: the indices of the tested points


def _grasps(path: Path):
    from sim.grasp import Grasps

    g = load_npz(path / "grasps.npz", required=("object_id", "position", "rotation", "q"))
    return Grasps(g["object_id"], g["position"], g["rotation"]), np.asarray(g["q"]) == 1


#: how a point is labelled from the checked candidates of its object (each within the cup
#: radius): ``nearest``, the verdict of the nearest one (:func:`sim.annotate.labels_nearest`);
#: ``within``, 1 when any passing one lies within the radius (the dataset's ``labels.npz``,
#: :func:`sim.annotate.labels_near`), which dilates the passing region by the cup radius
LABEL_RULES = ("nearest", "within")


#: where a training crop is centred: ``tested``, on a point a label was measured for (an
#: object's surface) when the cloud has one; ``any``, on any point. Inference reads each
#: point from the crop it lies most inward in (:mod:`policy.pointnet.infer`), so an
#: object's points are scored by crops centred on or near them; on ``any`` most training
#: crops are centred on the table (75-85 % of a view) and see the objects at their rims
CROP_CENTRES = ("tested", "any")


def _check_rule(rule: str) -> None:
    if rule not in LABEL_RULES:
        raise ConfigError(f"--labels {rule!r}: use one of {', '.join(LABEL_RULES)}")


def _point_labels(points, seg, path: Path, cup: CupSpec, rule: str):
    """(labels, tested) of points with object ids ``seg`` from the scene's ``grasps.npz``."""
    from sim.annotate import labels_near, labels_nearest, tested_near

    try:
        grasps, good = _grasps(path)
    except SimError as e:
        raise TrainDataError(f"{e}") from None
    if rule == "nearest":
        return labels_nearest(points, seg, grasps, good, cup.radius)
    return (
        labels_near(points, seg, grasps, good, cup.radius),
        tested_near(points, seg, grasps, cup.radius),
    )


def load_labelled_cloud(
    path: Path, cup: CupSpec, rule: str = "nearest"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points (N, 3) m, normals (N, 3), labels (N,) and tested (N,) bool of one scene
    directory's fused cloud, finite points only, labelled by ``rule`` (:data:`LABEL_RULES`;
    ``within`` reads ``labels.npz``); :class:`TrainDataError` when the arrays disagree or
    nothing is left."""
    _check_rule(rule)

    try:
        cloud = load_npz(path / "cloud.npz", required=CLOUD_KEYS)
        labels = load_npz(path / "labels.npz", required=("score",))["score"]
    except SimError as e:
        raise TrainDataError(f"{e}") from None
    pts = np.asarray(cloud["points"], np.float32)
    nrm = np.asarray(cloud["normals"], np.float32)
    lab = np.asarray(labels, np.float32).reshape(-1)
    if pts.ndim != 2 or pts.shape[1] != 3 or nrm.shape != pts.shape:
        raise TrainDataError(
            f"{path}/cloud.npz: points {pts.shape} and normals {nrm.shape} must both be (N, 3)"
        )
    if len(lab) != len(pts):
        raise TrainDataError(
            f"{path}: labels.npz has {len(lab)} scores for {len(pts)} cloud points; the labels "
            "belong to another cloud: re-annotate the scene with `sim dataset`"
        )
    ok = np.isfinite(pts).all(1) & np.isfinite(nrm).all(1) & np.isfinite(lab)
    if not ok.any():
        raise TrainDataError(f"{path}: no finite labelled cloud points")
    check_metres(pts[ok], f"{path}/cloud.npz")
    near, tested = _point_labels(pts, np.asarray(cloud["seg"]), path, cup, rule)
    if rule == "nearest":
        lab = near
    return pts[ok], nrm[ok], lab[ok], tested[ok]


#: what a training crop is cut from: the scene's fused multi-view cloud (exact, as the
#: dataset stores it) or one saved view as the camera delivered it (the scene's depth
#: model), observed by the policies' own code (:func:`policy.observation.observation_from_scene`)
CLOUDS = ("fused", "single")


def load_view_cloud(
    path: Path, view: int, cup: CupSpec, voxel: float = 0.002, rule: str = "nearest"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points, normals, labels and tested of saved view ``view`` of a scene as a policy
    sees it: the depth model's depth, normals estimated from it, the renderer's masks;
    each point on an object is labelled from the scene's checked candidates on it by
    ``rule`` (:data:`LABEL_RULES`), and tested within the cup radius of any of them."""
    from policy.observation import observation_from_scene

    _check_rule(rule)
    try:
        obs = observation_from_scene(path, view, voxel=voxel)
    except SimError as e:
        raise TrainDataError(f"{e}") from None
    lab, tested = _point_labels(obs.points, obs.instance, path, cup, rule)
    return obs.points.astype(np.float32), obs.normals.astype(np.float32), lab, tested


def augmentation(rng: np.random.Generator, tilt: float = MAX_TILT) -> tuple[np.ndarray, float]:
    """A random rotation (3, 3), about z then tilted by up to ``tilt`` rad about a random
    horizontal axis, and a scale in :data:`SCALE_RANGE`."""
    yaw = rng.uniform(0.0, 2.0 * math.pi)
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    phi, ang = rng.uniform(0.0, 2.0 * math.pi), rng.uniform(0.0, tilt)
    k = np.array([math.cos(phi), math.sin(phi), 0.0])
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    tilt_r = np.eye(3) + math.sin(ang) * kx + (1.0 - math.cos(ang)) * kx @ kx  # Rodrigues
    return tilt_r @ rz, float(rng.uniform(*SCALE_RANGE))


class SceneCrops(Dataset):
    """Crops of K points of labelled scenes; ``ds[i]`` -> dict of tensors ``xyz`` (K, 3) m,
    ``normals`` (K, 3), ``labels`` (K,), ``tested`` (K,) bool, and ``scene`` (its index
    in ``scenes``).

    Item ``i`` is crop ``i % crops_per_scene`` of scene ``i // crops_per_scene``, drawn from
    ``default_rng([seed, epoch, i])`` (:meth:`set_epoch`), cut from the fused cloud or, with
    ``clouds="single"``, from one saved view of the scene drawn per epoch (:data:`CLOUDS`),
    centred on a random point of ``centres`` (:data:`CROP_CENTRES`); ``augment=False``
    (validation) keeps the crop's centre random but leaves the points unrotated and
    unscaled. A cloud of fewer than K points gives all of them, repeated up to K. Scenes
    are read on first use and the most recent ``cache_scenes`` kept in memory.
    """

    def __init__(
        self,
        scenes: list[SceneEntry] | tuple[SceneEntry, ...],
        points: int = 10_000,
        seed: int = 0,
        augment: bool = True,
        crops_per_scene: int = 1,
        cache_scenes: int = 1024,
        clouds: str = "fused",
        *,
        cup: CupSpec,
        labels: str = "nearest",
        centres: str = "tested",
    ):
        if not scenes:
            raise TrainDataError("SceneCrops: no scenes")
        if isinstance(points, bool) or not isinstance(points, int) or points < 1:
            raise ConfigError(f"points per crop must be an integer >= 1, got {points!r}")
        if isinstance(crops_per_scene, bool) or not isinstance(crops_per_scene, int):
            raise ConfigError(f"crops per scene must be an integer >= 1, got {crops_per_scene!r}")
        if crops_per_scene < 1:
            raise ConfigError(f"crops per scene must be an integer >= 1, got {crops_per_scene}")
        if clouds not in CLOUDS:
            raise ConfigError(f"--clouds {clouds!r}: use one of {', '.join(CLOUDS)}")
        _check_rule(labels)
        if centres not in CROP_CENTRES:
            raise ConfigError(f"--crop-centres {centres!r}: use one of {', '.join(CROP_CENTRES)}")
        self.clouds, self.cup, self.labels, self.centres = clouds, cup, labels, centres
        self.scenes = tuple(scenes)
        self.points = points
        self.seed = seed
        self.augment = augment
        self.crops_per_scene = crops_per_scene
        self.epoch = 0
        self._cache: OrderedDict[tuple[int, int | None], _Loaded] = OrderedDict()
        self._n_views: dict[int, int] = {}
        self._cache_size = max(1, cache_scenes)

    def set_epoch(self, epoch: int) -> None:
        """Draw the crops of ``epoch`` (validation sets keep epoch 0: the same crops each
        time)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.scenes) * self.crops_per_scene

    def _scene(self, k: int, view: int | None = None) -> _Loaded:
        key = (k, view)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        if view is None:
            pts, nrm, lab, tested = load_labelled_cloud(self.scenes[k].path, self.cup, self.labels)
        else:
            pts, nrm, lab, tested = load_view_cloud(
                self.scenes[k].path, view, self.cup, rule=self.labels
            )
        loaded = _Loaded(pts, nrm, lab, tested, cKDTree(pts), np.flatnonzero(tested))
        self._cache[key] = loaded
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return loaded

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if not 0 <= i < len(self):
            raise IndexError(f"crop {i} of {len(self)}")
        k = i // self.crops_per_scene
        rng = np.random.default_rng([self.seed, self.epoch, i])
        view = None
        if self.clouds == "single":
            # one view per scene and epoch, drawn afresh each epoch: a view costs seconds
            # to observe (depth model, normals), so the crops of an epoch share it
            n_views = self._views(k)
            view = int(np.random.default_rng([self.seed, self.epoch, k, 7]).integers(n_views))
        sc = self._scene(k, view)
        n = len(sc.points)
        pool = sc.tested_index if self.centres == "tested" and len(sc.tested_index) else None
        centre = sc.points[rng.integers(n) if pool is None else pool[rng.integers(len(pool))]]
        if n <= self.points:
            idx = np.arange(n)
        else:
            idx = np.asarray(sc.tree.query(centre, k=self.points)[1])
        idx = np.resize(idx, self.points)  # repeats a small cloud's points up to K
        xyz = sc.points[idx].astype(np.float64)
        nrm = sc.normals[idx].astype(np.float64)
        if self.augment:
            rot, scale = augmentation(rng)
            mid = xyz.mean(0)
            xyz = (xyz - mid) @ rot.T * scale + mid
            nrm = nrm @ rot.T  # a uniform scale leaves normals' directions unchanged
        return dict(
            xyz=torch.from_numpy(xyz.astype(np.float32)),
            normals=torch.from_numpy(nrm.astype(np.float32)),
            labels=torch.from_numpy(sc.labels[idx].copy()),
            tested=torch.from_numpy(sc.tested[idx].copy()),
            scene=torch.tensor(k),
        )

    def _views(self, k: int) -> int:
        n = self._n_views.get(k)
        if n is None:
            n = len(sorted((self.scenes[k].path / "views").glob("*.npz")))
            if n == 0:
                raise TrainDataError(
                    f"{self.scenes[k].path}: no saved views for single-view crops; generate "
                    "the dataset with --save-views >= 1 or train on --clouds fused"
                )
            self._n_views[k] = n
        return n

    def batch(self, indices) -> dict[str, torch.Tensor]:
        """Items ``indices`` stacked along a new first dimension."""
        items = [self[int(i)] for i in indices]
        return {key: torch.stack([it[key] for it in items]) for key in items[0]}
