"""Fit the arm's collision spheres to its URDF collision meshes and print them as the
``collision_spheres`` block of ``deploy/assets/fetch_suction.yaml``
(:func:`deploy.planning.spheres.fit_spheres`), with the ``self_collision_ignore`` block: the
pairs of links two apart (two joints between them, which random joint positions sample
densely) whose meshes stay ``--within`` apart or more over random joint positions
(:func:`deploy.planning.spheres.closest_approach`).
~2 min on 2 cores.

    .venv/bin/python scripts/fit_arm_spheres.py [--tol 0.008] [--overshoot 0.015]

Links whose collision is a primitive (the suction tool's cylinder) keep the spheres the
description gives them. ``benchmarks/bench_arm_cover.py`` measures the result.
"""

from __future__ import annotations

import argparse
import xml.etree.ElementTree as ET

import numpy as np

from deploy.planning.body import link_mesh
from deploy.planning.spheres import closest_approach, fit_spheres
from deploy.robot.fetch_model import FETCH, suction_fetch
from sim.suction.cup import CupSpec

#: the arm's links the planner checks: from the shoulder out (the shoulder pan link sits
#: on the torso, inside the body check's reach of it)
LINKS = (
    "shoulder_lift_link",
    "upperarm_roll_link",
    "elbow_flex_link",
    "forearm_roll_link",
    "wrist_flex_link",
    "wrist_roll_link",
    "gripper_link",
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tol", type=float, default=0.008, help="m a surface point may be outside")
    ap.add_argument("--overshoot", type=float, default=0.015, help="m past the nearest surface")
    ap.add_argument("--min-radius", type=float, default=0.025, help="m, the smallest sphere")
    ap.add_argument("--links", nargs="+", default=list(LINKS), help="the links modelled")
    ap.add_argument("--within", type=float, default=0.01, help="m: pairs closer are checked")
    ap.add_argument("--poses", type=int, default=20000, help="random joint positions sampled")
    a = ap.parse_args()
    from deploy.planning.body import link_surface
    from deploy.planning.kinematics import FetchKinematics

    root = ET.parse(suction_fetch(CupSpec()).urdf).getroot()
    surfaces, fitted = {}, set()
    print(f"sphere_tol: {a.tol}  # m the meshes may lie outside the spheres")
    print(
        f"collision_spheres:  # fitted by scripts/fit_arm_spheres.py --tol {a.tol} "
        f"--overshoot {a.overshoot} --min-radius {a.min_radius}"
    )
    for name in a.links:
        link = next(ln for ln in root.iter("link") if ln.get("name") == name)
        mesh = link_mesh(link)
        if mesh is not None:
            spheres = fit_spheres(mesh, a.tol, a.overshoot, a.min_radius).tolist()
            fitted.add(name)
        elif name in FETCH.collision_spheres:
            spheres = FETCH.collision_spheres[name]
        else:
            raise SystemExit(f"{name}: no collision mesh to fit and no spheres in the description")
        rows = ", ".join("[" + ", ".join(f"{v:.4f}" for v in s) + "]" for s in spheres)
        print(f"  {name}: [{rows}]")
        pts = None if mesh is None else link_surface(link, 0.01, seed=0, least=100)
        surfaces[name] = pts if pts is not None else np.array(spheres)
    bounds = FETCH.limits().bounds
    kin = FetchKinematics(suction_fetch(CupSpec()), np.eye(4), bounds)
    gaps = closest_approach(kin, surfaces, bounds, a.poses)
    names = list(surfaces)
    print(
        f"self_collision_ignore:  # links two apart whose meshes stayed {a.within} m apart or "
        f"more over {a.poses} random joint positions (scripts/fit_arm_spheres.py)"
    )
    for (x, y), g in gaps.items():
        if names.index(y) - names.index(x) == 2 and g >= a.within and x in fitted and y in fitted:
            print(f"  - [{x}, {y}]  # closest {g * 1e3:.0f} mm")
    print(
        "# the closest pairs: "
        + ", ".join(
            f"{x} - {y} {g * 1e3:.0f} mm"
            for (x, y), g in sorted(gaps.items(), key=lambda t: t[1])[:4]
        )
    )


if __name__ == "__main__":
    main()
