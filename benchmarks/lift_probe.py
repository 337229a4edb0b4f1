"""What the seal goes through in one lift: an attempt of a logged twin run, its grasp
planned again on a fresh twin of the run, executed by the loop's own sequence, with the
suction joint's deformation and the contacts on the held object at every physics step.
For ``--attempt K`` > 0 the K attempts (and nudges) before it are executed again first from
their logged plans, which brings the twin to the state the run had if its physics repeats
(each re-executed outcome is printed beside the logged one as the check).

    python benchmarks/lift_probe.py runs/.../level2/scene005.mcap [--attempt 2]
        [--retreat 0.008] [--press 0.004] [--seal-stop on] [--touch 0.015]
        [--phase-sync on] [--every 10]

Prints, from the seal forming to the peak strain: the joint's compression (along < 0) or
pull along the approach (mm), its shear (mm), stretch and bend over what breaks them, the
object's height and the contact forces on it from each other body (N). Used to find why
light objects were set down in the bins (docs/deploy.md, issue 17).
"""

from __future__ import annotations

import argparse
import warnings
from dataclasses import replace

import numpy as np

from calibration.result import calibration_from_data
from deploy.log.replay import _re_execute, _re_look, logged_run, logged_workspace
from deploy.log.trial_log import as_logged, read_trials, split_segments
from deploy.nudge import is_nudge
from deploy.pick import NUDGE_SEGMENTS, execute_nudge, execute_pick, plan_first
from deploy.planning.planner import CollisionScene, make_planner
from deploy.robot.twin import SimFetch
from sim.grasp import Grasps
from sim.suction.cup import CupSpec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log")
    ap.add_argument("--retreat", type=float, default=None, help="m (default: the run's)")
    ap.add_argument("--press", type=float, default=None, help="m (default: the run's)")
    ap.add_argument("--seal-stop", choices=("on", "off"), default=None, help="default: the run's")
    ap.add_argument("--touch", type=float, default=None, help="m (default: the run's)")
    ap.add_argument("--phase-sync", choices=("on", "off"), default=None, help="default: the run's")
    ap.add_argument("--every", type=int, default=10, help="print every Nth step")
    ap.add_argument("--attempt", type=int, default=0, help="the attempt's index in the log")
    a = ap.parse_args()
    warnings.filterwarnings("ignore")
    tf = read_trials(a.log)
    meta = tf.metadata
    if not 0 <= a.attempt < len(tf.attempts):
        raise SystemExit(f"--attempt {a.attempt}: the log has attempts 0-{len(tf.attempts) - 1}")
    rec = tf.attempts[a.attempt]
    cup = CupSpec(**meta["cup"])
    run = logged_run(meta, a.log)
    cal = run.camera_calibration
    twin = SimFetch(run.twin, cup, None if cal is None else calibration_from_data(cal, a.log))
    ws = logged_workspace(meta, a.log)
    logged_planner = make_planner(ws, cup, run.pick.plan)  # the run's moves, as planned then
    for before in tf.attempts[: a.attempt]:
        _re_look(twin, logged_planner, before, run.pick.views)
        if is_nudge(before.details):
            segs = split_segments(before.planned, before.timings, NUDGE_SEGMENTS)
            done = bool(segs) and execute_nudge(twin, segs, logged_planner)[1]
            print(f"attempt {before.index}: nudge, again {'done' if done else 'not done'}")
            continue
        again = _re_execute(twin, logged_planner, before, run.pick)
        print(f"attempt {before.index}: logged {before.reason!r}, again success={again}")
    _re_look(twin, logged_planner, rec, run.pick.views)  # the attempt's own further views
    plan_cfg = run.pick.plan
    if a.retreat is not None:
        plan_cfg = replace(plan_cfg, retreat=a.retreat)
    if a.press is not None:
        plan_cfg = replace(plan_cfg, press=a.press)
    if a.touch is not None:
        plan_cfg = replace(plan_cfg, touch=a.touch)
    if a.phase_sync is not None:
        plan_cfg = replace(plan_cfg, phase_sync=a.phase_sync == "on")
    planner = make_planner(ws, cup, plan_cfg)
    c = rec.chosen
    g = Grasps(
        [rec.candidate_objects[c]],
        rec.candidate_positions[c : c + 1],
        rec.candidate_rotations[c : c + 1],
    )
    plan, _, why = plan_first(
        planner,
        twin.joint_positions(),
        twin.home,
        g,
        CollisionScene(rec.cloud_points),
        np.array(twin.cfg.drop_xyz),
        5,
    )
    if plan is None:
        raise SystemExit(f"not plannable again: {why[:1]}")
    rows = []
    step = twin._step
    dt = twin.sapien_scene.get_timestep()

    def watched():
        step()
        j = twin.joint
        if j is None or not j.attached:
            return
        attach, cf = j.attachment(), j.cup_entity.pose * j.in_cup
        d = np.asarray(attach.p - cf.p)
        along = float(d @ cf.to_transformation_matrix()[:3, 0])
        shear = float(np.sqrt(max(d @ d - along * along, 0.0)))
        stretch, angle = j._deformation()
        held = twin.objects[twin.held].entity
        forces = {}
        for con in twin.sapien_scene.get_contacts():
            ents = [b.entity for b in con.bodies]
            if held in ents:
                other = ents[1 - ents.index(held)].name
                f = sum(np.linalg.norm(np.asarray(p.impulse)) for p in con.points) / dt
                if f > 1e-3:
                    forces[other] = forces.get(other, 0.0) + f
        rows.append(
            (
                along * 1e3,
                shear * 1e3,
                stretch / j.max_stretch,
                angle / (j.cup.bend_angle + j.lift.bend_margin),
                float(held.pose.p[2]),
                forces,
            )
        )

    twin._step = watched
    out = execute_pick(
        twin,
        as_logged(plan.segments),  # as the loop executes a plan
        planner,
        run.pick.lift_check,
        twin,
        rec.object_id,
        run.pick.slip_strain,
        run.pick.seal_stop if a.seal_stop is None else a.seal_stop == "on",
    )
    tilt = np.degrees(np.arccos(-rec.candidate_rotations[c][2, 0]))
    print(
        f"{a.log}: attempt {rec.index} logged {rec.reason!r}; planned again with press {plan_cfg.press} m, retreat {plan_cfg.retreat} m, touch {plan_cfg.touch} m, phase sync {plan_cfg.phase_sync}: "
        f"{out.reason!r}, peak strain {out.peak_strain}; object {twin.object_name(rec.object_id)}, "
        f"approach {tilt:.0f} deg from straight down"
    )
    if not rows:
        return
    peak = int(np.argmax([max(r[2], r[3]) for r in rows]))
    print("| step | along mm | shear mm | stretch | bend | object z m | contact forces N |")
    print("|---:|---:|---:|---:|---:|---:|---|")
    for k in list(range(0, peak, a.every)) + [peak]:
        al, sh, st, be, z, f = rows[k]
        fs = ", ".join(f"{n} {v:.2f}" for n, v in sorted(f.items()))
        print(f"| {k} | {al:.2f} | {sh:.2f} | {st:.2f} | {be:.2f} | {z:.4f} | {fs} |")
    twin.close()


if __name__ == "__main__":
    main()
