"""``policy`` command line: thin wrappers over :mod:`policy.layer` and :mod:`policy.evaluate`."""

from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path

import typer

from sim.cli_common import fail as _fail
from sim.cli_common import run_app, setup_logging
from sim.errors import ConfigError, SimError

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Sim-Suction grasp policies.")


def _setup_logging(verbose: bool = False) -> None:
    setup_logging(verbose, logging.INFO)
    warnings.filterwarnings("ignore")


@app.command()
def version() -> None:
    """Print the installed version."""
    from importlib.metadata import version as v

    typer.echo(v("sim-suction"))


MAX_VOXEL_M = 0.01  #: a coarser cloud leaves too few points under a 1.5 cm cup


def _voxel(value: float) -> float:
    if not 0.0 < value <= MAX_VOXEL_M:
        raise typer.BadParameter(f"must be a size in (0, {MAX_VOXEL_M:g}] m, got {value}")
    return value


def _load_cup(cup: str):
    from sim.suction.cup import load_cup

    try:
        return load_cup(cup)
    except SimError as e:
        raise ConfigError(f"--cup: {e}") from None


@app.command(name="predict")
def predict_cmd(
    cloud: Path = typer.Option(..., help="A scene directory, or a cloud .npz / .ply / .pcd (m)."),
    policy: str = typer.Option("analytic", help="analytic | baseline | dexnet | pointnet."),
    checkpoint: Path = typer.Option(
        None, help="pointnet's network (default: the shipped checkpoint)."
    ),
    device: str = typer.Option("auto", help="pointnet's device: auto | cpu | cuda."),
    top: int = typer.Option(10, min=1, help="Grasps to print (>= 1)."),
    view: int = typer.Option(0, min=0, help="Saved view of a scene directory (single view)."),
    fused: bool = typer.Option(False, "--fused", help="Use a scene's fused cloud instead."),
    cup: str = typer.Option("bellows_15mm", help="Cup preset or YAML file."),
    per_object: int = typer.Option(48, min=1, help="Candidate points per object (>= 1)."),
    voxel: float = typer.Option(
        0.002, callback=_voxel, help="Voxel (m) a view or cloud file is thinned to, (0, 0.01]."
    ),
    segmenter: str = typer.Option(
        "geometric",
        help="Masks of a scene's saved view: geometric | groundingdino-sam | sim (the "
        "renderer's). Cloud files keep their own seg / instance; the fused cloud its labels.",
    ),
    weights: str = typer.Option(None, help="groundingdino-sam weights folder (DINO,SAM)."),
    out: Path = typer.Option(
        None,
        help="Picture of the top grasps: a .png (.pdf, .svg, .jpg) file, or a folder to write "
        "<cloud>_<policy>.png into.",
    ),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Ranked 6D suction grasps for one observation.

    Exit status 0 with grasps, 1 when the observation gave none (the reason is printed on
    stderr), 2 for bad input or options (nothing is computed or written).
    """
    _setup_logging()
    from policy.layer import LayerConfig, predict
    from policy.observation import load_observation
    from policy.policies import PointNetPolicy, check_policy_names, get_policy
    from policy.show import draw_affordance, draw_prediction, picture_path

    try:
        # every option and output is checked before the cloud is read
        name = check_policy_names([policy], "--policy")[0]
        extra = dict(device=device) if name == "pointnet" else {}
        pol = get_policy(name, checkpoint=checkpoint, **extra)
        cup_spec = _load_cup(cup)
        if isinstance(pol, PointNetPolicy):
            pol.scorer(cup_spec)  # a missing or mismatched checkpoint: before any reading
        layer = LayerConfig(per_object=per_object)
        picture = affordance_picture = None
        if out is not None:
            stem = cloud.name if cloud.is_dir() else cloud.stem
            picture = picture_path(out, f"{stem}{'_fused' if fused else ''}_{policy}")
            if isinstance(pol, PointNetPolicy):
                affordance_picture = picture.with_name(f"{picture.stem}_affordance{picture.suffix}")
        masks = None
        if cloud.is_dir() and not fused:
            from policy.segmentation import SegmenterConfig
            from policy.segmentation.io import scene_segmenter

            run = scene_segmenter(SegmenterConfig(segmenter, weights=weights))
            masks = lambda v, rec: run(v, rec)[1]  # noqa: E731
        obs = load_observation(cloud, view=None if fused else view, voxel=voxel, masks=masks)
        pred = predict(obs, pol, cup_spec, layer)
        res = pred.to_json(top)
        res["dropped_nonfinite"] = obs.dropped_nonfinite
        if picture is not None:
            res["picture"] = str(draw_prediction(obs, pred, picture, top))
        if affordance_picture is not None:
            scores = pol.affordance(obs, cup_spec)
            res["affordance_picture"] = str(draw_affordance(obs, scores, affordance_picture))
    except SimError as e:
        _fail(e)
    if as_json:
        print(json.dumps(res))
    else:
        c = pred.counts
        typer.echo(
            f"{policy}: {c['points']} points, {c['objects']} objects, {c['candidates']} "
            f"candidates, {c['on_ground']} on the ground, {c['near_neighbour']} too near a "
            f"neighbour, {c['ranked']} ranked ({pred.timings['total']:.2f} s)"
        )
        typer.echo(f"{'rank':>4} {'object':>6} {'score':>6}  {'position (m)':<26} approach")
        for gr in res["grasps"]:
            p, a = gr["position"], gr["approach"]
            star = "*" if gr["rank"] < pred.n_best else " "
            typer.echo(
                f"{gr['rank'] + 1:>3}{star} {gr['object_id']:>6} {gr['score']:>6.3f}  "
                f"({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f})   "
                f"({a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f})"
            )
        typer.echo("* best grasp of its object")
        if picture is not None:
            typer.echo(f"picture: {res['picture']}")
        if affordance_picture is not None:
            typer.echo(f"affordance map: {res['affordance_picture']}")
    if res["no_grasps_reason"] is not None:
        typer.secho(f"no grasps: {res['no_grasps_reason']}", fg="yellow", err=True)
        raise typer.Exit(1)


@app.command(name="segment")
def segment_cmd(
    prompt: str = typer.Option(..., help="What to find: 'all objects', 'the red box', ..."),
    rgb: Path = typer.Option(None, help="Colour image (PNG / JPG)."),
    depth: Path = typer.Option(None, help="Depth: 16-bit PNG in mm, or .npy (m or uint16 mm)."),
    intrinsics: Path = typer.Option(None, help="JSON: fx, fy, cx, cy | K | CameraInfo k."),
    scene: Path = typer.Option(None, help="A scene directory instead of --rgb/--depth."),
    view: int = typer.Option(0, min=0, help="Saved view of --scene."),
    segmenter: str = typer.Option(
        "geometric", help="geometric | groundingdino-sam | sim (scene directories only)."
    ),
    weights: str = typer.Option(None, help="groundingdino-sam weights folder (or DINO,SAM)."),
    out: Path = typer.Option(..., help="Folder for mask PNGs, overlay.png, instances.json."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Instance masks of the objects a text prompt names, from one RGB-D frame.

    Exit status 0 with instances, 1 when nothing matches (the files are still written), 2
    for bad input (nothing written)."""
    import time

    _setup_logging()
    from policy.segmentation import SegmenterConfig, check_frame, get_segmenter, label_image
    from policy.segmentation import io as sio
    from policy.segmentation.prompt import parse_prompt
    from sim.files import check_output_dir

    try:
        parse_prompt(prompt)
        cfg = SegmenterConfig(segmenter, weights=weights)
        check_output_dir(out, "--out")
        if scene is not None:
            if rgb or depth or intrinsics:
                raise ConfigError("give either --scene or --rgb/--depth/--intrinsics, not both")
            from sim.scene_dir import read_scene

            rec = read_scene(scene)
            v = rec.view(view)
            run = sio.scene_segmenter(cfg)
            t = time.perf_counter()
            instances, _ = run(v, rec, prompt)
            frame_rgb = v.rgb
        else:
            if not (rgb and depth and intrinsics):
                raise ConfigError("give --rgb, --depth and --intrinsics (or --scene)")
            if cfg.name == "sim":
                raise ConfigError("--segmenter sim reads renderer masks: only with --scene")
            frame_rgb, d, K = (
                sio.read_rgb(rgb),
                sio.read_depth(depth),
                sio.read_intrinsics(intrinsics),
            )
            check_frame(frame_rgb, d, K)
            seg = get_segmenter(cfg)
            t = time.perf_counter()
            instances = seg.segment(frame_rgb, d, K, prompt)
        seconds = time.perf_counter() - t
        label_image(instances, frame_rgb.shape[:2])
        doc = sio.write_outputs(
            out,
            frame_rgb,
            instances,
            dict(prompt=prompt, segmenter=cfg.name, seconds=round(seconds, 3)),
        )
    except SimError as e:
        _fail(e)
    if as_json:
        print(json.dumps(doc, default=float))
    else:
        typer.echo(f"{cfg.name}: {len(instances)} instance(s) for {prompt!r} ({seconds:.2f} s)")
        for r in doc["instances"]:
            typer.echo(f"{r['index']:>3} {r['label']:<24} score {r['score']:.2f} {r['pixels']} px")
        typer.echo(f"overlay: {out / 'overlay.png'}")
    if not instances:
        typer.secho(f"nothing matches {prompt!r}", fg="yellow", err=True)
        raise typer.Exit(1)


def _parse_sets(data: list[str]) -> dict[str, Path]:
    """``--data`` items (DIR or NAME=DIR) as {set name: folder}; a name given twice is
    refused rather than one set silently replacing the other."""
    sets: dict[str, Path] = {}
    for item in data:
        name, _, path = item.rpartition("=")
        if not path:
            raise ConfigError(f"--data {item!r}: no folder; give DIR or NAME=DIR")
        name = name or ("similar" if not sets else Path(path).name)
        if name in sets:
            raise ConfigError(
                f"--data: set name '{name}' is given twice ({sets[name]} and {path}); "
                "label the sets NAME=DIR"
            )
        sets[name] = Path(path)
    return sets


@app.command(name="eval")
def eval_cmd(
    data: list[str] = typer.Option(
        ..., help="Scene folder(s) to evaluate; NAME=DIR labels a set (e.g. novel=runs/novel)."
    ),
    policies: str = typer.Option(
        "analytic,baseline,dexnet", help="Comma-separated policies (and pointnet)."
    ),
    checkpoint: Path = typer.Option(
        None, help="pointnet's network (default: the shipped checkpoint)."
    ),
    views: str = typer.Option("single", help="single (saved views) | fused."),
    max_views: int = typer.Option(1, min=1, help="Saved views per scene in single-view mode."),
    min_score: float = typer.Option(
        0.2, min=0.0, max=1.0, help="Predictions below this score are not kept, in [0, 1]."
    ),
    dynamics: bool = typer.Option(True, "--dynamics/--no-dynamics", help="Lift in the oracle."),
    cup: str = typer.Option("bellows_15mm", help="Cup preset or YAML file."),
    csv: Path = typer.Option(
        None, help="CSV of the table, replaced (default: <first DIR>/policy_eval.csv)."
    ),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """The paper's online evaluation: top-k precision checked by the physics oracle.

    An unreadable scene or view is skipped, warned about and listed under the table (JSON:
    ``skipped``); the command fails (status 2, no CSV written) only when nothing could be
    evaluated or an option is wrong.
    """
    _setup_logging()
    from policy.evaluate import EvalConfig, evaluate, format_table, write_csv
    from policy.policies import check_policy_names
    from sim.files import check_output_file

    try:
        # every option and output is checked before the first scene is read
        cfg = EvalConfig(
            policies=check_policy_names(policies.split(","), "--policies"),
            views=views,
            max_views=max_views,
            min_score=min_score,
            dynamics=dynamics,
            checkpoint=None if checkpoint is None else str(checkpoint),
        )
        sets = _parse_sets(data)
        cup_spec = _load_cup(cup)
        csv_path = csv or (next(iter(sets.values())) / "policy_eval.csv")
        check_output_file(csv_path, "--csv", overwrite=True)
        res = evaluate(sets, cfg, cup_spec, progress=not as_json)
    except SimError as e:
        _fail(e)
    write_csv(res, csv_path)
    res["csv"] = str(csv_path)
    if as_json:
        print(json.dumps(res))
    else:
        typer.echo(format_table(res))
        typer.echo(f"csv: {csv_path}")


@app.command(name="train")
def train_cmd(
    data: list[Path] = typer.Option(..., help="`sim dataset` folder(s) of labelled scenes."),
    out: Path = typer.Option(..., help="Checkpoint file; metrics CSV and loss PNG go beside it."),
    config: str = typer.Option("small", help="Network: small (CPU) | paper (GPU)."),
    epochs: int = typer.Option(10, min=1, help="Total epochs (a resumed run continues to it)."),
    batch: int = typer.Option(4, min=1, help="Crops per optimizer step."),
    points: int = typer.Option(10_000, min=1, help="Points per crop (paper: 10000)."),
    clouds: str = typer.Option(
        "fused", help="Crops of: fused (multi-view, exact) | single (a saved view as seen)."
    ),
    crops_per_scene: int = typer.Option(1, min=1, help="Crops drawn per scene per epoch."),
    loss_points: str = typer.Option(
        "tested",
        help="Points the loss counts: tested (near a checked candidate) | all (untested = 0).",
    ),
    labels: str = typer.Option(
        "nearest",
        help="Point labels: nearest (the nearest checked candidate's verdict) | within "
        "(1 within the cup radius of any passing one, the dataset's labels.npz).",
    ),
    crop_centres: str = typer.Option(
        "tested",
        help="Crops centred on: tested (a labelled object point) | any (any point).",
    ),
    lr: float = typer.Option(1e-3, help="Adam learning rate."),
    val_fraction: float = typer.Option(0.1, help="Share of scenes held out, in [0, 1)."),
    seed: int = typer.Option(0, min=0, help="Seed of weights, split, crops and order."),
    device: str = typer.Option("cpu", help="cpu | cuda."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run saved at --out."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Train the PointNet++ suction affordance on labelled scenes.

    Exit status 0 when trained, 2 for bad input or options (nothing is written)."""
    _setup_logging()
    from policy.pointnet.train import TrainConfig, train

    try:
        cfg = TrainConfig(
            data=tuple(str(d) for d in data),
            out=str(out),
            config=config,
            epochs=epochs,
            batch=batch,
            points=points,
            clouds=clouds,
            crops_per_scene=crops_per_scene,
            loss_points=loss_points,
            labels=labels,
            crop_centres=crop_centres,
            lr=lr,
            val_fraction=val_fraction,
            seed=seed,
            device=device,
            resume=resume,
        )
        res = train(cfg)
    except SimError as e:
        _fail(e)
    if as_json:
        print(json.dumps(res.to_json(), default=float))
    else:
        m = res.last
        if m is None:
            typer.echo(f"nothing to run: {res.checkpoint} is at epoch {res.epoch}")
        else:
            typer.echo(
                f"epoch {m.epoch}: train MSE {m.train_loss:.4f}, validation MSE "
                f"{m.val_mse:.4f}, top precision {m.val_precision:.3f}, AUC {m.val_auc:.3f} "
                f"({res.train_scenes} train / {len(res.val_scenes)} validation scenes)"
            )
        typer.echo(
            f"checkpoint: {res.checkpoint}\nbest (lowest validation MSE): {res.best_checkpoint}\n"
            f"metrics: {res.metrics_csv}\ncurve: {res.loss_png}"
        )


def main() -> None:
    run_app(app)


if __name__ == "__main__":
    main()
