"""Table IV with ideal and with Carmine depth, side by side (issue 11).

The same scenes (same seeds: same objects, grasps and labels) observed through exact depth
and through the PrimeSense Carmine 1.09 model (sim.depth_model); `policy eval` on both.
Prints one table: top-1 / top-1% / top-5% / top-10% precision per sensing, the frames
where a policy scored every candidate 0 while the oracle seals one of them ("dead"), the
frame count and the median seconds per decision.

Run (the lead's Table IV: 20 held-out scenes x 4 views):
  nice .venv/bin/sim dataset --scenes 20 --seed0 9000 --num-objects 12 --views 8 \\
      --save-views 4 --out runs/t4/ideal
  nice .venv/bin/python benchmarks/bench_carmine_policies.py --ideal runs/t4/ideal \\
      --carmine runs/t4/carmine --max-views 4
A ``--carmine`` folder that does not exist is made from the ideal one: each scene copied,
its saved views sensed as `sim dataset --depth-model carmine` senses them (the same
generator, seeded by the scene's seed; the incidence angles come from the saved float16
normals, so pixels can differ from a generated carmine scene by that rounding), so the
scenes are generated once. An existing one
(e.g. from `sim dataset --depth-model carmine`, same seeds) is used as it is.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
import warnings
from pathlib import Path

import numpy as np

from policy.evaluate import EvalConfig, evaluate, format_table, scene_dirs
from sim.depth_model import sensing_record
from sim.files import atomic_write_text
from sim.scene_dir import read_scene, sense_views


def sensed_copy(ideal: Path, out: Path) -> Path:
    """``out``: every scene of ``ideal`` with its saved views' depth and colour replaced
    by the Carmine model's, recorded in its scene.json; grasps and labels untouched.
    Scenes already copied are kept (rerunning resumes)."""
    for scene in scene_dirs(ideal):
        dest = out / scene.name
        if (dest / "scene.json").is_file():
            continue
        tmp = out / f".{scene.name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(scene, tmp)
        rec = read_scene(tmp)
        if rec.meta.get("sensing", {}).get("depth_model", "ideal") != "ideal":
            raise SystemExit(f"{scene}: not an ideal-depth scene; give an ideal dataset")
        paths = rec.view_paths()
        views = [rec.view(i) for i in range(len(paths))]
        # as generate_scene senses the saved views: one generator, seeded [seed, 2]
        sense_views(views, np.random.default_rng([int(rec.meta["seed"]), 2]))
        for p, v in zip(paths, views, strict=True):
            z = dict(np.load(p))
            z.update(depth=v.depth, rgb=v.rgb)
            np.savez_compressed(p, **z)
        meta = dict(rec.meta, sensing=sensing_record("carmine"))
        meta["generator"] = dict(meta["generator"], depth_model="carmine")
        atomic_write_text(tmp / "scene.json", json.dumps(meta, indent=1))
        tmp.rename(dest)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ideal", type=Path, required=True, help="dataset with exact depth")
    ap.add_argument("--carmine", type=Path, required=True, help="the same scenes, Carmine")
    ap.add_argument("--max-views", type=int, default=2, help="saved views per scene")
    ap.add_argument("--policies", default="analytic,baseline,dexnet")
    ap.add_argument("--json", type=Path, help="also write the full results here")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    if not args.carmine.exists():
        t = time.perf_counter()
        sensed_copy(args.ideal, args.carmine)
        print(f"sensed copy of {args.ideal} in {args.carmine} ({time.perf_counter() - t:.0f} s)")
    cfg = EvalConfig(policies=tuple(args.policies.split(",")), max_views=args.max_views)
    t = time.perf_counter()
    res = evaluate(dict(ideal=args.ideal, carmine=args.carmine), cfg, progress=False)
    wall = time.perf_counter() - t
    n_scenes = len(scene_dirs(args.ideal))
    print(
        f"Table IV, {n_scenes} scenes x {args.max_views} views; sensing: ideal = exact depth, "
        "carmine = sim.depth_model Carmine 1.09 (policies see only the depth image and the "
        "masks; the oracle uses the exact meshes)"
    )
    print(format_table(res))
    print(
        f"({wall:.0f} s; dead = frames where every candidate scored 0 while the oracle "
        "seals at least one, per set: ideal/carmine; frames and s/decision of the ideal set)"
    )
    if args.json:
        atomic_write_text(args.json, json.dumps(res))


if __name__ == "__main__":
    main()
