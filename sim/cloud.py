"""Point clouds from views: back-projection, single-view and fused multi-view clouds."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.camera import View
from sim.errors import UnitsError

#: A tabletop cloud spanning more than this (m) is taken for centimetres or millimetres.
MAX_SCENE_SPAN_M = 20.0


@dataclass
class Cloud:
    """A point cloud in the world frame (metres). ``seg`` 0 = ground / background."""

    points: np.ndarray  #: float32 (N,3)
    normals: np.ndarray  #: float32 (N,3), unit
    seg: np.ndarray  #: int32 (N,)
    rgb: np.ndarray  #: uint8 (N,3)
    view: np.ndarray  #: int16 (N,), index of the view that saw the point

    def __len__(self) -> int:
        return len(self.points)

    def select(self, mask: np.ndarray) -> Cloud:
        return Cloud(
            self.points[mask], self.normals[mask], self.seg[mask], self.rgb[mask], self.view[mask]
        )

    def to_npz_dict(self) -> dict[str, np.ndarray]:
        return dict(
            points=self.points, normals=self.normals, seg=self.seg, rgb=self.rgb, view=self.view
        )

    @classmethod
    def from_npz(cls, z) -> Cloud:
        n = len(z["points"])
        view = z["view"] if "view" in z else np.zeros(n, np.int16)
        return cls(z["points"], z["normals"], z["seg"], z["rgb"], view)


def check_metres(points: np.ndarray, what: str = "cloud") -> None:
    """Refuse clouds whose extent suggests centimetres or millimetres."""
    finite = points[np.all(np.isfinite(points), axis=1)]
    if len(finite) == 0:
        return
    span = float(np.max(finite.max(axis=0) - finite.min(axis=0)))
    if span > MAX_SCENE_SPAN_M:
        raise UnitsError(
            f"{what} spans {span:.1f} m: clouds must be in metres; did you pass centimetres "
            "or millimetres? Divide by 100 or 1000."
        )


def backproject(
    depth: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(H,W) depth (m) -> (H*W,3) world points and a validity mask (depth > 0)."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    z = depth.astype(np.float64).reshape(-1)
    x = (u.reshape(-1) - K[0, 2]) * z / K[0, 0]
    y = (v.reshape(-1) - K[1, 2]) * z / K[1, 1]
    pc = np.stack([x, y, z], axis=1)
    pw = pc @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]
    return pw.astype(np.float32), z > 0


def view_cloud(view: View, index: int = 0, crop: np.ndarray | None = None) -> Cloud:
    """The cloud seen by one view, optionally cropped to an axis-aligned box (2,3) in m."""
    pts, valid = backproject(view.depth, view.K, view.cam_to_world)
    if crop is not None:
        valid &= np.all((pts >= crop[0]) & (pts <= crop[1]), axis=1)
    return Cloud(
        pts[valid],
        view.normals.reshape(-1, 3)[valid],
        view.seg.reshape(-1)[valid],
        view.rgb.reshape(-1, 3)[valid],
        np.full(int(valid.sum()), index, np.int16),
    )


def voxel_downsample(cloud: Cloud, voxel: float) -> Cloud:
    """Keep one real point per voxel (the first seen), so positions stay on the surface and
    ids, normals and colours stay those of a single observation (no blending across the
    boundary of two objects)."""
    if voxel <= 0 or len(cloud) == 0:
        return cloud
    keys = np.floor(cloud.points / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    _, first = np.unique(flat, return_index=True)
    return cloud.select(np.sort(first))


def fuse(views: list[View], voxel: float = 0.002, crop: np.ndarray | None = None) -> Cloud:
    """Multi-view fused cloud, voxel-downsampled to ``voxel`` m."""
    parts = [voxel_downsample(view_cloud(v, i, crop), voxel) for i, v in enumerate(views)]
    merged = Cloud(
        *(
            np.concatenate([getattr(p, f) for p in parts])
            for f in ("points", "normals", "seg", "rgb", "view")
        )
    )
    return voxel_downsample(merged, voxel)


def boxes_2d(seg: np.ndarray) -> np.ndarray:
    """(K,5) int32 rows (object id, x0, y0, x1, y1), inclusive pixel bounds, one per visible object."""
    rows = []
    for oid in np.unique(seg):
        if oid == 0:
            continue
        ys, xs = np.nonzero(seg == oid)
        rows.append((oid, xs.min(), ys.min(), xs.max(), ys.max()))
    return np.array(rows, np.int32).reshape(-1, 5)
