"""Planning per grasp on fixed targets: plannable count, time (IK + ruckig; with the
collision checks), IK solves per plan and their iterations, and whether a plan depends on
what was planned before (the same targets planned by one shared planner in order, in
reverse, and by a fresh planner each).

Targets: the analytic policy's ranked grasps of one observation of the twin (realistic
camera) for each scene given, the first ``--per-scene`` of each; the scene seeds and levels
fix them. Goal (issue 17): IK + ruckig <= 50 ms per grasp on 2 cores, history-free. Also the
planned robot motion per pick (median seconds per segment), what the robot then runs.

Also how far each plannable carry turns the cup's axis away from the lift's (the bound is
``PlanConfig.carry_tilt``; ``--carry-tilt off`` plans without it, as before 2026-12-24).

Run: .venv/bin/python benchmarks/bench_planning.py [--scenes 1:1000 2:1000] [--per-scene 24]
  [--carry-tilt DEG|off] [--touch M] [--phase-sync on|off] [--walls on|off]
  [--mesh-check on|off]
(``--touch 0 --phase-sync off``: the straight segments as planned before 2026-12-25, the
approach one piece and the joints time-synchronised. ``--walls off``: the bin's walls not
checked as known geometry, as before 2026-12-25, twelfth session. ``--mesh-check off``: the
arm's fitted spheres judged alone, without the meshes' narrow phase.)
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time
import warnings
from dataclasses import replace

import numpy as np

from deploy.pick import to_policy_observation
from deploy.planning.planner import CollisionScene, PickPlan, PlanConfig, make_planner
from deploy.robot.twin import SimFetch, TwinConfig
from policy.layer import LayerConfig, predict
from policy.policies import get_policy
from policy.surface import instance_ids


def targets(level: str, seed: int, n: int):
    """The robot and its first ``n`` ranked analytic grasps of one observation."""
    objects = {"1": 20, "2": 40, "mix": 60}[level]
    robot = SimFetch(TwinConfig(seed=seed, num_objects=objects, level=level))
    planner = make_planner(robot.workspace, robot.cup)
    obs = robot.observe()
    pobs = to_policy_observation(obs, obs.seg, robot.workspace.crop, planner)
    pred = predict(pobs, get_policy("analytic"), robot.cup, LayerConfig(min_score=0.2))
    scene = CollisionScene(pobs.points, pobs.instance)
    inst = instance_ids(pobs)
    out = []
    for i in range(min(n, len(pred))):
        oid = int(pred.grasps.object_id[i])
        out.append(
            dict(
                position=pred.grasps.position[i],
                rotation=pred.grasps.rotation[i],
                target=oid,
                held=pobs.points[inst == oid],
            )
        )
    return robot, scene, out


class Recorder:
    """Counts the IK solves of a planner: iterations and whether they converged."""

    def __init__(self, planner):
        self.calls: list[tuple[int, bool]] = []
        ik = planner.kin.ik

        def wrapped(*a, **k):
            r = ik(*a, **k)
            self.calls.append((r.iterations, r.q is not None))
            return r

        planner.kin.ik = wrapped


def plan(planner, robot, scene, t):
    return planner.plan_pick(
        robot.joint_positions(),
        robot.home,
        t["position"],
        t["rotation"],
        scene,
        t["target"],
        np.array(robot.cfg.drop_xyz),
        t["held"],
    )


def outcome(res) -> str:
    return "ok" if isinstance(res, PickPlan) else res.reason.split(":")[0]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", nargs="+", default=["1:1000", "2:1000"], help="level:seed")
    ap.add_argument("--per-scene", type=int, default=24)
    ap.add_argument("--outcomes", help="write each target's outcome (JSON list) here")
    ap.add_argument("--carry-tilt", default=None, help="degrees, or off (default: PlanConfig's)")
    ap.add_argument("--touch", type=float, default=None, help="m (default: PlanConfig's)")
    ap.add_argument("--phase-sync", choices=("on", "off"), default=None)
    ap.add_argument(
        "--walls", choices=("on", "off"), default="on", help="off: the bin's walls not checked"
    )
    ap.add_argument(
        "--mesh-check",
        choices=("on", "off"),
        default="on",
        help="off: the arm's spheres judged alone, without its meshes' narrow phase",
    )
    args = ap.parse_args()
    cfg = PlanConfig(mesh_check=args.mesh_check == "on")
    if args.carry_tilt is not None:
        tilt = None if args.carry_tilt == "off" else np.radians(float(args.carry_tilt))
        cfg = replace(cfg, carry_tilt=tilt)
    if args.touch is not None:
        cfg = replace(cfg, touch=args.touch)
    if args.phase_sync is not None:
        cfg = replace(cfg, phase_sync=args.phase_sync == "on")
    warnings.filterwarnings("ignore")
    logging.disable(logging.WARNING)
    fresh_res, shared, reverse, full = [], [], [], []
    ik_rk, total, per_plan_calls = [], [], []
    motion: dict[str, list[float]] = {}  # planned seconds of robot motion per segment
    rec_calls: list[tuple[int, bool]] = []
    turns: list[float] = []  # degrees the cup's axis turns from the lift's over the carry
    for spec in args.scenes:
        level, seed = spec.split(":")
        robot, scene, ts = targets(level, int(seed), args.per_scene)
        ws = robot.workspace if args.walls == "on" else replace(robot.workspace, bin=())
        one = make_planner(ws, robot.cup, cfg)
        for t in ts:  # a fresh planner per target: the reference, and the timings
            p = make_planner(ws, robot.cup, cfg)
            rec = Recorder(p)
            t0 = time.perf_counter()
            res = plan(p, robot, scene, t)
            total.append(time.perf_counter() - t0)
            fresh_res.append(outcome(res))
            full.append("ok" if isinstance(res, PickPlan) else res.reason)
            per_plan_calls.append(len(rec.calls))
            rec_calls += rec.calls
            if isinstance(res, PickPlan):
                ik_rk.append(res.ik_seconds + res.ruckig_seconds)
                axis = p.kin.fk(res.key_q["lift"])[:3, 0]
                turns.append(np.degrees(p.axis_turn(res.segments["place"], axis)))
                for name, seg in res.segments.items():
                    motion.setdefault(name, []).append(seg.duration)
                motion.setdefault("whole pick", []).append(
                    sum(s.duration for s in res.segments.values())
                )
        shared += [outcome(plan(one, robot, scene, t)) for t in ts]
        back = make_planner(ws, robot.cup, cfg)
        reverse += [outcome(plan(back, robot, scene, t)) for t in ts[::-1]][::-1]
    n = len(fresh_res)
    ok_iters = [i for i, ok in rec_calls if ok]
    bad_iters = [i for i, ok in rec_calls if not ok]
    print(f"targets: {n} ({' '.join(args.scenes)}, {args.per_scene} ranked analytic grasps each)")
    print(f"{'':<36} {'value':>12}")
    print(f"{'plannable (fresh planner each)':<36} {fresh_res.count('ok'):>8} / {n}")
    print(f"{'plannable (one planner, in order)':<36} {shared.count('ok'):>8} / {n}")
    print(f"{'plannable (one planner, reversed)':<36} {reverse.count('ok'):>8} / {n}")
    diff = sum(a != b or a != c for a, b, c in zip(fresh_res, shared, reverse, strict=True))
    print(f"{'outcomes that depend on history':<36} {diff:>12}")
    if ik_rk:
        print(f"{'IK + ruckig per plannable grasp':<36} {1000 * statistics.median(ik_rk):>9.1f} ms")
    print(f"{'whole plan per grasp (all checks)':<36} {1000 * statistics.median(total):>9.1f} ms")
    print(f"{'IK solves per plan':<36} {statistics.median(per_plan_calls):>12.1f}")
    if turns:
        tilt = "off" if cfg.carry_tilt is None else f"{np.degrees(cfg.carry_tilt):.0f} deg"
        print(
            f"{'carry: cup axis turn (bound ' + tilt + ')':<36} {statistics.median(turns):>7.1f} deg"
            f"  (90th pct {np.percentile(turns, 90):.1f}, max {max(turns):.1f}, "
            f"{sum(t > 30 for t in turns)} > 30)"
        )
    for name, ds in motion.items():  # what the robot (or the twin's physics) then runs
        print(f"{'  planned motion: ' + name:<36} {statistics.median(ds):>10.2f} s")
    if ok_iters:
        print(
            f"{'  converged: count, median iters':<36} {len(ok_iters):>5}, "
            f"{statistics.median(ok_iters):>5.0f} (max {max(ok_iters)})"
        )
    if bad_iters:
        print(
            f"{'  failed: count, median iters':<36} {len(bad_iters):>5}, "
            f"{statistics.median(bad_iters):>5.0f}"
        )
    why: dict[str, int] = {}
    for r in full:  # the whole reason: which link hits what
        if r != "ok":
            why[r] = why.get(r, 0) + 1
    for r, c in sorted(why.items(), key=lambda x: -x[1]):
        print(f"  {c:>3}  {r}")
    print("(medians; a fresh planner per target; 2-core CPU)")
    if args.outcomes:
        import json

        with open(args.outcomes, "w") as f:
            json.dump(fresh_res, f)


if __name__ == "__main__":
    main()
