"""Frames in, masks out: reading RGB-D frames from files and writing what a segmenter found.

A frame is a colour PNG/JPG, a depth image (a 16-bit PNG in millimetres as depth drivers
write it, or a ``.npy`` in float metres or uint16 millimetres) and intrinsics (JSON:
``{"fx", "fy", "cx", "cy"}``, ``{"K": 3x3}`` or a ROS CameraInfo's ``{"k": [9 numbers]}``).
Outputs: one mono8 PNG per instance (255 inside), ``overlay.png`` with labels and scores,
and ``instances.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from policy.segmentation.base import Instance, SegmentationError, depth_metres
from sim.files import atomic_write_bytes, atomic_write_text


def read_rgb(path: str | Path) -> np.ndarray:
    p = Path(path)
    if not p.is_file():
        raise SegmentationError(f"--rgb {p}: no such file")
    img = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if img is None:
        raise SegmentationError(f"--rgb {p}: not an image OpenCV can read (PNG or JPG)")
    return np.ascontiguousarray(img[..., ::-1])


def read_depth(path: str | Path) -> np.ndarray:
    """Float32 metres (0 = no return) from a 16-bit mm PNG or a ``.npy``."""
    p = Path(path)
    if not p.is_file():
        raise SegmentationError(f"--depth {p}: no such file")
    if p.suffix.lower() == ".npy":
        try:
            d = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as e:
            raise SegmentationError(f"--depth {p}: unreadable .npy ({e})") from None
    else:
        d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if d is None:
            raise SegmentationError(f"--depth {p}: not an image OpenCV can read")
        if d.dtype != np.uint16 or d.ndim != 2:
            raise SegmentationError(
                f"--depth {p}: a depth PNG must be single-channel 16-bit millimetres, got "
                f"{d.dtype} with shape {d.shape}"
            )
    if d.ndim != 2:
        raise SegmentationError(f"--depth {p}: must be (H, W), got shape {d.shape}")
    if d.dtype not in (np.uint16, np.float32, np.float64):
        raise SegmentationError(
            f"--depth {p}: {d.dtype} is neither float metres nor uint16 millimetres"
        )
    return depth_metres(d)


def read_intrinsics(path: str | Path) -> np.ndarray:
    p = Path(path)
    if not p.is_file():
        raise SegmentationError(f"--intrinsics {p}: no such file")
    try:
        j = json.loads(p.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SegmentationError(f"--intrinsics {p}: not JSON ({e})") from None
    try:
        if "K" in j:
            K = np.asarray(j["K"], float).reshape(3, 3)
        elif "k" in j:
            K = np.asarray(j["k"], float).reshape(3, 3)
        else:
            K = np.array([[j["fx"], 0, j["cx"]], [0, j["fy"], j["cy"]], [0, 0, 1.0]], float)
    except (KeyError, ValueError, TypeError):
        raise SegmentationError(
            f"--intrinsics {p}: give fx, fy, cx, cy (pixels), a 3x3 'K', or CameraInfo's 'k'"
        ) from None
    return K


def overlay(rgb: np.ndarray, instances: list[Instance]) -> np.ndarray:
    """The image with each instance tinted, outlined and labelled (label and score)."""
    out = rgb.astype(np.float32).copy()
    rng = np.random.default_rng(7)
    colours = rng.integers(60, 255, (max(1, len(instances)), 3))
    for inst, c in zip(instances, colours, strict=False):
        out[inst.mask] = 0.5 * out[inst.mask] + 0.5 * c
    img = np.clip(out, 0, 255).astype(np.uint8)
    for k, (inst, c) in enumerate(zip(instances, colours, strict=False)):
        contours, _ = cv2.findContours(
            inst.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
        )
        cv2.drawContours(img, contours, -1, tuple(int(x) for x in c), 1)
        x0, y0 = int(inst.box[0]), int(inst.box[1])
        text = f"{k + 1} {inst.label} {inst.score:.2f}"
        cv2.putText(img, text, (x0, max(10, y0 - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3)
        cv2.putText(
            img, text, (x0, max(10, y0 - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1
        )
    return img


def instance_records(instances: list[Instance]) -> list[dict]:
    return [
        dict(
            index=k + 1,
            label=inst.label,
            score=round(float(inst.score), 4),
            box=[round(float(v), 1) for v in inst.box],
            pixels=int(inst.mask.sum()),
            mask=f"mask_{k + 1:03d}.png",
            attributes=inst.attributes,
        )
        for k, inst in enumerate(instances)
    ]


def write_outputs(out_dir: Path, rgb: np.ndarray, instances: list[Instance], meta: dict) -> dict:
    """Masks, overlay and ``instances.json`` (each file written atomically)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    recs = instance_records(instances)
    for inst, r in zip(instances, recs, strict=True):
        ok, png = cv2.imencode(".png", inst.mask.astype(np.uint8) * 255)
        atomic_write_bytes(out_dir / r["mask"], png.tobytes())
    ok, png = cv2.imencode(".png", overlay(rgb, instances)[..., ::-1])
    atomic_write_bytes(out_dir / "overlay.png", png.tobytes())
    doc = dict(meta, instances=recs)
    atomic_write_text(out_dir / "instances.json", json.dumps(doc, indent=1, default=float))
    return doc


def scene_catalogue(rec) -> dict[int, dict]:
    """A scene directory's objects as a segmentation catalogue: id -> {name, color, category}."""
    return {
        int(o["id"]): dict(name=o["name"], color=o["color"], category=o["category"])
        for o in rec.objects
    }


def scene_segmenter(segmenter_cfg):
    """``run(view, scene_record, prompt) -> (instances, int32 label image)`` for saved views
    of scene directories, the backend loaded once. The segmenter sees the view's RGB-D
    with nothing outside the scene's crop box (the workspace); ``sim`` reads the view's
    renderer masks and the scene's catalogue."""
    from policy.segmentation.base import get_segmenter, label_image
    from sim.cloud import backproject

    backend = None if segmenter_cfg.name == "sim" else get_segmenter(segmenter_cfg)

    def run(view, rec, prompt: str = "all objects"):
        depth = np.asarray(view.depth, np.float32)
        half = rec.meta.get("generator", {}).get("crop_half")
        if half is not None:
            pts, _ = backproject(depth, view.K, view.cam_to_world)
            lo, hi = np.array([-half, -half, -0.01]), np.array([half, half, 1.0])
            inside = np.all((pts >= lo) & (pts <= hi), axis=1).reshape(depth.shape)
            depth = np.where(inside, depth, 0.0).astype(np.float32)
        seg = backend or get_segmenter(
            segmenter_cfg, truth=lambda: view.seg, catalogue=scene_catalogue(rec)
        )
        instances = seg.segment(view.rgb, depth, view.K, prompt)
        return instances, label_image(instances, depth.shape)

    return run
