"""``sim`` command line: thin wrappers over :mod:`sim.scene_dir` and :mod:`sim.show`.

Every command checks its options and outputs before any work; bad input ends in one
``error: ...`` line naming the option or file, with exit status 2."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import typer

from sim.cli_common import fail as _fail
from sim.cli_common import run_app, setup_logging
from sim.errors import OutputPathError, SimError
from sim.levels import LEVEL_CHOICES, level_numbers
from sim.objects.library import MAX_EXTENT_M, MIN_EXTENT_M
from sim.scene_dir import MAX_OBJECTS, MAX_VIEWS, MAX_VOXEL, MIN_VOXEL

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Sim-Suction simulated world.")


def _setup_logging(verbose: bool) -> None:
    setup_logging(verbose)


def _level(value: str) -> str:
    if level_numbers(value) is None:
        raise typer.BadParameter(f"{value!r}: give {LEVEL_CHOICES}")
    return value


@app.command()
def scene(
    seed: int = typer.Option(
        0, min=0, help="Scene seed: the same seed and settings give the same scene."
    ),
    num_objects: int = typer.Option(
        10, "--num-objects", "-n", min=1, max=MAX_OBJECTS, help="Objects dropped (paper: 1..20)."
    ),
    level: str = typer.Option(
        "mix", callback=_level, help=f"Difficulty level of the objects: {LEVEL_CHOICES}."
    ),
    objects: str = typer.Option(
        "procedural",
        help="procedural | pybullet | pybullet:A-B (random_urdfs A..B) | a folder of "
        "OBJ/STL/PLY/GLB meshes.",
    ),
    size_min: float = typer.Option(
        0.05,
        min=MIN_EXTENT_M,
        max=MAX_EXTENT_M,
        help="Smallest largest-extent of user meshes (m).",
    ),
    size_max: float = typer.Option(
        0.15, min=MIN_EXTENT_M, max=MAX_EXTENT_M, help="Largest largest-extent of user meshes (m)."
    ),
    use_bin: bool = typer.Option(
        False, "--bin/--no-bin", help="Drop into a bin instead of onto the ground."
    ),
    views: int = typer.Option(
        32, min=1, max=MAX_VIEWS, help="Rendered views fused into the cloud (paper: 800)."
    ),
    save_views: int = typer.Option(-1, min=-1, help="Views written to disk (-1: all)."),
    voxel: float = typer.Option(
        0.002, min=MIN_VOXEL, max=MAX_VOXEL, help="Fused-cloud voxel size (m)."
    ),
    depth_model: str = typer.Option(
        "ideal",
        help="Saved views' sensor: ideal (exact depth) | carmine (structured-light depth model, "
        "noisy colour; docs/sensing.md). The cloud and labels stay exact.",
    ),
    out: Path = typer.Option(
        Path("runs/scenes"), help="Output folder; the scene goes to OUT/scene_<seed>."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Generate a cluttered scene, settle it, render it and write its scene directory."""
    _setup_logging(verbose)
    from sim.clutter import ClutterConfig
    from sim.scene_dir import SceneGenConfig

    cfg = SceneGenConfig(
        clutter=ClutterConfig(seed=seed, num_objects=num_objects, level=level, use_bin=use_bin),
        objects=objects,
        size_range=(size_min, size_max),
        views=views,
        save_views=None if save_views < 0 else save_views,
        voxel=voxel,
        depth_model=depth_model,
    )
    try:
        result = run_scene(cfg, out)
    except (SimError, OSError) as e:
        _fail(e)
    if as_json:
        print(json.dumps(result))
    else:
        typer.echo(f"scene written to {result['path']}")
        typer.echo(
            f"  {result['objects']} objects ({result['removed']} fell out), {result['cloud_points']} cloud points"
        )
        typer.echo(f"  time: {result['seconds']:.1f} s")


def run_scene(cfg, out: Path) -> dict:
    """The function behind ``sim scene``: check ``cfg`` (a :class:`SceneGenConfig`) and
    ``out`` first, then generate and write the scene; returns what ``--json`` prints."""
    from sim.files import check_output_dir
    from sim.objects.collision import check_cache
    from sim.scene_dir import check_scene_config, generate_scene, scene_name, write_scene

    check_scene_config(cfg)
    check_output_dir(out, "--out")
    target = Path(out) / scene_name(cfg.clutter.seed)
    if target.exists() and not target.is_dir():
        raise OutputPathError(f"--out {out}: {target} is a file; move it or choose another --out")
    check_cache()  # the collision cache: a read-only one fails now, not after settling
    t0 = time.perf_counter()
    logging.getLogger("sim").info(
        "generating scene %d: %d objects, %d views",
        cfg.clutter.seed,
        cfg.clutter.num_objects,
        cfg.views,
    )
    gen = generate_scene(cfg)
    path = write_scene(gen, out)
    return dict(
        path=str(path),
        seed=cfg.clutter.seed,
        objects=len(gen.clutter.objects),
        removed=len(gen.clutter.removed),
        names=[o.spec.name for o in gen.clutter.objects],
        cloud_points=len(gen.cloud),
        views=cfg.views,
        at_rest=gen.clutter.at_rest,
        timings=gen.timings,
        seconds=time.perf_counter() - t0,
    )


@app.command()
def show(
    scene_dir: Path = typer.Argument(..., help="A scene directory made by `sim scene`."),
    out: Path = typer.Option(None, help="Folder for the PNGs (default: SCENE_DIR/pictures)."),
    max_views: int = typer.Option(4, min=0, help="Views to picture."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Write pictures of a scene: RGB, segmentation, and the fused cloud from above."""
    _setup_logging(False)
    from sim.show import show_scene

    try:
        paths = show_scene(scene_dir, out or Path(scene_dir) / "pictures", max_views)
    except (SimError, OSError) as e:
        _fail(e)
    if as_json:
        print(json.dumps({"pictures": [str(p) for p in paths]}))
    else:
        typer.echo(f"pictures in {Path(paths[0]).parent}:")
        for p in paths:
            typer.echo(f"  {p}")


def _parse_range(text: str) -> tuple[int, int]:
    a, _, b = text.partition("-")
    try:
        lo, hi = int(a), int(b or a)
    except ValueError:
        lo = hi = 0
    if not 1 <= lo <= hi <= MAX_OBJECTS:
        raise typer.BadParameter(f"{text!r}: give N or A-B with 1 <= A <= B <= {MAX_OBJECTS}")
    return lo, hi


def _check_range(text: str) -> str:
    _parse_range(text)  # a usage error naming --num-objects, before any work
    return text


@app.command()
def dataset(
    scenes: int = typer.Option(
        10, min=1, help="Scenes to generate (seeds SEED0 .. SEED0+SCENES-1)."
    ),
    out: Path = typer.Option(Path("runs/dataset"), help="Dataset folder (local path)."),
    workers: int = typer.Option(1, min=1, help="Worker processes (or Ray CPUs with --ray local)."),
    ray: str = typer.Option(
        "", "--ray", help="Run on Ray: 'auto' (existing cluster), 'local', or an ADDRESS."
    ),
    cup: str = typer.Option(
        "bellows_15mm", help="Cup preset (bellows_15mm, bellows_25mm) or a YAML file."
    ),
    objects: str = typer.Option(
        "procedural", help="procedural | pybullet | pybullet:A-B (random_urdfs A..B) | a folder."
    ),
    num_objects: str = typer.Option(
        "1-20",
        callback=_check_range,
        help=f"Objects per scene: N or A-B drawn uniformly (paper: 1-20; at most {MAX_OBJECTS}).",
    ),
    level: str = typer.Option("mix", callback=_level, help=LEVEL_CHOICES + "."),
    use_bin: bool = typer.Option(False, "--bin/--no-bin"),
    views: int = typer.Option(32, min=1, max=MAX_VIEWS, help="Views fused per scene."),
    save_views: int = typer.Option(
        None, min=0, help="Views kept on disk per scene (default: 4, or VIEWS if fewer)."
    ),
    per_object: int = typer.Option(32, min=1, help="FPS candidates per object."),
    depth_model: str = typer.Option(
        "ideal", help="Saved views' sensor: ideal | carmine (labels stay exact)."
    ),
    seed0: int = typer.Option(0, min=0, help="First scene seed."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Generate and annotate scenes end to end (resumable: finished scenes are skipped;
    a rerun over an existing dataset must use its settings, except --scenes/--seed0)."""
    _setup_logging(False)
    from sim.annotate import AnnotateConfig
    from sim.dataset import DatasetConfig, generate_dataset

    cfg = DatasetConfig(
        scenes=scenes,
        seed0=seed0,
        num_objects=_parse_range(num_objects),
        level=level,
        use_bin=use_bin,
        objects=objects,
        views=views,
        save_views=min(4, views) if save_views is None else save_views,
        cup=cup,
        depth_model=depth_model,
        annotate=AnnotateConfig(per_object=per_object),
    )
    try:
        res = generate_dataset(cfg, out, workers=workers, ray_address=ray or None)
    except (SimError, OSError) as e:
        _fail(e)
    if as_json:
        print(json.dumps(res))
    else:
        typer.echo(
            f"{res['generated']} scenes generated, {res['skipped']} already done, {len(res['failed'])} failed, in {res['out']} ({res['seconds']:.0f} s)"
        )
        for w in res["warnings"]:
            typer.secho(f"warning: {w}", fg="yellow", err=True)
    if res["failed"] or res["warnings"]:
        raise typer.Exit(1)


@app.command()
def stats(
    data: Path = typer.Argument(..., help="A dataset folder made by `sim dataset`."),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="Write DATA/stats/*.png."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Pass rates per check, per level and per mass bin, and the paper's Fig. 3 (f), (g) plots.

    Unreadable scenes are skipped and named (exit status 1); the rest are counted."""
    _setup_logging(False)
    from sim.stats import dataset_stats, format_stats

    try:
        s = dataset_stats(data, plots=plots)
    except (SimError, OSError) as e:
        _fail(e)
    if as_json:
        print(json.dumps(s))
    else:
        typer.echo(format_stats(s))
        if s.get("plots"):
            typer.echo("plots: " + ", ".join(s["plots"]))
    for bad in s["unreadable"]:
        typer.secho(f"warning: skipped {bad['scene']}: {bad['error']}", fg="yellow", err=True)
    if s["unreadable"]:
        raise typer.Exit(1)


def main() -> None:
    run_app(app)


if __name__ == "__main__":
    main()
