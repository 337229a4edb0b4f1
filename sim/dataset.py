"""Dataset generation at scale: the same per-scene task on a process pool or on Ray.

Each scene is generated, annotated and written atomically; a scene directory that holds
grasps.npz is finished, so a rerun skips it and an interrupted run resumes."""

from __future__ import annotations

import json
import logging
import time
import warnings
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from sim.annotate import AnnotateConfig
from sim.clutter import ClutterConfig
from sim.scene_dir import SceneGenConfig, scene_name

log = logging.getLogger(__name__)


@dataclass
class DatasetConfig:
    """A dataset: scene seeds seed0 .. seed0 + scenes - 1."""

    scenes: int = 10
    seed0: int = 0
    num_objects: tuple[int, int] = (1, 20)  #: per-scene count drawn uniformly (paper: [1, 20])
    level: str = "mix"
    use_bin: bool = False
    objects: str = "procedural"
    views: int = 32
    save_views: int | None = 4  #: views kept on disk per scene (all are fused)
    cup: str = "bellows_15mm"
    annotate: AnnotateConfig = field(default_factory=AnnotateConfig)


def scene_done(path: Path) -> bool:
    return (path / "grasps.npz").is_file() and (path / "scene.json").is_file()


def scene_task(seed: int, cfg: DatasetConfig, out: str) -> dict:
    """Generate, annotate and write one scene; returns a summary. Runs in a worker."""
    warnings.filterwarnings("ignore")
    from sim.annotate import annotate
    from sim.scene_dir import generate_scene, write_scene
    from sim.suction.cup import load_cup

    t0 = time.perf_counter()
    rng = np.random.default_rng([seed, 7])
    n = int(rng.integers(cfg.num_objects[0], cfg.num_objects[1] + 1))
    gen_cfg = SceneGenConfig(
        clutter=ClutterConfig(seed=seed, num_objects=n, level=cfg.level, use_bin=cfg.use_bin),
        objects=cfg.objects,
        views=cfg.views,
        save_views=cfg.save_views,
    )
    cup = load_cup(cfg.cup)
    gen = generate_scene(gen_cfg)
    ann = annotate(gen, cup, cfg.annotate, seed=seed)
    path = write_scene(gen, out, ann, cup)
    q = ann.arrays["q"]
    return dict(
        seed=seed,
        path=str(path),
        objects=len(gen.clutter.objects),
        candidates=len(q),
        positives=int((q == 1).sum()),
        seconds=time.perf_counter() - t0,
    )


def _progress(total: int):
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("scenes"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=False,
    )


def generate_dataset(
    cfg: DatasetConfig,
    out: str | Path,
    workers: int = 1,
    ray_address: str | None = None,
    progress: bool = True,
) -> dict:
    """Generate the missing scenes of ``cfg`` under ``out``; returns a summary."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = [cfg.seed0 + i for i in range(cfg.scenes)]
    todo = [s for s in seeds if not scene_done(out / scene_name(s))]
    skipped = len(seeds) - len(todo)
    if skipped:
        log.info("%d of %d scenes already done: resuming", skipped, len(seeds))
    (out / "dataset.json").write_text(json.dumps(asdict(cfg), indent=1))
    results: list[dict] = []
    failures: list[dict] = []
    t0 = time.perf_counter()
    bar = _progress(len(todo)) if progress else None
    task = bar.add_task("scenes", total=len(todo)) if bar else None
    if bar:
        bar.start()

    def done(res=None, seed=None, err=None):
        if err is not None:
            failures.append(dict(seed=seed, error=f"{type(err).__name__}: {err}"))
            log.error("scene %s failed: %s", seed, err)
        else:
            results.append(res)
        if bar:
            bar.advance(task)

    try:
        if ray_address:
            _run_ray(todo, cfg, str(out), ray_address, workers, done)
        elif workers <= 1:
            for s in todo:
                try:
                    done(scene_task(s, cfg, str(out)))
                except Exception as e:  # one bad scene must not end the run
                    done(seed=s, err=e)
        else:
            with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
                pending = {pool.submit(scene_task, s, cfg, str(out)): s for s in todo}
                while pending:
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for f in finished:
                        s = pending.pop(f)
                        try:
                            done(f.result())
                        except Exception as e:
                            done(seed=s, err=e)
    finally:
        if bar:
            bar.stop()
    return dict(
        out=str(out),
        requested=len(seeds),
        skipped=skipped,
        generated=len(results),
        failed=failures,
        seconds=time.perf_counter() - t0,
        scenes=sorted(results, key=lambda r: r["seed"]),
    )


def _run_ray(todo, cfg, out, address, workers, done) -> None:
    try:
        import ray
    except ImportError as e:
        raise RuntimeError("--ray needs the ray extra: pip install 'sim-suction[ray]'") from e
    started = False
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=max(workers, 1), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(scene_task)
        refs = {remote.remote(s, cfg, out): s for s in todo}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for r in ready:
                s = refs.pop(r)
                try:
                    done(ray.get(r))
                except Exception as e:
                    done(seed=s, err=e)
    finally:
        if started:
            ray.shutdown()
