"""Why the objects a pick-all run left got no grasp: one logged attempt's observation, per
visible object, through the policy layer stage by stage.

    python benchmarks/why_left.py runs/deploy/.../scene000.mcap [--attempt -1] [--png out.png]

For each instance the segmenter found in the attempt's first view: candidates, those the
safety margins dropped (ground, neighbour), and of the rest the Sim-Suction seal's verdict
on the observed surface (ok, ray missed: the ring runs off the observed surface; hit
another object: it runs onto a neighbour's; deformed; not smooth under the lip (or past
it, with a ``ROUGH_MARGIN``): a crease the estimate rounds off) and the collision check's. With
``--png``, the depth image and the instance masks with each kept candidate coloured by
its seal verdict. Prints a markdown table. Uses the logged run's layer (the main one, and
the fallback layer where the run has one) and the analytic policy's seal test whatever
the run's policy was.
"""

from __future__ import annotations

import argparse
from collections import Counter
from dataclasses import replace

import numpy as np

from deploy.log.replay import logged_run, logged_workspace
from deploy.log.trial_log import read_trials
from deploy.pick import to_policy_observation
from deploy.planning.planner import make_planner
from policy.layer import KEPT, NEAR_NEIGHBOUR, ON_GROUND, candidate_points, poses, safety_margin
from policy.policies import ROUGH_MARGIN, roughness_tolerance, slope_tolerance
from policy.surface import observed_geometry
from sim.suction import seal
from sim.suction.collision_check import collision_check
from sim.suction.cup import CupSpec


def stages(pobs, cup, layer):
    """Per object id: candidate counts by stage and seal / collision verdicts."""
    idx = candidate_points(pobs, cup, layer)
    cand = poses(pobs, idx, cup.radius, layer.ground_tol)
    why = safety_margin(pobs, cand, cup, layer)
    kept = cand.subset(why == KEPT)
    geom = observed_geometry(pobs, 1, kept.point_ids)
    col = collision_check(geom, kept.grasps, cup)
    rough = roughness_tolerance(pobs, kept)
    ss = seal.simsuction_seal(geom, kept.grasps, cup, slope_tolerance(pobs, kept), rough)
    if ROUGH_MARGIN > 0 and rough is not None and ss.ok.any():  # as the policy asks
        k = np.flatnonzero(ss.ok)
        wide = replace(cup, radius=cup.radius + ROUGH_MARGIN)
        past = k[seal.lip_roughness(geom, kept.grasps.subset(k), wide) > rough[k]]
        ss.ok[past], ss.reason[past] = False, seal.ROUGH
    rows = []
    for o in np.unique(cand.grasps.object_id):
        m, k = cand.grasps.object_id == o, kept.grasps.object_id == o
        reasons = Counter(seal.REASONS[int(r)] for r in ss.reason[k])
        pts = pobs.points[kept.point_ids == o] if k.any() else np.zeros((0, 3))
        ext = pts.max(0) - pts.min(0) if len(pts) else np.zeros(3)
        rows.append(
            dict(
                object=int(o),
                candidates=int(m.sum()),
                ground=int((m & (why == ON_GROUND)).sum()),
                neighbour=int((m & (why == NEAR_NEIGHBOUR)).sum()),
                kept=int(k.sum()),
                collision_fail=int((~col.ok[k]).sum()),
                seal=dict(reasons),
                both_ok=int((col.ok[k] & ss.ok[k]).sum()),
                extent_cm=tuple(round(100 * float(e), 1) for e in ext),
            )
        )
    return rows, kept, ss


def picture(pobs, kept, ss, path):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    v = pobs.view
    d = np.asarray(v.depth, float)
    seg = np.asarray(v.seg)
    c2w, k_mat = np.asarray(v.cam_to_world, float), np.asarray(v.K, float)
    pc = (kept.grasps.position - c2w[:3, 3]) @ c2w[:3, :3]
    u = k_mat[0, 0] * pc[:, 0] / pc[:, 2] + k_mat[0, 2]
    w = k_mat[1, 1] * pc[:, 1] / pc[:, 2] + k_mat[1, 2]
    fig = Figure(figsize=(14, 5.5), dpi=80)
    axes = fig.subplots(1, 2)
    axes[0].imshow(np.where(d > 0, d, np.nan), cmap="viridis")
    axes[0].set_title("depth (white: no return)")
    axes[1].imshow(seg % 20, cmap="tab20")
    axes[1].set_title("instances (segmenter)")
    colours = {seal.OK: "lime", seal.MISS: "red", seal.OTHER_OBJECT: "orange"}
    ys, xs = np.nonzero(seg > 0)
    for ax in axes:
        for code, c in colours.items():
            sel = ss.reason == code
            ax.scatter(u[sel], w[sel], s=10, c=c, label=seal.REASONS[code])
        sel = ~np.isin(ss.reason, list(colours))
        ax.scatter(u[sel], w[sel], s=10, c="magenta", label="deformed / other")
        for o in np.unique(kept.grasps.object_id):
            m = kept.grasps.object_id == o
            ax.text(u[m].mean(), w[m].mean(), str(o), color="white", fontsize=9)
        if len(xs):
            ax.set_xlim(xs.min() - 10, xs.max() + 10)
            ax.set_ylim(ys.max() + 10, ys.min() - 10)
    axes[0].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log")
    ap.add_argument("--attempt", type=int, default=-1, help="index into the attempts (-1: last)")
    ap.add_argument("--png", default=None)
    a = ap.parse_args()
    tf = read_trials(a.log)
    meta = tf.metadata
    cup = CupSpec(**meta["cup"])
    ws = logged_workspace(meta, a.log)
    planner = make_planner(ws, cup)
    pick = logged_run(meta, a.log).pick
    rec = tf.attempts[a.attempt]
    obs = rec.observation
    obs.depth_model = meta.get("sensing", {}).get("depth_model", "ideal")
    pobs = to_policy_observation(obs, rec.instances, ws.crop, planner)
    print(f"{a.log}: attempt {rec.index} ({rec.reason}), first view")
    layers = [("main", pick.layer)] + (
        [("fallback", pick.fallback_layer)] if pick.fallback_layer is not None else []
    )
    for name, layer in layers:
        rows, kept, ss = stages(pobs, cup, layer)
        n_ok = sum(r["both_ok"] > 0 for r in rows)
        print(
            f"\n## {name} layer (margin {layer.margin} m): {n_ok} of {len(rows)} objects keep a grasp"
        )
        print(
            "\n| object | extent cm | candidates | ground | neighbour | kept | collision fail | seal verdicts | pass both |"
        )
        print("| ---: | --- | ---: | ---: | ---: | ---: | ---: | --- | ---: |")
        for r in rows:
            verdicts = ", ".join(f"{k} {v}" for k, v in sorted(r["seal"].items()))
            print(
                f"| {r['object']} | {' x '.join(map(str, r['extent_cm']))} | {r['candidates']} | "
                f"{r['ground']} | {r['neighbour']} | {r['kept']} | {r['collision_fail']} | "
                f"{verdicts} | {r['both_ok']} |"
            )
        if a.png and name == "main":
            picture(pobs, kept, ss, a.png)
            print(f"\npicture: {a.png}")


if __name__ == "__main__":
    main()
