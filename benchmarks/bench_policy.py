"""Time per decision of each training-free policy on a 20-object single-view cloud.

Targets (2 cores): analytic <= 1 s, baseline <= 0.2 s. A decision is the whole policy layer:
candidates, poses, safety margins, scores, ranking (the observation is built beforehand, as
a camera driver would deliver it).

Run: .venv/bin/python benchmarks/bench_policy.py [--repeats 5] [--seed 300]
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

from policy.layer import LayerConfig, predict
from policy.observation import observation_from_view
from policy.policies import get_policy
from sim.clutter import ClutterConfig
from sim.scene_dir import SceneGenConfig, crop_box, generate_scene
from sim.suction.cup import load_cup


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=300)
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    cup = load_cup()
    cfg = SceneGenConfig(clutter=ClutterConfig(seed=args.seed, num_objects=20), views=1)
    gen = generate_scene(cfg)
    t = time.perf_counter()
    obs = observation_from_view(gen.views[0], crop=crop_box(cfg))
    t_obs = time.perf_counter() - t
    print(f"single view: {len(obs)} points, {len(set(obs.instance.tolist())) - 1} objects seen")
    print(f"observation (back-projection, 2 mm voxels): {t_obs:.3f} s")
    stages = ("sample_pose", "margin", "score", "rank", "total")
    print(f"{'policy':<10}" + "".join(f"{s:>13}" for s in stages) + f"{'ranked':>8}")
    for name in ("analytic", "baseline", "dexnet"):
        pol = get_policy(name)
        runs = [predict(obs, pol, cup, LayerConfig()) for _ in range(args.repeats)]
        med = {s: statistics.median(r.timings[s] for r in runs) for s in stages}
        print(f"{name:<10}" + "".join(f"{med[s]:>12.3f}s" for s in stages) + f"{len(runs[0]):>8d}")
    print(f"({args.repeats} repeats, medians; 2-core CPU)")


if __name__ == "__main__":
    main()
