"""Testboard trials on the suction Fetch (the twin or a robot on ROS 2), registered for
``testboard trial --robot NAME``.

One trial run: locate the board, score its candidates with both seal models on the board
where the robot believes it is, and execute those the chosen model (or either, ``both``)
predicts as sealed, one MCAP attempt each in the deploy format (``deploy report`` reads
them; the outcome's ``details.testboard`` holds the cell, the candidate and both
verdicts, which ``testboard compare --trials`` counts).

- **Locating.** ``tags``: ``calibration.board_pose`` on one head-camera frame (with
  depth), composed with the camera pose the robot believes (its calibration, if any).
  ``nominal``: where the user says the board is (``--board-xy``, ``--board-yaw``), as a
  board placed by hand and not located. ``truth``: the twin's exact placement.
- **An attempt.** Transit above the candidate, vacuum on, straight approach along the
  candidate's axis, pressed ``press`` m past first touch, a moment for the vacuum to
  build. On the base (taped to the table) it holds ``hold_s`` pressed; on a loose part
  it lifts the part ``lift`` m, holds, and lowers it back. Success: the vacuum still
  reports a seal at the end of the hold. Vacuum off, straight back out, home.
- **The twin** places the board at the nominal placement plus a seeded error
  (``placement_error``: a person's 5 mm / 1 deg), renders the tag sheet on it, and judges
  seals with the reference lip model (``TwinConfig.seal_model = "reference"``), so the
  outcome uses neither model under test. Loose parts that moved are put back after the
  attempt (the operator's job on a real robot: the command asks for it).
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from deploy.planning.planner import PlanConfig, make_planner
from deploy.types import AttemptRecord, JointTrajectory, Robot, empty_trajectory
from sim.errors import ConfigError
from sim.grasp import Grasps
from sim.suction.collision_check import collision_check
from sim.suction.seal import dexnet_seal, simsuction_seal
from testboard.compare import cell_candidates
from testboard.scene import BASE_ID, board_geometry
from testboard.trials import BoardPlacement, TrialConfig, trials_table

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Located:
    world_T_board: np.ndarray
    how: str
    detail: dict


def locate_board(robot: Robot, board, cfg: TrialConfig, truth: np.ndarray | None, obs):
    """The board pose the robot will act on (see the module doc)."""
    if cfg.locate == "truth":
        if truth is None:
            raise ConfigError("--locate truth: only the twin knows the board's true pose")
        return Located(truth, "truth", {})
    if cfg.locate == "nominal":
        return Located(cfg.placement.world_T_board(board), "nominal", {})
    from calibration.board_pose import estimate_board_pose
    from calibration.errors import CalibrationFailure

    try:
        # the tags are small at the board's range (about 25 px from a Fetch's head), so the
        # image-only plane is loose (measured 9 mm off where depth was right to 1.4 mm):
        # the depth gate is wide, a depth image of another scale still fails it
        bp = estimate_board_pose(obs.rgb, obs.K, None, board.tags, obs.depth, depth_gate=20.0)
    except CalibrationFailure as e:
        raise ConfigError(
            f"the testboard's tags were not found in the head camera's image ({e}): put the "
            "board (its tag strip uncovered) in front of the robot, in view of the head "
            "camera, or give --locate nominal with --board-xy/--board-yaw"
        ) from None
    T = obs.cam_to_world @ bp.cam_T_board @ np.linalg.inv(board.board_T_tags)
    detail = {
        "tags_used_depth": bool(bp.used_depth),
        "sigma_translation_m": float(np.max(bp.sigma_translation)),
    }
    return Located(T, "tags", detail)


def pose_error(a: np.ndarray, b: np.ndarray, point: np.ndarray) -> tuple[float, float]:
    """(m, deg): how far ``point`` (board frame) lands apart under poses a and b, and the
    rotation between them."""
    p = np.append(point, 1.0)
    d = float(np.linalg.norm((a @ p)[:3] - (b @ p)[:3]))
    r = Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).magnitude()
    return d, float(np.degrees(r))


def predicted_candidates(board, world_T_board: np.ndarray, cfg: TrialConfig, obs=None, crop=None):
    """Candidates on the board where the robot believes it is, both seal models' verdicts
    (on the board's model there) and, for ``--model pointnet``, the network's (on the
    observed cloud ``obs``, cropped to ``crop``)."""
    geom = board_geometry(board, world_T_board)
    cand = cell_candidates(board, geom, cfg.candidates, cfg.cells)
    g = cand.grasps
    free = collision_check(geom.geometry, g, board.cup).ok
    ss = simsuction_seal(geom.geometry, g, board.cup).ok & free
    merged = Grasps(np.full(len(g), BASE_ID), g.position, g.rotation)
    dn = dexnet_seal(geom.merged, merged, board.cup).ok & free
    pred = {"simsuction": ss, "dexnet": dn}
    if cfg.model == "pointnet":
        pred["pointnet"] = pointnet_verdicts(obs, crop, g.position, board.cup, cfg) & free
    return geom, cand, pred


#: m: a candidate farther than this from every observed point gets no pointnet verdict
#: (the camera did not see the spot: a hole, a shadow)
POINTNET_NEAREST = 0.005


def pointnet_verdicts(obs, crop, positions: np.ndarray, cup, cfg: TrialConfig) -> np.ndarray:
    """bool (M,): the network's score at the observed point nearest each candidate is at
    least ``cfg.pointnet_threshold``. The cloud is the head camera's, as the pick loop
    gives it to the policy (normals from depth, the workspace crop), as one instance: the
    network reads geometry only."""
    from scipy.spatial import cKDTree

    from deploy.pick import to_policy_observation
    from policy.policies import PointNetPolicy

    scorer = PointNetPolicy(checkpoint=cfg.checkpoint).scorer(cup)  # refused before motion
    pobs = to_policy_observation(obs, np.ones(np.shape(obs.depth), np.int32), crop)
    d, idx = cKDTree(pobs.points).query(np.asarray(positions, float))
    near = d <= POINTNET_NEAREST
    out = np.zeros(len(positions), bool)
    if near.any():
        s = scorer.score_points(pobs.points, pobs.normals, idx[near])
        out[near] = s >= cfg.pointnet_threshold
    return out


def _plan(planner, q_now, q_home, p, a, cfg: TrialConfig, lift: bool):
    """Segments of one attempt, or (None, why)."""
    planner.fresh()
    p_pre = p - cfg.pregrasp * a
    q_pre = planner.solve(p_pre, a, q_now, q_home)
    if q_pre is None:
        return None, "pre-grasp unreachable (no IK solution)"
    # via points above the pre-grasp, tried in turn until a transit clears the table (the
    # pick planner's routes do the same): with the joints moving in phase the transit
    # follows its joint line, and over one cell the lower via's swept the gripper through
    # the table
    vias = [planner.solve(p_pre + np.array([0, 0, h]), a, q_pre) for h in (0.12, 0.30)]
    vias = [q for q in vias if q is not None]
    if not vias:
        return None, "via point above the pre-grasp unreachable"
    p_contact = p + cfg.press * a
    approach = planner.straight(q_pre, p_pre, p_contact, a)
    if approach is None:
        return None, "straight approach unreachable"
    slow = planner.cfg.slow

    def chain(qs, scale=slow):
        return JointTrajectory.concat(
            [planner.segment(x, y, scale) for x, y in zip(qs[:-1], qs[1:], strict=True)]
        )

    why = None
    for q_via in vias:
        transit = chain([q_now, q_via, q_pre], 1.0)
        why = planner.collides(transit, None)
        if not why:
            break
    if why:
        return None, f"transit: {why}"
    segs = {"transit": transit, "approach": chain([q_pre, *approach])}
    q_c = approach[-1]
    if lift:
        up = planner.straight(q_c, p_contact, p_contact + np.array([0, 0, cfg.lift]), a)
        if up is None:
            return None, "straight lift unreachable"
        segs["lift"] = chain([q_c, *up])
        segs["lower"] = chain([up[-1], q_c])
    back = planner.straight(q_c, p_contact, p_pre, a)
    if back is None:
        return None, "straight retreat unreachable"
    segs["retreat"] = chain([q_c, *back])
    segs["home"] = planner.segment(back[-1], q_home)
    return segs, "ok"


def _attempt(robot: Robot, segs, loose: bool, cfg: TrialConfig):
    """Execute one planned attempt: (executed segments, success, reason)."""
    executed = []

    def run(name):
        ex = robot.execute(segs[name])
        executed.append(ex.executed)
        return ex

    ex = run("transit")
    if not ex.completed:
        return executed, False, f"transit: {ex.reason}"
    robot.set_vacuum(True)
    run("approach")
    if not robot.vacuum_sealed():
        robot.wait(0.3)  # let the vacuum build up
    sealed = robot.vacuum_sealed()
    reason = "ok"
    if not sealed:
        reason = "no seal"
    elif loose:
        run("lift")
        robot.wait(cfg.hold_s)
        if not robot.vacuum_sealed():
            reason = "seal broke during the lift and hold"
        run("lower")
    else:
        robot.wait(cfg.hold_s)
        if not robot.vacuum_sealed():
            reason = "seal broke during the hold"
    robot.set_vacuum(False)
    robot.wait(0.2)
    run("retreat")
    run("home")
    return executed, reason == "ok", reason


def run_trial(
    robot: Robot,
    board,
    cfg: TrialConfig,
    log_path,
    overwrite: bool = False,
    truth: np.ndarray | None = None,
    part_ids: dict[int, int] | None = None,
    put_back=None,
) -> dict:
    """Run the trial (module doc) on ``robot`` and log it to ``log_path``; a summary.
    ``truth``: the board's true pose (twin); ``part_ids``: board part id -> the robot's
    object id (twin, for the log); ``put_back()``: called after an attempt on a loose part."""
    from deploy.log.trial_log import TrialLogger

    t0 = time.perf_counter()
    obs = robot.observe()
    loc = locate_board(robot, board, cfg, truth, obs)
    geom, cand, pred = predicted_candidates(
        board, loc.world_T_board, cfg, obs, robot.workspace.crop
    )
    chosen = pred["simsuction"] | pred["dexnet"] if cfg.model == "both" else pred[cfg.model]
    order = np.nonzero(chosen)[0]
    if cfg.max_attempts:
        order = order[: cfg.max_attempts]
    if len(order) == 0:
        raise ConfigError(
            f"no candidate on cells {cfg.cells or 'all'} is predicted sealed by {cfg.model}: "
            "nothing to try; choose other cells or --model both"
        )
    planner = make_planner(robot.workspace, board.cup, PlanConfig(), robot.description)
    home = np.array(robot.workspace.home)
    centre = loc.world_T_board @ np.array([board.size[0] / 2, board.size[1] / 2, board.top_z, 1])
    above = centre[:3] + np.array([0.0, 0.0, cfg.pregrasp])
    if planner.solve(above, np.array([0.0, 0.0, -1.0]), robot.joint_positions(), home) is None:
        raise ConfigError(
            f"the testboard's centre at {np.round(centre[:3], 3).tolist()} m (table frame, "
            f"located by {loc.how}) is out of the arm's reach: put the board in front of the "
            "robot, within about 0.3 m of the table's centre"
        )
    err = {}
    if truth is not None:
        centre = np.array([board.size[0] / 2, board.size[1] / 2, board.top_z])
        d, r = pose_error(loc.world_T_board, truth, centre)
        err = {"board_error_mm": 1000 * d, "board_error_deg": r}
    meta = {
        "kind": "testboard_trial",
        "level": "testboard",
        "policy": cfg.model,
        "scene": f"testboard {board.cup.name}",
        "cup": board.cup.to_dict(),
        "testboard_trial": asdict(cfg),
        "located": {"how": loc.how, **loc.detail, **err},
        "num_objects": 0,
    }
    cells = board.cells
    rows = []
    with TrialLogger(log_path, meta, overwrite=overwrite) as logger:
        for n, i in enumerate(order):
            g = cand.grasps
            p, R = g.position[i], g.rotation[i]
            part = int(g.object_id[i])
            loose = part in geom.loose_ids
            cell = cells[int(cand.cell[i])]
            t_a = time.perf_counter()
            q_now = robot.joint_positions()
            segs, why = _plan(planner, q_now, home, p, R[:, 0], cfg, loose)
            t_plan = time.perf_counter() - t_a
            vac_since = robot.now()
            if segs is None:
                executed, success, reason = [], False, f"plan failed: {why}"
            else:
                executed, success, reason = _attempt(robot, segs, loose, cfg)
                if loose and put_back is not None:
                    put_back()
            to_board = np.linalg.inv(loc.world_T_board)
            details = {
                "testboard": {
                    "cup": board.cup.name,
                    "cell": cell.label,
                    "kind": cell.kind,
                    "expected": cell.expected,
                    "candidate": int(i),
                    "tilt_deg": float(cand.tilt_deg[i]),
                    "part": geom.part_names[part],
                    "loose": bool(loose),
                    "position_board": (to_board[:3, :3] @ p + to_board[:3, 3]).tolist(),
                    "approach_board": (to_board[:3, :3] @ R[:, 0]).tolist(),
                    "predicted": {m: bool(v[i]) for m, v in pred.items()},
                    "executed": segs is not None,
                    "located": loc.how,
                }
            }
            names = list(robot.joint_names)
            rec = AttemptRecord(
                index=n,
                stamp_ns=obs.stamp_ns,
                observation=obs,
                cloud_points=np.zeros((0, 3), np.float32),
                cloud_rgb=None,
                candidate_positions=p[None],
                candidate_rotations=R[None],
                candidate_scores=np.ones(1, np.float32),
                candidate_objects=np.array([part]),
                chosen=0 if segs is not None else -1,
                planned=None if segs is None else JointTrajectory.concat(list(segs.values())),
                executed=JointTrajectory.concat(executed) if executed else empty_trajectory(names),
                vacuum=robot.vacuum_events(vac_since),
                tf=robot.tf(),
                success=success,
                reason=reason,
                object_id=(part_ids or {}).get(part, part),
                object_name=geom.part_names[part],
                level=cell.label,
                scene=f"testboard {board.cup.name}",
                policy=cfg.model,
                timings={"plan": t_plan, "attempt": time.perf_counter() - t_a},
                details=details,
            )
            logger.write(rec)
            rows.append(details["testboard"] | {"success": success, "reason": reason})
            log.info(
                "%d/%d %s %s: %s",
                n + 1,
                len(order),
                cell.label,
                "held" if success else "failed",
                reason,
            )
    return trials_table(rows) | {
        "log": str(log_path),
        "located": {"how": loc.how, **loc.detail, **err},
        "config": asdict(cfg),
        "seconds": time.perf_counter() - t0,
    }


# ----------------------------------------------------------------------------- robots
@dataclass(frozen=True)
class TwinTrialOptions:
    """The twin of a testboard trial: its sensing and where the board really lies."""

    depth_model: str = "carmine"
    calibration_error: bool = True
    error_seed: int = 0
    placement_error: tuple[float, float] = (0.005, 1.0)  #: m, deg: a board placed by hand
    calibration_file: str | None = None  #: the camera calibration the robot believes


def sim_trial(cfg: TrialConfig, log_path, overwrite: bool = False, **options) -> dict:
    """A testboard trial in the twin (registered as ``sim``)."""
    from calibration.result import load_calibration
    from deploy.robot.twin import CalibrationError, SimFetch, TwinConfig
    from testboard.board import make_testboard
    from testboard.scene import part_meshes

    opts = TwinTrialOptions(**options)
    board = make_testboard(cfg.cup)
    err = (
        CalibrationError(seed=opts.error_seed)
        if opts.calibration_error
        else CalibrationError.none()
    )
    cal = None if opts.calibration_file is None else load_calibration(opts.calibration_file)
    twin = SimFetch(
        TwinConfig(
            seed=opts.error_seed,
            num_objects=0,
            depth_model=opts.depth_model,
            calibration=err,
            seal_model="reference",
        ),
        board.cup,
        calibration=cal,
    )
    try:
        rng = np.random.default_rng([opts.error_seed, 15])
        d, deg = opts.placement_error
        v = rng.normal(size=2)
        off = d * v / np.linalg.norm(v)
        p = cfg.placement
        true = BoardPlacement(
            p.x + off[0], p.y + off[1], p.yaw_deg + deg * float(np.sign(rng.normal()) or 1)
        )
        T = true.world_T_board(board)
        parts = board.parts()
        meshes = part_meshes(board, T)
        ids = twin.add_parts(
            [
                (f"testboard/{pt.name}", meshes[i], pt.loose)
                for i, pt in enumerate(parts, start=BASE_ID)
            ]
        )
        part_ids = dict(zip(range(BASE_ID, BASE_ID + len(parts)), ids, strict=True))
        _show_tags(twin, board, T)
        start = {oid: twin.objects[oid].entity.pose for oid in ids}

        def put_back():
            for oid in ids:
                ent = twin.objects[oid].entity
                if np.linalg.norm(ent.pose.p - start[oid].p) > 1e-4:
                    ent.set_pose(start[oid])
            twin.wait(0.3)

        return run_trial(twin, board, cfg, log_path, overwrite, T, part_ids, put_back)
    finally:
        twin.close()


def _show_tags(twin, board, world_T_board: np.ndarray) -> None:
    """The tag sheet glued on the board's top (0.3 mm of paper above it)."""
    from calibration.boards import board_image

    px_per_m = 300 / 0.0254
    img = board_image(board.tags, px_per_m, board.tag_sheet_margin)
    x0, y0, x1, y1 = board.tag_sheet
    # the picture's extent in the tag frame (x right, y down): the sheet's corners
    inv = np.linalg.inv(board.board_T_tags)
    c = np.array([[x0, y0, board.top_z, 1], [x1, y1, board.top_z, 1]]) @ inv.T
    ext = (min(c[:, 0]), min(c[:, 1]), max(c[:, 0]), max(c[:, 1]))
    lift = np.eye(4)
    lift[2, 3] = -0.0003  # toward the camera: the printed side faces the tag frame's -z
    twin.show_picture(img, ext, world_T_board @ board.board_T_tags @ lift)


def ros2_trial(cfg: TrialConfig, log_path, overwrite: bool = False, **options) -> dict:
    """A testboard trial on a Fetch over ROS 2 (registered as ``ros2``): the board located
    by its tags; after an attempt on a loose part the operator puts it back."""
    from calibration.result import load_calibration
    from deploy.robot.workspace import load_workspace
    from deploy.ros.ros2_fetch import Ros2Fetch, load_ros2_config
    from testboard.board import make_testboard

    board = make_testboard(cfg.cup)
    ros_cfg = load_ros2_config(options.get("ros_config"))
    cal_file = options.get("calibration_file")
    fetch = Ros2Fetch(
        ros_cfg,
        workspace=load_workspace(options.get("workspace")),
        calibration=None if cal_file is None else load_calibration(cal_file),
    )

    def put_back():
        input("put the lifted testboard part back where the drawing shows it, then press Enter ")

    try:
        return run_trial(fetch, board, cfg, log_path, overwrite, None, None, put_back)
    finally:
        fetch.close()


__all__ = ["run_trial", "sim_trial", "ros2_trial"]
