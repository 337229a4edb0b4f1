"""Which object models a suction cup can pick at all: the screen behind the twin's Table III
object sets.

The paper's real-robot experiment (Sec. V-C) picks "60 household items" that the authors
selected, and runs "until no objects remain": every object there could be picked by the
1.5 cm cup in the poses it came to rest in. Our procedural levels are not selected: a ring
of 1-1.8 cm tube radius offers no patch a 1.5 cm cup seals on, and a T-bracket lying on
either side shows only its 1.2-2 cm thick bars. A run on such a set cannot clear the bin
however good the policy, so the twin's presets draw from models that pass this screen (and
report how many did), as the paper's experimenters chose theirs.

The test is physical and exact, not a guess from the mesh: each model is dropped alone onto
a flat table ``drops`` times from random orientations, settled by PhysX (the resting poses
of curved objects are what the physics makes of them; trimesh's quasi-static
``compute_stable_poses`` finds none for a sphere), and in each resting pose
:func:`sim.annotate.sealable_spots` counts the spots of its exact surface the cup could
seal and reach from within ``max_tilt_deg`` of straight down. The *pickable share* of a
model is the fraction of its drops with at least one such spot; a model passes with a
share of at least ``min_share``. Shares are cached per mesh (:attr:`ObjectSpec.key`), cup
and settings under ``$SIMSUCTION_CACHE/screen``.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict, dataclass

import numpy as np
import sapien
import trimesh
from scipy.spatial.transform import Rotation

from sim.errors import ConfigError
from sim.objects.library import ObjectSpec
from sim.suction.cup import CupSpec

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScreenConfig:
    """How object models are screened for suction (module docstring)."""

    min_share: float = 0.5  #: a model passes when at least this share of drops is pickable
    drops: int = 16  #: resting poses tried per model
    seed: int = 0  #: drop orientations
    max_tilt_deg: float = 60.0  #: approach tilts that count (sealable_spots)
    friction: float = 0.5  #: object and table
    settle_s: float = 4.0  #: s of simulation at most for the drops to come to rest
    spacing: float = 0.5  #: m between drops on the table (they never touch)

    def __post_init__(self) -> None:
        if not 0.0 < self.min_share <= 1.0:
            raise ConfigError(
                f"screen min_share {self.min_share}: a share of drops in (0, 1] (0 would "
                "pass every model: screen nothing instead)"
            )
        if self.drops < 1:
            raise ConfigError(f"screen drops {self.drops}: at least 1")

    def cache_key(self, cup: CupSpec) -> str:
        """What the cached shares depend on (not ``min_share``: the cut is applied after)."""
        d = asdict(self)
        d.pop("min_share")
        d["cup"] = asdict(cup)
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _settle(scene: sapien.Scene, bodies: list, max_steps: int) -> None:
    for _ in range(0, max_steps, 12):
        for _k in range(12):
            scene.step()
        if all(
            b.is_sleeping
            or (
                np.linalg.norm(b.linear_velocity) < 0.005
                and np.linalg.norm(b.angular_velocity) < 0.05
            )
            for b in bodies
        ):
            return


def drop_poses(spec: ObjectSpec, cfg: ScreenConfig) -> list[np.ndarray]:
    """``cfg.drops`` resting poses (4x4, table top at z = 0, centred at the origin) of
    ``spec`` alone on a flat table, each dropped from a random orientation."""
    from sim.world import build_object, new_scene

    rng = np.random.default_rng([cfg.seed, int(spec.key[:8], 16)])
    scene = new_scene(1.0 / 240.0, ground_friction=cfg.friction)
    radius = 0.5 * float(np.linalg.norm(spec.mesh.extents))
    ents = []
    for i in range(cfg.drops):
        q_xyzw = Rotation.random(random_state=rng).as_quat()
        pose = sapien.Pose([i * cfg.spacing, 0.0, radius + 0.01], q_xyzw[[3, 0, 1, 2]])
        ents.append(build_object(scene, spec, pose, 500.0, cfg.friction, name=f"drop_{i}"))
    bodies = [e.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent) for e in ents]
    _settle(scene, bodies, round(cfg.settle_s * 240))
    out = []
    for i, e in enumerate(ents):
        t = e.pose.to_transformation_matrix()
        t[0, 3] -= i * cfg.spacing
        out.append(t)
    return out


def pickable_share(spec: ObjectSpec, cup: CupSpec, cfg: ScreenConfig) -> float:
    """The share of ``spec``'s drops (:func:`drop_poses`) in which the cup finds a spot it
    seals and reaches (module docstring)."""
    from sim.annotate import sealable_spots
    from sim.suction.geometry import SceneGeometry

    ok = 0
    for t in drop_poses(spec, cfg):
        m = trimesh.Trimesh(
            spec.mesh.vertices @ t[:3, :3].T + t[:3, 3], spec.mesh.faces, process=False
        )
        geom = SceneGeometry({1: m}, None)
        ok += sealable_spots(geom, cup, [1], max_tilt_deg=cfg.max_tilt_deg, seed=cfg.seed)[1] > 0
    return ok / cfg.drops


def pickable_shares(
    library: list[ObjectSpec], cup: CupSpec, cfg: ScreenConfig, cache: bool = True
) -> dict[str, float]:
    """:func:`pickable_share` of every model of ``library`` by :attr:`ObjectSpec.key`,
    from the cache where it has them (each new share is written at once)."""
    from sim.files import atomic_write_text
    from sim.paths import cache_dir

    path = cache_dir("screen") / f"{cup.name}_{cfg.cache_key(cup)}.json" if cache else None
    known: dict[str, float] = {}
    if path is not None and path.exists():
        try:
            known = {str(k): float(v) for k, v in json.loads(path.read_text()).items()}
        except (ValueError, AttributeError):
            log.warning("screen cache %s is unreadable: screening again", path)
    out = {}
    for spec in library:
        if spec.key not in known:
            known[spec.key] = pickable_share(spec, cup, cfg)
            log.info("screen: %s pickable in %.0f %% of drops", spec.name, 100 * known[spec.key])
            if path is not None:
                atomic_write_text(path, json.dumps(known, indent=0, sort_keys=True))
        out[spec.key] = known[spec.key]
    return out


@dataclass(frozen=True)
class ScreenResult:
    """The models that passed, and every model's share (by source, for the record)."""

    passed: list[ObjectSpec]
    shares: dict[str, float]  #: ObjectSpec.source -> pickable share

    def record(self) -> dict:
        return {
            "passed": len(self.passed),
            "models": len(self.shares),
            "shares": {k: round(v, 3) for k, v in sorted(self.shares.items())},
        }


def screen_library(
    library: list[ObjectSpec], cup: CupSpec, cfg: ScreenConfig, cache: bool = True
) -> ScreenResult:
    """The models of ``library`` whose pickable share is at least ``cfg.min_share``."""
    shares = pickable_shares(library, cup, cfg, cache)
    passed = [s for s in library if shares[s.key] >= cfg.min_share]
    return ScreenResult(passed, {s.source: shares[s.key] for s in library})
