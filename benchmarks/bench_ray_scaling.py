"""Dataset generation throughput: the local process pool against Ray, 1 and 2 workers.

Each run makes the same ``--scenes`` scenes (seeds from ``--seed0``) with `sim dataset`
into a fresh folder and is timed end to end (start-up included), so the table's ratio is
what a second worker buys on this machine; a Ray cluster of N cores scales the same way
while scenes outnumber workers (scenes are independent). Prints scenes per minute.

Run: .venv/bin/python benchmarks/bench_ray_scaling.py [--scenes 4] [--seed0 30000]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SIM = str(Path(sys.executable).with_name("sim"))


def run(out: Path, scenes: int, seed0: int, workers: int, ray: bool, extra: list[str]) -> float:
    cmd = [SIM, "dataset", "--scenes", str(scenes), "--seed0", str(seed0), "--out", str(out)]
    cmd += ["--workers", str(workers), "--json", *extra]
    if ray:
        cmd += ["--ray", "local"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    t = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{r.stderr[-2000:]}")
    done = json.loads(r.stdout.strip().splitlines()[-1])
    n = done["generated"]
    if n != scenes:
        print(f"warning: {n} of {scenes} scenes made", file=sys.stderr)
    return wall


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--seed0", type=int, default=30000)
    args, extra = ap.parse_known_args()
    extra = extra or ["--level", "mix", "--no-bin", "--num-objects", "1-20", "--views", "32"]
    extra += ["--depth-model", "carmine"]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, workers, ray in (("pool", 1, False), ("ray", 1, True), ("ray", 2, True)):
            wall = run(Path(tmp) / f"{name}{workers}", args.scenes, args.seed0, workers, ray, extra)
            rows.append((name, workers, wall))
    base = rows[1][2]
    print(f"{args.scenes} scenes ({' '.join(extra)}), wall time including start-up")
    print(f"{'runner':<8} {'workers':>7} {'wall (s)':>9} {'scenes/min':>11} {'vs ray 1':>9}")
    for name, workers, wall in rows:
        print(
            f"{name:<8} {workers:>7} {wall:>9.1f} {60 * args.scenes / wall:>11.2f} {base / wall:>8.2f}x"
        )


if __name__ == "__main__":
    main()
