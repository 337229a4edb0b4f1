"""``deploy`` command line: the pick loops on the twin or a real Fetch, trial reports, replay."""

from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path

import typer

from deploy.nudge import NudgeConfig
from sim.cli_common import fail as _fail
from sim.cli_common import run_app, setup_logging
from sim.errors import ConfigError, OutputPathError, SimError
from sim.levels import LEVEL_CHOICES, level_numbers

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Sim-Suction deployment.")
log = logging.getLogger("deploy")


def _setup_logging(verbose: bool = False) -> None:
    setup_logging(verbose, logging.WARNING)
    warnings.filterwarnings("ignore")


@app.command()
def version() -> None:
    """Print the installed version."""
    from importlib.metadata import version as v

    typer.echo(v("sim-suction"))


ROBOTS = ("auto", "sim", "ros2")
#: s that --robot auto waits for a Fetch's arm controller to answer on the ROS 2 graph
AUTO_TIMEOUT_S = 2.0
#: the paper's real-robot protocol (Table III): objects and level per clutter level
#: Table III's scenes: 20 level-1 objects on the table, 40 level-2 in a bin, and the mixed
#: bin of 60 drawn from levels 1 and 2 (the paper's real objects: it left level 3 out)
TWIN_PRESETS = {"level1": (20, "1"), "level2": (40, "2"), "mix": (60, "1+2")}
#: the object screen of the presets (sim.objects.screen): as the paper's experimenters chose
#: household objects their cup could pick, a preset draws only models the cup can pick alone
#: in at least half of their resting poses (``--screen 0``: every model of the level)
PRESET_SCREEN = 0.5
MAX_OBJECTS = 200  #: more than a table (or the clutter generator) holds
VIDEO_SUFFIXES = (".mp4",)  #: what the twin's OpenCV mp4v writer produces


def check_run(
    *,
    prompt: str,
    robot_kind: str,
    policy: str,
    seed: int,
    num_objects: int,
    level: str,
    max_attempts: int | None,
    give_up_after: int,
    log_path: Path | None,
    video: Path | None,
    cup_name: str,
    overwrite: bool = False,
    checkpoint: str | None = None,
):
    """Every check of a pick run that needs no scene, before anything is built or opened
    (so a refused run leaves an existing log and video untouched): the cup spec, or
    :class:`SimError` naming the option that is wrong."""
    from policy.policies import POLICIES, PointNetPolicy, get_policy
    from policy.segmentation.prompt import parse_prompt
    from sim.files import check_output_file
    from sim.suction.cup import load_cup

    if robot_kind not in ROBOTS:
        raise ConfigError(f"--robot {robot_kind!r}: choose one of {', '.join(ROBOTS)}")
    if robot_kind == "ros2":
        import importlib.util

        if importlib.util.find_spec("rclpy") is None:
            raise ConfigError(
                "--robot ros2 needs rclpy, which is not installed: run scripts/setup_ros.sh "
                "(README, 'ROS 2'), or use --robot sim (the twin)"
            )
        if video is not None:
            raise ConfigError("--video records the twin's overview camera: not with --robot ros2")
    if level_numbers(level) is None:
        raise ConfigError(f"--level {level!r}: choose {LEVEL_CHOICES}")
    if not 1 <= num_objects <= MAX_OBJECTS:
        raise ConfigError(f"--num-objects {num_objects}: choose 1 to {MAX_OBJECTS}")
    if seed < 0:
        raise ConfigError(f"--scene {seed}: scene seeds are 0 or more")
    if max_attempts is not None and max_attempts < 0:
        raise ConfigError(f"--max-attempts {max_attempts}: must be 0 (no attempt) or more")
    if give_up_after < 0:
        raise ConfigError(f"--give-up-after {give_up_after}: must be 0 (never) or more")
    if policy not in POLICIES:
        raise ConfigError(f"--policy {policy!r}: unknown; choose one of {', '.join(POLICIES)}")
    parse_prompt(prompt)
    try:
        cup = load_cup(cup_name)
    except SimError as e:
        raise ConfigError(f"--cup {cup_name}: {e}") from None
    pol = get_policy(policy, checkpoint=checkpoint)
    if isinstance(pol, PointNetPolicy):
        pol.scorer(cup)  # a missing, corrupt or other cup's checkpoint: refused here
    if log_path is not None:
        check_output_file(log_path, "--log", overwrite)
    if video is not None:
        if video.suffix.lower() not in VIDEO_SUFFIXES:
            raise ConfigError(f"--video {video}: the twin writes MP4; give a name ending in .mp4")
        check_output_file(video, "--video", overwrite)
        if log_path is not None and video.absolute() == log_path.absolute():
            raise ConfigError(f"--video and --log name the same file {video}; give two names")
    return cup


def _checkpoint_record(policy: str, checkpoint: str | None) -> dict | str:
    """What the run log says of the policy's network: none, or the checkpoint's file,
    config, cup, depth model, epochs and training scenes."""
    if policy != "pointnet":
        return f"none ({policy} policy has no network)"
    from policy.pointnet.checkpoint import load_checkpoint
    from policy.pointnet.infer import SHIPPED_CHECKPOINT

    path = SHIPPED_CHECKPOINT if checkpoint is None else Path(checkpoint)
    ck = load_checkpoint(path)
    return dict(
        path=str(path),
        shipped=checkpoint is None,
        config=ck.config.name,
        cup=ck.cup.name,
        depth_model=ck.depth_model,
        epochs=ck.training.epoch,
        scenes=ck.dataset.get("num_scenes"),
        package_version=ck.package_version,
    )


def choose_robot(kind: str, ros_config: Path | None = None) -> tuple[str, str]:
    """(``sim`` or ``ros2``, why): ``auto`` is a live Fetch when its arm controller answers
    on the ROS 2 graph within :data:`AUTO_TIMEOUT_S` (and rclpy is installed), else the
    twin."""
    if kind != "auto":
        return kind, f"--robot {kind}"
    from deploy.ros.ros2_fetch import fetch_on_graph, load_ros2_config

    found, why = fetch_on_graph(load_ros2_config(ros_config), AUTO_TIMEOUT_S)
    kind = "ros2" if found else "sim"
    typer.secho(f"--robot auto: {kind} ({why})", err=True, fg="cyan")
    return kind, f"auto: {why}"


CALIBRATION_CHOICES = "auto | none | FILE"


def resolve_calibration(choice: str | None, robot_kind: str, robot_name: str):
    """The head camera's calibration a run uses, and the line that says so (stderr).

    ``auto`` (the default): on a real robot, the file ``calibration head-camera`` writes
    (``<cache>/calibration/<robot>/head_camera.yaml``) if there is one; the twin uses none
    unless given a file (a real robot's calibration is not the twin's). ``none``: the
    URDF's camera and the nominal intrinsics. A file: that file, refused if it is for
    another robot or camera. Stale or partial files are used with a warning."""
    from calibration.result import check_calibration, default_calibration_path, load_calibration
    from deploy.robot.fetch_model import CAMERA_FRAME

    choice = choice or "auto"
    if choice == "none":
        return None, ["calibration: none (--calibration none): the URDF's camera pose"]
    if choice == "auto":
        path = default_calibration_path(robot_name)
        if robot_kind != "ros2" or not path.is_file():
            why = (
                "the twin's believed camera (the URDF's, off by --calibration-error)"
                if robot_kind != "ros2"
                else f"the URDF's camera pose and camera_info; no {path} (run `calibration "
                "intrinsics --robot ros2` and `calibration head-camera --robot ros2`)"
            )
            return None, [f"{'warning: ' if robot_kind == 'ros2' else ''}calibration: none: {why}"]
    else:
        path = Path(choice)
    cal = load_calibration(path)
    if cal.robot != robot_name or cal.camera_frame != CAMERA_FRAME:
        raise ConfigError(
            f"--calibration {path} is for robot {cal.robot!r}, camera {cal.camera_frame!r}; "
            f"this run is {robot_name!r}, {CAMERA_FRAME!r}: give that robot's calibration"
        )
    parts = [n for n in ("intrinsics", "extrinsics") if getattr(cal, n) is not None]
    lines = [f"calibration: {path} ({' + '.join(parts) or 'empty'})"]
    lines += [
        f"warning: calibration: {w}" for w in check_calibration(cal, robot_name, CAMERA_FRAME)
    ]
    return cal, lines


def _real_robot(ros_config: Path | None, workspace: Path | None, calibration=None):
    """A Fetch over ROS 2 (no oracle: nothing but its sensors), and what the log says of it."""
    from deploy.robot.workspace import load_workspace
    from deploy.ros.ros2_fetch import Ros2Fetch, load_ros2_config

    cfg = load_ros2_config(ros_config)
    robot = Ros2Fetch(cfg, workspace=load_workspace(workspace), calibration=calibration)
    meta = dict(ros2=cfg, sensing=dict(depth_model=cfg.depth_model))
    return robot, None, meta


def run_picks(
    *,
    prompt: str,
    robot_kind: str,
    policy: str,
    seed: int,
    num_objects: int,
    level: str,
    max_attempts: int | None,
    log_path: Path | None,
    video: Path | None,
    search: bool,
    cup_name: str,
    quiet: bool,
    give_up_after: int = 2,
    overwrite: bool = False,
    preset: str | None = None,
    screen: float | None = None,
    depth_model: str = "carmine",
    calibration_error: bool = True,
    segmenter: str | None = None,
    weights: str | None = None,
    ros_config: Path | None = None,
    workspace: Path | None = None,
    calibration: str | None = None,
    checkpoint: str | None = None,
    views: str = "fallback",
    slip_strain: float = 0.95,
    seal_stop: bool = False,
    nudges: int = NudgeConfig.in_a_row,
    substeps: int | None = None,
) -> dict:
    """The body of ``pick-all`` / ``pick``: returns the run summary.

    ``max_attempts``: None for 2 x objects + 3, 0 for none (the robot does not move);
    ``give_up_after``: failed grasps before an object is left, 0 for never. Everything is
    checked (:func:`check_run`, then the prompt against the built scene) before the log
    or the video is opened. With ``overwrite`` an existing log is kept whole until the run
    ends and then replaced (see :class:`deploy.log.trial_log.TrialLogger`); stderr says so.
    """
    from calibration.result import calibration_to_data
    from deploy.log.trial_log import TrialLogger
    from deploy.nudge import is_nudge
    from deploy.pick import PickConfig, RunConfig, first_look, pick_all
    from deploy.robot.twin import CalibrationError, SimFetch, TwinConfig
    from deploy.views import ViewConfig
    from policy.segmentation import (
        SegmenterConfig,
        default_segmenter_name,
        get_segmenter,
    )
    from policy.segmentation.prompt import match_catalogue, parse_prompt
    from sim.depth_model import check_depth_model, sensing_record

    if preset is not None:
        if preset not in TWIN_PRESETS:
            raise ConfigError(f"--preset {preset!r}: choose one of {', '.join(TWIN_PRESETS)}")
        num_objects, level = TWIN_PRESETS[preset]
    if screen is None:
        screen = PRESET_SCREEN if preset is not None else 0.0
    check_depth_model(depth_model)
    if not 0 <= slip_strain <= 1:
        raise ConfigError(
            f"--slip-strain {slip_strain}: a share of the strain that breaks the seal, in "
            "(0, 1], or 0 to never set an object down"
        )
    view_cfg = ViewConfig(mode=views)  # a bad --views is refused before anything is built
    nudge_cfg = NudgeConfig(in_a_row=nudges)  # and so is a bad --nudges
    seg_cfg = SegmenterConfig(segmenter or default_segmenter_name(weights), weights=weights)
    robot_kind, robot_choice = choose_robot(robot_kind, ros_config)
    if robot_kind == "ros2" and seg_cfg.name == "sim":
        raise ConfigError(
            "--segmenter sim reads the twin's renderer masks: a real robot has none; use "
            "geometric or groundingdino-sam with --robot ros2"
        )
    cup = check_run(
        prompt=prompt,
        robot_kind=robot_kind,
        policy=policy,
        seed=seed,
        num_objects=num_objects,
        level=level,
        max_attempts=max_attempts,
        give_up_after=give_up_after,
        log_path=log_path,
        video=video,
        cup_name=cup_name,
        overwrite=overwrite,
        checkpoint=checkpoint,
    )
    from deploy.robot.fetch_model import FETCH

    camera_cal, cal_lines = resolve_calibration(calibration, robot_kind, FETCH.name)
    if not quiet:
        for line in cal_lines:
            typer.secho(line, err=True, fg="yellow" if line.startswith("warning") else None)
    # models load before the robot is built: missing weights are a clear error, at once
    seg = None if seg_cfg.name == "sim" else get_segmenter(seg_cfg)
    if robot_kind == "ros2":
        robot, oracle, robot_meta = _real_robot(ros_config, workspace, camera_cal)
    else:
        twin_cfg = TwinConfig(
            seed=seed,
            num_objects=num_objects,
            level=level,
            depth_model=depth_model,
            calibration=CalibrationError() if calibration_error else CalibrationError.none(),
            screen=screen,
            **({} if substeps is None else dict(substeps=substeps)),
        )
        robot = oracle = SimFetch(twin_cfg, cup, camera_cal)
        robot_meta = dict(
            sensing=sensing_record(twin_cfg.depth_model),
            seed=seed,
            level=level,
            num_objects=len(robot.objects),
            screen=_screen_record(robot, screen),
            objects={
                oid: dict(name=o.name, category=o.category, color=o.color, level=o.level)
                for oid, o in robot.objects.items()
            },
        )
    if seg_cfg.name == "sim":
        cat = oracle.catalogue()
        seg = get_segmenter(seg_cfg, truth=oracle.truth_masks, catalogue=cat)
        if not match_catalogue(parse_prompt(prompt), cat):
            names = ", ".join(sorted({o["name"] for o in cat.values()}))
            raise ConfigError(
                f"--prompt {prompt!r}: nothing in the scene matches (the scene holds: "
                f"{names}); name one of them"
            )
    else:
        try:  # refused here, before the log is opened
            first_look(robot, cup, seg, prompt, search)
        except SimError:
            robot.close()
            raise
    cfg = PickConfig(
        policy=policy,
        checkpoint=checkpoint,
        prompt=prompt,
        max_attempts=max_attempts,
        search=search,
        give_up_after=None if give_up_after == 0 else give_up_after,  # 0: never give up
        views=view_cfg,
        slip_strain=None if slip_strain == 0 else slip_strain,  # 0: never set down
        seal_stop=seal_stop,
        nudge=nudge_cfg,
    )
    run = RunConfig(
        robot=robot_kind,
        robot_choice=robot_choice,
        pick=cfg,
        segmenter=seg_cfg,
        cup=cup_name,
        twin=None if oracle is None else robot.cfg,
        ros2=robot_meta.pop("ros2", None),
        camera_calibration=None if camera_cal is None else calibration_to_data(camera_cal),
        camera_calibration_file=None if camera_cal is None else str(camera_cal.path),
    )
    meta = dict(
        run=run.to_dict(),  # the whole run: deploy replay rebuilds it from this
        robot=robot_kind,
        policy=policy,
        policy_checkpoint=_checkpoint_record(policy, checkpoint),
        prompt=prompt,
        **robot_meta,
        workspace=robot.workspace.to_dict(),
        cup=cup.to_dict(),
    )
    if video is not None:
        try:
            robot.start_video(video)
        except RuntimeError as e:
            raise OutputPathError(f"--video {video}: {e}") from None
    logger = None
    try:
        if log_path is not None:
            logger = TrialLogger(log_path, meta, overwrite=overwrite)
            if logger.replacing:
                typer.secho(
                    f"warning: --overwrite: {log_path} will be replaced when this run ends; "
                    f"until then the old log is kept and attempts go to {logger.writing_to}",
                    fg="yellow",
                    err=True,
                )

        def on_attempt(rec):
            if logger is not None:
                logger.write(rec)
            if not quiet and is_nudge(rec.details):
                typer.echo(
                    f"nudge        object {rec.object_id:>3} {rec.object_name:<20.20} "
                    f"({rec.details['stuck']}): {rec.reason}",
                    err=True,
                )
            elif not quiet:
                t = rec.timings
                score = rec.candidate_scores[rec.chosen] if rec.chosen >= 0 else float("nan")
                typer.echo(
                    f"attempt {rec.index + 1:>3}  object {rec.object_id:>3} "
                    f"{rec.object_name:<20.20} score {score:5.2f}  "
                    f"plan {1000 * t.get('plan', 0):6.0f} ms  "
                    f"{'picked' if rec.success else 'FAILED: ' + rec.reason}",
                    err=True,
                )

        res = pick_all(robot, cup, cfg, segmenter=seg, on_attempt=on_attempt, oracle=oracle)
    finally:
        robot.close()
        if logger is not None:
            logger.close()
            if logger.replacing:
                typer.secho(
                    f"warning: replaced the existing log {log_path} "
                    f"({logger.count} attempt(s) logged)",
                    fg="yellow",
                    err=True,
                )
    scene = (
        dict(robot="ros2", objects=None)
        if oracle is None
        else dict(
            seed=seed,
            level=level,
            objects=len(robot.objects),
            removed_at_drop=len(robot.removed),
            screen=_screen_record(robot, screen),
            depth_model=depth_model,
            calibration_error=calibration_error,
        )
    )
    return dict(
        robot=robot_kind,
        robot_choice=robot_choice,
        scene=scene,
        segmenter=seg_cfg.name,
        attempts=len(res.attempts),
        successes=res.successes,
        success_rate=(res.successes / len(res.attempts)) if res.attempts else None,
        cleared=res.cleared,
        remaining=res.remaining,
        given_up=res.given_up,
        left={str(k): v for k, v in res.left.items()},
        left_sealable={str(k): v for k, v in res.left_sealable.items()},
        left_seen=res.left_seen,
        knocked_off=res.knocked_off,
        stopped=res.stopped,
        prompt=prompt,
        search=search,
        objects_picked=len({a.object_id for a in res.attempts if a.success}),
        nudges=[
            dict(
                index=n.index,
                object_id=n.object_id,
                object=n.object_name,
                reason=n.reason,
                stuck=n.details["stuck"],
                push=n.details["push"],
                timings=n.timings,
            )
            for n in res.nudges
        ],
        seconds=res.seconds,
        log=str(log_path) if log_path else None,
        log_replaced=logger is not None and logger.replacing,
        video=str(video) if video else None,
        per_attempt=[
            dict(
                index=a.index,
                object_id=a.object_id,
                object=a.object_name,
                success=a.success,
                reason=a.reason,
                timings=a.timings,
                lift=a.details.get("lift"),
                truth=a.details.get("truth"),
                pile=a.details.get("pile"),
            )
            for a in res.attempts
        ],
    )


def _summary_line(res: dict) -> str:
    rate = "n/a" if res["success_rate"] is None else f"{100 * res['success_rate']:.1f}%"
    return (
        f"{res['successes']}/{res['attempts']} attempts succeeded ({rate}); "
        f"{res['objects_picked']}/{res['scene']['objects'] or '?'} objects picked; "
        + (
            ("every match picked" if res.get("search") else "table clear")
            if res["cleared"]
            else "left: " + str(res["remaining"])
        )
        + (f" ({res['stopped']})" if res.get("stopped") else "")
        + (f"; {len(res['nudges'])} nudge(s)" if res.get("nudges") else "")
        + " "
        f"({res['seconds']:.0f} s)" + (f"; log {res['log']}" if res["log"] else "")
    )


_ROBOT_HELP = (
    "auto (a Fetch answering on the ROS 2 graph, else the twin) | sim (the SAPIEN twin) | "
    "ros2 (a Fetch over ROS 2: a real one, or `deploy twin-node`)."
)
_ROS_CONFIG_HELP = "ROS 2 interface names and timeouts (YAML over deploy/assets/ros2_fetch.yaml)."
_WORKSPACE_HELP = "Where the table is for a real robot (default deploy/assets/workspace.yaml)."
_POLICY_HELP = "analytic | baseline | dexnet | pointnet (the learned one)."
_CHECKPOINT_HELP = "pointnet's network (default: the shipped checkpoint)."
_LEVEL_HELP = f"Object level: {LEVEL_CHOICES} (all but 1: in a bin)."
_ATTEMPTS_HELP = "Attempt budget (default: 2 x objects + 3; 0: no attempt, nothing moves)."
_GIVE_UP_HELP = "Leave an object after this many failed grasps on it (0: never)."
_LOG_HELP = "Write every attempt to this MCAP file (an existing one only with --overwrite)."
_PRESET_HELP = (
    "The paper's real-robot protocol: level1 (20 primitive objects on the table), level2 "
    "(40 objects in a bin), mix (60 of levels 1 and 2 in a bin: --level 1+2); sets "
    "--num-objects and --level."
)
_SCREEN_HELP = (
    "Twin objects: draw only models the cup can pick alone in at least this share of "
    f"their resting poses (default {PRESET_SCREEN} with --preset, else 0: every model)."
)
_DEPTH_HELP = "Head-camera sensor: carmine (structured-light depth, a real Fetch) | ideal."
_CALIB_HELP = "Believed camera pose / intrinsics off by a few mm and 0.3 deg, as a real robot."
_CALIBRATION_HELP = (
    "Head-camera calibration: auto (a real robot's file from `calibration head-camera`, if "
    "any; none on the twin) | none | a calibration YAML (its intrinsics and extrinsics "
    "replace the believed camera)."
)
_SLIP_HELP = (
    "Set the object down where it was when the seal's strain passes this share of what "
    "breaks it during the lift (0: never; robots without a strain reading never do)."
)
_SEAL_STOP_HELP = (
    "Stop the approach where the vacuum seals (a guarded move) and back out from there "
    "(default: press on to the planned contact)."
)
_SUBSTEPS_HELP = (
    "Twin only: physics steps per 1/240 s control step (default: the twin's, "
    "deploy.robot.twin.TwinConfig.substeps); the scene is made the same either way."
)
_OVERWRITE_HELP = "Replace an existing --log / --video; the old log is kept until the run ends."


def _screen_record(twin, screen: float) -> dict | None:
    """The twin's object screen for the run's record (None: none)."""
    return None if twin.screened is None else dict(min_share=screen, **twin.screened.record())


def _pick_command(search: bool, as_json: bool, verbose: bool, **opts) -> None:
    _setup_logging(verbose)
    try:
        res = run_picks(search=search, quiet=as_json, **opts)
    except SimError as e:
        _fail(e)
    print(json.dumps(res)) if as_json else typer.echo(_summary_line(res))


_NUDGES_HELP = (
    "Where an observation gives no plannable grasp, the cup pushes the highest object "
    "without a grasp and the loop looks again: at most this many times in a row without a "
    "successful pick (0: never; the run ends there)."
)
_VIEWS_HELP = (
    "Head views per attempt: single | fallback (the default: two more head poses when the "
    "first view shows no target or nothing plannable, fused in the table frame) | always."
)
_SEGMENTER_HELP = (
    "Instance masks from: geometric (RGB-D alone, no weights; the default) | "
    "groundingdino-sam (needs --weights; the default when they are given) | sim (the "
    "renderer's masks: an ablation's upper bound, twin only)."
)
_WEIGHTS_HELP = (
    "groundingdino-sam weights: a folder with grounding-dino/ and sam/ (Hugging Face "
    "save_pretrained folders), or DINO,SAM."
)


def _pick_cli(name: str, search: bool, prompt_option, doc: str) -> None:
    """Register ``pick-all`` / ``pick``: one option list for both (they differ in the
    prompt's default and in ``search``)."""

    def command(
        prompt: str = prompt_option,
        robot: str = typer.Option("auto", help=_ROBOT_HELP),
        ros_config: Path = typer.Option(None, help=_ROS_CONFIG_HELP),
        workspace: Path = typer.Option(None, help=_WORKSPACE_HELP),
        policy: str = typer.Option("analytic", help=_POLICY_HELP),
        checkpoint: Path = typer.Option(None, help=_CHECKPOINT_HELP),
        segmenter: str = typer.Option(None, help=_SEGMENTER_HELP),
        weights: str = typer.Option(None, help=_WEIGHTS_HELP),
        scene: int = typer.Option(0, min=0, help="Twin scene seed."),
        num_objects: int = typer.Option(
            10, min=1, max=MAX_OBJECTS, help="Objects dropped into the twin scene."
        ),
        level: str = typer.Option("1", help=_LEVEL_HELP),
        max_attempts: int = typer.Option(None, min=0, help=_ATTEMPTS_HELP),
        give_up_after: int = typer.Option(2, min=0, help=_GIVE_UP_HELP),
        log_file: Path = typer.Option(None, "--log", help=_LOG_HELP),
        video: Path = typer.Option(None, help="Third-person MP4 of the twin's run."),
        overwrite: bool = typer.Option(False, "--overwrite", help=_OVERWRITE_HELP),
        cup: str = typer.Option("bellows_15mm", help="Cup preset or YAML file."),
        preset: str = typer.Option(None, help=_PRESET_HELP),
        screen: float = typer.Option(None, min=0.0, max=1.0, help=_SCREEN_HELP),
        depth_model: str = typer.Option("carmine", help=_DEPTH_HELP),
        calibration_error: bool = typer.Option(True, help=_CALIB_HELP),
        calibration: str = typer.Option(None, help=_CALIBRATION_HELP),
        views: str = typer.Option("fallback", help=_VIEWS_HELP),
        slip_strain: float = typer.Option(0.95, min=0.0, max=1.0, help=_SLIP_HELP),
        seal_stop: bool = typer.Option(False, help=_SEAL_STOP_HELP),
        nudges: int = typer.Option(NudgeConfig.in_a_row, min=0, help=_NUDGES_HELP),
        substeps: int = typer.Option(None, min=1, help=_SUBSTEPS_HELP),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
        verbose: bool = typer.Option(False, "--verbose", "-v"),
    ) -> None:
        _pick_command(
            search,
            as_json,
            verbose,
            prompt=prompt,
            robot_kind=robot,
            ros_config=ros_config,
            workspace=workspace,
            policy=policy,
            checkpoint=None if checkpoint is None else str(checkpoint),
            segmenter=segmenter,
            weights=weights,
            seed=scene,
            num_objects=num_objects,
            level=level,
            max_attempts=max_attempts,
            give_up_after=give_up_after,
            log_path=log_file,
            video=video,
            overwrite=overwrite,
            cup_name=cup,
            preset=preset,
            screen=screen,
            depth_model=depth_model,
            calibration_error=calibration_error,
            calibration=calibration,
            views=views,
            slip_strain=slip_strain,
            seal_stop=seal_stop,
            nudges=nudges,
            substeps=substeps,
        )

    command.__doc__ = doc
    app.command(name=name)(command)


_pick_cli(
    "pick-all",
    False,
    typer.Option("all objects", help="What to pick: 'all objects', or colour / shape words."),
    "Pick every object matching the prompt until the table is clear.",
)
_pick_cli(
    "pick",
    True,
    typer.Option(..., help='The target, e.g. "the red box".'),
    "Pick only the objects matching the prompt; while none is visible, clear the others.",
)


@app.command()
def report(
    files: list[Path] = typer.Argument(..., help="Trial logs (.mcap) from pick-all / pick."),
    out: Path = typer.Option(None, help="Folder for report.md, report.csv, success_rate.png."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """The paper's Table III per clutter level from trial logs. A damaged log counts its
    complete attempts (with a warning); a missing file, a non-MCAP or non-trial file, or an
    unwritable --out is an error; a log given twice is counted once."""
    _setup_logging()
    from deploy.log.report import (
        OUT_FILES,
        format_report,
        report_json,
        trial_report,
        write_report_files,
    )
    from deploy.log.trial_log import TrialLogError, check_trial_path
    from sim.files import check_output_dir, check_output_file

    try:
        if out is not None:  # before reading any log: a report is never lost at the end
            check_output_dir(out, "--out")
            for name in OUT_FILES:
                check_output_file(out / name, "--out", overwrite=True)
        for f in files:
            check_trial_path(f)
        rep = trial_report(files)
        if rep["not_trial"]:
            raise TrialLogError("; ".join(e["error"] for e in rep["not_trial"]))
        if out is not None:
            rep["written"] = write_report_files(rep, out)
    except SimError as e:
        _fail(e)
    for d in rep["duplicates"]:
        typer.secho(f"warning: {d}", fg="yellow", err=True)
    if as_json:
        print(report_json(rep))
    else:
        typer.echo(format_report(rep))
        for e in rep.get("errors", []):
            typer.secho(f"warning: {e['path']}: {e['error']}", fg="yellow", err=True)
    if not rep.get("files") or all(f.get("attempts", 0) == 0 for f in rep["files"]):
        raise typer.Exit(1)


@app.command()
def replay(
    file: Path = typer.Argument(..., help="A trial log (.mcap)."),
    execute: bool = typer.Option(
        False, "--execute", help="Re-execute the logged trajectories on a twin."
    ),
    top: int = typer.Option(5, min=1, help="Ranked candidates compared per attempt."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Re-run the policy on each logged observation and compare the grasp ranking."""
    _setup_logging()
    from deploy.log.replay import format_replay, replay_log

    try:
        res = replay_log(file, execute=execute, top=top)
    except SimError as e:
        _fail(e)
    print(json.dumps(res)) if as_json else typer.echo(format_replay(res))
    if not res["intact"]:
        raise typer.Exit(1)


@app.command("twin-node")
def twin_node(
    scene: int = typer.Option(0, min=0, help="Twin scene seed."),
    num_objects: int = typer.Option(
        10, min=0, max=MAX_OBJECTS, help="Objects dropped into the twin scene (0: none)."
    ),
    level: str = typer.Option("1", help=_LEVEL_HELP),
    screen: float = typer.Option(
        0.0,
        min=0.0,
        max=1.0,
        help="Draw only models the cup can pick alone in this share of drops.",
    ),
    depth_model: str = typer.Option("carmine", help=_DEPTH_HELP),
    calibration_error: bool = typer.Option(True, help=_CALIB_HELP),
    cup: str = typer.Option("bellows_15mm", help="Cup preset or YAML file."),
    ros_config: Path = typer.Option(
        None, help="Interface names: a YAML over deploy/assets/ros2_fetch.yaml."
    ),
    node_name: str = typer.Option("fetch_twin", help="The node's name on the graph."),
    camera_hz: float = typer.Option(
        5.0, min=0, help="Head-camera frames per simulated second (0: no camera)."
    ),
    real_time_factor: float = typer.Option(
        1.0, min=0, help="Simulated s per wall-clock s (0: as fast as it goes)."
    ),
    stamps: str = typer.Option(
        "sim", help="Header stamps: sim (sim time, on /clock) | wall (the system clock at send)."
    ),
    record_frames: Path = typer.Option(
        None, help="Write each published camera frame (the twin's own data) here as .npz."
    ),
    carry_plate: Path = typer.Option(
        None, help="A tag board YAML held on the cup (for calibration head-camera --robot ros2)."
    ),
    fault_camera_paused: bool = typer.Option(
        False, "--fault-camera-paused", help="Fault: the head camera publishes nothing."
    ),
    fault_abort_after: float = typer.Option(
        -1.0, help="Fault: abort every trajectory goal this many s after it starts (-1: off)."
    ),
    as_json: bool = typer.Option(
        False, "--json", help="Print one JSON object on stdout once the node serves."
    ),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Serve the twin on a ROS 2 graph with a real Fetch's interfaces, until Ctrl-C or
    SIGTERM (needs scripts/setup_ros.sh; set ROS_DOMAIN_ID and, for a machine of your own,
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST)."""
    _setup_logging(verbose)
    if not verbose:
        logging.getLogger("deploy.ros.twin_node").setLevel(logging.INFO)
    from deploy.robot.twin import CalibrationError, TwinConfig
    from deploy.ros.twin_node import TwinNodeConfig, serve_twin

    if level_numbers(level) is None:
        _fail(ConfigError(f"--level {level!r}: choose {LEVEL_CHOICES}"))
    twin_cfg = TwinConfig(
        seed=scene,
        num_objects=num_objects,
        level=level,
        depth_model=depth_model,
        calibration=CalibrationError() if calibration_error else CalibrationError.none(),
        screen=screen,
    )
    node_cfg = TwinNodeConfig(
        node_name=node_name,
        camera_hz=camera_hz,
        real_time_factor=real_time_factor,
        stamps=stamps,
        record_dir=record_frames,
        carry_plate=carry_plate,
        fault_camera_paused=fault_camera_paused,
        fault_abort_after_s=fault_abort_after,
    )

    def ready(info: dict) -> None:
        if as_json:
            print(json.dumps(info), flush=True)
        else:
            typer.secho(
                f"twin node {info['node']} serving on ROS_DOMAIN_ID {info['domain_id']} "
                "(Ctrl-C to stop)",
                err=True,
                fg="cyan",
            )

    try:
        serve_twin(twin_cfg, node_cfg, ros_config, cup, on_ready=ready)
    except SimError as e:
        _fail(e)


def main() -> None:
    run_app(app)


if __name__ == "__main__":
    main()
