"""How well the planner's arm spheres cover the arm: for each link with spheres
(``collision_spheres`` of ``deploy/assets/fetch_suction.yaml``), how far the surface of
its URDF collision meshes lies outside the union of all the arm's spheres, over the home
pose and random joint positions within the limits (seeded); and how far the link's own
spheres reach past its mesh (a sphere reaching further refuses paths the arm clears).

The planner clears the cloud by ``PlanConfig.clearance`` (1 cm) beyond the spheres: a
surface further out than that can strike what the check passed. Found by a transit that
drove the forearm into the bin's rim at 281 N while its planned spheres cleared the rim's
points by 9 mm or more (twin, level-2 bin 1005, attempt 38, code da88542, 2026-12-25).

    .venv/bin/python benchmarks/bench_arm_cover.py [--poses 20] [--spacing 0.005]

Prints a table per link: the surface's worst and 99th-percentile distance outside the
spheres, the share of it more than the clearance outside, and the link's spheres' reach
past its mesh (worst and median over points on the spheres' union outside the mesh).

The spheres on the links' x axes set by hand until 2026-12-25 (19 in all): 19-37 % of the
shoulder's to wrist's surface more than 1 cm out, worst 60 mm; reach past the meshes up
to 84 mm. The fitted ones (``scripts/fit_arm_spheres.py``, 38): worst 8 mm out, reach up
to 15 mm.
"""

from __future__ import annotations

import argparse
import xml.etree.ElementTree as ET

import numpy as np

from deploy.planning.body import link_mesh, link_surface
from deploy.planning.planner import ARM_SPHERES, PlanConfig, arm_spheres, make_planner
from deploy.planning.spheres import outside
from deploy.robot.workspace import load_workspace
from sim.suction.cup import CupSpec


def link_surfaces(urdf, spacing: float) -> dict[str, np.ndarray]:
    """Link name -> points (P,3) on its collision meshes, in the link frame, about
    ``spacing`` m apart (seeded); links whose collision is not a mesh are skipped."""
    root = ET.parse(urdf).getroot()
    out = {}
    for name in ARM_SPHERES:
        link = next(ln for ln in root.iter("link") if ln.get("name") == name)
        local = link_surface(link, spacing, seed=0, least=200)
        if local is not None:
            out[name] = local
    return out


def reach_past(urdf, name: str, seed: int = 0) -> np.ndarray:
    """(P,) m points on the surface of link ``name``'s sphere union lie outside its mesh."""
    import trimesh

    link = next(ln for ln in ET.parse(urdf).getroot().iter("link") if ln.get("name") == name)
    mesh = link_mesh(link)
    sph = np.array(ARM_SPHERES[name])
    u = np.random.default_rng(seed).normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    pts = (sph[:, None, :3] + u[None] * sph[:, None, 3:]).reshape(-1, 3)
    pts = pts[outside(pts, sph) > -1e-9]  # on the union's surface
    pts = pts[~mesh.contains(pts)]
    if not len(pts):
        return np.zeros(1)
    return -trimesh.proximity.ProximityQuery(mesh).signed_distance(pts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--poses", type=int, default=20, help="random joint positions besides home")
    ap.add_argument("--spacing", type=float, default=0.005, help="m between surface samples")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    from deploy.robot.fetch_model import suction_fetch

    cup = CupSpec()
    ws = load_workspace()
    planner = make_planner(ws, cup)
    kin, clearance = planner.kin, PlanConfig().clearance
    urdf = suction_fetch(cup).urdf
    surfaces = link_surfaces(urdf, a.spacing)
    lo, hi = planner.limits.bounds[:, 0], planner.limits.bounds[:, 1]
    rng = np.random.default_rng(a.seed)
    qs = np.vstack([np.asarray(ws.home)[None], rng.uniform(lo, hi, (a.poses, len(lo)))])
    poses = kin.link_poses(qs)
    centres, radii = arm_spheres(kin, qs)
    print(
        f"{len(qs)} poses (home and {a.poses} random), surface samples ~{a.spacing * 1e3:.0f} mm apart"
    )
    print(
        "| link | spheres | surface points | worst outside the spheres (mm) | 99th percentile (mm) "
        "| share > clearance | reach past the mesh: worst / median (mm) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, local in surfaces.items():
        worst, p99, share = [], [], []
        for k in range(len(qs)):
            m = poses[name][k]
            w = local @ m[:3, :3].T + m[:3, 3]
            out = (np.linalg.norm(w[:, None] - centres[k][None], axis=2) - radii[k][None]).min(
                axis=1
            )
            worst.append(out.max())
            p99.append(np.percentile(out, 99))
            share.append(np.mean(out > clearance))
        past = reach_past(urdf, name)
        print(
            f"| {name} | {len(ARM_SPHERES[name])} | {len(local)} | {max(worst) * 1e3:.1f} | "
            f"{max(p99) * 1e3:.1f} | {np.mean(share):.1%} | {past.max() * 1e3:.0f} / "
            f"{np.median(past) * 1e3:.0f} |"
        )
    missing = sorted(set(ARM_SPHERES) - set(surfaces))
    if missing:
        print(f"not meshes (not measured): {', '.join(missing)}")


if __name__ == "__main__":
    main()
