"""The robot's own body (base, torso, head) for the arm's self-collision check.

mplib checks the arm against the whole robot's meshes; our arm is spheres fitted to its meshes
(:data:`deploy.planning.planner.ARM_SPHERES`), so the body is kept as what it is in the
URDF: the collision meshes of the links the description names (``body_links``), sampled
about every centimetre on their surfaces and held in one KD-tree per chain link that
carries them. A sphere clears the body when no sampled point lies within its radius. A
box or cylinder model was tried first: over the 27 configurations of 24 benchmark plans it
refused, the twin's meshes cleared the head by 0.1 to 6.7 cm, so boxes refused plans
that clear the head by 5 cm and more. Sampling leaves gaps of at most ~1 cm, well under
the smallest sphere's radius (2.2 cm).

Links outside the planned chain (the head) are placed on a chain link through the joints
between them, at every combination of the positions the description lists (the head at
pan 0 over the tilts it looks at the table with), and the union is kept.
"""

from __future__ import annotations

import itertools
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from deploy.robot.description import BodyLink

#: m between sampled surface points (about: the samples are random, seeded)
SPACING = 0.01


def _origin(el) -> np.ndarray:
    from deploy.planning.kinematics import _rpy_matrix

    t = np.eye(4)
    if el is not None:
        t[:3, :3] = _rpy_matrix([float(v) for v in el.get("rpy", "0 0 0").split()])
        t[:3, 3] = [float(v) for v in el.get("xyz", "0 0 0").split()]
    return t


def _motion(kind: str, axis: np.ndarray, q: float) -> np.ndarray:
    m = np.eye(4)
    if kind == "prismatic":
        m[:3, 3] = q * axis
    elif kind in ("revolute", "continuous"):
        from scipy.spatial.transform import Rotation

        m[:3, :3] = Rotation.from_rotvec(axis / np.linalg.norm(axis) * q).as_matrix()
    return m


def link_mesh(link):
    """The collision meshes of a URDF ``<link>`` element as one :class:`trimesh.Trimesh` in
    the link's frame, or None where it has none (primitive shapes are not meshes)."""
    import trimesh

    parts = []
    for col in link.iter("collision"):
        mesh_el = col.find("geometry/mesh")
        if mesh_el is None:
            continue
        mesh = trimesh.load(mesh_el.get("filename"), force="mesh")
        parts.append(mesh.apply_transform(_origin(col.find("origin"))))
    if not parts:
        return None
    return parts[0] if len(parts) == 1 else trimesh.util.concatenate(parts)


def link_surface(link, spacing: float = SPACING, seed: int = 0, least: int = 50):
    """(P, 3) points about ``spacing`` m apart (random, seeded; at least ``least`` per
    mesh) on the collision meshes of a URDF ``<link>`` element, in the link's frame; None
    where it has no collision mesh (primitive shapes are not sampled)."""
    import trimesh

    mesh = link_mesh(link)
    if mesh is None:
        return None
    n = max(least, int(mesh.area / spacing**2))
    p, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return p


@dataclass(frozen=True)
class RobotBody:
    """Sampled body points per carrying chain link (in that link's frame), with the name
    of the body link each point belongs to."""

    trees: dict[str, cKDTree]
    names: dict[str, np.ndarray]  #: chain link -> (P,) body link name of each point

    @classmethod
    def from_urdf(cls, urdf: Path, links: dict[str, BodyLink], seed: int = 0) -> RobotBody:
        root = ET.parse(urdf).getroot()
        by_child = {j.find("child").get("link"): j for j in root.iter("joint")}
        pts: dict[str, list[np.ndarray]] = {}
        names: dict[str, list[np.ndarray]] = {}
        for name, spec in links.items():
            link = next((ln for ln in root.iter("link") if ln.get("name") == name), None)
            if link is None:
                raise ValueError(f"body link {name!r} is not in {urdf}")
            local = link_surface(link, SPACING, seed)
            if local is None:
                continue
            parent = spec.parent or name
            chain, cur = [], name  # joints from the parent down to the link
            while cur != parent:
                j = by_child.get(cur)
                if j is None:
                    raise ValueError(f"body link {name!r} does not hang from {parent!r}")
                chain.append(j)
                cur = j.find("parent").get("link")
            chain = chain[::-1]
            listed = dict(spec.joints)
            grids = [listed.get(j.get("name"), (0.0,)) for j in chain]
            for qs in itertools.product(*grids):
                t = np.eye(4)
                for j, q in zip(chain, qs, strict=True):
                    ax = j.find("axis")
                    axis = np.array(
                        [float(v) for v in (ax.get("xyz") if ax is not None else "1 0 0").split()]
                    )
                    t = t @ _origin(j.find("origin")) @ _motion(j.get("type"), axis, q)
                pts.setdefault(parent, []).append(local @ t[:3, :3].T + t[:3, 3])
                names.setdefault(parent, []).append(np.full(len(local), name, dtype=object))
        return cls(
            {k: cKDTree(np.concatenate(v)) for k, v in pts.items()},
            {k: np.concatenate(v) for k, v in names.items()},
        )

    def clearance(self, link_poses: dict[str, np.ndarray], c, r, sphere_links, chain):
        """(N, S) clearance (m, negative: overlap; inf: not checked) of spheres ``c``
        (N,S,3), ``r`` (N,S) from the body, and the body link nearest each; a carrying
        link is checked against the spheres of links three or more along ``chain`` from
        it (the shoulder sits against the torso by construction)."""
        best = np.full(c.shape[:2], np.inf)
        which = np.full(c.shape[:2], "", dtype=object)
        idx = np.array([chain.index(s) for s in sphere_links])
        for link, tree in self.trees.items():
            far = np.abs(idx - chain.index(link)) >= 3
            if not far.any():
                continue
            m = np.broadcast_to(link_poses[link], (len(c), 4, 4))
            local = np.einsum("nji,nsj->nsi", m[:, :3, :3], c[:, far] - m[:, None, :3, 3])
            d, k = tree.query(local.reshape(-1, 3), distance_upper_bound=float(r.max()) + 0.05)
            gap = d.reshape(local.shape[:2]) - r[:, far]
            sub_best, sub_which = best[:, far], which[:, far]
            closer = gap < sub_best
            sub_best[closer] = gap[closer]
            kk = np.minimum(k.reshape(local.shape[:2]), len(self.names[link]) - 1)
            sub_which[closer] = self.names[link][kk[closer]]
            best[:, far], which[:, far] = sub_best, sub_which
        return best, which


@lru_cache(maxsize=8)
def robot_body(urdf: str, links: tuple[tuple[str, BodyLink], ...]) -> RobotBody:
    """The :class:`RobotBody` of a URDF file (built once per file)."""
    return RobotBody.from_urdf(Path(urdf), dict(links))
