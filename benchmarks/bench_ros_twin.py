"""The same pick-all run on the twin directly and through ROS 2 (issue 13).

Per seed: `deploy pick-all --robot sim` (the loop drives SimFetch in-process), then
`deploy twin-node` in a second process and `deploy pick-all --robot ros2` against it over
DDS on loopback (its own ROS_DOMAIN_ID). Prints, per seed, the attempts and their
outcomes (success, reason) both ways, whether they are the same, and the wall time.

Run: .venv/bin/python benchmarks/bench_ros_twin.py --seeds 1 2 3 --num-objects 3
(needs scripts/setup_ros.sh). Logs go to --out (default runs/ros_twin).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

DEPLOY = str(Path(sys.executable).with_name("deploy"))


def _env(domain: int) -> dict:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain))
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    return env


def _pick(robot: str, seed: int, n: int, log: Path, env: dict) -> tuple[dict, float]:
    t = time.perf_counter()
    cmd = [DEPLOY, "pick-all", "--robot", robot, "--num-objects", str(n), "--json"]
    cmd += ["--log", str(log), "--overwrite"]
    if robot == "sim":
        cmd += ["--scene", str(seed)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=3600)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout), time.perf_counter() - t


def _via_ros(seed: int, n: int, log: Path, domain: int) -> tuple[dict, float]:
    env = _env(domain)
    node = subprocess.Popen(
        [DEPLOY, "twin-node", "--scene", str(seed), "--num-objects", str(n), "--json"]
        + ["--camera-hz", "2"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = node.stdout.readline()  # the node prints one JSON line once it serves
        if not line:
            raise RuntimeError(f"twin-node did not start:\n{node.stderr.read()[-3000:]}")
        return _pick("ros2", seed, n, log, env)
    finally:
        node.terminate()
        try:
            node.wait(20)
        except subprocess.TimeoutExpired:
            node.kill()


def outcomes(res: dict) -> list[tuple[bool, str]]:
    return [(a["success"], a["reason"]) for a in res["per_attempt"]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--num-objects", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("runs/ros_twin"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for k, seed in enumerate(args.seeds):
        direct, t_direct = _pick(
            "sim", seed, args.num_objects, args.out / f"direct_{seed}.mcap", _env(90 + k)
        )
        ros, t_ros = _via_ros(seed, args.num_objects, args.out / f"ros_{seed}.mcap", 90 + k)
        rows.append((seed, direct, ros, t_direct, t_ros))
        print(f"seed {seed}: direct {outcomes(direct)}  ros {outcomes(ros)}", flush=True)
    print()
    print(
        "| seed | direct: attempts / successes | ROS 2: attempts / successes | same outcomes | wall s direct / ROS |"
    )
    print("|---|---|---|---|---|")
    for seed, d, r, td, tr in rows:
        same = outcomes(d) == outcomes(r)
        print(
            f"| {seed} | {d['attempts']} / {d['successes']} | {r['attempts']} / {r['successes']} "
            f"| {'yes' if same else 'no'} | {td:.0f} / {tr:.0f} |"
        )
    (args.out / "summary.json").write_text(
        json.dumps(
            [dict(seed=s, direct=d, ros=r, wall_direct=td, wall_ros=tr) for s, d, r, td, tr in rows]
        )
    )


if __name__ == "__main__":
    main()
