"""Text-prompt instance segmentation: one interface, several backends (see ``base``)."""

from policy.segmentation.base import (
    SEGMENTERS,
    Instance,
    SegmentationError,
    Segmenter,
    SegmenterConfig,
    check_frame,
    default_segmenter_name,
    depth_metres,
    get_segmenter,
    label_image,
)

__all__ = [
    "SEGMENTERS",
    "Instance",
    "SegmentationError",
    "Segmenter",
    "SegmenterConfig",
    "check_frame",
    "default_segmenter_name",
    "depth_metres",
    "get_segmenter",
    "label_image",
]
