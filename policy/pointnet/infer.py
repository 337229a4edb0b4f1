"""Scoring an observed cloud with a trained PointNet++: the crops the network was trained
on, batched, covering every point asked for.

The network is trained on crops of the K points nearest a centre (``policy train
--points``, the paper: 10 000). Inference runs on the same kind of crop, so a point is
scored with the context it was trained with, whatever the size of the cloud: the first
centre is the first point to score, each next one the point still uncovered that lies
farthest from every centre so far (farthest point sampling); a crop covers the points
within ``interior`` of its radius (the distance of its K-th point), and every point takes
its score from the crop in which it lies most inward (smallest distance to the centre
over crop radius). The crops are those of the whole cloud, whichever points are asked
for, so that a point's score does not depend on the others scored with it; only the crops
read from are run, ``batch`` at a time. A cloud of at most K points is one crop.
Deterministic: the same cloud and checkpoint give the same scores.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from sim.errors import ConfigError

#: the shipped checkpoint (issue 16): the ``small`` config, trained with ``policy train``
#: on a ``sim dataset`` of carmine depth; its model card is MODEL_CARD.md beside it
SHIPPED_CHECKPOINT = Path(__file__).with_name("checkpoints") / "sim_suction_small.pt"
DEVICES = ("auto", "cpu", "cuda")


@dataclass(frozen=True)
class InferenceConfig:
    """How a cloud is cut into crops and run."""

    points: int | None = None  #: points per crop (None: the checkpoint's training crops)
    interior: float = 0.85  #: a crop covers the points within this share of its radius
    batch: int = 4  #: crops per forward pass
    device: str = "auto"  #: ``auto`` (CUDA when there is one), ``cpu`` or ``cuda``

    def __post_init__(self):
        if self.points is not None and (
            isinstance(self.points, bool) or not isinstance(self.points, int) or self.points < 1
        ):
            raise ConfigError(f"crop points {self.points!r}: an integer >= 1 (or None)")
        if not 0.0 < self.interior <= 1.0:
            raise ConfigError(f"interior {self.interior}: must be in (0, 1]")
        if isinstance(self.batch, bool) or not isinstance(self.batch, int) or self.batch < 1:
            raise ConfigError(f"batch {self.batch!r}: an integer >= 1")
        if self.device not in DEVICES:
            raise ConfigError(f"device {self.device!r}: use one of {', '.join(DEVICES)}")


@dataclass(frozen=True)
class CropCover:
    """Crops that cover the target points: ``crops[c]`` indexes the cloud (K each, or the
    whole cloud), target ``t`` is read from crop ``crop_of[t]`` at position ``slot[t]``."""

    crops: list[np.ndarray]
    crop_of: np.ndarray  #: int64 (T,)
    slot: np.ndarray  #: int64 (T,)


def crop_cover(points: np.ndarray, targets: np.ndarray, k: int, interior: float) -> CropCover:
    """Greedy K-nearest crops of ``points`` (N, 3) covering the cloud indices ``targets``
    (see the module docstring)."""
    points = np.asarray(points, np.float64)
    targets = np.asarray(targets, np.int64)
    n, t = len(points), len(targets)
    if n <= k:
        return CropCover([np.arange(n)], np.zeros(t, np.int64), targets.copy())
    tree, ttree = cKDTree(points), cKDTree(points[targets])
    crops: list[np.ndarray] = []
    crop_of = np.full(t, -1, np.int64)
    slot = np.zeros(t, np.int64)
    best = np.full(t, np.inf)  # distance / radius of the crop each target is read from
    covered = np.zeros(t, bool)
    gap = np.full(t, np.inf)  # distance of each target to the nearest crop centre so far
    nxt = 0
    while not covered.all():
        centre = points[targets[nxt]]
        dist, idx = tree.query(centre, k=k)
        radius = max(float(dist[-1]), 1e-9)
        # only targets strictly inside the K-th distance are surely in the crop
        inside = np.asarray(ttree.query_ball_point(centre, radius * (1 - 1e-9)), np.int64)
        inside = np.union1d(inside, np.array([nxt], np.int64))
        order = np.argsort(idx)
        pos = order[np.searchsorted(idx, targets[inside], sorter=order)]
        found = idx[pos] == targets[inside]  # a tie at the K-th distance may drop one
        inside, pos = inside[found], pos[found]
        ratio = dist[pos] / radius
        better = ratio < best[inside]
        c = len(crops)
        crops.append(np.asarray(idx, np.int64))
        crop_of[inside[better]] = c
        slot[inside[better]] = pos[better]
        best[inside[better]] = ratio[better]
        covered[inside[ratio <= interior]] = True
        covered[nxt] = True
        # the next centre: the uncovered target farthest from every centre so far
        gap = np.minimum(gap, np.linalg.norm(points[targets] - centre, axis=1))
        nxt = int(np.argmax(np.where(covered, -1.0, gap)))
    return CropCover(crops, crop_of, slot)


def _device(name: str):
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device cuda: no CUDA device here (torch.cuda.is_available() is False)")
    return torch.device(name)


class PointNetScorer:
    """A loaded checkpoint ready to score clouds (:meth:`score_points`)."""

    def __init__(self, checkpoint: str | Path, cup=None, cfg: InferenceConfig = InferenceConfig()):
        from policy.pointnet.checkpoint import load_checkpoint

        self.path = Path(checkpoint)
        self.checkpoint = load_checkpoint(self.path, expect_cup=cup)
        self.cfg = cfg
        trained = self.checkpoint.dataset.get("points_per_crop")
        self.points = int(cfg.points or trained or 10_000)
        self.device = _device(cfg.device)
        self.model = self.checkpoint.model.to(self.device).eval()

    def score_points(
        self, points: np.ndarray, normals: np.ndarray, targets: np.ndarray | None = None
    ) -> np.ndarray:
        """float32 scores in [0, 1] of the cloud points ``targets`` (default: all)."""
        import torch

        points = np.asarray(points, np.float32)
        normals = np.asarray(normals, np.float32)
        if targets is None:
            targets = np.arange(len(points))
        targets = np.asarray(targets, np.int64)
        out = np.zeros(len(targets), np.float32)
        if len(targets) == 0 or len(points) == 0:
            return out
        # the crops cover the whole cloud whatever is asked, so a point's score does not
        # depend on which others are scored with it; only crops read from are run
        cover = crop_cover(points, np.arange(len(points)), self.points, self.cfg.interior)
        crop_of, slot = cover.crop_of[targets], cover.slot[targets]
        used = np.unique(crop_of)
        b = self.cfg.batch
        with torch.inference_mode():
            for i in range(0, len(used), b):
                chunk = used[i : i + b]
                xyz = np.stack([points[cover.crops[c]] for c in chunk])
                nrm = np.stack([normals[cover.crops[c]] for c in chunk])
                s = self.model(
                    torch.from_numpy(xyz).to(self.device), torch.from_numpy(nrm).to(self.device)
                )
                s = s.float().cpu().numpy()
                for c, scores in zip(chunk, s, strict=True):
                    sel = crop_of == c
                    out[sel] = scores[slot[sel]]
        return out
