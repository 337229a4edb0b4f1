"""SAPIEN world: a scene with ground, lights and optional bin; objects built from specs.

SAPIEN needs a Vulkan device even to build visuals; :func:`new_scene` turns SAPIEN's
"failed to find a rendering device" into an error that says how to install one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import sapien.physx as physx
import sapien.render as srender

from sim.errors import RenderDeviceError
from sim.objects.collision import convex_parts
from sim.objects.library import ObjectSpec


@dataclass(frozen=True)
class BinSpec:
    """A rectangular open bin standing on the ground, centred at the origin."""

    inner_x: float = 0.40  #: inner width along x (m)
    inner_y: float = 0.40  #: inner width along y (m)
    height: float = 0.12  #: wall height (m)
    wall: float = 0.01  #: wall and floor thickness (m)


def new_scene(
    timestep: float = 1.0 / 240.0, ground_friction: float = 0.5, ground_z: float | None = 0.0
) -> sapien.Scene:
    """A physics + render scene with a ground plane at ``ground_z`` (None: none) and simple
    lighting."""
    try:
        scene = sapien.Scene()
    except RuntimeError as e:
        if "rendering device" in str(e) or "Vulkan" in str(e):
            raise RenderDeviceError(
                "SAPIEN found no Vulkan device. On Debian 12 install the Mesa driver from "
                "bookworm-backports (scripts/setup.sh does this as root): "
                "apt-get install -t bookworm-backports mesa-vulkan-drivers"
            ) from e
        raise
    scene.set_timestep(timestep)
    mat = physx.PhysxMaterial(ground_friction, ground_friction, 0.0)
    if ground_z is not None:
        scene.add_ground(
            ground_z,
            material=mat,
            render_material=srender.RenderMaterial(base_color=[0.55, 0.55, 0.5, 1]),
        )
    scene.set_ambient_light([0.35, 0.35, 0.35])
    scene.add_directional_light([0.3, 0.2, -1.0], [0.9, 0.9, 0.85], shadow=False)
    scene.add_point_light([0.0, 0.0, 1.6], [0.6, 0.6, 0.6], shadow=False)
    return scene


def bin_boxes(spec: BinSpec) -> list[tuple[list[float], list[float]]]:
    """(centre, half extents) in m of the bin's floor and four walls."""
    hx, hy, h, w = spec.inner_x / 2, spec.inner_y / 2, spec.height, spec.wall
    return [
        ([0, 0, w / 2], [hx + w, hy + w, w / 2]),
        ([hx + w / 2, 0, h / 2], [w / 2, hy + w, h / 2]),
        ([-hx - w / 2, 0, h / 2], [w / 2, hy + w, h / 2]),
        ([0, hy + w / 2, h / 2], [hx, w / 2, h / 2]),
        ([0, -hy - w / 2, h / 2], [hx, w / 2, h / 2]),
    ]


def add_bin(scene: sapien.Scene, spec: BinSpec, friction: float = 0.5) -> sapien.Entity:
    """Static bin: floor plus four walls (segmentation id 0, like the ground)."""
    b = scene.create_actor_builder()
    mat = physx.PhysxMaterial(friction, friction, 0.0)
    rmat = srender.RenderMaterial(base_color=[0.25, 0.3, 0.35, 1])
    for p, half in bin_boxes(spec):
        b.add_box_collision(sapien.Pose(p), half, material=mat)
        b.add_box_visual(sapien.Pose(p), half, material=rmat)
    b.set_name("bin")
    return b.build_static(name="bin")


def flat_mesh_arrays(m):
    """Flat-shaded triangle arrays of a trimesh: vertices unmerged so that rendered normals
    are the true face normals of the mesh (smoothed vertex normals would bend them at every
    edge)."""
    v = np.asarray(m.vertices[m.faces.reshape(-1)], np.float32)
    f = np.arange(len(v), dtype=np.uint32).reshape(-1, 3)
    n = np.repeat(np.asarray(m.face_normals, np.float32), 3, axis=0)
    return v, f, n


#: m/s: the fastest PhysX may push two interpenetrating bodies apart. Its default
#: (1e32) let the overlaps of a settled pile (sleeping, slightly interpenetrating bodies)
#: resolve explosively once a pick woke them: in the twin's level-2 scene 1000 the first
#: approach and lift flung 7 objects off the table, up to 6 m away. 0.5 m/s separates
#: them within a few steps and flings none there
MAX_DEPENETRATION_VELOCITY = 0.5


def _dynamic_body() -> physx.PhysxRigidDynamicComponent:
    body = physx.PhysxRigidDynamicComponent()
    body.set_max_depenetration_velocity(MAX_DEPENETRATION_VELOCITY)
    return body


def build_object(
    scene: sapien.Scene,
    spec: ObjectSpec,
    pose: sapien.Pose,
    density: float,
    friction: float,
    name: str,
) -> sapien.Entity:
    """A dynamic rigid body with CoACD collision parts (or the convex pieces the model is
    made of, ``spec.parts``), whose mass is ``density`` times the
    mesh's true volume (the hulls overshoot concave surfaces, so PhysX's own mass from the
    parts is rescaled, inertia with it)."""
    parts = convex_parts(spec.mesh, spec.key, spec.parts)
    mat = physx.PhysxMaterial(friction, friction, 0.0)
    body = _dynamic_body()
    one = np.ones(3, np.float32)
    for verts in parts:
        shape = physx.PhysxCollisionShapeConvexMesh(vertices=verts, scale=one, material=mat)
        shape.set_density(density)
        body.attach(shape)
    visual = _visual(spec.mesh, spec.rgba)
    ent = sapien.Entity()
    ent.set_name(name)
    ent.add_component(body)
    ent.add_component(visual)
    ent.set_pose(pose)
    scene.add_entity(ent)
    target, auto = density * spec.volume, float(body.mass)
    if auto > 0:
        inertia = np.asarray(body.inertia, np.float32) * (target / auto)
        body.set_mass(target)
        body.set_inertia(inertia)
    return ent


def add_picture_plate(
    scene: sapien.Scene,
    picture: np.ndarray,
    extent: tuple[float, float, float, float],
    name: str = "picture",
) -> sapien.Entity:
    """A printed sheet (a calibration board, a tag) as a visual-only entity: ``picture``
    (H,W) or (H,W,3) uint8 covers the rectangle ``extent`` = (x0, y0, x1, y1) m of the
    entity's z = 0 plane, pixel (u, v) centred at (x0 + (u + 0.5) (x1 - x0) / W, y0 + (v +
    0.5) (y1 - y0) / H). The frame is OpenCV's board frame: x right and y down in the
    picture, z into the sheet; the printed side faces -z. It has no collision shape: it
    is paper on something else's surface (the caller keeps it on that surface)."""
    img = np.asarray(picture)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or min(img.shape[:2]) < 2:
        raise ValueError(f"picture must be (H,W) or (H,W,3) uint8, got {img.dtype} {img.shape}")
    rgb = np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img[..., :3]
    rgba = np.ascontiguousarray(np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)]))
    levels = int(np.log2(max(rgba.shape[:2]))) + 1  # mipmaps: no aliasing when far
    tex = srender.RenderTexture2D(
        rgba, "R8G8B8A8Unorm", mipmap_levels=levels, address_mode="edge", srgb=True
    )
    mat = srender.RenderMaterial(base_color=[1.0, 1.0, 1.0, 1.0], roughness=0.9)
    mat.base_color_texture = tex
    x0, y0, x1, y1 = map(float, extent)
    v = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], np.float32)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    nrm = np.tile(np.float32([0, 0, -1]), (4, 1))
    tri = np.array([[0, 2, 1], [0, 3, 2]], np.uint32)  # wound to face -z
    body = srender.RenderBodyComponent()
    body.attach(srender.RenderShapeTriangleMesh(v, tri, nrm, uv, mat))
    ent = sapien.Entity()
    ent.name = name
    ent.add_component(body)
    scene.add_entity(ent)
    return ent


def _visual(mesh, rgba) -> srender.RenderBodyComponent:
    v, f, n = flat_mesh_arrays(mesh)
    visual = srender.RenderBodyComponent()
    rmat = srender.RenderMaterial(base_color=list(rgba), roughness=0.7)
    visual.attach(srender.RenderShapeTriangleMesh(v, f, n, np.zeros((len(v), 2), np.float32), rmat))
    return visual


def _add_entity(scene, name, body, mesh, rgba, pose) -> sapien.Entity:
    ent = sapien.Entity()
    ent.set_name(name)
    ent.add_component(body)
    ent.add_component(_visual(mesh, rgba))
    ent.set_pose(pose or sapien.Pose())
    scene.add_entity(ent)
    return ent


def add_fixed_mesh(
    scene: sapien.Scene,
    mesh,
    friction: float,
    name: str,
    rgba=(0.85, 0.85, 0.8, 1.0),
    pose: sapien.Pose | None = None,
) -> sapien.Entity:
    """A static body whose collision shape is the triangle mesh itself (PhysX allows a
    non-convex mesh on a static body: grooves, holes and dimples stay exact), e.g. a
    testboard taped to the table. ``mesh``: a trimesh in the entity's frame (m)."""
    mat = physx.PhysxMaterial(friction, friction, 0.0)
    body = physx.PhysxRigidStaticComponent()
    body.attach(
        physx.PhysxCollisionShapeTriangleMesh(
            np.asarray(mesh.vertices, np.float32),
            np.asarray(mesh.faces, np.uint32),
            np.ones(3, np.float32),
            mat,
        )
    )
    return _add_entity(scene, name, body, mesh, rgba, pose)


def add_convex_body(
    scene: sapien.Scene,
    mesh,
    density: float,
    friction: float,
    name: str,
    rgba=(0.8, 0.6, 0.3, 1.0),
    pose: sapien.Pose | None = None,
) -> sapien.Entity:
    """A dynamic body whose collision shape is the convex hull of ``mesh`` (for parts that
    are convex: blocks, plates), of ``density`` kg/m^3. ``mesh`` in the entity's frame (m)."""
    hull = mesh.convex_hull
    mat = physx.PhysxMaterial(friction, friction, 0.0)
    body = _dynamic_body()
    shape = physx.PhysxCollisionShapeConvexMesh(
        vertices=np.asarray(hull.vertices, np.float32), scale=np.ones(3, np.float32), material=mat
    )
    shape.set_density(density)
    body.attach(shape)
    return _add_entity(scene, name, body, mesh, rgba, pose)
