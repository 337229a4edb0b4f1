"""``testboard`` command line: export the printable board, compare the seal models on it."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from sim.cli_common import run_app, user_errors
from sim.files import json_default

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
    spacing: float = typer.Option(0.1, min=0.01, help="Candidate grid pitch, in cup radii."),
    tilts: str = typer.Option("0,10", help="Approach tilts from vertical, degrees."),
    picture: Path = typer.Option(None, help="PNG: the board coloured by each model's verdict."),
    out: Path = typer.Option(None, help="JSON file for the whole result (config included)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace --out and --picture."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Table II in the twin: of the candidates each seal model (DexNet, Sim-Suction)
    predicts as sealed, how many hold by the reference seal model and the lift."""
    from sim.cli_common import setup_logging
    from sim.errors import ConfigError
    from sim.files import atomic_write_text, check_output_file
    from testboard.board import make_testboard
    from testboard.compare import (
        CandidateConfig,
        CompareConfig,
        compare_in_twin,
        comparison_picture,
        table_markdown,
    )

    setup_logging()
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


def main() -> None:
    run_app(app)
