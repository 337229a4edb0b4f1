"""The paper's online evaluation (Sec. VI-A, Table IV).

For every scene and view: run each policy, keep the predictions scoring >= 0.2, sort them by
score, take the top-1, top-1%, top-5% and top-10%, and check each kept grasp with the
physics oracle in the TRUE scene: Q_collision and the Sim-Suction seal on the exact meshes,
then a D6 lift in the scene rebuilt from its settled state (not the pre-annotated
candidates: a policy proposes poses nobody annotated). Precision = oracle positives /
kept predictions, averaged over frames. A frame where a policy keeps no prediction counts
as precision 0 for it. ``dead`` counts the frames where a policy scored every candidate 0
while the oracle passes (collision and seal) at least one of them: a robot that would find
no grasp where there are some.

Each view is observed as its camera delivered it (scene.json ``sensing``), through
:func:`policy.observation.observation_from_scene`: the policies never see the renderer's
normals; the oracle and the labels use the exact meshes.

A frame or scene that cannot be read (a truncated view, a corrupt scene) is skipped, named
in ``skipped`` and warned about; the evaluation fails only when nothing could be evaluated.
"""

from __future__ import annotations

import csv
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from policy.layer import LayerConfig, predict
from policy.observation import observation_from_scene, reading
from policy.policies import PointNetPolicy, check_policy_names, get_policy
from sim.errors import ConfigError, SceneDirError, SimError
from sim.files import atomic_open
from sim.grasp import Grasps
from sim.scene_dir import read_scene
from sim.suction import seal
from sim.suction.collision_check import collision_check
from sim.suction.cup import CupSpec, load_cup
from sim.suction.dynamics import DynamicsTester, LiftConfig
from sim.suction.geometry import SceneGeometry

log = logging.getLogger(__name__)

CUTS = (("top-1", None), ("top-1%", 0.01), ("top-5%", 0.05), ("top-10%", 0.10))


@dataclass(frozen=True)
class EvalConfig:
    policies: tuple[str, ...] = ("analytic", "baseline", "dexnet")
    views: str = "single"  #: "single": saved views one by one; "fused": the fused cloud
    max_views: int = 1  #: saved views per scene used in single-view mode
    min_score: float = 0.2  #: the paper's threshold on predictions
    dynamics: bool = True  #: include the lift in the oracle (Q = collision x seal x dynamics)
    layer: LayerConfig = field(default_factory=LayerConfig)
    lift: LiftConfig = field(default_factory=LiftConfig)
    checkpoint: str | None = None  #: pointnet's network (None: the shipped checkpoint)

    def __post_init__(self):
        object.__setattr__(
            self, "policies", check_policy_names(self.policies, "policies (--policies)")
        )
        if self.checkpoint is not None and "pointnet" not in self.policies:
            raise ConfigError(
                f"--checkpoint {self.checkpoint}: no pointnet among the policies "
                f"({', '.join(self.policies)}); add pointnet to --policies or drop --checkpoint"
            )
        if self.views not in ("single", "fused"):
            raise ConfigError(f"views (--views) must be 'single' or 'fused', not '{self.views}'")
        if not self.max_views >= 1:
            raise ConfigError(f"max_views (--max-views) must be >= 1, got {self.max_views}")
        if not 0.0 <= self.min_score <= 1.0:
            raise ConfigError(f"min_score (--min-score) must be in [0, 1], got {self.min_score}")


class NothingEvaluatedError(SimError):
    """Every frame of an evaluation was skipped."""


def cut_sizes(n: int) -> dict[str, int]:
    """How many of ``n`` sorted predictions each cut keeps (at least one when n > 0)."""
    out = {}
    for name, frac in CUTS:
        out[name] = min(n, 1) if frac is None else (0 if n == 0 else max(1, math.ceil(frac * n)))
    return out


class Oracle:
    """Q_collision x Q_seal x Q_dynamics of arbitrary grasps in one recorded scene."""

    def __init__(self, scene_path: Path, cup: CupSpec, dynamics: bool, lift: LiftConfig):
        with reading(Path(scene_path) / "scene.json"):
            self.rec = read_scene(scene_path)
        self.geom = SceneGeometry.from_record(self.rec)
        self.cup = cup
        self.tester = None
        if dynamics:
            from sim.rebuild import physics_from_record

            rebuilt = physics_from_record(self.rec)
            self._rebuilt = rebuilt  # keeps the scene alive
            self.tester = DynamicsTester(rebuilt.scene, rebuilt.bodies, cup, lift)

    def seals(self, grasps: Grasps) -> np.ndarray:
        """bool (M,): Q_collision x Q_seal on the exact meshes (no lift)."""
        ok = collision_check(self.geom, grasps, self.cup).ok
        ok &= seal.simsuction_seal(self.geom, grasps, self.cup).ok
        return ok & np.isin(grasps.object_id, [o["id"] for o in self.rec.objects])

    def check(self, grasps: Grasps) -> np.ndarray:
        ok = self.seals(grasps)
        if self.tester is not None and ok.any():
            ok &= self.tester.run(grasps, ok).ok
        return ok


def _frames(rec, cfg: EvalConfig) -> list[int | None]:
    if cfg.views == "fused":
        return [None]
    n = len(rec.view_paths())
    if n == 0:
        raise SceneDirError(f"{rec.path}: no saved views for single-view evaluation")
    return list(range(min(n, cfg.max_views)))


def scene_dirs(root: Path) -> list[Path]:
    root = Path(root)
    if (root / "scene.json").is_file():
        return [root]
    dirs = sorted(p for p in root.glob("scene_*") if (p / "scene.json").is_file())
    if not dirs:
        raise SceneDirError(f"{root}: no scene directories (scene_*/scene.json) to evaluate")
    return dirs


def evaluate(
    data: dict[str, Path],
    cfg: EvalConfig = EvalConfig(),
    cup: CupSpec | None = None,
    progress: bool = True,
) -> dict:
    """Precision per (set, policy, cut), averaged over frames; plus timings and counts.

    Scenes and frames that cannot be read are skipped (``skipped``: ``[{path, error}]``,
    each warned about); :class:`NothingEvaluatedError` when no frame is left."""
    cup = cup or load_cup()
    policies = {
        name: get_policy(name, checkpoint=cfg.checkpoint if name == "pointnet" else None)
        for name in cfg.policies
    }
    for pol in policies.values():
        if isinstance(pol, PointNetPolicy):
            pol.scorer(cup)  # a missing or mismatched checkpoint fails before any scene is read
    # every candidate is scored and ranked; the cut to min_score is made per frame, which
    # keeps the same grasps in the same order (suppression only by better ones) and shows
    # the frames where every candidate scored 0
    layer = LayerConfig(**{**asdict(cfg.layer), "min_score": 0.0})
    per_frame: list[dict] = []
    skipped: list[dict] = []

    def skip(path: Path, e: Exception) -> None:
        msg = str(e).removeprefix(f"{path}: ")  # the path is a field of its own
        log.warning("skipped %s: %s", path, msg)
        skipped.append(dict(path=str(path), error=msg))

    # every set is checked for scenes before the long work starts
    jobs = [(set_name, d) for set_name, root in data.items() for d in scene_dirs(root)]
    from rich.progress import Progress

    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("frames", total=len(jobs))
        for set_name, d in jobs:
            try:
                oracle = Oracle(d, cup, cfg.dynamics, cfg.lift)
                frames = _frames(oracle.rec, cfg)
            except SimError as e:
                skip(d, e)
                bar.advance(task)
                continue
            for v in frames:
                try:
                    obs = observation_from_scene(d, v)
                except SimError as e:
                    skip(d / "cloud.npz" if v is None else oracle.rec.view_paths()[v], e)
                    continue
                for name, pol in policies.items():
                    per_frame.append(
                        _frame(oracle, obs, pol, cup, layer, cfg.min_score, set_name, d, v, name)
                    )
            bar.advance(task)
    if not per_frame:
        first = f"; first {skipped[0]['path']}: {skipped[0]['error']}" if skipped else ""
        raise NothingEvaluatedError(
            f"nothing could be evaluated: {len(skipped)} scene(s) / frame(s) skipped{first}"
        )
    res = summarise(per_frame, cfg)
    res["skipped"] = skipped
    return res


def _frame(oracle, obs, pol, cup, layer, min_score, set_name, d, v, name) -> dict:
    """One row of per-frame results: ``pol``'s predictions scoring >= ``min_score``
    checked by ``oracle``; ``all_zero`` with ``oracle_seals`` (how many of the ranked
    candidates the oracle passes, counted only then) tells a frame the policy found dead."""
    t = time.perf_counter()
    ranked = predict(obs, pol, cup, layer)
    t_pred = time.perf_counter() - t
    all_zero = bool(len(ranked) and not np.any(ranked.scores > 0))
    seals = int(oracle.seals(ranked.grasps).sum()) if all_zero else None
    keep = np.nonzero(ranked.scores >= min_score)[0]
    kept, scores = ranked.grasps.subset(keep), ranked.scores[keep]
    order = np.lexsort((np.arange(len(keep)), -scores.astype(np.float64)))
    sizes = cut_sizes(len(order))
    n_max = max(sizes.values()) if sizes else 0
    ok = oracle.check(kept.subset(order[:n_max])) if n_max else np.zeros(0, bool)
    row = dict(
        set=set_name,
        scene=d.name,
        view="fused" if v is None else v,
        policy=name,
        predictions=len(order),
        decision_s=t_pred,
        all_zero=all_zero,
        oracle_seals=seals,
    )
    for cut, k in sizes.items():
        row[cut] = float(ok[:k].mean()) if k else 0.0
    return row


def summarise(per_frame: list[dict], cfg: EvalConfig) -> dict:
    table: dict = {}
    for row in per_frame:
        cell = table.setdefault(row["set"], {}).setdefault(
            row["policy"], {"frames": 0, "dead_frames": 0}
        )
        cell["frames"] += 1
        dead = bool(row.get("all_zero")) and (row.get("oracle_seals") or 0) > 0
        cell["dead_frames"] += int(dead)
        for cut, _ in CUTS:
            cell.setdefault(cut, []).append(row[cut])
        cell.setdefault("decision_s", []).append(row["decision_s"])
    for pols in table.values():
        for cell in pols.values():
            for cut, _ in CUTS:
                cell[cut] = float(np.mean(cell[cut]))
            cell["decision_s"] = float(np.median(cell["decision_s"]))
    return dict(config=_jsonable(asdict(cfg)), table=table, frames=per_frame)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def format_table(res: dict) -> str:
    """The paper's Table IV layout: one row per policy, top-k precision per object set."""
    sets = list(res["table"])
    cuts = [c for c, _ in CUTS]
    head = (
        "| policy | "
        + " | ".join(f"{s} {c}" for s in sets for c in cuts)
        + " | frames | dead | s/decision |"
    )
    sep = "|---" * (2 + len(sets) * len(cuts) + 2) + "|"
    lines = [head, sep]
    policies = list(dict.fromkeys(p for s in sets for p in res["table"][s]))
    for p in policies:
        cells = []
        for s in sets:
            c = res["table"][s].get(p)
            cells += ["n/a"] * len(cuts) if c is None else [f"{100 * c[k]:.1f}%" for k in cuts]
        first = res["table"][sets[0]].get(p, {})
        lines.append(
            f"| {p} | "
            + " | ".join(cells)
            + f" | {first.get('frames', 0)} | "
            + "/".join(str(res["table"][s].get(p, {}).get("dead_frames", 0)) for s in sets)
            + f" | {first.get('decision_s', float('nan')):.2f} |"
        )
    skipped = res.get("skipped", [])
    if skipped:
        lines.append("")
        lines.append(f"skipped {len(skipped)} scene(s) / frame(s), not in the table:")
        lines += [f"- {s['path']}: {s['error']}" for s in skipped]
    return "\n".join(lines)


def write_csv(res: dict, path: Path) -> None:
    """The table as CSV at ``path``, written atomically (an old table stays until the new
    one is complete)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["set", "policy", *(c for c, _ in CUTS), "frames", "dead_frames", "decision_s"])
        for s, pols in res["table"].items():
            for p, c in pols.items():
                w.writerow(
                    [
                        s,
                        p,
                        *(f"{c[k]:.4f}" for k, _ in CUTS),
                        c["frames"],
                        c.get("dead_frames", 0),
                        f"{c['decision_s']:.3f}",
                    ]
                )
