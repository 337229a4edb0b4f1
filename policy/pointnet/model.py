"""The PointNet++ segmentation network that scores each point of a cloud for suction.

Architecture (Qi et al. 2017, single-scale grouping, as Sim-Suction-Pointnet modifies it):
set abstraction levels (farthest point sampling, ball query, a shared MLP over each group,
max-pool), feature propagation levels (3-NN inverse squared-distance interpolation, skip
concatenation, a unit MLP), then a per-point head (MLP, dropout, one output, sigmoid).
Every MLP layer is Linear -> BatchNorm -> ReLU, applied to channel-last tensors (the same
as PointNet++'s 1x1 convolutions).

Inputs: ``xyz`` (B, N, 3) in metres and ``normals`` (B, N, 3). :func:`normalize_inputs`,
the one normalisation used by training and inference alike (``forward`` calls it), centres
each cloud on its centroid and keeps metres: no scaling, because the ball radii are
physical (the first is about the cup radius) and the labels are a ball query of the cup
radius. Inside each set abstraction the grouped coordinates relative to their centre are
divided by the level's radius (as PointNeXt does), so they lie in [-1, 1] beside unit
normals; plain PointNet++ skips that but trains on clouds scaled to a unit sphere.

Channels: the first level groups (relative xyz, normals); the last feature propagation
level concatenates (centred xyz, normals) as its skip features. A level's ``npoint`` is
clipped to the number of points it receives (``min(npoint, N)``), so any config runs on
any cloud of at least one point.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.distributed as dist
from torch import nn
from torch.nn import functional as F

from policy.pointnet.ops import (
    ball_query,
    farthest_point_sample,
    gather_points,
    interpolate_features,
)
from sim.cloud import MAX_SCENE_SPAN_M
from sim.dataclass_io import from_dict
from sim.errors import ConfigError, UnitsError


class PointNetInputError(ConfigError):
    """Clouds the network cannot take (wrong shapes, non-finite values)."""


class PointNetUnitsError(PointNetInputError, UnitsError):
    """A cloud whose extent says it is not in metres."""


@dataclass(frozen=True)
class SetAbstractionConfig:
    """One set abstraction level SA(npoint, radius, mlp)."""

    npoint: int  #: centres kept by farthest point sampling (clipped to the points given)
    radius: float  #: ball radius (m) of each centre's group
    nsample: int  #: points per group (PointNet++: the first nsample in the ball)
    mlp: tuple[int, ...]  #: widths of the shared MLP applied to every grouped point

    def __post_init__(self):
        object.__setattr__(self, "mlp", tuple(self.mlp))  # a list given: still hashable


@dataclass(frozen=True)
class PointNetConfig:
    """A PointNet++ segmentation network: SA levels, FP levels (one per SA, applied from
    the coarsest level back to the input points) and the per-point head."""

    name: str
    sa: tuple[SetAbstractionConfig, ...]
    fp: tuple[tuple[int, ...], ...]  #: widths of each FP unit MLP, coarsest level first
    head: tuple[int, ...] = (128,)  #: hidden widths of the per-point head before its output
    dropout: float = 0.5  #: dropout after the head's hidden layers (PointNet++: 0.5)

    def __post_init__(self):
        # lists given (from a YAML or JSON record) become tuples: hashable, comparable
        where = f"PointNet config {self.name!r}"
        try:
            object.__setattr__(self, "sa", tuple(self.sa))
            object.__setattr__(self, "fp", tuple(tuple(f) for f in self.fp))
            object.__setattr__(self, "head", tuple(self.head))
        except TypeError:
            raise ConfigError(
                f"{where}: sa, fp (one width list per level) and head must be sequences"
            ) from None
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError("PointNet config: name must be a non-empty string")
        if not self.sa:
            raise ConfigError(f"{where}: needs at least one set abstraction level")
        if len(self.fp) != len(self.sa):
            raise ConfigError(
                f"{where}: {len(self.sa)} set abstraction levels need as many feature "
                f"propagation levels, got {len(self.fp)}"
            )
        for i, sa in enumerate(self.sa):
            if not isinstance(sa, SetAbstractionConfig):
                raise ConfigError(f"{where}: sa[{i}] must be a SetAbstractionConfig")
            if not (_posint(sa.npoint) and _posint(sa.nsample)):
                raise ConfigError(f"{where}: sa[{i}] npoint and nsample must be positive integers")
            if not 0 < sa.radius <= 1.0:
                raise ConfigError(
                    f"{where}: sa[{i}] radius must be in (0, 1] m, got {sa.radius} "
                    "(radii are in metres: 0.02 = 2 cm)"
                )
        for what, widths in [*(("sa", s.mlp) for s in self.sa), *(("fp", f) for f in self.fp)]:
            if not widths or not all(_posint(w) for w in widths):
                raise ConfigError(f"{where}: every {what} MLP needs >= 1 positive integer width")
        if not all(_posint(w) for w in self.head):
            raise ConfigError(f"{where}: head widths must be positive integers")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"{where}: dropout must be in [0, 1), got {self.dropout}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> PointNetConfig:
        return from_dict(cls, data, "PointNet config")


def _posint(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v > 0


#: The paper's network (Sim-Suction-Pointnet). nsample 64 / 32 / 32: the first level's 2 cm
#: ball holds ~100-150 points of a 3 mm cloud, of which 64 describe it; the coarser levels
#: group FPS centres, 32 each as in PointNet++'s SSG segmentation nets. Head: 128, as
#: PointNet++'s segmentation head.
PAPER = PointNetConfig(
    name="paper",
    sa=(
        SetAbstractionConfig(5120, 0.02, 64, (128, 128, 256)),
        SetAbstractionConfig(1024, 0.08, 32, (256, 256, 512)),
        SetAbstractionConfig(256, 0.2, 32, (512, 512, 1024)),
    ),
    fp=((1024, 1024), (512, 512), (256, 256, 256)),
    head=(128,),
)

#: The paper's structure (same radii, so the same physical receptive fields), sized for
#: two CPU cores: 10x fewer first-level centres (512: ~13 mm apart on a 20k-point crop,
#: still overlapping 2 cm balls), 4x fewer at the coarser levels (256 / 64, the paper's
#: 4x step between them), 4x narrower MLPs, nsample 32 everywhere. 20k-point inference:
#: 0.16 s with 1 thread, 0.58 s with 2 threads on the busy development machine (load 5;
#: benchmarks/bench_pointnet.py); 0.33 M parameters against the paper's 5.2 M.
SMALL = PointNetConfig(
    name="small",
    sa=(
        SetAbstractionConfig(512, 0.02, 32, (32, 32, 64)),
        SetAbstractionConfig(256, 0.08, 32, (64, 64, 128)),
        SetAbstractionConfig(64, 0.2, 32, (128, 128, 256)),
    ),
    fp=((256, 256), (128, 128), (64, 64)),
    head=(64,),
)

CONFIGS: dict[str, PointNetConfig] = {c.name: c for c in (PAPER, SMALL)}


def get_config(name: str) -> PointNetConfig:
    """The named config (``paper`` or ``small``)."""
    try:
        return CONFIGS[name]
    except KeyError:
        raise ConfigError(
            f"PointNet config {name!r}: unknown; use one of {', '.join(CONFIGS)}"
        ) from None


# ---------------------------------------------------------------- inputs


def normalize_inputs(xyz: torch.Tensor, normals: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The network's input normalisation, for training and inference alike.

    ``xyz`` (B, N, 3) in m is centred on each cloud's centroid (metres kept, no scaling);
    ``normals`` (B, N, 3) are made unit length (zero normals stay zero). Raises
    :class:`PointNetInputError` for bad shapes or non-finite values and
    :class:`PointNetUnitsError` for a cloud spanning more than any scene in metres.
    """
    if xyz.dim() != 3 or xyz.shape[-1] != 3 or xyz.shape[1] < 1:
        raise PointNetInputError(f"xyz must be (B, N, 3) with N >= 1, got {tuple(xyz.shape)}")
    if normals.shape != xyz.shape:
        raise PointNetInputError(
            f"normals must have the shape of xyz {tuple(xyz.shape)}, got {tuple(normals.shape)}"
        )
    # a NaN or inf makes the span non-finite; a sum is non-finite iff a normal is
    span = float((xyz.amax(1) - xyz.amin(1)).max())
    if not (math.isfinite(span) and math.isfinite(float(normals.sum()))):
        raise PointNetInputError("xyz and normals must be finite; drop invalid points first")
    if span > MAX_SCENE_SPAN_M:
        raise PointNetUnitsError(
            f"cloud spans {span:.1f} m: clouds must be in metres; did you pass centimetres "
            "or millimetres? Divide by 100 or 1000."
        )
    centred = xyz - xyz.mean(1, keepdim=True)
    unit = normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return centred, unit


# ---------------------------------------------------------------- layers


#: BatchNorm running-statistics momentum at construction: PointNet++ starts its BN decay
#: at 0.5 (momentum 0.5) and a trainer lowers it as training settles (:func:`set_bn_momentum`)
BN_MOMENTUM = 0.5


def set_bn_momentum(model: nn.Module, momentum: float) -> None:
    """Set every BatchNorm's running-statistics momentum in ``model`` (PointNet++ decays it
    from 0.5 towards 0.01 during training)."""
    if not 0.0 < momentum <= 1.0:
        raise ConfigError(f"BatchNorm momentum must be in (0, 1], got {momentum}")
    for mod in model.modules():
        if isinstance(mod, nn.modules.batchnorm._BatchNorm):
            mod.momentum = momentum


class _AllReduceSum(torch.autograd.Function):
    """Sum over the processes; its gradient is the sum of theirs (what each process's
    loss owes to every process's contribution)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        y = x.clone(memory_format=torch.contiguous_format)
        dist.all_reduce(y)
        return y

    @staticmethod
    def backward(ctx, g: torch.Tensor) -> torch.Tensor:
        g = g.clone(memory_format=torch.contiguous_format)
        dist.all_reduce(g)
        return g


class GlobalBatchNorm1d(nn.BatchNorm1d):
    """BatchNorm1d whose training statistics span every process of a distributed run, so
    that N processes on shards of a batch normalise as one process on the whole batch.
    Written here because torch's SyncBatchNorm runs only on GPUs and training must also
    scale over CPU processes (gloo); the mean and the variance are each one autograd-aware
    all-reduce of sums. In one process, or in eval mode, it is exactly BatchNorm1d (same
    parameters and state dict)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and dist.is_available() and dist.is_initialized()):
            return super().forward(x)
        if dist.get_world_size() == 1:
            return super().forward(x)
        all_reduce = _AllReduceSum.apply
        c = x.shape[1]
        n_local = torch.full((1,), float(x.shape[0]), dtype=x.dtype, device=x.device)
        packed = all_reduce(torch.cat([x.sum(0), n_local]))
        n = packed[c]
        mean = packed[:c] / n
        var = all_reduce(((x - mean) ** 2).sum(0)) / n  # two passes: no cancellation
        with torch.no_grad():
            self.num_batches_tracked += 1
            m = (
                self.momentum
                if self.momentum is not None
                else 1.0 / float(self.num_batches_tracked)
            )
            unbiased = var * (n / torch.clamp(n - 1, min=1.0))
            self.running_mean.mul_(1 - m).add_(m * mean)
            self.running_var.mul_(1 - m).add_(m * unbiased)
        return (x - mean) * torch.rsqrt(var + self.eps) * self.weight + self.bias


def _mlp(widths: tuple[int, ...], c_in: int) -> nn.ModuleList:
    layers = []
    for w in widths:
        bn = GlobalBatchNorm1d(w, momentum=BN_MOMENTUM)
        layers.append(nn.ModuleDict(dict(linear=nn.Linear(c_in, w, bias=False), bn=bn)))
        c_in = w
    return nn.ModuleList(layers)


def _run_mlp(layers: nn.ModuleList, x: torch.Tensor, dropout: nn.Module | None = None):
    """Apply Linear -> BatchNorm -> ReLU (-> dropout) layers to the last dim of ``x``.

    In eval mode each BatchNorm is folded into its Linear (the same arithmetic up to
    rounding, one pass over the activations instead of two)."""
    shape = x.shape[:-1]
    h = x.reshape(-1, x.shape[-1])
    for layer in layers:
        lin, bn = layer["linear"], layer["bn"]
        if bn.training or bn.running_var is None:
            h = torch.relu(bn(lin(h)))
        else:
            scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
            h = F.linear(h, lin.weight * scale[:, None], bn.bias - bn.running_mean * scale)
            h = h.relu_()
        if dropout is not None:
            h = dropout(h)
    return h.reshape(*shape, h.shape[-1])


class SetAbstraction(nn.Module):
    """FPS centres, ball-query groups, shared MLP over (relative xyz / radius, features),
    max-pool over each group."""

    def __init__(self, cfg: SetAbstractionConfig, in_features: int):
        super().__init__()
        self.cfg = cfg
        self.mlp = _mlp(cfg.mlp, 3 + in_features)
        self.out_features = cfg.mlp[-1]

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``xyz`` (B, N, 3), ``feats`` (B, N, C) -> centres (B, S, 3), features (B, S, C')."""
        s = min(self.cfg.npoint, xyz.shape[1])
        centres = gather_points(xyz, farthest_point_sample(xyz, s))
        group = ball_query(xyz, centres, self.cfg.radius, self.cfg.nsample)  # (B, S, K)
        rel = (gather_points(xyz, group) - centres[:, :, None, :]) / self.cfg.radius
        h = _run_mlp(self.mlp, torch.cat([rel, gather_points(feats, group)], -1))
        # max rather than amax: its backward routes each gradient to the argmax alone, which
        # is several times cheaper than amax's tie-sharing mask on CPU
        return centres, h.max(2).values


class FeaturePropagation(nn.Module):
    """3-NN interpolation of the coarse level's features onto the finer level's points,
    concatenated with the finer level's own features, then a unit MLP."""

    def __init__(self, widths: tuple[int, ...], coarse_features: int, skip_features: int):
        super().__init__()
        self.mlp = _mlp(widths, coarse_features + skip_features)
        self.out_features = widths[-1]

    def forward(
        self,
        xyz: torch.Tensor,
        coarse_xyz: torch.Tensor,
        skip: torch.Tensor,
        coarse: torch.Tensor,
    ) -> torch.Tensor:
        """Features (B, N, C') at ``xyz`` (B, N, 3) from ``coarse`` (B, S, C) at
        ``coarse_xyz`` (B, S, 3) and ``skip`` (B, N, C_skip) at ``xyz``."""
        interp = interpolate_features(xyz, coarse_xyz, coarse, k=3)
        return _run_mlp(self.mlp, torch.cat([interp, skip], -1))


class PointNetSeg(nn.Module):
    """PointNet++ scoring each point: ``forward(xyz, normals)`` -> (B, N) scores in [0, 1]."""

    def __init__(self, config: PointNetConfig):
        super().__init__()
        self.config = config
        self.sa = nn.ModuleList()
        widths = [3]  # features at each level; the input level has its normals
        for cfg in config.sa:
            self.sa.append(SetAbstraction(cfg, widths[-1]))
            widths.append(cfg.mlp[-1])
        # the input level's skip features are (centred xyz, normals)
        skips = [6, *widths[1:-1]]
        self.fp = nn.ModuleList()
        coarse = widths[-1]
        for fp_widths, skip in zip(config.fp, reversed(skips), strict=True):
            self.fp.append(FeaturePropagation(fp_widths, coarse, skip))
            coarse = fp_widths[-1]
        self.head = _mlp(config.head, coarse)
        self.dropout = nn.Dropout(config.dropout)
        self.out = nn.Linear(config.head[-1] if config.head else coarse, 1)

    def forward(self, xyz: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
        """Scores (B, N) in [0, 1] for ``xyz`` (B, N, 3) in m and ``normals`` (B, N, 3);
        normalised by :func:`normalize_inputs` first."""
        dtype = self.out.weight.dtype  # float64 clouds straight from numpy work too
        xyz, normals = normalize_inputs(xyz.to(dtype), normals.to(dtype))
        levels_xyz, levels_feats = [xyz], [normals]
        for sa in self.sa:
            c, f = sa(levels_xyz[-1], levels_feats[-1])
            levels_xyz.append(c)
            levels_feats.append(f)
        skips = [torch.cat([xyz, normals], -1), *levels_feats[1:-1]]
        h = levels_feats[-1]
        for i, fp in enumerate(self.fp):
            fine = len(self.sa) - 1 - i
            h = fp(levels_xyz[fine], levels_xyz[fine + 1], skips[fine], h)
        h = _run_mlp(self.head, h, self.dropout)
        return torch.sigmoid(self.out(h)).squeeze(-1)


def build_model(config: PointNetConfig | str, seed: int | None = 0) -> PointNetSeg:
    """A freshly initialised network for ``config`` (a :class:`PointNetConfig` or a name
    in :data:`CONFIGS`); the same ``seed`` gives the same weights (None: torch's global
    generator as it stands)."""
    cfg = get_config(config) if isinstance(config, str) else config
    if seed is None:
        return PointNetSeg(cfg)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return PointNetSeg(cfg)


def score_loss(
    scores: torch.Tensor, labels: torch.Tensor, tested: torch.Tensor | None = None
) -> torch.Tensor:
    """The paper's loss: mean squared error between predicted scores (B, N) and the point
    labels (B, N) in [0, 1]. With ``tested`` (bool (B, N)), only the points a label was
    measured for count (:func:`sim.annotate.tested_near`); the sum is still divided by
    B * N, so that a batch split over processes gives the gradient of the whole batch
    (each process's share has the same B * N) and a crop with few tested points weighs
    less."""
    if scores.shape != labels.shape:
        raise PointNetInputError(
            f"labels must have the scores' shape {tuple(scores.shape)}, got {tuple(labels.shape)}"
        )
    err = (scores - labels.to(scores.dtype)) ** 2
    if tested is None:
        return torch.mean(err)
    if tested.shape != scores.shape:
        raise PointNetInputError(
            f"the tested mask must have the scores' shape {tuple(scores.shape)}, "
            f"got {tuple(tested.shape)}"
        )
    return torch.sum(err * tested.to(err.dtype)) / err.numel()
