"""The segmentation interface: a text prompt and an RGB-D frame in, instance masks out.

Every backend (``geometric``, ``groundingdino-sam``, ``sim``) implements
:class:`Segmenter`; callers pick one by name through :func:`get_segmenter` with one
:class:`SegmenterConfig`. Depth is metres as float32 (0 = no return); a frame whose depth
is in millimetres, NaN, or of another size than the image is refused by
:func:`check_frame` before any backend runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from sim.errors import ConfigError, SimError


class SegmentationError(SimError, ValueError):
    """A frame, prompt or model a segmenter cannot work with; the message says what to do."""


@dataclass(frozen=True)
class Instance:
    """One segmented object in the image."""

    mask: np.ndarray  #: bool (H, W)
    box: tuple[float, float, float, float]  #: pixels, (x0, y0, x1, y1), x1/y1 exclusive
    score: float  #: the backend's confidence that this instance is what the prompt names
    label: str  #: what the backend calls it ("red box", a detector phrase, ...)
    attributes: dict = field(default_factory=dict)  #: what the backend measured (colour, shape...)

    @staticmethod
    def from_mask(mask: np.ndarray, score: float, label: str, **attributes) -> Instance:
        ys, xs = np.nonzero(mask)
        if len(xs) == 0:
            raise ValueError("an instance needs at least one pixel")
        box = (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))
        return Instance(np.asarray(mask, bool), box, float(score), label, dict(attributes))


@dataclass(frozen=True)
class SegmenterConfig:
    """Which backend and its settings; logged whole with a run."""

    name: str = "geometric"  #: geometric | groundingdino-sam | sim
    #: groundingdino-sam: a local directory holding ``grounding-dino/`` and ``sam/`` (each a
    #: Hugging Face ``save_pretrained`` folder), or "DINO_DIR_OR_ID,SAM_DIR_OR_ID"
    weights: str | None = None
    box_threshold: float = 0.27  #: the paper's code: Grounding DINO box threshold
    text_threshold: float = 0.3  #: the paper's code: Grounding DINO text threshold
    device: str = "auto"  #: auto (CUDA when present) | cpu | cuda
    min_pixels: int = 150  #: an instance smaller than this is dropped (all backends)

    def __post_init__(self):
        if self.name not in SEGMENTERS:
            raise ConfigError(f"--segmenter {self.name!r}: choose one of {', '.join(SEGMENTERS)}")
        for k in ("box_threshold", "text_threshold"):
            v = getattr(self, k)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"{k} must be in [0, 1], got {v}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ConfigError(f"device must be auto, cpu or cuda, got {self.device!r}")
        if self.min_pixels < 1:
            raise ConfigError(f"min_pixels must be 1 or more, got {self.min_pixels}")


class Segmenter(Protocol):
    """Text prompt -> instances, from one RGB-D frame."""

    name: str

    def segment(
        self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, prompt: str
    ) -> list[Instance]:
        """The instances ``prompt`` names, best first. ``depth`` is float metres, 0 where
        there is no return (callers zero what must be ignored, e.g. the robot's own arm)."""
        ...


def check_frame(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray) -> None:
    """Refuse a frame no backend can use, saying what is wrong (before any model runs)."""
    rgb, depth, K = np.asarray(rgb), np.asarray(depth), np.asarray(K)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise SegmentationError(f"rgb must be (H, W, 3), got shape {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise SegmentationError(f"rgb must be uint8, got {rgb.dtype}")
    if depth.shape != rgb.shape[:2]:
        raise SegmentationError(
            f"depth is {depth.shape[1]}x{depth.shape[0]} but rgb is "
            f"{rgb.shape[1]}x{rgb.shape[0]}: register the depth to the colour image first"
        )
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise SegmentationError(f"K must be a 3x3 camera matrix with fx, fy > 0, got {K.tolist()}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise SegmentationError(
            f"depth must be float metres, got {depth.dtype}; a 16-bit driver image is "
            "millimetres: divide by 1000 (policy.segmentation.depth_metres does)"
        )
    if np.isnan(depth).any() or np.isinf(depth).any():
        raise SegmentationError(
            f"depth has {int((~np.isfinite(depth)).sum())} NaN / inf pixels: mark pixels "
            "without a return with 0"
        )
    if (depth < 0).any():
        raise SegmentationError("depth has negative values; pixels without a return are 0")
    valid = depth[depth > 0]
    if len(valid) and np.median(valid) > 20.0:
        raise SegmentationError(
            f"depth looks like millimetres (median {np.median(valid):.0f}); give metres"
        )


def depth_metres(depth: np.ndarray) -> np.ndarray:
    """Float32 metres from a driver image (uint16 millimetres) or float metres."""
    d = np.asarray(depth)
    if d.dtype == np.uint16:
        return d.astype(np.float32) / 1000.0
    return d.astype(np.float32)


def label_image(instances: list[Instance], shape: tuple[int, int]) -> np.ndarray:
    """int32 (H, W): 0 background, i + 1 for instances[i]; where masks overlap, the
    earlier (better) instance keeps the pixel."""
    out = np.zeros(shape, np.int32)
    for i in reversed(range(len(instances))):
        out[instances[i].mask] = i + 1
    return out


def _geometric(cfg: SegmenterConfig, **kw) -> Segmenter:
    from policy.segmentation.geometric import GeometricSegmenter

    return GeometricSegmenter(cfg, **kw)


def _grounded_sam(cfg: SegmenterConfig, **kw) -> Segmenter:
    from policy.segmentation.grounded_sam import GroundedSamSegmenter

    return GroundedSamSegmenter(cfg)


def _sim(cfg: SegmenterConfig, **kw) -> Segmenter:
    from policy.segmentation.truth import SimSegmenter

    return SimSegmenter(cfg, **kw)


#: backend name -> factory(cfg, **backend-specific arguments)
SEGMENTERS: dict[str, Callable[..., Segmenter]] = {
    "geometric": _geometric,
    "groundingdino-sam": _grounded_sam,
    "sim": _sim,
}


def get_segmenter(cfg: SegmenterConfig, **kw) -> Segmenter:
    """The backend ``cfg.name`` (``sim`` takes ``truth=`` and ``catalogue=``, see
    :class:`policy.segmentation.truth.SimSegmenter`)."""
    return SEGMENTERS[cfg.name](cfg, **kw)


def default_segmenter_name(weights: str | Path | None) -> str:
    """``groundingdino-sam`` where weights are configured, else ``geometric``."""
    return "groundingdino-sam" if weights else "geometric"
