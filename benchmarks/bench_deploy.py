"""Deploy timings on 2 cores: per-attempt split (observe, segment, infer, plan, execute) of
`pick-all` in the twin, and planning time per grasp (IK + ruckig, and with the collision
checks), medians.

Targets: <= 10 s per attempt in the twin (simulated motion included); <= 50 ms for IK +
ruckig per grasp.

Run: .venv/bin/python benchmarks/bench_deploy.py [--attempts 8] [--objects 20]
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time
import warnings

import numpy as np

from deploy.pick import PickConfig, pick_all, to_policy_observation
from deploy.planning.planner import CollisionScene, PickPlan, make_planner
from deploy.robot.twin import SimFetch, TwinConfig
from policy.layer import LayerConfig, predict
from policy.policies import get_policy
from policy.surface import instance_ids


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--attempts", type=int, default=8)
    ap.add_argument("--objects", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--policy", default="analytic")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    logging.disable(logging.WARNING)
    t = time.perf_counter()
    robot = SimFetch(TwinConfig(seed=args.seed, num_objects=args.objects, level="1"))
    setup = time.perf_counter() - t
    robot.observe()  # the renderer's one-off pipeline compile (~4 s) is not an attempt's cost
    # planning time per grasp over the ranked candidates of one observation
    planner = make_planner(robot.workspace, robot.cup)
    obs = robot.observe()
    pobs = to_policy_observation(obs, obs.seg, robot.workspace.crop, planner)
    pred = predict(pobs, get_policy(args.policy), robot.cup, LayerConfig(min_score=0.2))
    scene = CollisionScene(pobs.points, pobs.instance)
    inst = instance_ids(pobs)
    ik_rk, total, ok = [], [], 0
    for i in range(min(40, len(pred))):
        res = planner.plan_pick(
            robot.joint_positions(),
            robot.home,
            pred.grasps.position[i],
            pred.grasps.rotation[i],
            scene,
            int(pred.grasps.object_id[i]),
            np.array(robot.cfg.drop_xyz),
            pobs.points[inst == pred.grasps.object_id[i]],  # carried-object check, as the loop
        )
        total.append(res.seconds)
        if isinstance(res, PickPlan):
            ok += 1
            ik_rk.append(res.ik_seconds + res.ruckig_seconds)
    res = pick_all(
        robot, robot.cup, PickConfig(policy=args.policy, max_attempts=args.attempts), oracle=robot
    )
    stages = ("observe", "segment", "infer", "plan", "execute")
    rows = {s: [a.timings.get(s, 0.0) for a in res.attempts] for s in stages}
    per_attempt = [sum(a.timings.get(s, 0.0) for s in stages) for a in res.attempts]
    sim_s = [
        sum(
            a.timings.get(f"seg_{k}", 0.0)
            for k in ("transit", "approach", "retreat", "lift", "place", "home")
        )
        for a in res.attempts
    ]
    print(f"twin: {len(robot.objects)} objects, set-up {setup:.1f} s; policy {args.policy}")
    print(f"{'stage':<28} {'median (s)':>11}")
    for s in stages:
        print(f"{s:<28} {statistics.median(rows[s]):>11.3f}")
    print(f"{'attempt total (wall)':<28} {statistics.median(per_attempt):>11.3f}")
    print(f"{'  simulated motion per attempt':<28} {statistics.median(sim_s):>9.1f} s sim")
    print(
        f"{'planning per grasp, IK+ruckig':<28} {1000 * statistics.median(ik_rk):>9.1f} ms ({ok} plannable of {len(total)})"
    )
    print(
        f"{'planning per grasp, all':<28} {1000 * statistics.median(total):>9.1f} ms (with collision checks)"
    )
    print(f"({len(res.attempts)} attempts, {res.successes} picked; medians; 2-core CPU)")


if __name__ == "__main__":
    main()
