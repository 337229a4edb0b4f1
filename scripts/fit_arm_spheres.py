"""Fit the arm's collision spheres to its URDF collision meshes and print them as the
``collision_spheres`` block of ``deploy/assets/fetch_suction.yaml``
(:func:`deploy.planning.spheres.fit_spheres`; ~40 s on 2 cores).

    .venv/bin/python scripts/fit_arm_spheres.py [--tol 0.008] [--overshoot 0.015]

Links whose collision is a primitive (the suction tool's cylinder) keep the spheres the
description gives them. ``benchmarks/bench_arm_cover.py`` measures the result.
"""

from __future__ import annotations

import argparse
import xml.etree.ElementTree as ET

from deploy.planning.body import link_mesh
from deploy.planning.spheres import fit_spheres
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
    a = ap.parse_args()
    root = ET.parse(suction_fetch(CupSpec()).urdf).getroot()
    print(
        f"collision_spheres:  # fitted by scripts/fit_arm_spheres.py --tol {a.tol} "
        f"--overshoot {a.overshoot} --min-radius {a.min_radius}"
    )
    for name in a.links:
        link = next(ln for ln in root.iter("link") if ln.get("name") == name)
        mesh = link_mesh(link)
        if mesh is not None:
            spheres = fit_spheres(mesh, a.tol, a.overshoot, a.min_radius).tolist()
        elif name in FETCH.collision_spheres:
            spheres = FETCH.collision_spheres[name]
        else:
            raise SystemExit(f"{name}: no collision mesh to fit and no spheres in the description")
        rows = ", ".join("[" + ", ".join(f"{v:.4f}" for v in s) + "]" for s in spheres)
        print(f"  {name}: [{rows}]")


if __name__ == "__main__":
    main()
