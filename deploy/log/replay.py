"""Replay of a trial log: re-run the policy on each logged observation and compare the grasp
ranking; optionally re-execute the logged plans on a twin rebuilt from the run metadata.

A truncated or corrupt log replays what is intact and says where it stopped.
"""

from __future__ import annotations

import json

import numpy as np

from deploy.log.trial_log import TrialLogError, read_trials, split_segments
from deploy.nudge import is_nudge
from policy.policies import get_policy
from sim.errors import ConfigError, SimError
from sim.suction.cup import CupSpec, load_cup


def replay_log(path, execute: bool = False, top: int = 5) -> dict:
    """Replay the trial log at ``path``: per attempt whether the policy ranks the same
    ``top`` candidates again (and, with ``execute``, whether the logged plan picks on a
    rebuilt twin). Raises :class:`TrialLogError` for a path that is not a trial log,
    :class:`ConfigError` for ``top`` < 1."""
    if top < 1:
        raise ConfigError(f"--top {top}: compare at least 1 ranked candidate")
    tf = read_trials(path)
    why_not = tf.not_trial_reason()
    if why_not:
        raise TrialLogError(why_not)
    meta = tf.metadata
    try:
        cup = CupSpec(**meta["cup"]) if "cup" in meta else load_cup()
    except (TypeError, SimError) as e:
        raise TrialLogError(f"{path}: the run metadata's cup is unusable: {e}") from None
    policy_name = meta.get("policy", "analytic")
    try:
        checkpoint = ((meta.get("run") or {}).get("pick") or {}).get("checkpoint")
        policy = get_policy(policy_name, checkpoint=checkpoint)
    except KeyError as e:
        raise TrialLogError(f"{path}: {e.args[0]} (logged as the run's policy)") from None
    twin = None
    planner = None
    crop = None
    ws = None
    if "twin" in meta or (meta.get("run") or {}).get("twin"):
        from deploy.planning.planner import make_planner

        ws = logged_workspace(meta, path)
        # the run's own plan settings: the moves the loop plans as it executes (a set-down,
        # a back-out) come out as they did in the run
        planner = make_planner(ws, cup, logged_run(meta, path).pick.plan)
        crop = ws.crop
    if execute:
        if planner is None:
            raise SimError(
                f"{path}: the run metadata has no twin config; --execute needs a twin run"
            )
        from calibration.result import calibration_from_data
        from deploy.robot.twin import SimFetch

        run = logged_run(meta, path)
        cal = run.camera_calibration
        twin = SimFetch(run.twin, cup, None if cal is None else calibration_from_data(cal, path))
    from deploy.pick import (
        Look,
        LoopMemory,
        fuse_looks,
        off_support,
        perceive,
        rank_views,
        to_policy_observation,
    )
    from policy.surface import instance_ids
    from sim.cloud import backproject

    pick_cfg = logged_run(meta, path).pick
    depth_model = meta.get("sensing", {}).get("depth_model", "ideal")
    rows = []
    memory = LoopMemory()  # the failures as the loop knew them before each attempt
    for rec in tf.attempts:
        row = dict(index=rec.index, logged_success=rec.success, logged_reason=rec.reason)
        # the masks the loop used: the segmenter's (logs before it: the renderer's)
        masks = rec.instances if rec.instances is not None else rec.observation.seg
        if masks is None:
            row["ranking"] = "not checked (no masks logged)"
        else:
            # every view the attempt took, as the loop saw them: the same fusion, ranking
            # and order (failed spots, loads, weight moments) as deploy.pick
            looks = []
            for obs, labels in [(rec.observation, masks)] + [
                (v.observation, v.instances) for v in rec.views
            ]:
                # the policy estimates the surface with the logged camera's noise figures
                obs.depth_model = depth_model
                if ws is not None:  # as the loop cleared them (logs before: not yet)
                    seen = perceive(obs, planner, crop)
                    pts, valid = backproject(seen.workspace, obs.K, obs.cam_to_world)
                    labels = off_support(labels, pts, valid, ws)
                pobs = to_policy_observation(obs, labels, crop, planner)
                looks.append(Look(obs, None, labels, pobs, instance_ids(pobs)))
            layer = pick_cfg.fallback_layer if rec.timings.get("layer") == 1 else pick_cfg.layer
            fused = fuse_looks(looks, memory, pick_cfg)
            grasps, _, _, _ = rank_views(looks, fused, policy, cup, pick_cfg, layer)
            row["views"] = len(looks)
            row["same_ranking"] = same_top(
                grasps.object_id,
                grasps.position,
                rec.candidate_objects,
                rec.candidate_positions,
                top,
            )
            row["compared"] = int(min(top, max(len(grasps), len(rec.candidate_positions))))
        if not rec.success and rec.chosen >= 0:
            memory.failures.append((rec.candidate_positions[rec.chosen].copy(), rec.object_id))
        if twin is not None:
            _re_look(twin, planner, rec, pick_cfg.views)
        if is_nudge(rec.details):  # a push of the pile: executed again, never scored
            row["action"] = "nudge"
            if twin is not None:
                from deploy.pick import NUDGE_SEGMENTS, execute_nudge

                segs = split_segments(rec.planned, rec.timings, NUDGE_SEGMENTS)
                row["replayed_nudge"] = bool(segs) and execute_nudge(twin, segs, planner)[1]
        elif twin is not None and rec.planned is not None:
            row["replayed_success"] = _re_execute(twin, planner, rec, pick_cfg)
        rows.append(row)
    n_same = sum(r.get("same_ranking", False) for r in rows)
    return dict(
        file=str(path),
        intact=tf.intact,
        error=tf.error,
        policy=policy_name,
        attempts=sum(r.get("action") != "nudge" for r in rows),
        nudges=sum(r.get("action") == "nudge" for r in rows),
        same_ranking=n_same,
        rows=rows,
    )


def same_top(objs_a, pos_a, objs_b, pos_b, top: int, atol: float = 1e-4) -> bool:
    """Whether two rankings agree on their first ``top`` candidates: the same number of
    them (a shorter list differs), the same objects, positions within ``atol`` m."""
    ka, kb = min(top, len(pos_a)), min(top, len(pos_b))
    if ka != kb:
        return False
    return bool(
        np.array_equal(np.asarray(objs_a)[:ka], np.asarray(objs_b)[:kb])
        and np.allclose(np.asarray(pos_a)[:ka], np.asarray(pos_b)[:kb], atol=atol)
    )


def _re_look(twin, planner, rec, views) -> None:
    """The head and arm moves of the attempt's further views, made again on the twin by
    the loop's own functions (nothing is rendered): they step the physics, and a pile
    left to settle for fewer steps than in the run is no longer the run's. The views
    from the rest pose were taken if any view was logged; those from the ``aside`` pose
    if a logged view's arm stood elsewhere than the first view's. A view whose frame the
    loop could not use is not logged; if all were such, their moves are not made again."""
    if not rec.views:
        return
    from deploy.pick import aside_looks, extra_looks

    def nothing(prompt=None):
        return None

    arm0 = np.asarray(rec.observation.joint_positions, float)
    extra_looks(twin, nothing, views, {})
    if any(
        np.abs(np.asarray(v.observation.joint_positions, float) - arm0).max() > 1e-3
        for v in rec.views
    ):
        aside_looks(twin, planner, nothing, views, {})


def _re_execute(twin, planner, rec, pick_cfg) -> bool | None:
    """The logged plan executed again on a fresh twin of the run, by the loop's own
    sequence (:func:`deploy.pick.execute_pick`) and the run's lift check and slip
    threshold (logs before slip detection read the default)."""
    from deploy.pick import execute_pick

    segs = split_segments(rec.planned, rec.timings)
    if not segs:
        return None
    return execute_pick(
        twin,
        segs,
        planner,
        pick_cfg.lift_check,
        oracle=twin,
        object_id=rec.object_id,
        slip_strain=pick_cfg.slip_strain,
        seal_stop=pick_cfg.seal_stop,
    ).success


#: pick and plan settings added after logs were first written whole, with the value that
#: does what those runs did (a missing key would read today's default instead)
LEGACY_PICK = {
    "buried_depth": None,  # no ordering by depth in the pile before 2026-12-24
    "seal_stop": False,  # approaches pressed on to the planned contact before 2026-12-25
}
LEGACY_PLAN = {
    "carry_tilt": None,  # carries not bounded in the cup's turn before 2026-12-24
    "touch": 0.0,  # the approach one straight piece before 2026-12-25 (eleventh session)
    "phase_sync": False,  # ruckig's time synchronisation before 2026-12-25 (eleventh)
}
LEGACY_TWIN = {"substeps": 1}  # one physics step per control step before 2026-12-24 (fifth)


def logged_run(meta: dict, path):
    """The run's :class:`deploy.pick.RunConfig`: logged whole since the robot-boundary
    change; from older logs, what they logged (the twin config, some pick settings)."""
    from dataclasses import fields

    from deploy.pick import PickConfig, RunConfig
    from policy.segmentation.base import SegmenterConfig

    if "run" in meta:
        run = json.loads(json.dumps(meta["run"]))  # a copy, the legacy settings filled in
        pick = run.get("pick") or {}
        for key, value in LEGACY_PICK.items():
            pick.setdefault(key, value)
        plan = pick.get("plan") or {}
        for key, value in LEGACY_PLAN.items():
            plan.setdefault(key, value)
        if run.get("twin") is not None:
            for key, value in LEGACY_TWIN.items():
                run["twin"].setdefault(key, value)
        return RunConfig.from_dict(run, f"{path}: run")
    twin = None
    if "twin" in meta:
        t = dict(LEGACY_TWIN) | dict(meta["twin"])
        t.setdefault(
            "calibration", dict(translation=0.0, rotation_deg=0.0, focal=0.0, principal_px=0.0)
        )
        twin = RunConfig.from_dict(
            dict(robot="sim", robot_choice="", pick={}, segmenter={}, cup="", twin=t),
            f"{path}: twin",
        ).twin
    known = {f.name for f in fields(PickConfig)}
    pick = PickConfig(**{k: v for k, v in (meta.get("pick") or {}).items() if k in known})
    seg = SegmenterConfig(**(meta.get("segmenter") or {}))
    return RunConfig(meta.get("robot", "sim"), "", pick, seg, "", twin)


def logged_workspace(meta: dict, path):
    """The run's workspace: logged whole since the robot-boundary change; older twin logs
    give its base, table and drop point in the twin config (and the rest pose is the
    twin's, as planned then)."""
    from deploy.robot.workspace import Workspace

    if "workspace" in meta:
        return Workspace.from_dict(meta["workspace"], f"{path}: workspace")
    t = meta["twin"]  # logs before the workspace was logged are twin logs
    bx, by = t["base_xy"]
    return Workspace(
        base_xyz=(bx, by, -t["table_height"]),
        table_half=t["table_half"],
        drop_xyz=tuple(t["drop_xyz"]),
    )


def format_replay(res: dict) -> str:
    lines = [
        f"{res['file']}: {res['attempts']} attempts"
        + (f" and {res['nudges']} nudges" if res.get("nudges") else "")
        + f", policy {res['policy']}, "
        f"{res['same_ranking']} with the same grasp ranking"
        + ("" if res["intact"] else f"  (log damaged: {res['error']}; replayed what is intact)")
    ]
    for r in res["rows"]:
        if r.get("action") == "nudge":
            parts = [f"nudge   {r['index'] + 1:>3}: logged {r['logged_reason']}"]
        else:
            parts = [
                f"attempt {r['index'] + 1:>3}: logged "
                f"{'ok' if r['logged_success'] else r['logged_reason']}"
            ]
        if "same_ranking" in r:
            parts.append(
                f"ranking {'same' if r['same_ranking'] else 'DIFFERENT'} (top {r['compared']})"
            )
        if "replayed_success" in r:
            parts.append(f"re-executed: {'picked' if r['replayed_success'] else 'not picked'}")
        if "replayed_nudge" in r:
            parts.append(f"re-executed: {'pushed' if r['replayed_nudge'] else 'push stopped'}")
        lines.append("  " + ", ".join(parts))
    return "\n".join(lines)
