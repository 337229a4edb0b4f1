"""Could a perfect observer pick what a pick-all run left? The run's twin rebuilt, its
logged plans executed again in order (the loop's own sequence, as ``deploy replay
--execute``), then every object still in the workspace checked on its exact mesh.

    python benchmarks/left_oracle.py runs/deploy/.../level2/scene000.mcap [...] [--tilt 60]

Per object left: candidates on its exact surface (mesh samples whose approach is within
``--tilt`` degrees of straight down, the cup radius' spacing), the Sim-Suction seal on
the exact scene (rays onto another object or off the object fail) and the cup's
collision check. An object with a spot that passes both could be sealed as it lies; one
without needs the pile to change (a nudge, a topple) or another cup. Whether it was in
the run's last frame (the renderer's masks) says if a camera could have seen it.
The dynamics (the lift) is not run: this is the static bound. Prints a markdown table.
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np
import trimesh

from deploy.log.replay import _split, logged_run, logged_workspace
from deploy.log.trial_log import read_trials
from deploy.pick import execute_pick
from deploy.planning.planner import make_planner
from sim.cloud import Cloud
from sim.suction import seal
from sim.suction.collision_check import collision_check
from sim.suction.cup import CupSpec
from sim.suction.sampling import sample_candidates


def exact_candidates(geom, oids, cup, tilt_deg: float, n: int = 4000, seed: int = 0):
    """Candidates on the exact surfaces of ``oids``, approach within ``tilt_deg`` of down."""
    rng = np.random.default_rng(seed)
    pts, nrm, seg = [], [], []
    for oid in oids:
        m = geom.meshes[oid]
        p, f = trimesh.sample.sample_surface(m, n, seed=int(rng.integers(1 << 31)))
        nn = np.asarray(m.face_normals)[f]
        up = nn[:, 2] >= np.cos(np.radians(tilt_deg))
        pts.append(p[up]), nrm.append(nn[up]), seg.append(np.full(int(up.sum()), oid))
    if not pts:
        return None
    p, nn, s = (np.concatenate(a) for a in (pts, nrm, seg))
    cloud = Cloud(
        p.astype(np.float32),
        nn.astype(np.float32),
        s.astype(np.int32),
        np.zeros((len(p), 3), np.uint8),
        np.zeros(len(p), np.int16),
    )
    return sample_candidates(cloud, cup.radius, per_object=512, seed=seed)


def check_log(path: str, tilt: float) -> list[dict]:
    from deploy.robot.twin import SimFetch

    tf = read_trials(path)
    meta = tf.metadata
    cup = CupSpec(**meta["cup"])
    run = logged_run(meta, path)
    planner = make_planner(logged_workspace(meta, path), cup)
    twin = SimFetch(run.twin, cup, None)  # the believed camera does not move objects
    same = 0
    moved = [r for r in tf.attempts if r.planned is not None]
    for rec in moved:
        out = execute_pick(
            twin,
            _split(rec.planned, rec.timings),
            planner,
            run.pick.lift_check,
            oracle=twin,
            object_id=rec.object_id,
            slip_strain=run.pick.slip_strain,
        )
        same += out.success == rec.success
    last = tf.attempts[-1].observation.seg if tf.attempts else None
    seen = set() if last is None else set(np.unique(last[last > 0]).tolist())
    left = sorted(twin.on_table())
    geom = twin.geometry()
    cand = exact_candidates(geom, left, cup, tilt)
    rows = []
    if cand is not None and len(cand):
        col = collision_check(geom, cand, cup)
        ss = seal.simsuction_seal(geom, cand, cup)
        ok = col.ok & ss.ok
    for oid in left:
        m = np.zeros(0, bool) if cand is None else cand.object_id == oid
        reasons = Counter(seal.REASONS[int(r)] for r in ss.reason[m]) if m.any() else {}
        rows.append(
            dict(
                scene=path,
                object=oid,
                name=twin.object_name(oid),
                seen=oid in seen,
                candidates=int(m.sum()),
                passing=int(ok[m].sum()) if m.any() else 0,
                seal_ok=int(ss.ok[m].sum()) if m.any() else 0,
                top_reason=max(reasons, key=reasons.get) if reasons else "-",
            )
        )
    print(
        f"{path}: {len(moved)} attempts re-executed, {same} with the logged outcome; "
        f"{len(left)} objects left",
        flush=True,
    )
    twin.close()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("logs", nargs="+")
    ap.add_argument("--tilt", type=float, default=60.0, help="deg from straight down")
    ap.add_argument("--per-object", action="store_true", help="a row per object left")
    a = ap.parse_args()
    rows = [r for p in a.logs for r in check_log(p, a.tilt)]
    if a.per_object:
        print(
            "| scene | object | seen | candidates | seal ok | seal + collision ok | most common seal verdict |"
        )
        print("|---|---|---|---:|---:|---:|---|")
        for r in rows:
            print(
                f"| {r['scene'].rsplit('/', 1)[-1]} | {r['object']} {r['name']} | {r['seen']} | "
                f"{r['candidates']} | {r['seal_ok']} | {r['passing']} | {r['top_reason']} |"
            )
    n = len(rows)
    g = sum(r["passing"] > 0 for r in rows)
    s = sum(r["seen"] for r in rows)
    gs = sum(r["passing"] > 0 and r["seen"] for r in rows)
    print()
    print("| objects left | sealable as they lie (exact) | seen in the last frame | both |")
    print("|---:|---:|---:|---:|")
    print(f"| {n} | {g} | {s} | {gs} |")


if __name__ == "__main__":
    main()
