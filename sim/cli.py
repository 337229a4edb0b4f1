"""``sim`` command line: thin wrappers over :mod:`sim.scene_dir` and :mod:`sim.show`."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import typer

from sim.cli_common import fail as _fail
from sim.cli_common import setup_logging
from sim.errors import SimError

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Sim-Suction simulated world.")


def _setup_logging(verbose: bool) -> None:
    setup_logging(verbose)


@app.command()
def scene(
    seed: int = typer.Option(0, help="Scene seed: the same seed and settings give the same scene."),
    num_objects: int = typer.Option(
        10, "--num-objects", "-n", help="Objects dropped (paper: 1..20)."
    ),
    level: str = typer.Option("mix", help="Difficulty level of the objects: 1, 2, 3 or mix."),
    objects: str = typer.Option(
        "procedural", help="procedural | pybullet | a folder of OBJ/STL/PLY/GLB meshes."
    ),
    size_min: float = typer.Option(0.05, help="Smallest largest-extent of user meshes (m)."),
    size_max: float = typer.Option(0.15, help="Largest largest-extent of user meshes (m)."),
    use_bin: bool = typer.Option(
        False, "--bin/--no-bin", help="Drop into a bin instead of onto the ground."
    ),
    views: int = typer.Option(32, help="Rendered views fused into the cloud (paper: 800)."),
    save_views: int = typer.Option(-1, help="Views written to disk (-1: all)."),
    voxel: float = typer.Option(0.002, help="Fused-cloud voxel size (m)."),
    depth_noise: bool = typer.Option(
        False, help="Add Carmine-like noise to the saved depth images."
    ),
    out: Path = typer.Option(
        Path("runs/scenes"), help="Output folder; the scene goes to OUT/scene_<seed>."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Generate a cluttered scene, settle it, render it and write its scene directory."""
    _setup_logging(verbose)
    try:
        result = run_scene(
            seed,
            num_objects,
            level,
            objects,
            (size_min, size_max),
            use_bin,
            views,
            None if save_views < 0 else save_views,
            voxel,
            depth_noise,
            out,
        )
    except (SimError, ValueError) as e:
        _fail(e)
    if as_json:
        print(json.dumps(result))
    else:
        typer.echo(f"scene written to {result['path']}")
        typer.echo(
            f"  {result['objects']} objects ({result['removed']} fell out), {result['cloud_points']} cloud points"
        )
        typer.echo(f"  time: {result['seconds']:.1f} s")


def run_scene(
    seed,
    num_objects,
    level,
    objects,
    size_range,
    use_bin,
    views,
    save_views,
    voxel,
    depth_noise,
    out,
) -> dict:
    """The function behind ``sim scene``; returns what ``--json`` prints."""
    from sim.clutter import ClutterConfig
    from sim.scene_dir import SceneGenConfig, generate_scene, write_scene

    if views < 1:
        raise ValueError("--views must be at least 1")
    t0 = time.perf_counter()
    cfg = SceneGenConfig(
        clutter=ClutterConfig(
            seed=seed, num_objects=num_objects, level=str(level), use_bin=use_bin
        ),
        objects=objects,
        size_range=size_range,
        views=views,
        save_views=save_views,
        voxel=voxel,
        depth_noise=depth_noise,
    )
    logging.getLogger("sim").info(
        "generating scene %d: %d objects, %d views", seed, num_objects, views
    )
    gen = generate_scene(cfg)
    path = write_scene(gen, out)
    return dict(
        path=str(path),
        seed=seed,
        objects=len(gen.clutter.objects),
        removed=len(gen.clutter.removed),
        names=[o.spec.name for o in gen.clutter.objects],
        cloud_points=len(gen.cloud),
        views=views,
        at_rest=gen.clutter.at_rest,
        timings=gen.timings,
        seconds=time.perf_counter() - t0,
    )


@app.command()
def show(
    scene_dir: Path = typer.Argument(..., help="A scene directory made by `sim scene`."),
    out: Path = typer.Option(None, help="Folder for the PNGs (default: SCENE_DIR/pictures)."),
    max_views: int = typer.Option(4, help="Views to picture."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Write pictures of a scene: RGB, segmentation, and the fused cloud from above."""
    _setup_logging(False)
    from sim.show import show_scene

    try:
        paths = show_scene(scene_dir, out or Path(scene_dir) / "pictures", max_views)
    except SimError as e:
        _fail(e)
    if as_json:
        print(json.dumps({"pictures": [str(p) for p in paths]}))
    else:
        typer.echo(f"pictures in {Path(paths[0]).parent}:")
        for p in paths:
            typer.echo(f"  {p}")


def _parse_range(text: str) -> tuple[int, int]:
    a, _, b = text.partition("-")
    lo, hi = int(a), int(b or a)
    if not 1 <= lo <= hi:
        raise ValueError(f"--num-objects {text!r}: give N or A-B with 1 <= A <= B")
    return lo, hi


@app.command()
def dataset(
    scenes: int = typer.Option(10, help="Scenes to generate (seeds SEED0 .. SEED0+SCENES-1)."),
    out: Path = typer.Option(Path("runs/dataset"), help="Dataset folder (local path)."),
    workers: int = typer.Option(1, help="Worker processes (or Ray CPUs with --ray local)."),
    ray: str = typer.Option(
        "", "--ray", help="Run on Ray: 'auto' (existing cluster), 'local', or an ADDRESS."
    ),
    cup: str = typer.Option(
        "bellows_15mm", help="Cup preset (bellows_15mm, bellows_25mm) or a YAML file."
    ),
    objects: str = typer.Option("procedural", help="procedural | pybullet | a folder of meshes."),
    num_objects: str = typer.Option(
        "1-20", help="Objects per scene: N or A-B drawn uniformly (paper: 1-20)."
    ),
    level: str = typer.Option("mix", help="1, 2, 3 or mix."),
    use_bin: bool = typer.Option(False, "--bin/--no-bin"),
    views: int = typer.Option(32, help="Views fused per scene."),
    save_views: int = typer.Option(4, help="Views kept on disk per scene."),
    per_object: int = typer.Option(32, help="FPS candidates per object."),
    seed0: int = typer.Option(0, help="First scene seed."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Generate and annotate scenes end to end (resumable: finished scenes are skipped)."""
    _setup_logging(False)
    from sim.annotate import AnnotateConfig
    from sim.dataset import DatasetConfig, generate_dataset
    from sim.suction.cup import load_cup

    try:
        load_cup(cup)  # fail before any work on a bad cup
        cfg = DatasetConfig(
            scenes=scenes,
            seed0=seed0,
            num_objects=_parse_range(num_objects),
            level=level,
            use_bin=use_bin,
            objects=objects,
            views=views,
            save_views=save_views,
            cup=cup,
            annotate=AnnotateConfig(per_object=per_object),
        )
        res = generate_dataset(cfg, out, workers=workers, ray_address=ray or None)
    except (SimError, ValueError, RuntimeError) as e:
        _fail(e)
    if as_json:
        print(json.dumps(res))
    else:
        typer.echo(
            f"{res['generated']} scenes generated, {res['skipped']} already done, {len(res['failed'])} failed, in {res['out']} ({res['seconds']:.0f} s)"
        )
    if res["failed"]:
        raise typer.Exit(1)


@app.command()
def stats(
    data: Path = typer.Argument(..., help="A dataset folder made by `sim dataset`."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Pass rates per check, per level and per mass bin, and the paper's Fig. 3 (f), (g) plots."""
    _setup_logging(False)
    from sim.stats import dataset_stats, format_stats

    try:
        s = dataset_stats(data)
    except SimError as e:
        _fail(e)
    if as_json:
        print(json.dumps(s))
    else:
        typer.echo(format_stats(s))
        typer.echo("plots: " + ", ".join(s.get("plots", [])))


def main() -> None:
    app()


if __name__ == "__main__":
    main()
