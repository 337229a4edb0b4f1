"""Exact scene geometry for ray tests: every object's mesh at its pose, the ground and the
bin, in one Embree scene (open3d's RaycastingScene). All rays of a batch go in one call."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import trimesh

from sim.transforms import pose_to_matrix, transform_points

MISS = -1  #: id of a ray that hit nothing
GROUND = 0  #: id of the ground, the bin and any other background


@dataclass
class RayHits:
    t: np.ndarray  #: float32 (N,) distance along the ray (inf on a miss)
    ids: np.ndarray  #: int32 (N,) object id, 0 background, -1 miss
    normals: np.ndarray  #: float32 (N,3) geometric normal of the hit triangle


class SceneGeometry:
    """Ray casting against the exact meshes of a scene (metres, world frame)."""

    def __init__(
        self,
        meshes: dict[int, trimesh.Trimesh],
        bin_spec: dict | None = None,
        ground_half: float = 5.0,
        solid: bool = True,
        ground_z: float | None = 0.0,
    ):
        """``solid``: the meshes are closed, so points can be tested for lying inside them
        (False for surfaces reconstructed from an observed cloud). ``ground_z``: height of the
        ground plane (None: no plane)."""
        self.meshes = meshes
        self.solid, self.ground_z = solid, ground_z
        self._scene = o3d.t.geometry.RaycastingScene()
        self._solids = o3d.t.geometry.RaycastingScene()  # closed meshes only: inside tests
        self._gid_to_obj: list[int] = []
        for oid, m in sorted(meshes.items()):
            self._add(np.asarray(m.vertices), np.asarray(m.faces), oid)
            if solid:
                self._add_solid(np.asarray(m.vertices), np.asarray(m.faces))
        if ground_z is not None:
            g, z = ground_half, ground_z
            ground_v = np.array([[-g, -g, z], [g, -g, z], [g, g, z], [-g, g, z]], float)
            self._add(ground_v, np.array([[0, 1, 2], [0, 2, 3]]), GROUND)
        if bin_spec:
            for box in _bin_boxes(bin_spec):
                self._add(np.asarray(box.vertices), np.asarray(box.faces), GROUND)
                self._add_solid(np.asarray(box.vertices), np.asarray(box.faces))
        self._lut = np.array(self._gid_to_obj + [MISS], np.int32)

    def _add(self, v: np.ndarray, f: np.ndarray, oid: int) -> None:
        gid = self._scene.add_triangles(
            o3d.core.Tensor(np.asarray(v, np.float32)), o3d.core.Tensor(np.asarray(f, np.uint32))
        )
        assert gid == len(self._gid_to_obj)
        self._gid_to_obj.append(oid)

    def _add_solid(self, v: np.ndarray, f: np.ndarray) -> None:
        self._solids.add_triangles(
            o3d.core.Tensor(np.asarray(v, np.float32)), o3d.core.Tensor(np.asarray(f, np.uint32))
        )

    def inside(self, points: np.ndarray) -> np.ndarray:
        """bool (...): points inside any object or the bin walls, or below the ground."""
        shape = points.shape[:-1]
        q = np.asarray(points, np.float32).reshape(-1, 3)
        below = np.zeros(len(q), bool) if self.ground_z is None else q[:, 2] < self.ground_z
        if not self.solid:
            return below.reshape(shape)
        occ = self._solids.compute_occupancy(o3d.core.Tensor(q)).numpy().astype(bool)
        return (occ | below).reshape(shape)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """Cast rays (unit ``directions``); one Embree call for the whole batch."""
        rays = np.concatenate([origins, directions], axis=-1).reshape(-1, 6).astype(np.float32)
        return self.cast_rays(rays)

    def cast_rays(self, rays: np.ndarray) -> RayHits:
        """Cast prepared (N,6) float32 rays (origin, unit direction)."""
        out = self._scene.cast_rays(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays, np.float32))
        )
        t = out["t_hit"].numpy()
        gid = out["geometry_ids"].numpy().astype(np.int64)
        gid = np.where(gid >= len(self._gid_to_obj), len(self._gid_to_obj), gid)
        return RayHits(t, self._lut[gid], out["primitive_normals"].numpy())

    @classmethod
    def from_record(cls, rec) -> SceneGeometry:
        """From a scene directory opened with :func:`sim.scene_dir.read_scene`."""
        meshes = {}
        for o in rec.objects:
            m = rec.mesh(o)
            q, p = np.array(o["pose_wxyz_xyz"][:4]), np.array(o["pose_wxyz_xyz"][4:])
            meshes[o["id"]] = trimesh.Trimesh(
                transform_points(pose_to_matrix(q, p), m.vertices), m.faces, process=False
            )
        return cls(meshes, rec.meta.get("bin"))

    @classmethod
    def from_clutter(cls, clutter) -> SceneGeometry:
        from dataclasses import asdict

        meshes = {
            o.id: trimesh.Trimesh(
                transform_points(o.pose_matrix(), o.spec.mesh.vertices),
                o.spec.mesh.faces,
                process=False,
            )
            for o in clutter.objects
        }
        return cls(meshes, asdict(clutter.config.bin) if clutter.config.use_bin else None)


def _bin_boxes(b: dict) -> list[trimesh.Trimesh]:
    from sim.world import BinSpec, bin_boxes

    out = []
    for centre, half in bin_boxes(BinSpec(**b)):
        box = trimesh.creation.box(extents=2 * np.asarray(half, float))
        box.apply_translation(centre)
        out.append(box)
    return out
