"""Train the PointNet++ affordance on labelled scene directories (``policy train``).

Adam on the paper's MSE loss (:func:`score_loss`) over the points a label was measured
for (``TrainConfig.loss_points``), a step decay of the learning rate and
of the BatchNorm momentum (PointNet++: 0.5 halving towards 0.01), validation on whole
held-out scenes each epoch, and after each epoch: a row of the metrics CSV (flushed), the
loss-curve PNG and the checkpoint (atomic), all next to each other. Every random draw
(crops, augmentation, batch order, dropout) is a function of (seed, epoch), so a run
resumed from its checkpoint gives the weights an uninterrupted run gives. Started by
``torchrun`` it trains data-parallel over the processes (:mod:`policy.pointnet.distributed`).
"""

from __future__ import annotations

import csv
import io
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from policy.pointnet.checkpoint import (
    CheckpointError,
    TrainingState,
    load_checkpoint,
    save_checkpoint,
)
from policy.pointnet.data import (
    CLOUDS,
    CROP_CENTRES,
    LABEL_RULES,
    SceneCrops,
    SceneSet,
    find_scenes,
    split_by_scene,
)
from policy.pointnet.distributed import DistContext, barrier, context_from_env
from policy.pointnet.model import CONFIGS, build_model, score_loss, set_bn_momentum
from sim.errors import ConfigError
from sim.files import atomic_write_bytes, check_output_dir

DEVICES = ("cpu", "cuda")
#: BatchNorm momentum at epoch 0 and its floor (PointNet++'s BN decay 0.5 -> 0.99)
BN_MOMENTUM_START, BN_MOMENTUM_MIN = 0.5, 0.01
METRIC_FIELDS = (
    "epoch",
    "step",
    "lr",
    "bn_momentum",
    "train_loss",
    "val_mse",
    "val_precision",
    "val_auc",
    "seconds",
)
#: which points the loss and the validation metrics count: ``tested``, those within the cup
#: radius of a checked candidate (:func:`sim.annotate.tested_near`); ``all``, every point,
#: the untested ones as failures (what the first runs did: 78-87 % of a carmine scene's
#: points are untested, so the network learnt where candidates were sampled, and scored a
#: big box top, sampled sparsely, below its edges)
LOSS_POINTS = ("tested", "all")
#: TrainConfig fields a resumed run may change (the rest must match the checkpoint's run)
_RESUMABLE = ("epochs", "resume", "device", "out")


@dataclass(frozen=True)
class TrainConfig:
    """One training run. Lengths in m; ``lr`` per optimizer step."""

    data: tuple[str, ...]  #: `sim dataset` folders (or single scene directories)
    out: str  #: checkpoint path; the metrics CSV and loss PNG are written beside it
    config: str = "small"  #: network: ``small`` (CPU) or ``paper`` (GPU, the paper's)
    epochs: int = 10  #: total epochs; a resumed run continues up to this many
    batch: int = 4  #: crops per optimizer step
    lr: float = 1e-3  #: Adam learning rate at epoch 0
    weight_decay: float = 1e-4  #: Adam L2 penalty
    points: int = 10_000  #: points per crop (paper: 10 000); fewer: faster, less context
    clouds: str = "fused"  #: crops of the fused cloud or of single saved views (data.CLOUDS)
    loss_points: str = "tested"  #: the points the loss counts (:data:`LOSS_POINTS`)
    #: how points are labelled from the checked candidates (:data:`policy.pointnet.data.LABEL_RULES`)
    labels: str = "nearest"
    #: what training and validation crops are centred on (:data:`policy.pointnet.data.CROP_CENTRES`)
    crop_centres: str = "tested"
    crops_per_scene: int = 1  #: crops drawn from each training scene per epoch
    val_fraction: float = 0.1  #: share of scenes held out whole for validation (0: none)
    seed: int = 0  #: weights, split, crops, augmentation, batch order and dropout
    device: str = "cpu"  #: ``cpu`` or ``cuda``
    resume: bool = False  #: continue the run whose checkpoint is at ``out``
    lr_decay: float = 0.7  #: learning-rate factor every ``decay_every`` epochs
    bn_decay: float = 0.5  #: BatchNorm momentum factor every ``decay_every`` epochs
    decay_every: int = 20  #: epochs between decay steps
    precision_top: float = 0.01  #: validation precision over this top-scored share of a crop
    #: training crops whose BatchNorm statistics the saved network keeps, measured after
    #: each epoch with the weights frozen (0: keep the running averages of training)
    bn_crops: int = 64

    def __post_init__(self):
        object.__setattr__(self, "data", tuple(str(d) for d in self.data))
        object.__setattr__(self, "out", str(self.out))
        if self.config not in CONFIGS:
            raise ConfigError(f"--config {self.config!r}: use one of {', '.join(CONFIGS)}")
        for name, opt in (
            ("epochs", "--epochs"),
            ("batch", "--batch"),
            ("points", "--points"),
            ("crops_per_scene", "crops_per_scene"),
            ("decay_every", "decay_every"),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"{opt} {v!r}: must be an integer >= 1")
        if isinstance(self.bn_crops, bool) or not isinstance(self.bn_crops, int):
            raise ConfigError(f"bn_crops {self.bn_crops!r}: an integer >= 0")
        if self.bn_crops < 0:
            raise ConfigError(f"bn_crops {self.bn_crops}: an integer >= 0")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed {self.seed!r}: seeds are integers >= 0")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ConfigError(f"lr {self.lr}: must be a positive number")
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise ConfigError(f"weight_decay {self.weight_decay}: must be >= 0")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ConfigError(f"val_fraction {self.val_fraction}: must be in [0, 1)")
        for name in ("lr_decay", "bn_decay", "precision_top"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                raise ConfigError(f"{name} {v}: must be in (0, 1]")
        if self.clouds not in CLOUDS:
            raise ConfigError(f"--clouds {self.clouds!r}: use one of {', '.join(CLOUDS)}")
        if self.labels not in LABEL_RULES:
            raise ConfigError(f"--labels {self.labels!r}: use one of {', '.join(LABEL_RULES)}")
        if self.crop_centres not in CROP_CENTRES:
            raise ConfigError(
                f"--crop-centres {self.crop_centres!r}: use one of {', '.join(CROP_CENTRES)}"
            )
        if self.loss_points not in LOSS_POINTS:
            raise ConfigError(
                f"--loss-points {self.loss_points!r}: use one of {', '.join(LOSS_POINTS)}"
            )
        if self.device not in DEVICES:
            raise ConfigError(f"--device {self.device!r}: use one of {', '.join(DEVICES)}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["data"] = list(self.data)
        return d

    @property
    def metrics_path(self) -> Path:
        p = Path(self.out)
        return p.with_name(f"{p.stem}_metrics.csv")

    @property
    def curve_path(self) -> Path:
        p = Path(self.out)
        return p.with_name(f"{p.stem}_loss.png")

    @property
    def best_path(self) -> Path:
        """The checkpoint of the epoch with the lowest validation MSE so far (no
        optimizer state: for inference, not for resuming)."""
        p = Path(self.out)
        return p.with_name(f"{p.stem}_best{p.suffix}")


@dataclass(frozen=True)
class EpochMetrics:
    """One epoch's row of the metrics CSV; ``val_*`` are NaN without a validation split."""

    epoch: int  #: epochs completed (1-based)
    step: int  #: optimizer steps taken in all
    lr: float
    bn_momentum: float
    train_loss: float  #: MSE over the counted points of the epoch's training crops
    val_mse: float  #: MSE over the counted points of the validation crops
    #: share labelled > 0.5 of a crop's top-scored counted points, mean over crops
    val_precision: float
    val_auc: float  #: how often a counted validation point labelled 1 outranks one labelled 0
    seconds: float  #: wall time of the epoch


@dataclass(frozen=True)
class TrainSummary:
    """What :func:`train` did."""

    checkpoint: str
    best_checkpoint: str | None  #: lowest validation MSE so far (None: no validation split)
    metrics_csv: str
    loss_png: str
    epoch: int  #: epochs completed in all
    epochs_run: int  #: epochs run by this call
    resumed_from: int | None  #: the checkpoint's epoch when resumed, else None
    steps: int
    train_scenes: int
    val_scenes: tuple[str, ...]
    last: EpochMetrics | None  #: the final epoch's metrics (None: nothing left to run)
    device: str

    def to_json(self) -> dict:
        d = asdict(self)
        d["val_scenes"] = list(self.val_scenes)
        if d["last"] is not None:  # JSON has no NaN: no validation split gives null
            d["last"] = {k: None if v != v else v for k, v in d["last"].items()}
        return d


def lr_at(cfg: TrainConfig, epoch: int) -> float:
    """Learning rate of 0-based ``epoch``."""
    return cfg.lr * cfg.lr_decay ** (epoch // cfg.decay_every)


def bn_momentum_at(cfg: TrainConfig, epoch: int) -> float:
    """BatchNorm momentum of 0-based ``epoch``."""
    return max(BN_MOMENTUM_START * cfg.bn_decay ** (epoch // cfg.decay_every), BN_MOMENTUM_MIN)


def _device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda: no CUDA device is available to torch; use --device cpu")
    return torch.device(name)


def _cpu(obj):
    """``obj`` with every tensor moved to the CPU (a checkpoint is device-free)."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: _cpu(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(_cpu(v) for v in obj)
    return obj


def _global_mean(ctx: DistContext, value: torch.Tensor) -> float:
    """The mean of ``value`` over the processes (itself in a single-process run)."""
    if not ctx.enabled:
        return float(value)
    t = value.detach().to(torch.float64).cpu().reshape(1)
    dist.all_reduce(t)
    return float(t) / ctx.world


def _seed_of(*key: int) -> int:
    return int(np.random.default_rng(list(key)).integers(2**62))


def dataset_record(cfg: TrainConfig, scenes: SceneSet, train_ids, val_ids) -> dict:
    """The checkpoint's description of the training data and run."""
    return dict(
        dirs=[str(d) for d in scenes.dirs],
        num_scenes=len(scenes.scenes),
        train_scenes=list(train_ids),
        val_scenes=list(val_ids),
        points_per_crop=cfg.points,
        crops_per_scene=cfg.crops_per_scene,
        val_fraction=cfg.val_fraction,
        seed=cfg.seed,
        train_config=cfg.to_dict(),
    )


def _check_resumable(cfg: TrainConfig, record: dict, path: Path, ids: list[str]) -> None:
    old = record.get("train_config")
    if not isinstance(old, dict):
        raise CheckpointError(
            f"--resume {path}: the checkpoint records no training run; it cannot be resumed"
        )
    new = cfg.to_dict()
    # runs from before the label rule and the crop centres were settings
    old = {"labels": "within", "crop_centres": "any", **old}
    diff = [
        f"{k}: {old.get(k)!r} -> {new[k]!r}"
        for k in new
        if k not in _RESUMABLE and old.get(k) != new[k]
    ]
    if diff:
        raise ConfigError(
            f"--resume {path}: the run was made with other settings ({'; '.join(diff)}); "
            "resume with the same settings (only --epochs and --device may change)"
        )
    if sorted(ids) != sorted(record.get("train_scenes", []) + record.get("val_scenes", [])):
        raise ConfigError(
            f"--resume {path}: the --data folders now hold other scenes than the run was "
            f"trained on ({record.get('num_scenes')} then, {len(ids)} now); resume on the "
            "same scenes or start a new run"
        )


def population_bn_stats(model, ds: SceneCrops, indices: np.ndarray, cfg: TrainConfig, ctx, device):
    """Replace every BatchNorm's running statistics by the mean of its batch statistics
    over the crops ``indices`` of ``ds``, the weights frozen and dropout off (what the
    network sees in eval mode), in batches of ``cfg.batch`` shared over the processes.

    The running averages of training are not fit for inference here: PointNet++ starts
    its BatchNorm momentum at 0.5, so they hold the last two or three batches of four
    crops, whose statistics differ widely (a crop of bin wall, one of objects). The first
    network trained on them ranked held-out points backwards in eval mode (AUC 0.28) that
    it ranked well with these statistics (0.89). torch.optim.swa_utils.update_bn does
    this for a model of one input; this network takes two, and its dropout must be off."""
    bns = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if not bns or len(indices) == 0:
        return
    saved = [m.momentum for m in bns]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # a cumulative average over the batches
    model.train()
    for m in model.modules():
        if isinstance(m, nn.Dropout):
            m.eval()
    with torch.no_grad():
        for b0 in range(0, len(indices), cfg.batch):
            b = ds.batch(ctx.shard(indices[b0 : b0 + cfg.batch]))
            model(b["xyz"].to(device), b["normals"].to(device))
    for m, mom in zip(bns, saved, strict=True):
        m.momentum = mom


def _auc(scores: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of ``scores`` for the boolean ``positive`` (ties count
    half): how often a positive point outranks a negative one; NaN without both."""
    from scipy.stats import rankdata

    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if n_pos == 0 or n_neg == 0:
        return math.nan
    ranks = rankdata(scores)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def _counted(cfg: TrainConfig, b: dict) -> torch.Tensor:
    """bool (B, N): the points of batch ``b`` the loss and metrics count."""
    if cfg.loss_points == "all":
        return torch.ones_like(b["tested"])
    return b["tested"]


def _evaluate(model, ds: SceneCrops | None, cfg: TrainConfig, device) -> tuple[float, float, float]:
    """(MSE, mean top-scored precision, AUC) over the counted points of the validation
    crops (:func:`_counted`)."""
    if ds is None:
        return math.nan, math.nan, math.nan
    model.eval()
    k = max(1, round(cfg.precision_top * cfg.points))
    se, n_pts, prec, all_s, all_l = 0.0, 0, [], [], []
    with torch.no_grad():
        for start in range(0, len(ds), cfg.batch):
            b = ds.batch(range(start, min(start + cfg.batch, len(ds))))
            scores = model(b["xyz"].to(device), b["normals"].to(device)).cpu().double()
            labels, counted = b["labels"].double(), _counted(cfg, b)
            se += float((((scores - labels) ** 2) * counted).sum())
            n_pts += int(counted.sum())
            for s_c, l_c, m_c in zip(scores, labels, counted, strict=True):
                if m_c.any():
                    s_m, l_m = s_c[m_c], l_c[m_c]
                    top = s_m.topk(min(k, len(s_m))).indices
                    prec.append(float((l_m[top] > 0.5).double().mean()))
                    all_s.append(s_m.numpy())
                    all_l.append(l_m.numpy() > 0.5)
    if n_pts == 0:
        return math.nan, math.nan, math.nan
    auc = _auc(np.concatenate(all_s), np.concatenate(all_l))
    return se / n_pts, float(np.mean(prec)), auc


def _read_rows(path: Path, upto: int) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if int(r["epoch"]) <= upto]


def _write_rows(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=METRIC_FIELDS)
        w.writeheader()
        w.writerows(rows)
        f.flush()
        os.fsync(f.fileno())


def _append_row(path: Path, m: EpochMetrics) -> None:
    with open(path, "a", newline="") as f:
        csv.DictWriter(f, fieldnames=METRIC_FIELDS).writerow(asdict(m))
        f.flush()
        os.fsync(f.fileno())


def plot_curve(csv_path: Path, png_path: Path) -> None:
    """The loss curves (training and validation MSE per epoch) of a metrics CSV as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    rows = _read_rows(csv_path, upto=2**62)
    ep = [int(r["epoch"]) for r in rows]
    fig = Figure(figsize=(5, 3.2), dpi=100)
    ax = fig.add_subplot()
    ax.plot(ep, [float(r["train_loss"]) for r in rows], "o-", label="train")
    val = [float(r["val_mse"]) for r in rows]
    if any(math.isfinite(v) for v in val):
        ax.plot(ep, val, "s-", label="validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(png_path, buf.getvalue())


def _progress(enabled: bool):
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        disable=not enabled,
    )


def train(cfg: TrainConfig, progress: bool = True) -> TrainSummary:
    """Train (or, with ``cfg.resume``, continue training) and return a summary.

    Everything is checked before the first step: the device, the data (:func:`find_scenes`
    refuses no scenes, unlabelled scenes, mixed cups), the output path (an existing
    checkpoint is refused unless resuming) and, when resuming, that the checkpoint's run
    had the same settings and scenes. Raises :class:`ConfigError` (or a subclass) for those.
    """
    ctx = context_from_env(cfg.device)
    if cfg.batch % ctx.world:
        raise ConfigError(
            f"--batch {cfg.batch}: split over {ctx.world} processes it must be a multiple of "
            f"{ctx.world} (each process takes an equal share of every batch)"
        )
    device = _device(cfg.device)
    if device.type == "cuda" and ctx.enabled:
        device = torch.device("cuda", ctx.local_rank)
    out = Path(cfg.out)
    if out.is_dir():
        raise ConfigError(f"--out {out}: is a folder; give a checkpoint file name (run.pt)")
    check_output_dir(out.parent, "--out")
    if cfg.resume and not out.is_file():
        raise ConfigError(f"--resume: no checkpoint at {out} to resume; drop --resume to start")
    if not cfg.resume and out.exists():
        raise ConfigError(
            f"--out {out}: a checkpoint exists; pass --resume to continue its run, or choose "
            "another name"
        )
    scenes = find_scenes(cfg.data)
    train_ids, val_ids = split_by_scene(scenes.ids, cfg.val_fraction, cfg.seed)
    by_id = {s.scene_id: s for s in scenes.scenes}
    clouds = dict(clouds=cfg.clouds, cup=scenes.cup, labels=cfg.labels, centres=cfg.crop_centres)
    train_ds = SceneCrops(
        [by_id[i] for i in train_ids], cfg.points, cfg.seed, True, cfg.crops_per_scene, **clouds
    )
    # validation: other seed stream, no augmentation, epoch 0 always (the same crops), as
    # many crops per scene as training draws (one crop of each of 3 scenes was noise)
    val_ds = (
        SceneCrops(
            [by_id[i] for i in val_ids],
            cfg.points,
            cfg.seed + 1,
            False,
            cfg.crops_per_scene,
            **clouds,
        )
        if val_ids
        else None
    )
    record = dataset_record(cfg, scenes, train_ids, val_ids)

    model = build_model(cfg.config, seed=cfg.seed).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    start, step, resumed_from = 0, 0, None
    if cfg.resume:
        ck = load_checkpoint(out, expect_config=cfg.config, expect_cup=scenes.cup)
        _check_resumable(cfg, ck.dataset, out, scenes.ids)
        if ck.training.optimizer is None:
            raise CheckpointError(f"--resume {out}: the checkpoint holds no optimizer state")
        model.load_state_dict(ck.model.state_dict())
        opt.load_state_dict(ck.training.optimizer)
        start, step, resumed_from = ck.training.epoch, ck.training.step, ck.training.epoch
    csv_path, png_path = cfg.metrics_path, cfg.curve_path
    if ctx.main:
        _write_rows(csv_path, _read_rows(csv_path, upto=start) if cfg.resume else [])
    net = model
    if ctx.enabled:
        ids = [device.index] if device.type == "cuda" else None
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)

    n_batches = math.ceil(len(train_ds) / cfg.batch)
    last = None
    devices = [device.index or 0] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices), _progress(progress and ctx.main) as bar:
        task = bar.add_task("train", total=(max(cfg.epochs - start, 0)) * n_batches)
        for epoch in range(start, cfg.epochs):
            t0 = time.perf_counter()
            lr, bn = lr_at(cfg, epoch), bn_momentum_at(cfg, epoch)
            for g in opt.param_groups:
                g["lr"] = lr
            set_bn_momentum(model, bn)
            train_ds.set_epoch(epoch)
            order = np.random.default_rng([cfg.seed, 11, epoch]).permutation(len(train_ds))
            order = order[: len(order) - len(order) % ctx.world]  # equal shares
            # dropout; one process keeps the seed of a single-process run
            key = (cfg.seed, 13, epoch) if not ctx.enabled else (cfg.seed, 13, epoch, ctx.rank)
            torch.manual_seed(_seed_of(*key))
            net.train()
            total, count = 0.0, 0
            for b0 in range(0, len(order), cfg.batch):
                b = train_ds.batch(ctx.shard(order[b0 : b0 + cfg.batch]))
                scores = net(b["xyz"].to(device), b["normals"].to(device))
                counted = _counted(cfg, b).to(device)
                loss = score_loss(scores, b["labels"].to(device), counted)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                step += 1
                # squared error and counted points summed over the processes
                total += _global_mean(ctx, loss.detach() * scores.numel()) * ctx.world
                count += _global_mean(ctx, counted.sum().double()) * ctx.world
                bar.update(
                    task,
                    advance=1,
                    description=f"epoch {epoch + 1}/{cfg.epochs} loss {total / max(count, 1):.4f}",
                )
            # the statistics the saved network normalises with, every process taking part
            bn_idx = order[: min(cfg.bn_crops, len(order))]
            bn_idx = bn_idx[: len(bn_idx) - len(bn_idx) % ctx.world]
            population_bn_stats(model, train_ds, bn_idx, cfg, ctx, device)
            if not ctx.main:  # rank 0 validates and writes; the others wait for it
                barrier(ctx)
                continue
            val_mse, val_prec, val_auc = _evaluate(model, val_ds, cfg, device)
            last = EpochMetrics(
                epoch + 1,
                step,
                lr,
                bn,
                total / count if count else math.nan,
                val_mse,
                val_prec,
                val_auc,
                round(time.perf_counter() - t0, 3),
            )
            # the row before the checkpoint: a crash between them reruns this epoch, whose
            # row a resume drops (rows past the checkpoint's epoch are discarded)
            earlier = [float(r["val_mse"]) for r in _read_rows(csv_path, upto=epoch)]
            _append_row(csv_path, last)
            plot_curve(csv_path, png_path)
            if val_ds is not None and all(val_mse < v for v in earlier if v == v):
                save_checkpoint(
                    cfg.best_path,
                    model,
                    scenes.cup,
                    scenes.depth_model,
                    dataset=record,
                    training=TrainingState(epoch + 1, step, None),
                )
            save_checkpoint(
                out,
                model,
                scenes.cup,
                scenes.depth_model,
                dataset=record,
                training=TrainingState(epoch + 1, step, _cpu(opt.state_dict())),
            )
            barrier(ctx)
    if ctx.main and cfg.epochs <= start and not png_path.exists() and csv_path.is_file():
        plot_curve(csv_path, png_path)
    return TrainSummary(
        checkpoint=str(out),
        best_checkpoint=str(cfg.best_path) if val_ids and cfg.best_path.is_file() else None,
        metrics_csv=str(csv_path),
        loss_png=str(png_path),
        epoch=max(start, cfg.epochs),
        epochs_run=max(cfg.epochs - start, 0),
        resumed_from=resumed_from,
        steps=step,
        train_scenes=len(train_ids),
        val_scenes=tuple(val_ids),
        last=last,
        device=cfg.device,
    )


__all__ = [
    "DEVICES",
    "LOSS_POINTS",
    "METRIC_FIELDS",
    "EpochMetrics",
    "TrainConfig",
    "TrainSummary",
    "bn_momentum_at",
    "lr_at",
    "plot_curve",
    "train",
]
