"""What the seal goes through in one pick: an attempt of a logged twin run executed on a
fresh twin of the run by the loop's own sequence, with the suction joint's deformation and
the contacts on the held object at every physics step. The attempts (and nudges) before it
are executed again first from their logged plans, which brings the twin to the state the
run had (replays are exact since 2026-12-25; each re-executed outcome is printed beside the
logged one as the check). The attempt itself runs its logged plan; any of ``--retreat``,
``--press``, ``--touch`` or ``--phase-sync`` plans it again with that one setting changed
(the carry checked with the object's points of the attempt's first view).

    python benchmarks/lift_probe.py runs/.../level2/scene005.mcap [--attempt 2]
        [--retreat 0.008] [--press 0.004] [--seal-stop on] [--touch 0.015]
        [--phase-sync on] [--every 10]

Prints, from the seal forming to the peak strain: the joint's compression (along < 0) or
pull along the approach (mm), its shear (mm), stretch and bend over what breaks them, the
object's height and the contact forces on it from each other body (N). Then each body the
held object first pressed on with 1 N or more: when, where in the cup frame (x along the
approach), and how far that point was from the nearest point of the attempt's cloud, beside
the box today's planner carries for it (``deploy.planning.planner.held_volume`` of its
points in the first view).
Used to find why light objects were set down in the bins and why objects fell off on the
way to the box (docs/deploy.md, issue 17).
"""

from __future__ import annotations

import argparse
import warnings
from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from calibration.result import calibration_from_data
from deploy.log.replay import _re_execute, _re_look, logged_run, logged_workspace
from deploy.log.trial_log import as_logged, read_trials, split_segments
from deploy.nudge import is_nudge
from deploy.pick import NUDGE_SEGMENTS, execute_nudge, execute_pick, plan_first
from deploy.planning.planner import CollisionScene, box_corners, held_volume, make_planner
from deploy.robot.twin import SimFetch
from sim.cloud import backproject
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
    # the target's points in the attempt's first view (the segmenter's instances)
    c = rec.chosen
    target = int(rec.candidate_objects[c])
    pts, valid = backproject(rec.observation.depth, rec.observation.K, rec.observation.cam_to_world)
    labels = np.zeros(len(pts), int) if rec.instances is None else rec.instances.reshape(-1)
    held_pts = pts[valid & (labels == target)].astype(float)
    changes = {
        k: v
        for k, v in dict(
            retreat=a.retreat,
            press=a.press,
            touch=a.touch,
            phase_sync=None if a.phase_sync is None else a.phase_sync == "on",
        ).items()
        if v is not None
    }
    plan_cfg = replace(run.pick.plan, **changes)
    planner = make_planner(ws, cup, plan_cfg)
    if changes:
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
            held={target: held_pts},
        )
        if plan is None:
            raise SystemExit(f"not plannable again: {why[:1]}")
        segments = as_logged(plan.segments)  # as the loop executes a plan
        how = "planned again with " + ", ".join(f"{k} {v}" for k, v in changes.items())
    else:
        segments = split_segments(rec.planned, rec.timings)
        if not segments:
            raise SystemExit(f"attempt {rec.index} has no logged plan: {rec.reason!r}")
        how = "its logged plan"
    t_c = planner.kin.fk(segments["approach"].positions[-1])
    box = (
        (box_corners(held_volume(held_pts)) - t_c[:3, 3]) @ t_c[:3, :3]
        if len(held_pts)
        else np.zeros((1, 3))
    )
    cloud = cKDTree(rec.cloud_points)
    names = {o.entity.name: oid for oid, o in twin.objects.items()}
    touched: dict[str, tuple] = {}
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
        m_cup = cf.to_transformation_matrix()
        for con in twin.sapien_scene.get_contacts():
            ents = [b.entity for b in con.bodies]
            if held in ents:
                other = ents[1 - ents.index(held)].name
                f = sum(np.linalg.norm(np.asarray(p.impulse)) for p in con.points) / dt
                if f > 1e-3:
                    forces[other] = forces.get(other, 0.0) + f
                if f >= 1.0 and other in names and other not in touched:
                    at = np.mean([np.asarray(p.position) for p in con.points], axis=0)
                    d_cloud = float(cloud.query(at)[0])
                    touched[other] = (len(rows), f, (at - m_cup[:3, 3]) @ m_cup[:3, :3], d_cloud)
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
        segments,
        planner,
        run.pick.lift_check,
        twin,
        rec.object_id,
        run.pick.slip_strain,
        run.pick.seal_stop if a.seal_stop is None else a.seal_stop == "on",
    )
    tilt = np.degrees(np.arccos(-rec.candidate_rotations[c][2, 0]))
    print(
        f"{a.log}: attempt {rec.index} logged {rec.reason!r}; {how}: "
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
    lo, hi = box.min(axis=0), box.max(axis=0)
    print(
        f"\nthe box carried (cup frame, m): x {lo[0]:.3f} .. {hi[0]:.3f}, y {lo[1]:.3f} .. "
        f"{hi[1]:.3f}, z {lo[2]:.3f} .. {hi[2]:.3f}"
    )
    print(
        "| body first pressed on (>= 1 N) | step | N | where, cup frame (m) | to the cloud (mm) |"
    )
    print("|---|---:|---:|---|---:|")
    for other, (k, f, at, d_cloud) in touched.items():
        where = ", ".join(f"{v:.3f}" for v in at)
        print(
            f"| {other} ({twin.object_name(names[other])}) | {k} | {f:.1f} | {where} | {d_cloud * 1e3:.1f} |"
        )
    twin.close()


if __name__ == "__main__":
    main()
