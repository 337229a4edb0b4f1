"""``policy`` command line: thin wrappers over :mod:`policy.layer` and :mod:`policy.evaluate`."""

from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path

import typer

from sim.cli_common import fail as _fail
from sim.cli_common import setup_logging
from sim.errors import SimError

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Sim-Suction grasp policies.")


def _setup_logging(verbose: bool = False) -> None:
    setup_logging(verbose, logging.INFO)
    warnings.filterwarnings("ignore")


@app.command()
def version() -> None:
    """Print the installed version."""
    from importlib.metadata import version as v

    typer.echo(v("sim-suction"))


@app.command(name="predict")
def predict_cmd(
    cloud: Path = typer.Option(..., help="A scene directory, or a cloud .npz / .ply / .pcd (m)."),
    policy: str = typer.Option("analytic", help="analytic | baseline | dexnet."),
    top: int = typer.Option(10, help="Grasps to print."),
    view: int = typer.Option(0, help="Saved view of a scene directory (single view)."),
    fused: bool = typer.Option(False, "--fused", help="Use a scene's fused cloud instead."),
    cup: str = typer.Option("bellows_15mm", help="Cup preset or YAML file."),
    per_object: int = typer.Option(48, help="Candidate points per object."),
    out: Path = typer.Option(None, help="Write a picture of the top grasps (PNG)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Ranked 6D suction grasps for one observation."""
    _setup_logging()
    from policy.layer import LayerConfig, predict
    from policy.observation import load_observation
    from policy.policies import get_policy
    from sim.suction.cup import load_cup

    try:
        obs = load_observation(cloud, view=None if fused else view)
        pred = predict(obs, get_policy(policy), load_cup(cup), LayerConfig(per_object=per_object))
    except (SimError, KeyError, ValueError) as e:
        _fail(e)
    res = pred.to_json(top)
    res["dropped_nonfinite"] = obs.dropped_nonfinite
    if out is not None:
        from policy.show import draw_prediction

        res["picture"] = str(draw_prediction(obs, pred, out, top))
    if as_json:
        print(json.dumps(res))
        return
    c = pred.counts
    typer.echo(
        f"{policy}: {c['points']} points, {c['candidates']} candidates, {c['on_ground']} on the "
        f"ground, {c['near_neighbour']} too near a neighbour, {c['ranked']} ranked "
        f"({pred.timings['total']:.2f} s)"
    )
    typer.echo(f"{'rank':>4} {'object':>6} {'score':>6}  {'position (m)':<26} approach")
    for gr in res["grasps"]:
        p, a = gr["position"], gr["approach"]
        star = "*" if gr["rank"] < pred.n_best else " "
        typer.echo(
            f"{gr['rank'] + 1:>3}{star} {gr['object_id']:>6} {gr['score']:>6.3f}  "
            f"({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f})   ({a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f})"
        )
    typer.echo("* best grasp of its object")
    if out is not None:
        typer.echo(f"picture: {res['picture']}")


@app.command(name="eval")
def eval_cmd(
    data: list[str] = typer.Option(
        ..., help="Scene folder(s) to evaluate; NAME=DIR labels a set (e.g. novel=runs/novel)."
    ),
    policies: str = typer.Option("analytic,baseline,dexnet", help="Comma-separated policies."),
    views: str = typer.Option("single", help="single (saved views) | fused."),
    max_views: int = typer.Option(1, help="Saved views per scene in single-view mode."),
    min_score: float = typer.Option(0.2, help="Predictions below this score are not kept."),
    dynamics: bool = typer.Option(True, "--dynamics/--no-dynamics", help="Lift in the oracle."),
    cup: str = typer.Option("bellows_15mm", help="Cup preset or YAML file."),
    csv: Path = typer.Option(None, help="CSV of the table (default: <first DIR>/policy_eval.csv)."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """The paper's online evaluation: top-k precision checked by the physics oracle."""
    _setup_logging()
    from policy.evaluate import EvalConfig, evaluate, format_table, write_csv
    from sim.suction.cup import load_cup

    sets: dict[str, Path] = {}
    for item in data:
        name, _, path = item.rpartition("=")
        name = name or ("similar" if not sets else Path(path).name)
        sets[name] = Path(path)
    try:
        cfg = EvalConfig(
            policies=tuple(p.strip() for p in policies.split(",") if p.strip()),
            views=views,
            max_views=max_views,
            min_score=min_score,
            dynamics=dynamics,
        )
        res = evaluate(sets, cfg, load_cup(cup), progress=not as_json)
    except (SimError, KeyError, ValueError) as e:
        _fail(e)
    csv_path = csv or (next(iter(sets.values())) / "policy_eval.csv")
    write_csv(res, csv_path)
    res["csv"] = str(csv_path)
    if as_json:
        print(json.dumps(res))
    else:
        typer.echo(format_table(res))
        typer.echo(f"csv: {csv_path}")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
