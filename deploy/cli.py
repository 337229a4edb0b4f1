"""``deploy`` command line: the pick loops on the twin or a real Fetch, trial reports, replay."""

from __future__ import annotations

import json
import logging
import warnings
from dataclasses import asdict
from pathlib import Path

import typer

from sim.cli_common import fail as _fail
from sim.cli_common import setup_logging
from sim.errors import SimError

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


def run_picks(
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
) -> dict:
    """The body of ``pick-all`` / ``pick``: returns the run summary."""
    from deploy.pick import PickConfig, pick_all
    from deploy.sim_fetch import SimFetch, TwinConfig
    from deploy.trial_log import TrialLogger
    from sim.suction.cup import load_cup

    cup = load_cup(cup_name)
    if robot_kind == "ros2":
        from deploy.ros2_fetch import Ros2Fetch

        Ros2Fetch()  # raises with a clear message where rclpy is missing
        raise SimError(
            "the ros2 robot needs a segmenter (text-prompt segmentation arrives with its issue); "
            "use --robot sim for now"
        )
    if robot_kind != "sim":
        raise SimError(f"unknown robot '{robot_kind}': use sim or ros2")
    twin_cfg = TwinConfig(seed=seed, num_objects=num_objects, level=level)
    robot = SimFetch(twin_cfg, cup)
    if video is not None:
        robot.start_video(video)
    cfg = PickConfig(
        policy=policy,
        prompt=prompt,
        max_attempts=max_attempts,
        search=search,
        give_up_after=give_up_after or None,
    )
    meta = dict(
        robot="sim",
        policy=policy,
        policy_checkpoint="none (analytic policy)",
        prompt=prompt,
        seed=seed,
        level=level,
        num_objects=len(robot.objects),
        objects={
            oid: dict(name=o.name, category=o.category, color=o.color, level=o.level)
            for oid, o in robot.objects.items()
        },
        twin=asdict(twin_cfg),
        pick=dict(
            policy=policy,
            prompt=prompt,
            max_attempts=max_attempts,
            search=search,
            top_k=cfg.top_k,
            per_object=cfg.per_object,
            load_points=cfg.load_points,
            give_up_after=cfg.give_up_after,
        ),
        cup=cup.to_dict(),
    )
    logger = TrialLogger(log_path, meta, overwrite=True) if log_path else None

    def on_attempt(rec):
        if logger:
            logger.write(rec)
        if not quiet:
            t = rec.timings
            score = rec.candidate_scores[rec.chosen] if rec.chosen >= 0 else float("nan")
            typer.echo(
                f"attempt {rec.index + 1:>3}  object {rec.object_id:>3} {rec.object_name:<20.20} "
                f"score {score:5.2f}  plan {1000 * t.get('plan', 0):6.0f} ms  "
                f"{'picked' if rec.success else 'FAILED: ' + rec.reason}",
                err=True,
            )

    try:
        res = pick_all(robot, cup, cfg, on_attempt=on_attempt)
    finally:
        if logger:
            logger.close()
        if video is not None:
            robot.stop_video()
    return dict(
        scene=dict(
            seed=seed, level=level, objects=len(robot.objects), removed_at_drop=len(robot.removed)
        ),
        attempts=len(res.attempts),
        successes=res.successes,
        success_rate=(res.successes / len(res.attempts)) if res.attempts else None,
        cleared=res.cleared,
        remaining=res.remaining,
        given_up=res.given_up,
        stopped=res.stopped,
        prompt=prompt,
        search=search,
        objects_picked=len({a.object_id for a in res.attempts if a.success}),
        seconds=res.seconds,
        log=str(log_path) if log_path else None,
        video=str(video) if video else None,
        per_attempt=[
            dict(
                index=a.index,
                object_id=a.object_id,
                object=a.object_name,
                success=a.success,
                reason=a.reason,
                timings=a.timings,
            )
            for a in res.attempts
        ],
    )


def _summary_line(res: dict) -> str:
    rate = "n/a" if res["success_rate"] is None else f"{100 * res['success_rate']:.1f}%"
    return (
        f"{res['successes']}/{res['attempts']} attempts succeeded ({rate}); "
        f"{res['objects_picked']}/{res['scene']['objects']} objects picked; "
        + (
            ("every match picked" if res.get("search") else "table clear")
            if res["cleared"]
            else "left: " + str(res["remaining"])
        )
        + (f" ({res['stopped']})" if res.get("stopped") else "")
        + " "
        f"({res['seconds']:.0f} s)" + (f"; log {res['log']}" if res["log"] else "")
    )


@app.command(name="pick-all")
def pick_all_cmd(
    prompt: str = typer.Option(
        "all objects", help="What to pick (the twin matches names, colours, categories)."
    ),
    robot: str = typer.Option("sim", help="sim (the SAPIEN twin) | ros2 (a real Fetch)."),
    policy: str = typer.Option("analytic", help="analytic | baseline | dexnet."),
    scene: int = typer.Option(0, help="Twin scene seed."),
    num_objects: int = typer.Option(10, help="Objects dropped into the twin scene."),
    level: str = typer.Option("1", help="Object level 1, 2, 3 or mix (2, 3, mix: in a bin)."),
    max_attempts: int = typer.Option(None, help="Attempt budget (default: 2 x objects + 3)."),
    give_up_after: int = typer.Option(
        2, help="Leave an object after this many failed grasps on it (0: never)."
    ),
    log_file: Path = typer.Option(None, "--log", help="Write every attempt to this MCAP file."),
    video: Path = typer.Option(None, help="Third-person MP4 of the twin's run."),
    cup: str = typer.Option("bellows_15mm", help="Cup preset or YAML file."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Pick every object matching the prompt until the table is clear."""
    _setup_logging(verbose)
    try:
        res = run_picks(
            prompt,
            robot,
            policy,
            scene,
            num_objects,
            level,
            max_attempts,
            log_file,
            video,
            False,
            cup,
            as_json,
            give_up_after,
        )
    except (SimError, KeyError, ValueError, RuntimeError) as e:
        _fail(e)
    print(json.dumps(res)) if as_json else typer.echo(_summary_line(res))


@app.command(name="pick")
def pick_cmd(
    prompt: str = typer.Option(..., help='The target, e.g. "the red mug".'),
    robot: str = typer.Option("sim"),
    policy: str = typer.Option("analytic"),
    scene: int = typer.Option(0),
    num_objects: int = typer.Option(10),
    level: str = typer.Option("1"),
    max_attempts: int = typer.Option(None),
    give_up_after: int = typer.Option(2, help="Leave an object after this many failures."),
    log_file: Path = typer.Option(None, "--log"),
    video: Path = typer.Option(None),
    cup: str = typer.Option("bellows_15mm"),
    as_json: bool = typer.Option(False, "--json"),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Pick only the objects matching the prompt; while none is visible, clear the others."""
    _setup_logging(verbose)
    try:
        res = run_picks(
            prompt,
            robot,
            policy,
            scene,
            num_objects,
            level,
            max_attempts,
            log_file,
            video,
            True,
            cup,
            as_json,
            give_up_after,
        )
    except (SimError, KeyError, ValueError, RuntimeError) as e:
        _fail(e)
    print(json.dumps(res)) if as_json else typer.echo(_summary_line(res))


@app.command()
def report(
    files: list[Path] = typer.Argument(..., help="Trial logs (.mcap) from pick-all / pick."),
    out: Path = typer.Option(None, help="Folder for report.md, report.csv, success_rate.png."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """The paper's Table III per clutter level from trial logs."""
    _setup_logging()
    from deploy.report import format_report, report_json, trial_report, write_report_files

    rep = trial_report(files)
    if out is not None:
        rep["written"] = write_report_files(rep, out)
    if as_json:
        print(report_json(rep))
    else:
        typer.echo(format_report(rep))
        for e in rep.get("errors", []):
            typer.secho(f"warning: {e}", fg="yellow", err=True)
    if not rep.get("files") or all(f.get("attempts", 0) == 0 for f in rep["files"]):
        raise typer.Exit(1)


@app.command()
def replay(
    file: Path = typer.Argument(..., help="A trial log (.mcap)."),
    execute: bool = typer.Option(
        False, "--execute", help="Re-execute the logged trajectories on a twin."
    ),
    top: int = typer.Option(5, help="Ranked candidates compared per attempt."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Re-run the policy on each logged observation and compare the grasp ranking."""
    _setup_logging()
    from deploy.replay import format_replay, replay_log

    try:
        res = replay_log(file, execute=execute, top=top)
    except SimError as e:
        _fail(e)
    print(json.dumps(res)) if as_json else typer.echo(format_replay(res))
    if not res["intact"]:
        raise typer.Exit(1)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
