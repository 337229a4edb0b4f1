"""Suction checks speed: Sim-Suction seal evaluations per second and their ratio to the raw
ray throughput of the same engine on the same rays; DexNet seal, collision, dynamics
trials per second; full annotation time of a 20-object scene.

Run: .venv/bin/python benchmarks/bench_suction.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

from sim.annotate import AnnotateConfig, annotate
from sim.clutter import ClutterConfig
from sim.scene_dir import SceneGenConfig, generate_scene
from sim.suction import seal
from sim.suction.collision_check import q_collision
from sim.suction.cup import load_cup
from sim.suction.dynamics import DynamicsTester
from sim.suction.geometry import SceneGeometry
from sim.suction.sampling import sample_candidates


def med(f, repeats):
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    cup = load_cup()
    gen = generate_scene(SceneGenConfig(clutter=ClutterConfig(seed=100, num_objects=20), views=32))
    geom = SceneGeometry.from_clutter(gen.clutter)
    grasps = sample_candidates(gen.cloud, cup.radius, per_object=32)
    m = len(grasps)
    # the exact rays the seal model casts, precomputed
    rays = seal.seal_rays(grasps, cup)
    t_rays = med(lambda: geom.cast_rays(rays), args.repeats)
    t_seal = med(lambda: seal.simsuction_seal(geom, grasps, cup), args.repeats)
    t_dex = med(lambda: seal.dexnet_seal(geom, grasps, cup), args.repeats)
    t_col = med(lambda: q_collision(geom, grasps, cup), args.repeats)
    bodies = {o.id: o.entity for o in gen.clutter.objects}
    tester = DynamicsTester(gen.clutter.scene, bodies, cup)
    n_dyn = min(40, m)
    t = time.perf_counter()
    for i in range(n_dyn):
        tester.trial(int(grasps.object_id[i]), grasps.position[i], grasps.rotation[i])
    t_dyn = (time.perf_counter() - t) / n_dyn
    t_ann = []
    for r in range(3):
        g = generate_scene(
            SceneGenConfig(clutter=ClutterConfig(seed=200 + r, num_objects=20), views=32)
        )
        t = time.perf_counter()
        a = annotate(g, cup, AnnotateConfig(per_object=32))
        t_ann.append((time.perf_counter() - t, a.timings["trials"], len(a.grasps)))
    n_rays = m * cup.rings * cup.vertices
    print(f"{'measure':<44} {'value':>12}")
    print(f"{'candidates (20 objects, 32 per object)':<44} {m:>12d}")
    print(f"{'raw rays/s (open3d Embree, same rays)':<44} {n_rays / t_rays:>12.3e}")
    print(f"{'Sim-Suction seal evaluations/s (960 rays)':<44} {m / t_seal:>12.0f}")
    print(f"{'  ratio to raw ray throughput':<44} {t_rays / t_seal:>12.2f}")
    print(f"{'DexNet seal evaluations/s':<44} {m / t_dex:>12.0f}")
    print(f"{'collision checks/s':<44} {m / t_col:>12.0f}")
    print(f"{'dynamics trials/s (lift 10 cm + hold)':<44} {1 / t_dyn:>12.1f}")
    ann = statistics.median(x[0] for x in t_ann)
    print(f"{'full annotation of a 20-object scene (s)':<44} {ann:>12.2f}")
    print(
        f"{'  (median of 3; trials per scene)':<44} {statistics.median(x[1] for x in t_ann):>12.0f}"
    )
    print(f"({args.repeats} repeats, medians; 2-core CPU)")


if __name__ == "__main__":
    main()
