"""Scene generation speed: settle, render per view, fusion, for 1, 10 and 20 objects.

Run: .venv/bin/python benchmarks/bench_scene.py [--views 32] [--repeats 3]
Prints one table of medians. The first call warms the CoACD cache and SAPIEN's pipeline
compile (once per process); the table reports warm runs only.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

from sim.clutter import ClutterConfig
from sim.objects.library import procedural_library
from sim.scene_dir import SceneGenConfig, generate_scene, write_scene


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--views", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="/tmp/bench_scenes")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    lib = procedural_library(seed=0, per_category=3)
    rows = []
    for n in (1, 10, 20):
        samples = []
        for r in range(args.repeats + 1):  # run 0 warms caches
            cfg = SceneGenConfig(
                clutter=ClutterConfig(seed=100 + r % 2, num_objects=n, level="mix"),
                views=args.views,
            )
            t0 = time.perf_counter()
            gen = generate_scene(cfg, lib)
            t1 = time.perf_counter()
            write_scene(gen, args.out)
            t2 = time.perf_counter()
            if r:
                samples.append(
                    (
                        gen.timings["settle"],
                        gen.timings["render"] / args.views,
                        gen.timings["fuse"],
                        t2 - t1,
                        t1 - t0,
                        t2 - t0,
                        len(gen.cloud),
                    )
                )
        med = [statistics.median(s[i] for s in samples) for i in range(7)]
        rows.append((n, *med))
    print(
        f"{'objects':>7} {'settle s':>9} {'render/view s':>13} {'fuse s':>7} {'write s':>8} {'generate s':>10} {'total s':>8} {'points':>8}"
    )
    for n, settle, per_view, fuse, write, gen, total, pts in rows:
        print(
            f"{n:>7} {settle:>9.2f} {per_view:>13.3f} {fuse:>7.2f} {write:>8.2f} {gen:>10.2f} {total:>8.2f} {int(pts):>8}"
        )
    print(
        f"({args.views} views at 640x480, medians of {args.repeats} warm runs; render includes SAPIEN's one-off pipeline compile only in the first scene of a process)"
    )


if __name__ == "__main__":
    main()
