"""``sim``: the renderer's ground-truth masks, for ablations only.

The upper bound the other backends are measured against; never a default. The prompt is
matched against the scene's catalogue (each object's name, colour word and category) with
the same interpretation as the other backends (:func:`policy.segmentation.prompt.
match_catalogue`), so "crimson cube" finds a red box here too.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from policy.segmentation.base import Instance, SegmentationError, SegmenterConfig, check_frame


class SimSegmenter:
    """Masks from ``truth()`` (the current frame's int32 object-id image, 0 background);
    ``catalogue``: object id -> {name, color, category}."""

    name = "sim"

    def __init__(
        self,
        cfg: SegmenterConfig = SegmenterConfig(name="sim"),
        truth: Callable[[], np.ndarray | None] | None = None,
        catalogue: dict[int, dict] | None = None,
    ):
        if truth is None or catalogue is None:
            raise SegmentationError(
                "the sim segmenter reads the renderer's masks: it works on the twin and on "
                "scene directories only; on a real camera use --segmenter geometric"
            )
        self.cfg = cfg
        self.truth = truth
        self.catalogue = catalogue

    def matches(self, prompt: str) -> set[int]:
        """Object ids of the catalogue the prompt names (may be empty)."""
        from policy.segmentation.prompt import match_catalogue, parse_prompt

        return match_catalogue(parse_prompt(prompt), self.catalogue)

    def segment(self, rgb, depth, K, prompt: str) -> list[Instance]:
        check_frame(rgb, depth, K)
        want = self.matches(prompt)
        seg = self.truth()
        if seg is None:
            raise SegmentationError("the sim segmenter got a frame without renderer masks")
        seg = np.where(np.asarray(depth) > 0, seg, 0)  # what the camera saw (arm, crop cut)
        ids, counts = np.unique(seg[seg > 0], return_counts=True)
        out = []
        for oid, n in zip(ids.tolist(), counts.tolist(), strict=True):
            if oid not in want or n < self.cfg.min_pixels:
                continue
            o = self.catalogue[oid]
            out.append(Instance.from_mask(seg == oid, 1.0, str(o.get("name", oid)), object_id=oid))
        out.sort(key=lambda inst: -int(inst.mask.sum()))
        return out
