"""How often the policy's ranked grasps seal on the true meshes, at the first look of a
twin run: the loop's own perception (``take_look``, ``fuse_looks``, ``rank_views`` with the
run's layer) on a fresh twin of each scene, then every ranked grasp cast along its approach
onto the exact meshes and judged by the 960-ray Sim-Suction seal there, as the twin judges
a cup that reaches the surface. No arm moves: a static check of the first frame.

    python benchmarks/seal_truth.py --preset level2 --seeds 1000-1009 [--policy analytic]
        [--top 20] [--calibration FILE] [--csv out.csv]

Prints, for the ranked grasps the loop would try first (the first ``--top`` of each
frame), how many fail the true seal, by object kind, by what the camera saw there (the
angle between the surface normal and the line of sight, how far the grasp lies inside its
instance's silhouette in px) and by how far the true contact lies from a sharp edge of
the object's mesh. The CSV adds the true seal with the cup turned onto the true normal,
and the strain the policy believed on the observed surface. Used for the level-2 "no
seal" attempts (issue 17).
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import Counter

import numpy as np
from scipy import ndimage

from deploy.cli import PRESET_SCREEN, TWIN_PRESETS, resolve_calibration
from deploy.pick import LoopMemory, PickConfig, fuse_looks, rank_views, take_look
from deploy.planning.planner import make_planner
from deploy.robot.fetch_model import FETCH
from deploy.robot.twin import CalibrationError, SimFetch, TwinConfig
from deploy.views import InstanceFusion
from policy.policies import STRAIN_SIGMAS, get_policy
from policy.segmentation import SegmenterConfig, get_segmenter
from policy.surface import instance_ids, observed_geometry, resolution_at
from sim.grasp import Grasps
from sim.suction import seal

#: m behind the grasp along its approach the true-surface ray starts from
RAY_BACK = 0.03


def seeds_of(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def true_seal(robot: SimFetch, g: Grasps):
    """Per grasp: (true object id hit, strain, ok, reason) of the cup reaching the exact
    surface along its approach from :data:`RAY_BACK` behind the planned contact."""
    geom = robot.geometry()
    a = g.rotation[:, :, 0]
    hits = geom.cast(g.position - RAY_BACK * a, a)
    oid = hits.ids.astype(int)
    contact = g.position + (hits.t[:, None] - RAY_BACK) * a
    ok = np.zeros(len(g), bool)
    strain = np.full(len(g), np.nan)
    why = ["not on an object"] * len(g)
    on = np.flatnonzero((oid > 0) & np.isfinite(hits.t))
    if len(on):
        res = seal.simsuction_seal(geom, Grasps(oid[on], contact[on], g.rotation[on]), robot.cup)
        ok[on] = res.ok
        strain[on] = res.max_strain
        for k, i in enumerate(on):
            why[i] = "ok" if res.ok[k] else seal.REASONS[int(res.reason[k])]
    # the same cup turned onto the true surface's normal there: what the seal would be with
    # the approach estimated without error (the curvature alone)
    aligned = np.full(len(g), np.nan)
    mis = np.full(len(g), np.nan)
    if len(on):
        n = hits.normals[on].astype(np.float64)
        n *= np.sign((n * -a[on]).sum(1, keepdims=True))  # outward, toward the cup
        mis[on] = np.degrees(np.arccos(np.clip((n * -a[on]).sum(1), -1, 1)))
        rot = np.stack([rotation_with_x(-ni) for ni in n])
        res = seal.simsuction_seal(geom, Grasps(oid[on], contact[on], rot), robot.cup)
        aligned[on] = res.max_strain
    edge = np.full(len(g), np.nan)
    for i in on:
        edge[i] = sharp_edge_distance(geom.meshes[oid[i]], contact[i])
    return oid, strain, ok, why, hits.t - RAY_BACK, aligned, mis, edge


#: degrees between two faces' normals that make their shared edge a sharp one
SHARP_DEG = 20.0


def sharp_edge_distance(mesh, point: np.ndarray) -> float:
    """m from ``point`` to the nearest edge of ``mesh`` whose faces meet at more than
    :data:`SHARP_DEG` (a rim, a shoulder's start; a 48-sided cylinder's facets meet at
    7.5 degrees and are not sharp); inf without one."""
    sharp = mesh.face_adjacency_edges[np.degrees(mesh.face_adjacency_angles) > SHARP_DEG]
    if len(sharp) == 0:
        return float("inf")
    a, b = mesh.vertices[sharp[:, 0]], mesh.vertices[sharp[:, 1]]
    ab = b - a
    s = np.clip(((point - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-18), 0, 1)
    return float(np.linalg.norm(a + s[:, None] * ab - point, axis=1).min())


def rotation_with_x(x: np.ndarray) -> np.ndarray:
    """A rotation whose first column is the unit vector ``x``."""
    x = x / np.linalg.norm(x)
    h = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(h, x)
    y /= np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="level2", choices=sorted(TWIN_PRESETS))
    ap.add_argument("--seeds", default="1000-1009")
    ap.add_argument("--policy", default="analytic")
    ap.add_argument("--top", type=int, default=20, help="ranked grasps per frame judged")
    ap.add_argument("--calibration", default="auto")
    ap.add_argument(
        "--rough-sigmas",
        type=float,
        default=None,
        help="analytic: the roughness test's depth sigmas (inf: off; default the policy's)",
    )
    ap.add_argument(
        "--rough-margin",
        type=float,
        default=None,
        help="analytic: m of smooth surface past the lip",
    )
    ap.add_argument("--csv", default=None)
    args = ap.parse_args()
    n, level = TWIN_PRESETS[args.preset]
    cal, lines = resolve_calibration(args.calibration, "sim", FETCH.name)
    print("\n".join(lines), file=sys.stderr)
    cfg = PickConfig(policy=args.policy)
    kw = {} if args.rough_sigmas is None else {"rough_sigmas": args.rough_sigmas}
    if args.rough_margin is not None:
        kw["rough_margin"] = args.rough_margin
    policy = get_policy(cfg.policy, **kw)
    segmenter = get_segmenter(SegmenterConfig("geometric"))
    rows = []
    for seed in seeds_of(args.seeds):
        tc = TwinConfig(
            seed=seed,
            num_objects=n,
            level=level,
            depth_model="carmine",
            calibration=CalibrationError(),
            screen=PRESET_SCREEN,
        )
        robot = SimFetch(tc, None, cal)
        cup = robot.cup
        planner = make_planner(robot.workspace, cup, cfg.plan, robot.description)
        fusion = InstanceFusion(cfg.views.match_radius, cfg.views.min_overlap)
        look = take_look(
            robot, planner, segmenter, robot.workspace.crop, cfg.prompt, fusion, cfg.views, {}
        )
        fused = fuse_looks([look], LoopMemory(), cfg)
        g, scores, _, no_grasp = rank_views([look], fused, policy, cup, cfg, cfg.layer)
        with_grasp = len(np.unique(g.object_id))
        g, scores = g.subset(np.arange(min(args.top, len(g)))), scores[: args.top]
        oid, strain, ok, why, off, aligned, mis, edge = true_seal(robot, g)
        # what the policy believed there: its seal on the observed surface, with and without
        # the sensor's slope allowance
        obs = look.pobs
        geom_obs = observed_geometry(obs, 1, instance_ids(obs))
        tol = STRAIN_SIGMAS * resolution_at(obs, g.position).slope
        believed = seal.simsuction_seal(geom_obs, g, cup, slope_tolerance=tol).max_strain
        raw = seal.simsuction_seal(geom_obs, g, cup).max_strain
        cam = look.obs.cam_to_world
        K = look.obs.K
        sight = cam[:3, 3] - g.position
        sight /= np.linalg.norm(sight, axis=1, keepdims=True)
        normal = -g.rotation[:, :, 0]
        view_deg = np.degrees(np.arccos(np.clip((sight * normal).sum(1), -1, 1)))
        pc = (g.position - cam[:3, 3]) @ cam[:3, :3]
        u = np.round(K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2]).astype(int)
        v = np.round(K[1, 1] * pc[:, 1] / pc[:, 2] + K[1, 2]).astype(int)
        h, w = look.labels.shape
        cat = robot.catalogue()
        for k in range(len(g)):
            iid = int(g.object_id[k])
            inside = ndimage.distance_transform_edt(look.labels == iid)
            px = float(inside[np.clip(v[k], 0, h - 1), np.clip(u[k], 0, w - 1)])
            true_id = int(oid[k])
            rows.append(
                dict(
                    seed=seed,
                    rank=k,
                    score=float(scores[k]),
                    object=cat[true_id]["name"] if true_id in cat else "-",
                    ok=bool(ok[k]),
                    why=why[k],
                    strain=float(strain[k]),
                    view_deg=float(view_deg[k]),
                    tilt_deg=float(np.degrees(np.arccos(np.clip(normal[k, 2], -1, 1)))),
                    inside_px=px,
                    surface_off_mm=float(1000 * off[k]),
                    aligned_strain=float(aligned[k]),
                    misaligned_deg=float(mis[k]),
                    edge_mm=float(1000 * edge[k]),
                    believed_strain=float(believed[k]),
                    raw_strain=float(raw[k]),
                    slope_tol=float(tol[k]),
                )
            )
        robot.close()
        fails = sum(1 for r in rows if r["seed"] == seed and not r["ok"])
        print(
            f"seed {seed}: {len(g)} ranked grasps judged, {fails} fail the true seal; "
            f"{with_grasp} targets with a ranked grasp, {len(no_grasp)} without",
            flush=True,
        )
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            wr = csv.DictWriter(f, fieldnames=list(rows[0]))
            wr.writeheader()
            wr.writerows(rows)
    table(rows)


def table(rows: list[dict]) -> None:
    def line(name, sel):
        n = len(sel)
        bad = sum(1 for r in sel if not r["ok"])
        print(f"| {name} | {n} | {bad} | {100 * bad / max(n, 1):.1f} % |")

    print("\n| ranked grasps | judged | fail the true seal | share |\n|---|---|---|---|")
    line("all", rows)
    line("first of each frame", [r for r in rows if r["rank"] == 0])
    for name in sorted({r["object"].split()[-1] for r in rows}):
        line(f"object {name}", [r for r in rows if r["object"].split()[-1] == name])
    for lo, hi in ((0, 30), (30, 45), (45, 60), (60, 75), (75, 180)):
        line(f"line of sight {lo}-{hi} deg", [r for r in rows if lo <= r["view_deg"] < hi])
    for lo, hi in ((0, 5), (5, 10), (10, 20), (20, 10**6)):
        line(f"{lo}-{hi} px inside the silhouette", [r for r in rows if lo <= r["inside_px"] < hi])
    for lo, hi in ((0, 10), (10, 15), (15, 20), (20, 10**6)):
        line(
            f"true contact {lo}-{hi} mm from a sharp edge",
            [r for r in rows if lo <= r["edge_mm"] < hi],
        )
    print("\nwhy the true seal fails:", dict(Counter(r["why"] for r in rows if not r["ok"])))


if __name__ == "__main__":
    main()
