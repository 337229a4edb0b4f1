"""``testboard`` command line: export the printable board, compare the seal models on it."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from sim.cli_common import run_app, user_errors
from sim.files import atomic_write_text, check_output_file, json_default

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Sim-Suction testboard.")


@app.command()
def version() -> None:
    """Print the installed version."""
    from importlib.metadata import version as v

    typer.echo(v("sim-suction"))


@app.command()
@user_errors
def export(
    cup: str = typer.Option(
        "bellows_15mm", help="Cup preset (bellows_15mm, bellows_25mm) or YAML."
    ),
    out: Path = typer.Option(..., help="Folder to write the STL, GLB, drawing and tag sheet into."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing files."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Write the printable seal testboard for a cup: STL (mm), twin GLB (m), drawing with
    print instructions, tag sheet and a JSON description."""
    from testboard.board import make_testboard
    from testboard.export import export_testboard

    summary = export_testboard(make_testboard(cup), out, overwrite=overwrite)
    if as_json:
        typer.echo(json.dumps(summary, default=json_default))
        return
    x, y, z = summary["size_mm"]
    typer.echo(
        f"{summary['out']}: testboard for {summary['cup']}, {x:.1f} x {y:.1f} x {z:.1f} mm, "
        f"{summary['parts']} parts ({summary['mass_kg'] * 1e3:.0f} g of PLA), "
        f"{len(summary['files'])} files"
    )
    typer.echo("print it as drawing.png says; tags.png at 100 % scale")


@app.command()
@user_errors
def compare(
    cup: str = typer.Option(
        "bellows_15mm", help="Cup preset (bellows_15mm, bellows_25mm) or YAML."
    ),
    cells: str = typer.Option(None, help="Comma-separated cell labels (default: all)."),
    trials: list[Path] = typer.Option(
        None, help="Trial logs (MCAP) of `testboard trial`: the table from what the robot did."
    ),
    spacing: float = typer.Option(0.1, min=0.01, help="Candidate grid pitch, in cup radii."),
    tilts: str = typer.Option("0,10", help="Approach tilts from vertical, degrees."),
    picture: Path = typer.Option(None, help="PNG: the board coloured by each model's verdict."),
    out: Path = typer.Option(None, help="JSON file for the whole result (config included)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace --out and --picture."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Table II: of the candidates each seal model (DexNet, Sim-Suction) predicts as
    sealed, how many hold: in the twin by the reference seal model and the lift, or, with
    --trials, as the robot's vacuum reported in logged trials."""
    from sim.cli_common import setup_logging
    from sim.errors import ConfigError
    from sim.files import check_output_file
    from testboard.board import make_testboard
    from testboard.compare import (
        CandidateConfig,
        CompareConfig,
        compare_in_twin,
        comparison_picture,
        table_markdown,
    )

    setup_logging()
    if trials:
        from testboard.trials import read_trial_attempts, trials_table

        rows = [r for t in trials for r in read_trial_attempts(t)]
        summary = trials_table(rows) | {"trials": [str(t) for t in trials]}
        if out is not None:
            check_output_file(out, "--out", overwrite=overwrite)
            atomic_write_text(out, json.dumps(summary, indent=1, default=json_default))
        if as_json:
            typer.echo(json.dumps(summary, default=json_default))
            return
        typer.echo(_trials_markdown(summary))
        return
    try:
        tilt_list = tuple(float(t) for t in tilts.split(","))
    except ValueError:
        raise ConfigError(
            f"--tilts {tilts!r}: give degrees separated by commas, e.g. 0,10"
        ) from None
    if any(not 0 <= t < 45 for t in tilt_list):
        raise ConfigError(f"--tilts {tilts}: each tilt must be in [0, 45) degrees")
    for path, option in ((out, "--out"), (picture, "--picture")):
        if path is not None:
            check_output_file(path, option, overwrite=overwrite)
    board = make_testboard(cup)
    labels = None if cells is None else tuple(c.strip() for c in cells.split(",") if c.strip())
    cfg = CompareConfig(
        cup=board.cup.name,
        cells=labels,
        candidates=CandidateConfig(spacing=spacing, tilts_deg=tilt_list),
    )
    result = compare_in_twin(board, cfg)
    summary = result.summary()
    if picture is not None:
        comparison_picture(board, result, picture)
        summary["picture"] = str(picture)
    if out is not None:
        atomic_write_text(out, json.dumps(summary, indent=1, default=json_default))
    if as_json:
        typer.echo(json.dumps(summary, default=json_default))
        return
    typer.echo(table_markdown(result))
    typer.echo(
        f"{summary['candidates']} candidates on {len(summary['cells'])} cells, "
        f"{summary['seconds']:.0f} s; outcome: reference seal model + lift (loose parts)"
    )


def _trials_markdown(summary: dict) -> str:
    def cell(d):
        rate = "-" if d["rate"] is None else f"{d['rate']:.2f} %"
        return f"{d['held']} / {d['predicted']} ({rate})"

    names = {"dexnet": "DexNet", "simsuction": "Sim-Suction", "pointnet": "PointNet"}
    models = [m for m in names if m in summary["table"]]
    lines = ["| model | predicted sealed | held | held rate |", "|---|---|---|---|"]
    for m in models:
        t = summary["table"][m]
        rate = "-" if t["rate"] is None else f"{t['rate']:.2f} %"
        lines.append(f"| {names[m]} | {t['predicted']} | {t['held']} | {rate} |")
    head = " | ".join(f"{names[m]} held / predicted" for m in models)
    lines += ["", f"| cell | kind | {head} |", "|---|---|" + "---|" * len(models)]
    for c in summary["cells"]:
        row = " | ".join(cell(c[m]) for m in models)
        lines.append(f"| {c['label']} | {c['kind']} | {row} |")
    lines.append(
        f"{summary['attempts']} attempts, {summary['not_executed']} not executed (no plan)"
    )
    return "\n".join(lines)


@app.command()
@user_errors
def trial(
    robot: str = typer.Option("sim", help="sim (the twin) or ros2 (a Fetch over ROS 2)."),
    model: str = typer.Option(
        "simsuction",
        help="Whose predicted-sealed candidates to try: simsuction, dexnet, pointnet, both.",
    ),
    checkpoint: Path = typer.Option(
        None, help="pointnet's checkpoint (--model pointnet; default: the shipped one)."
    ),
    cup: str = typer.Option("bellows_15mm", help="Cup preset or YAML (the board it has)."),
    cells: str = typer.Option(None, help="Comma-separated cell labels (default: all)."),
    spacing: float = typer.Option(0.4, min=0.01, help="Candidate grid pitch, in cup radii."),
    tilts: str = typer.Option("0", help="Approach tilts from vertical, degrees."),
    max_attempts: int = typer.Option(0, min=0, help="0: every chosen candidate."),
    locate: str = typer.Option(
        "tags", help="tags (calibration board-pose), nominal (--board-xy), truth (twin)."
    ),
    board_xy: str = typer.Option("0,0", help="x,y (m) of the board's centre on the table."),
    board_yaw: float = typer.Option(0.0, help="Board yaw on the table, degrees."),
    log: Path = typer.Option(..., help="MCAP trial log to write."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace --log."),
    calibration: Path = typer.Option(None, help="Camera calibration YAML the robot uses."),
    error_seed: int = typer.Option(0, help="Twin: seed of its camera and placement error."),
    calibration_error: bool = typer.Option(
        True, "--calibration-error/--no-calibration-error", help="Twin: a believed camera off."
    ),
    depth_model: str = typer.Option("carmine", help="Twin: carmine or ideal."),
    ros_config: Path = typer.Option(None, help="ROS 2 interface YAML (--robot ros2)."),
    workspace: Path = typer.Option(None, help="Workspace YAML (--robot ros2)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Locate the board by its tags, execute each candidate the model predicts as sealed
    (planner, vacuum, lift-and-hold) and log every attempt to MCAP (deploy's format)."""
    from sim.cli_common import setup_logging
    from sim.errors import ConfigError
    from testboard.compare import CandidateConfig
    from testboard.trials import BoardPlacement, TrialConfig, run_on_robot

    setup_logging()
    try:
        x, y = (float(v) for v in board_xy.split(","))
        tilt_list = tuple(float(t) for t in tilts.split(","))
    except ValueError:
        raise ConfigError(
            f"--board-xy {board_xy!r} / --tilts {tilts!r}: give numbers separated by commas"
        ) from None
    cfg = TrialConfig(
        cup=cup,
        model=model,
        checkpoint=None if checkpoint is None else str(checkpoint),
        cells=None if cells is None else tuple(c.strip() for c in cells.split(",") if c.strip()),
        candidates=CandidateConfig(spacing=spacing, tilts_deg=tilt_list),
        max_attempts=max_attempts,
        locate=locate,
        placement=BoardPlacement(x, y, board_yaw),
    )
    check_output_file(log, "--log", overwrite=overwrite)
    if cfg.model == "pointnet":  # a missing or wrong checkpoint is refused before the robot
        from policy.policies import PointNetPolicy
        from sim.suction.cup import load_cup

        PointNetPolicy(checkpoint=cfg.checkpoint).scorer(load_cup(cfg.cup))
    cal = None if calibration is None else str(calibration)
    if robot == "sim":
        options = dict(
            depth_model=depth_model,
            calibration_error=calibration_error,
            error_seed=error_seed,
            calibration_file=cal,
        )
    else:
        options = dict(ros_config=ros_config, workspace=workspace, calibration_file=cal)
    summary = run_on_robot(robot, cfg, log, overwrite, **options)
    if as_json:
        typer.echo(json.dumps(summary, default=json_default))
        return
    typer.echo(_trials_markdown(summary))
    loc = summary["located"]
    err = (
        f", {loc['board_error_mm']:.1f} mm / {loc['board_error_deg']:.2f} deg from the truth"
        if "board_error_mm" in loc
        else ""
    )
    typer.echo(
        f"{summary['attempts']} attempts logged to {summary['log']}; board located by "
        f"{loc['how']}{err}; {summary['seconds']:.0f} s"
    )


def main() -> None:
    run_app(app)
