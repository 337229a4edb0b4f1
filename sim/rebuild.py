"""A settled scene rebuilt for physics from its scene directory.

The scene directory records every object's mesh, mass, friction and settled pose, so the
physics oracle (dynamics trials of new grasps, the twin's start state) needs no re-drop and
no re-settle: the objects are placed where they came to rest. Collision parts come from
the CoACD cache, keyed by the mesh's content hash (recomputed once if the cache is cold).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import sapien

from sim.objects.library import ObjectSpec
from sim.world import BinSpec, add_bin, build_object, new_scene


@dataclass
class RebuiltScene:
    scene: sapien.Scene
    bodies: dict[int, sapien.Entity]  #: object id -> entity
    specs: dict[int, ObjectSpec]  #: object id -> its model


@dataclass
class RecordedSpec(ObjectSpec):
    """An object model read back from a scene directory. Its cache key is the recorded one:
    the PLY stores float32 vertices, so re-hashing them would miss the CoACD cache."""

    recorded_key: str = field(default="", repr=False)

    @property
    def key(self) -> str:
        return self.recorded_key or super().key


def spec_from_record(rec, obj: dict) -> RecordedSpec:
    """The model of one object of a scene record (mesh from meshes/)."""
    rgba = _rgba(obj.get("color", ""))
    return RecordedSpec(
        name=obj["name"],
        category=obj["category"],
        level=int(obj["level"]),
        color=obj.get("color", ""),
        rgba=rgba,
        mesh=rec.mesh(obj),
        source=obj.get("source", ""),
        density=obj.get("density"),
        recorded_key=obj.get("mesh_key", ""),
    )


def _rgba(color: str) -> tuple[float, float, float, float]:
    from sim.objects.procedural import COLOURS

    c = COLOURS.get(color)
    return (0.6, 0.6, 0.6, 1.0) if c is None else tuple(c)


def physics_from_record(
    rec, timestep: float | None = None, scene: sapien.Scene | None = None
) -> RebuiltScene:
    """A SAPIEN scene with the record's objects at their settled poses, masses as recorded
    (into ``scene`` if given, e.g. one with a table instead of the ground)."""
    gen = rec.meta.get("generator", {}).get("clutter", {})
    if scene is None:
        scene = new_scene(timestep or float(gen.get("timestep", 1.0 / 240.0)))
    if rec.meta.get("bin"):
        add_bin(scene, BinSpec(**rec.meta["bin"]))
    items = [(int(o["id"]), spec_from_record(rec, o), o["pose_wxyz_xyz"], o) for o in rec.objects]
    return place_objects(scene, items)


def place_objects(scene: sapien.Scene, items) -> RebuiltScene:
    """Build ``items`` = [(id, spec, pose_wxyz_xyz, record dict with mass, density,
    friction)] as dynamic bodies at the given poses, masses as recorded."""
    bodies, specs = {}, {}
    for oid, spec, pose, obj in items:
        q, p = np.array(pose[:4], float), np.array(pose[4:], float)
        density = float(obj.get("density") or 500.0)
        ent = build_object(
            scene, spec, sapien.Pose(p, q), density, float(obj["friction"]), f"obj_{oid}"
        )
        body = ent.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        mass = float(obj["mass"])
        if abs(float(body.mass) - mass) > 1e-6 * max(1.0, mass):
            inertia = np.asarray(body.inertia, np.float32) * (mass / body.mass)
            body.set_mass(mass)
            body.set_inertia(inertia)
        bodies[oid] = ent
        specs[oid] = spec
    return RebuiltScene(scene, bodies, specs)
