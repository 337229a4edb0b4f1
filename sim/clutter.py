"""Cluttered scenes as in the paper: objects dropped one by one and settled.

Distribution (paper, Sec. IV-A): 1..20 objects sampled with replacement, drop positions
uniform in [-0.1, 0.1] x [-0.1, 0.1] x [0.5, 0.8] m, uniform random orientation, Coulomb
friction uniform in [0, 1]; simulated until every object is at rest. Masses are drawn from
a household mass model fitted to the YCB object set (sim.objects.mass).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import sapien
from scipy.spatial.transform import Rotation

from sim.errors import NoValidObjectsError
from sim.levels import LEVEL_CHOICES, level_numbers
from sim.objects.library import ObjectSpec
from sim.objects.mass import MODEL_YCB, MassModelConfig, object_mass
from sim.world import BinSpec, add_bin, build_object, new_scene

log = logging.getLogger(__name__)


@dataclass
class ClutterConfig:
    """How a cluttered scene is drawn and settled."""

    seed: int = 0
    num_objects: int = 10  #: objects dropped (the paper draws it from [1, 20])
    #: which library levels to draw from: "1", "2", "3", "mix" (all three) or levels joined
    #: by "+" ("1+2": the paper's mixed bin, whose real objects were levels 1 and 2)
    level: str = "mix"
    use_bin: bool = False  #: drop into a bin instead of onto the bare ground
    drop_low: tuple[float, float, float] = (-0.1, -0.1, 0.5)  #: m
    drop_high: tuple[float, float, float] = (0.1, 0.1, 0.8)  #: m
    #: bounds of the household mass model each object's mass is drawn from (sim.objects.mass,
    #: docs/objects.md); an object model with a fixed density keeps it
    mass: MassModelConfig = field(default_factory=MassModelConfig)
    friction_range: tuple[float, float] = (0.0, 1.0)  #: Coulomb mu, as in the paper
    timestep: float = 1.0 / 240.0  #: s; lower it only if thin objects tunnel
    drop_interval: float = 0.3  #: s of simulation between drops; raise if objects interpenetrate
    lin_vel_tol: float = 0.005  #: m/s below which an object counts as at rest
    ang_vel_tol: float = 0.05  #: rad/s below which an object counts as at rest
    max_settle_time: float = 8.0  #: s of simulation after the last drop before giving up
    workspace_half: float = 0.5  #: m; objects beyond |x| or |y| of this are removed
    #: times objects that rolled out of the workspace (or bin) are picked up and dropped
    #: again over the pile before they are removed; 0 (the dataset) removes them at once.
    #: The robot twin uses it so a scene holds the object count asked for, as when
    #: experimenters dump objects onto a table and put back what rolled off.
    redrop_rounds: int = 0
    bin: BinSpec = field(default_factory=BinSpec)


@dataclass
class PlacedObject:
    """An object of a generated scene, with its settled pose."""

    id: int  #: 1..N, the segmentation id
    spec: ObjectSpec
    mass: float  #: kg
    density: float  #: kg/m^3, mass over the mesh volume
    friction: float
    quat_wxyz: np.ndarray
    position: np.ndarray  #: m
    entity: sapien.Entity | None = None
    #: what gave the mass: sim.objects.mass.MODEL_YCB or MODEL_FIXED (a fixed density)
    mass_model: str = MODEL_YCB

    def pose_matrix(self) -> np.ndarray:
        from sim.transforms import pose_to_matrix

        return pose_to_matrix(self.quat_wxyz, self.position)


@dataclass
class ClutterScene:
    """A settled scene: the live SAPIEN scene plus the record of what is in it."""

    config: ClutterConfig
    scene: sapien.Scene
    objects: list[PlacedObject]
    removed: list[dict]  #: objects that fell out of the workspace, with the reason
    settle_time: float  #: s of simulated time until rest
    at_rest: bool  #: False if max_settle_time ran out first

    def by_entity_id(self) -> dict[int, int]:
        """SAPIEN per-scene entity id -> object id (absent ids are background, 0)."""
        return {o.entity.per_scene_id: o.id for o in self.objects}


def _select(library: list[ObjectSpec], level: str) -> list[ObjectSpec]:
    levels = level_numbers(level)
    if levels is None:
        raise ValueError(f"level must be {LEVEL_CHOICES}, not {level!r}")
    chosen = [s for s in library if s.level in levels]
    if not chosen:
        raise NoValidObjectsError(
            f"the object library has no level-{level} object; try --level mix"
        )
    return chosen


def _settle(scene, bodies, config: ClutterConfig) -> tuple[int, bool]:
    """Step until every body is at rest or max_settle_time runs out: (steps, at rest)."""
    steps, max_steps, check_every = 0, round(config.max_settle_time / config.timestep), 12
    while steps < max_steps:
        for _ in range(check_every):
            scene.step()
        steps += check_every
        if _at_rest(bodies, config.lin_vel_tol, config.ang_vel_tol):
            return steps, True
    return steps, False


def _outside(o: PlacedObject, config: ClutterConfig) -> str | None:
    """Why a settled object is out of the scene (outside the workspace or the bin, or fallen
    through the ground), or None."""
    p = np.asarray(o.entity.pose.p, float)
    if config.use_bin:
        half_x = config.bin.inner_x / 2 + config.bin.wall
        half_y = config.bin.inner_y / 2 + config.bin.wall
    else:
        half_x = half_y = config.workspace_half
    if abs(p[0]) > half_x or abs(p[1]) > half_y:
        return "outside the bin" if config.use_bin else "outside the workspace"
    if p[2] < -0.01:
        return "fell through the ground"
    return None


def _at_rest(bodies, lin_tol: float, ang_tol: float) -> bool:
    for b in bodies:
        if b.is_sleeping:
            continue
        if (
            np.linalg.norm(b.linear_velocity) > lin_tol
            or np.linalg.norm(b.angular_velocity) > ang_tol
        ):
            return False
    return True


def generate_clutter(library: list[ObjectSpec], config: ClutterConfig) -> ClutterScene:
    """Drop ``config.num_objects`` objects one by one and simulate until all are at rest."""
    if config.num_objects < 1:
        raise ValueError("num_objects must be at least 1")
    pool = _select(library, config.level)
    rng = np.random.default_rng(config.seed)
    scene = new_scene(config.timestep)
    if config.use_bin:
        add_bin(scene, config.bin)
    picks = rng.integers(len(pool), size=config.num_objects)
    lo, hi = np.array(config.drop_low), np.array(config.drop_high)
    steps_per_drop = max(1, round(config.drop_interval / config.timestep))
    placed: list[PlacedObject] = []
    for i, k in enumerate(picks):
        spec = pool[int(k)]
        pos = rng.uniform(lo, hi)
        quat_xyzw = Rotation.random(random_state=rng).as_quat()
        drawn = object_mass(spec, rng, config.mass)
        friction = float(rng.uniform(*config.friction_range))
        # keep a new object clear of everything already dropped: never spawn in contact
        radius = 0.5 * float(np.linalg.norm(spec.mesh.extents))
        top = max(
            (
                o.entity.find_component_by_type(
                    sapien.physx.PhysxRigidDynamicComponent
                ).get_global_aabb_fast()[1][2]
                for o in placed
            ),
            default=0.0,
        )
        pos[2] = max(pos[2], top + radius + 0.02)
        q_wxyz = quat_xyzw[[3, 0, 1, 2]]
        ent = build_object(
            scene, spec, sapien.Pose(pos, q_wxyz), drawn.density, friction, name=f"obj_{i + 1}"
        )
        body = ent.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        placed.append(
            PlacedObject(
                i + 1,
                spec,
                float(body.mass),
                drawn.density,
                friction,
                q_wxyz,
                pos,
                ent,
                mass_model=drawn.model,
            )
        )
        for _ in range(steps_per_drop):
            scene.step()
    bodies = [
        o.entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent) for o in placed
    ]
    settle_steps, at_rest = _settle(scene, bodies, config)
    for _ in range(config.redrop_rounds):
        out = [o for o in placed if _outside(o, config)]
        if not out:
            break
        for o in out:  # pick it up and drop it again over the pile
            body = o.entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
            pos = rng.uniform(lo, hi)
            top = max(
                (
                    b.get_global_aabb_fast()[1][2]
                    for q, b in zip(placed, bodies, strict=True)
                    if q is not o and not _outside(q, config)
                ),
                default=0.0,
            )
            radius = 0.5 * float(np.linalg.norm(o.spec.mesh.extents))
            pos[2] = max(pos[2], top + radius + 0.02)
            q_wxyz = Rotation.random(random_state=rng).as_quat()[[3, 0, 1, 2]]
            o.entity.set_pose(sapien.Pose(pos, q_wxyz))
            body.set_linear_velocity([0.0, 0.0, 0.0])
            body.set_angular_velocity([0.0, 0.0, 0.0])
            body.wake_up()
            for _ in range(steps_per_drop):
                scene.step()
            settle_steps += steps_per_drop
        more, at_rest = _settle(scene, bodies, config)
        settle_steps += more
    if not at_rest:
        log.warning(
            "scene seed %d: not at rest after %.1f s; keeping the last state",
            config.seed,
            config.max_settle_time,
        )
    settle_time = (len(picks) * steps_per_drop + settle_steps) * config.timestep
    kept, removed = _take_out_strays(scene, placed, config)
    return ClutterScene(config, scene, kept, removed, settle_time, at_rest)


def _take_out_strays(
    scene: sapien.Scene, placed: list[PlacedObject], config: ClutterConfig
) -> tuple[list[PlacedObject], list[dict]]:
    """Remove the settled objects that left the workspace (recording why), store the
    others' poses and number them 1..N."""
    kept, removed = [], []
    for o in placed:
        p = np.asarray(o.entity.pose.p, float)
        reason = _outside(o, config)
        if reason:
            removed.append(
                {
                    "name": o.spec.name,
                    "source": o.spec.source,
                    "position": p.tolist(),
                    "reason": reason,
                }
            )
            scene.remove_entity(o.entity)
            continue
        o.position, o.quat_wxyz = p, np.asarray(o.entity.pose.q, float)
        kept.append(o)
    # ids stay 1..N contiguous after removals
    for new_id, o in enumerate(kept, start=1):
        o.id = new_id
        o.entity.set_name(f"obj_{new_id}")
    return kept, removed


def remove_objects(clutter: ClutterScene, ids: set[int], reason: str) -> None:
    """Take objects ``ids`` out of a settled scene (recorded in ``removed`` with
    ``reason``), let the rest settle again, take out what then left the workspace, and
    number the remaining objects 1..N again. Changes ``clutter`` in place."""
    cfg = clutter.config
    rest = []
    for o in clutter.objects:
        if o.id in ids:
            clutter.removed.append(
                {
                    "name": o.spec.name,
                    "source": o.spec.source,
                    "position": np.asarray(o.position, float).tolist(),
                    "reason": reason,
                }
            )
            clutter.scene.remove_entity(o.entity)
        else:
            rest.append(o)
    bodies = [
        o.entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent) for o in rest
    ]
    for b in bodies:
        b.wake_up()
    steps, clutter.at_rest = _settle(clutter.scene, bodies, cfg)
    clutter.settle_time += steps * cfg.timestep
    kept, removed = _take_out_strays(clutter.scene, rest, cfg)
    clutter.objects = kept
    clutter.removed.extend(removed)
