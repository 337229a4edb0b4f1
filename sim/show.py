"""Pictures a person looks at: RGB, segmentation colours, the fused cloud from above."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from sim.scene_dir import read_scene


def palette(n: int) -> np.ndarray:
    """(n+1,3) uint8 colours; index 0 (background) is dark grey."""
    rng = np.random.default_rng(12345)
    cols = rng.integers(40, 256, size=(max(n, 1) + 1, 3)).astype(np.uint8)
    cols[0] = (40, 40, 40)
    return cols


def seg_image(seg: np.ndarray, n: int) -> np.ndarray:
    return palette(max(n, int(seg.max())))[seg]


def top_down(
    points: np.ndarray, colours: np.ndarray, half: float = 0.35, px: int = 350, zoom: int = 2
) -> np.ndarray:
    """Orthographic view from above: per pixel, the colour of the highest point (pixels of
    about the cloud's voxel size, then enlarged ``zoom`` times so the picture has no gaps)."""
    img = np.full((px, px, 3), 255, np.uint8)
    u = ((points[:, 0] + half) / (2 * half) * (px - 1)).round().astype(int)
    v = ((half - points[:, 1]) / (2 * half) * (px - 1)).round().astype(int)
    ok = (u >= 0) & (u < px) & (v >= 0) & (v < px)
    u, v, z, c = u[ok], v[ok], points[ok, 2], colours[ok]
    order = np.argsort(z)  # later writes win: highest point last
    img[v[order], u[order]] = c[order]
    return np.repeat(np.repeat(img, zoom, axis=0), zoom, axis=1)


def show_scene(scene_dir: str | Path, out_dir: str | Path, max_views: int = 4) -> list[Path]:
    """Write PNGs for a scene directory; returns their paths."""
    rec = read_scene(scene_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n = len(rec.objects)
    written = []
    for i in range(min(max_views, len(rec.view_paths()))):
        v = rec.view(i)
        for kind, img in (("rgb", v.rgb), ("seg", seg_image(v.seg, n))):
            p = out / f"view{i:03d}_{kind}.png"
            Image.fromarray(img).save(p)
            written.append(p)
    cloud = rec.cloud()
    p = out / "cloud_top_objects.png"
    Image.fromarray(top_down(cloud.points, palette(n)[cloud.seg])).save(p)
    written.append(p)
    p = out / "cloud_top_rgb.png"
    Image.fromarray(top_down(cloud.points, cloud.rgb)).save(p)
    written.append(p)
    return written
