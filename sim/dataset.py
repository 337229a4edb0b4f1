"""Dataset generation at scale: the same per-scene task on a process pool or on Ray.

Each scene is generated, annotated and written atomically; a scene directory that holds
grasps.npz is finished, so a rerun skips it and an interrupted run resumes. A rerun must
use the settings the dataset was made with (``dataset.json``): only the number of scenes,
the first seed and the workers may change, so a dataset never mixes labels of two cups."""

from __future__ import annotations

import json
import logging
import os
import socket
import sys
import time
import warnings
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from sim.annotate import AnnotateConfig
from sim.clutter import ClutterConfig
from sim.errors import ConfigError, DataFileError
from sim.files import atomic_write_text, check_output_dir
from sim.objects.collision import check_cache
from sim.scene_dir import (
    MAX_OBJECTS,
    SceneGenConfig,
    check_scene_config,
    recover_scenes,
    scene_name,
)

log = logging.getLogger(__name__)

#: Settings a resumed run may change: they say which seeds to make and where, not how.
RESUMABLE = ("scenes", "seed0")
#: s: a cluster's port that does not answer a TCP connect in this long is not there
RAY_CONNECT_TIMEOUT = 3.0
RAY_GCS_PORT = 6379  #: Ray's default head (GCS) port
RAY_CLIENT_PORT = 10001  #: Ray's default ``ray://`` client port
#: The address a ``--ray local`` instance advertises and its agents listen on. Ray turns
#: 127.0.0.1 (and "localhost") into the machine's outward address, so Linux, where all of
#: 127/8 is loopback, gets 127.0.0.2; macOS and Windows Ray keeps on loopback by itself.
LOOPBACK = "127.0.0.2" if sys.platform.startswith("linux") else "127.0.0.1"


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
    depth_model: str = "ideal"  #: the saved views' sensor (sim.depth_model); labels stay exact
    annotate: AnnotateConfig = field(default_factory=AnnotateConfig)


def scene_done(path: Path) -> bool:
    return (path / "grasps.npz").is_file() and (path / "scene.json").is_file()


def _scene_config(seed: int, cfg: DatasetConfig) -> SceneGenConfig:
    rng = np.random.default_rng([seed, 7])
    n = int(rng.integers(cfg.num_objects[0], cfg.num_objects[1] + 1))
    return SceneGenConfig(
        clutter=ClutterConfig(seed=seed, num_objects=n, level=cfg.level, use_bin=cfg.use_bin),
        objects=cfg.objects,
        views=cfg.views,
        save_views=cfg.save_views,
        depth_model=cfg.depth_model,
    )


def scene_task(seed: int, cfg: DatasetConfig, out: str) -> dict:
    """Generate, annotate and write one scene; returns a summary. Runs in a worker."""
    warnings.filterwarnings("ignore")
    from sim.annotate import annotate
    from sim.scene_dir import generate_scene, write_scene
    from sim.suction.cup import load_cup

    t0 = time.perf_counter()
    gen_cfg = _scene_config(seed, cfg)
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


def check_dataset_config(cfg: DatasetConfig) -> None:
    """Refuse settings that cannot give a dataset, naming the ``sim dataset`` option."""
    if cfg.scenes < 1:
        raise ConfigError(f"--scenes {cfg.scenes}: must be at least 1")
    if cfg.seed0 < 0:
        raise ConfigError(f"--seed0 {cfg.seed0}: seeds are integers >= 0")
    lo, hi = cfg.num_objects
    if not 1 <= lo <= hi <= MAX_OBJECTS:
        raise ConfigError(
            f"--num-objects {lo}-{hi}: give N or A-B with 1 <= A <= B <= {MAX_OBJECTS}"
        )
    if cfg.annotate.per_object < 1:
        raise ConfigError(f"--per-object {cfg.annotate.per_object}: must be at least 1")
    # the per-scene settings are those of `sim scene`, checked the same way
    check_scene_config(_scene_config(cfg.seed0, cfg))


def check_user_objects(cfg: DatasetConfig) -> None:
    """For a folder of meshes: load it once here, so that a folder with no usable mesh (or
    none of ``cfg.level``) is refused before the run instead of failing every scene. The
    shipped sources hold every level and need no check."""
    from sim.errors import NoValidObjectsError
    from sim.levels import level_numbers
    from sim.objects.library import load_library, shipped_source

    if shipped_source(cfg.objects):
        return

    lib = load_library(cfg.objects)
    if not any(s.level in level_numbers(cfg.level) for s in lib):
        raise NoValidObjectsError(
            f"--objects {cfg.objects}: no level-{cfg.level} mesh among {len(lib)}; try --level mix"
        )


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _objects_key(objects: str) -> str:
    # a folder is recorded by absolute path: the same folder named from another cwd
    from sim.objects.library import shipped_source

    if shipped_source(objects):
        return objects
    return str(Path(objects).resolve())


def _record(cfg: DatasetConfig, cup) -> dict:
    """What dataset.json holds: the settings, and the cup by content (a YAML path may be
    edited between runs), JSON-normalised so that a read-back record compares equal."""
    from sim.suction.dynamics import SLERP_LIMIT_GAIN, SLERP_STIFFNESS_GAIN
    from sim.world import MAX_DEPENETRATION_VELOCITY

    d = asdict(cfg)
    d["objects"] = _objects_key(d["objects"])
    d["cup_spec"] = cup.to_dict()
    d["physics"] = dict(
        max_depenetration_velocity=MAX_DEPENETRATION_VELOCITY,
        slerp_gains=[SLERP_STIFFNESS_GAIN, SLERP_LIMIT_GAIN],
    )
    return json.loads(json.dumps(d))


def _recorded_settings(out: Path) -> tuple[dict | None, str]:
    """The settings an existing dataset in ``out`` was made with, and where they come from:
    dataset.json, else the scene.json of a scene already there (older runs, a deleted
    dataset.json), else None."""
    meta_path = out / "dataset.json"
    if meta_path.is_file():
        try:
            rec = json.loads(meta_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise DataFileError(
                f"{meta_path}: unreadable ({e}); it records the settings of the scenes in "
                f"{out}: restore it, or use another --out"
            ) from None
        if not isinstance(rec, dict):
            raise DataFileError(f"{meta_path}: not a JSON object; use another --out")
        if "cup_spec" not in rec:  # written before the cup was recorded by content
            cup = _first_scene_cup(out)
            if cup is not None:
                rec["cup_spec"] = cup
        if isinstance(rec.get("objects"), str):
            rec["objects"] = _objects_key(rec["objects"])
        return rec, str(meta_path)
    for p in sorted(out.glob("scene_*/scene.json")):
        try:
            meta = json.loads(p.read_text())
            gen = meta["generator"]
            rec = dict(
                level=gen["clutter"]["level"],
                use_bin=gen["clutter"]["use_bin"],
                objects=_objects_key(gen["objects"]),
                views=gen["views"],
                save_views=gen["save_views"],
            )
            if meta.get("cup") is not None:
                rec["cup_spec"] = meta["cup"]
            return json.loads(json.dumps(rec)), str(p)
        except (OSError, ValueError, KeyError, TypeError):
            continue  # an unreadable scene is regenerated, it records nothing
    return None, ""


def _first_scene_cup(out: Path) -> dict | None:
    for p in sorted(out.glob("scene_*/scene.json")):
        try:
            cup = json.loads(p.read_text()).get("cup")
        except (OSError, ValueError, AttributeError):
            continue
        if cup is not None:
            return cup
    return None


#: what a setting recorded by no older dataset meant before it existed (the behaviour of
#: the code then), so that such a dataset resumed under other physics is refused rather
#: than mixed: PhysX's 10 / 1 solver iterations for a sealed object, its unbounded
#: depenetration velocity (sim.world.MAX_DEPENETRATION_VELOCITY), bellows as stiff
#: pressed as pulled (LiftConfig.press_stiffness), and the bend drive passed to PhysX as
#: specified, which realised a quarter of its stiffness (sim.suction.dynamics.SLERP_STIFFNESS_GAIN)
LEGACY_SETTINGS = {
    "annotate.lift.solver_iterations": [10, 1],
    "annotate.lift.press_stiffness": None,
    "physics.max_depenetration_velocity": None,
    "physics.slerp_gains": [1.0, 1.0],
}


def settings_diff(old: dict, new: dict) -> list[str]:
    """``key old -> new`` for every setting of ``new`` that ``old`` records otherwise (a
    setting ``old`` predates counts as its :data:`LEGACY_SETTINGS` value)."""
    a, b = _flat(old), _flat(new)
    for k, v in LEGACY_SETTINGS.items():
        a.setdefault(k, v)
    # the cup compares by content (cup_spec); its name alone changes no label
    skip = set(RESUMABLE) | {"cup", "cup_spec.name"}
    keys = [k for k in b if k not in skip and k in a and a[k] != b[k]]
    if "cup_spec.name" not in a and "cup" in a and a["cup"] != b["cup"]:
        keys.append("cup")  # nothing but the name to compare
    return [f"{k.replace('cup_spec.', 'cup ')} {a[k]!r} -> {b[k]!r}" for k in keys]


def _ray_address(address: str) -> tuple[str, int]:
    """(host, port) of ``HOST[:PORT]`` or ``ray://HOST[:PORT]``; ConfigError if malformed."""
    client = address.startswith("ray://")
    rest = address[len("ray://") :] if client else address
    host, sep, port_text = rest.rpartition(":")
    if not sep:
        host, port_text = rest, str(RAY_CLIENT_PORT if client else RAY_GCS_PORT)
    host = host.strip("[]")
    if not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ConfigError(
            f"--ray {address!r}: give auto, local, HOST:PORT or ray://HOST:PORT "
            "(e.g. 10.0.0.5:6379)"
        )
    return host, int(port_text)


def _check_reachable(address: str, shown: str) -> None:
    host, port = _ray_address(address)
    try:
        with socket.create_connection((host, port), timeout=RAY_CONNECT_TIMEOUT):
            pass
    except OSError as e:
        why = "timed out" if isinstance(e, TimeoutError) else (e.strerror or str(e))
        raise ConfigError(
            f"--ray {shown}: no Ray cluster answers at {host}:{port} ({why}); start one "
            f"there with `ray start --head --port {port}`, or use --ray local"
        ) from None


@contextmanager
def ray_session(address: str, workers: int):
    """Connect to (or start) Ray for ``--ray ADDRESS``; checked before any work.

    ``local`` starts a private instance on this machine, advertised on a loopback address
    (:data:`LOOPBACK`), without the dashboard. (Ray's core gRPC servers still listen on
    every interface, which Ray offers no option against; its token authentication, on
    by default, guards them.) ``auto`` joins the cluster ``ray start`` recorded on this machine (or
    ``RAY_ADDRESS``). An address is checked with a TCP connect first, so an unreachable
    cluster fails in seconds instead of Ray retrying for minutes.
    """
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "--ray needs Ray, which is not installed: pip install 'sim-suction[ray]'"
        ) from None
    started = False
    if not ray.is_initialized():
        if address == "local":
            ray.init(
                address="local",
                num_cpus=max(workers, 1),
                include_dashboard=False,
                dashboard_host="127.0.0.1",
                _node_ip_address=LOOPBACK,
                log_to_driver=False,
            )
        else:
            target = _auto_address() if address == "auto" else address
            if target != "auto":  # "auto" left: this Ray finds the cluster itself
                _check_reachable(target, address)
            try:
                ray.init(address=target, log_to_driver=False)
            except ConnectionError as e:
                raise ConfigError(f"--ray {address}: cannot join the cluster ({e})") from None
        started = True
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def _auto_address() -> str:
    """The address ``--ray auto`` means: ``RAY_ADDRESS``, else the cluster ``ray start``
    last recorded on this machine; ConfigError when there is none."""
    env = os.environ.get("RAY_ADDRESS", "")
    if env and env != "auto":
        return env
    try:
        from ray._private.services import canonicalize_bootstrap_address
    except ImportError:  # a Ray without that helper: let ray.init find the cluster
        return "auto"
    try:
        found = canonicalize_bootstrap_address("auto")
    except ConnectionError:
        found = None
    if not found:
        raise ConfigError(
            "--ray auto: no Ray cluster is running on this machine; start one with "
            "`ray start --head`, give its address (--ray HOST:PORT), or use --ray local"
        )
    return found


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
    """Generate the missing scenes of ``cfg`` under ``out``; returns a summary.

    Everything is checked before any file is written: the settings, the cup, ``out``,
    that a dataset already in ``out`` was made with the same settings (else
    :class:`ConfigError` listing each difference), and the Ray cluster. ``warnings`` in
    the summary says when no candidate passed (a cup or scene setting is likely wrong).
    """
    from sim.suction.cup import load_cup

    out = Path(out)
    if workers < 1:
        raise ConfigError(f"--workers {workers}: must be at least 1")
    check_dataset_config(cfg)
    if ray_address not in (None, "auto", "local"):
        _ray_address(ray_address)  # malformed: refused before anything else
    try:
        cup = load_cup(cfg.cup)
    except ConfigError as e:
        raise ConfigError(f"--cup: {e}") from None
    check_output_dir(out, "--out")
    check_cache()  # every scene needs the collision cache: a bad one fails here
    record = _record(cfg, cup)
    old, source = _recorded_settings(out) if out.is_dir() else (None, "")
    if old is not None:
        diff = settings_diff(old, record)
        if diff:
            raise ConfigError(
                f"--out {out} holds a dataset made with other settings ({source}): "
                f"{'; '.join(diff)}; use another --out for these settings, or rerun with "
                "the dataset's own"
            )
        if "seed0" in old and "scenes" in old:  # the record covers every seed asked so far
            lo = min(cfg.seed0, int(old["seed0"]))
            hi = max(cfg.seed0 + cfg.scenes, int(old["seed0"]) + int(old["scenes"]))
            record.update(seed0=lo, scenes=hi - lo)
    check_user_objects(cfg)
    with ray_session(ray_address, workers) if ray_address else _no_session() as ray:
        out.mkdir(parents=True, exist_ok=True)
        for line in recover_scenes(out):
            log.warning("%s: %s (left by a writer that died)", out, line)
        seeds = [cfg.seed0 + i for i in range(cfg.scenes)]
        todo = [s for s in seeds if not scene_done(out / scene_name(s))]
        skipped = len(seeds) - len(todo)
        if skipped:
            log.info("%d of %d scenes already done: resuming", skipped, len(seeds))
        atomic_write_text(out / "dataset.json", json.dumps(record, indent=1))
        results, failures, seconds = _run(todo, cfg, out, workers, ray, progress)
    candidates = sum(r["candidates"] for r in results)
    positives = sum(r["positives"] for r in results)
    warn = []
    if results and positives == 0:
        warn.append(
            f"no candidate passed all checks ({candidates} candidates in {len(results)} "
            f"scenes): the labels are all 0; check the cup ({cfg.cup}) and the scene settings"
        )
    for w in warn:
        log.warning(w)
    return dict(
        out=str(out),
        requested=len(seeds),
        skipped=skipped,
        generated=len(results),
        failed=failures,
        candidates=candidates,
        positives=positives,
        warnings=warn,
        seconds=seconds,
        scenes=sorted(results, key=lambda r: r["seed"]),
    )


@contextmanager
def _no_session():
    yield None


def _run(todo, cfg, out: Path, workers: int, ray, progress: bool):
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
        if ray is not None:
            _run_ray(ray, todo, cfg, str(out), done)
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
    return results, failures, time.perf_counter() - t0


def _run_ray(ray, todo, cfg, out, done) -> None:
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
