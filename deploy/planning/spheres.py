"""Fitting collision spheres to a link's collision mesh.

The planner checks the arm as spheres against the cloud (a KD-tree query per sphere); the
spheres were once a few per link on the link's x axis, sized by hand, and left a third of
the shoulder's, forearm's and wrist's URDF collision surface more than the 1 cm clearance
outside them (``benchmarks/bench_arm_cover.py``): a forearm struck the bin's rim at 281 N on
a path whose spheres cleared the rim's points by 9 mm.

:func:`fit_spheres` covers the mesh's surface: every surface sample ends within ``tol`` of
some sphere, and no sphere reaches more than ``overshoot`` past the surface nearest its
centre (each sphere's radius is its centre's distance to the surface plus ``overshoot``).
Centres are drawn from a grid inside the (watertight) mesh, and picked greedily, each the
one covering most of what is left uncovered (the classic greedy set cover). Written here
because no maintained Python package fits sphere sets to meshes (cuRobo's fitter needs
CUDA and a GPU; the sphere-tree tools of Bradshaw and O'Sullivan are C++ programs of 2004).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from sim.errors import ConfigError


def fit_spheres(
    mesh,
    tol: float = 0.008,
    overshoot: float = 0.015,
    min_radius: float = 0.025,
    grid: float = 0.005,
    spacing: float = 0.003,
    seed: int = 0,
) -> np.ndarray:
    """(K, 4) spheres ``[x, y, z, radius]`` (m, the mesh's frame) whose union holds every
    point of ``mesh``'s surface within ``tol``, each reaching at most ``overshoot`` past
    the surface nearest its centre and at least ``min_radius`` in radius (the planner's
    check step must stay under the smallest). ``mesh``: a watertight :class:`trimesh.Trimesh`;
    ``grid``: m between candidate centres; ``spacing``: m between the surface samples the
    cover is judged on."""
    import trimesh

    if not mesh.is_watertight:
        raise ConfigError(
            "fit_spheres needs a watertight mesh (its inside picks the centres); "
            "repair it first (trimesh.repair.fill_holes) or give the link a convex hull"
        )
    n = max(500, int(mesh.area / spacing**2))
    surface, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    lo, hi = mesh.bounds
    axes = [np.arange(a + grid / 2, b, grid) for a, b in zip(lo, hi, strict=True)]
    cand = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    cand = cand[mesh.contains(cand)]
    depth, _ = cKDTree(surface).query(cand)
    radius = depth + overshoot
    keep = radius >= min_radius
    if not keep.any():
        raise ConfigError(
            f"no point inside the mesh is {min_radius - overshoot:.3f} m from its surface: "
            f"lower min_radius ({min_radius} m) or raise overshoot ({overshoot} m)"
        )
    cand, radius = cand[keep], radius[keep]
    covers = cKDTree(surface).query_ball_point(cand, radius + tol)
    cover = np.zeros((len(cand), len(surface)), bool)
    for i, idx in enumerate(covers):
        cover[i, idx] = True
    left = np.ones(len(surface), bool)
    chosen = []
    while left.any():
        gain = cover[:, left].sum(axis=1)
        best = int(np.argmax(gain))
        if gain[best] == 0:
            worst = float(np.max(np.linalg.norm(surface[left] - cand.mean(axis=0), axis=1)))
            raise ConfigError(
                f"{left.sum()} surface points (up to {worst:.3f} m from the centre) lie where "
                f"no sphere of radius >= {min_radius} m fits inside the mesh: lower min_radius "
                "or raise overshoot"
            )
        chosen.append(best)
        left &= ~cover[best]
    # a sphere picked early can end up covering only what later ones cover too
    chosen = _prune(cover, chosen)
    return np.column_stack([cand[chosen], radius[chosen]])


def _prune(cover: np.ndarray, chosen: list[int]) -> list[int]:
    """``chosen`` without the spheres whose points all others cover (smallest gain first)."""
    kept = list(chosen)
    for i in sorted(chosen, key=lambda k: cover[k].sum()):
        rest = [k for k in kept if k != i]
        if rest and not (cover[i] & ~cover[rest].any(axis=0)).any():
            kept = rest
    return kept


def outside(points: np.ndarray, spheres: np.ndarray) -> np.ndarray:
    """(P,) how far (m) each point lies outside the union of ``spheres`` (K, 4); <= 0 inside."""
    d = np.linalg.norm(points[:, None] - spheres[None, :, :3], axis=2) - spheres[None, :, 3]
    return d.min(axis=1)


def closest_approach(
    kin, surfaces: dict[str, np.ndarray], bounds: np.ndarray, n: int = 3000, seed: int = 0
) -> dict[tuple[str, str], float]:
    """(link a, link b) -> the least distance (m) between their surfaces over ``n`` random
    joint positions within ``bounds`` (8, 2) (seeded), for links two or more apart in
    ``surfaces`` (link -> (P, 3) points in its frame, chain order; a link given as
    (P, 4) rows [x, y, z, radius] is its spheres). The pairs that stay apart need no
    self-collision check: MoveIt's setup assistant disables such "never in collision"
    pairs the same way, by sampling."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(bounds[:, 0], bounds[:, 1], (n, len(bounds)))
    poses = kin.link_poses(q)
    links = list(surfaces)
    out = {}
    for a_i, a in enumerate(links):
        sa = surfaces[a]
        tree, ra = cKDTree(sa[:, :3]), (sa[:, 3] if sa.shape[1] == 4 else np.zeros(len(sa)))
        for b in links[a_i + 2 :]:
            sb = surfaces[b]
            rb = sb[:, 3] if sb.shape[1] == 4 else np.zeros(len(sb))
            ma, mb = poses[a], poses[b]
            rot = np.einsum("nji,njk->nik", ma[:, :3, :3], mb[:, :3, :3])
            off = np.einsum("nji,nj->ni", ma[:, :3, :3], mb[:, :3, 3] - ma[:, :3, 3])
            pts = np.einsum("nij,pj->npi", rot, sb[:, :3]) + off[:, None]
            d, k = tree.query(pts.reshape(-1, 3))
            gap = d - ra[k] - np.tile(rb, n)
            out[(a, b)] = float(gap.min())
    return out
