"""Which procedural object models a suction cup can pick at all (sim.objects.screen): the
share of drops alone on a flat table, from random orientations, that come to rest with a
spot the cup seals and reaches; per model and per category, and which pass the screen the
twin's Table III presets use.

  .venv/bin/python benchmarks/pickable_objects.py [--drops 8] [--min-share 0.5] [--cup bellows_15mm]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import defaultdict

from sim.objects.library import load_library
from sim.objects.screen import ScreenConfig, pickable_share
from sim.suction.cup import load_cup


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--drops", type=int, default=ScreenConfig.drops)
    ap.add_argument("--min-share", type=float, default=ScreenConfig.min_share)
    ap.add_argument("--cup", default="bellows_15mm")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    cfg = ScreenConfig(min_share=a.min_share, drops=a.drops, seed=a.seed)
    cup = load_cup(a.cup)
    lib = load_library("procedural", seed=0)
    by_cat = defaultdict(list)
    print(
        f"cup {cup.name} (radius {cup.radius * 1000:.0f} mm), {cfg.drops} drops per model, seed {cfg.seed}"
    )
    print("\n| level | model | pickable share | passes | s |\n| --- | --- | ---: | --- | ---: |")
    seconds = []
    for spec in lib:
        t0 = time.perf_counter()
        share = pickable_share(spec, cup, cfg)
        seconds.append(time.perf_counter() - t0)
        by_cat[(spec.level, spec.category)].append(share)
        ok = "yes" if share >= cfg.min_share else "no"
        print(
            f"| {spec.level} | {spec.name} ({spec.source}) | {share:.2f} | {ok} | {seconds[-1]:.1f} |",
            flush=True,
        )
    print("\n| level | category | models passing | mean share |\n| --- | --- | ---: | ---: |")
    for (lvl, cat), v in by_cat.items():
        n = sum(s >= cfg.min_share for s in v)
        print(f"| {lvl} | {cat} | {n} / {len(v)} | {statistics.mean(v):.2f} |")
    for lvl in sorted({k[0] for k in by_cat}):
        v = [s for k, vs in by_cat.items() if k[0] == lvl for s in vs]
        print(f"level {lvl}: {sum(s >= cfg.min_share for s in v)} of {len(v)} models pass")
    print(f"median {statistics.median(seconds):.2f} s per model (CoACD parts cached)")


if __name__ == "__main__":
    main()
