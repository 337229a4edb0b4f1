"""PointNet++ point operations in plain torch: sampling, grouping, interpolation.

Every function takes batched clouds ``(B, N, 3)`` in metres and returns indices (no
gradient flows through an index) or gathered values (gradients flow through those).
Two implementations sit behind each index function, chosen by ``backend``:

- ``"torch"``: brute force, chunked so memory stays bounded; any device (the CUDA path).
- ``"cpu"``: numpy and scipy's compiled KD-tree; CPU tensors only.
- ``"auto"`` (default): ``"cpu"`` for CPU tensors, ``"torch"`` otherwise.

Both give the same indices (up to points exactly on a ball's boundary and exact distance
ties). The CPU default is ``"cpu"`` because benchmarks/bench_pointnet.py measured it
faster for every op (20 000 points, 2 torch threads, medians; on the 2-core development
machine while its load average was 5-6 from other jobs, so only the ratios mean much):

=========================================  =======  ======  ==========================
operation                                  torch    cpu     open3d
=========================================  =======  ======  ==========================
farthest point sampling, 1024 of 20 000    14.4 s   0.09 s  16.4 s (t.geometry FPS)
ball query r = 2 cm, 32 of 1024 centres    1.03 s   0.08 s  --
3-NN of 20 000 among 1024 / 5120 points    0.98 /   0.04 /  --
                                           4.3 s    0.03 s
=========================================  =======  ======  ==========================

Open3D's ``farthest_point_down_sample`` was slower still and returns its points in index
order (the sampling order is lost), so it is not offered. The sequential FPS loop is
slow in torch on CPU from per-iteration dispatch and, on a loaded machine, its thread
pool; a numpy loop over the same arithmetic avoids both. On CUDA the torch path is the
only one (no custom kernels).
"""

from __future__ import annotations

import itertools

import numpy as np
import torch
from scipy.spatial import cKDTree

from sim.errors import ConfigError

BACKENDS = ("auto", "torch", "cpu")
#: elements of one brute-force distance block (rows x points); bounds the torch path's
#: memory to about 4 bytes x this per temporary
_BLOCK = 1 << 22


def _backend(backend: str, *tensors: torch.Tensor) -> str:
    if backend not in BACKENDS:
        raise ConfigError(f"backend {backend!r}: use one of {', '.join(BACKENDS)}")
    on_cpu = all(t.device.type == "cpu" for t in tensors)
    if backend == "auto":
        return "cpu" if on_cpu else "torch"
    if backend == "cpu" and not on_cpu:
        raise ConfigError("backend 'cpu' needs CPU tensors; use 'torch' or 'auto' on CUDA")
    return backend


def _check_cloud(name: str, x: torch.Tensor) -> None:
    if x.dim() != 3 or x.shape[-1] != 3:
        raise ConfigError(f"{name} must be (B, N, 3), got {tuple(x.shape)}")


def _np32(x: torch.Tensor) -> np.ndarray:
    return x.detach().to("cpu", torch.float32).numpy()


# ---------------------------------------------------------------- farthest point sampling


def farthest_point_sample(
    xyz: torch.Tensor, npoint: int, start: int | torch.Tensor = 0, backend: str = "auto"
) -> torch.Tensor:
    """Indices ``(B, npoint)`` of ``npoint`` points of each cloud ``xyz`` (B, N, 3), each
    the farthest (Euclidean) from those chosen before it, beginning with ``start`` (one
    index for all clouds, or a (B,) tensor). Deterministic: ties go to the lowest index.

    ``npoint`` must be in [1, N].
    """
    _check_cloud("xyz", xyz)
    b, n, _ = xyz.shape
    if not 1 <= npoint <= n:
        raise ConfigError(f"farthest_point_sample: npoint must be in [1, {n}], got {npoint}")
    starts = torch.as_tensor(start, dtype=torch.long).reshape(-1).expand(b).cpu()
    if bool(((starts < 0) | (starts >= n)).any()):
        raise ConfigError(f"farthest_point_sample: start must be in [0, {n}), got {start}")
    if _backend(backend, xyz) == "cpu":
        pts = _np32(xyz)
        out = np.stack([_fps_numpy(pts[i], npoint, int(starts[i])) for i in range(b)])
        return torch.from_numpy(out).to(xyz.device)
    return _fps_torch(xyz.detach(), npoint, starts.to(xyz.device))


def _fps_numpy(pts: np.ndarray, npoint: int, start: int) -> np.ndarray:
    # one coordinate row at a time into preallocated buffers: three passes of 4 N bytes
    # per iteration instead of a (N, 3) temporary
    rows = np.ascontiguousarray(pts.T)
    dist = np.full(len(pts), np.inf, np.float32)
    acc = np.empty(len(pts), np.float32)
    tmp = np.empty(len(pts), np.float32)
    out = np.empty(npoint, np.int64)
    far = start
    for i in range(npoint):
        out[i] = far
        c = pts[far]
        np.subtract(rows[0], c[0], out=acc)
        np.multiply(acc, acc, out=acc)
        for k in (1, 2):
            np.subtract(rows[k], c[k], out=tmp)
            np.multiply(tmp, tmp, out=tmp)
            acc += tmp
        np.minimum(dist, acc, out=dist)
        far = int(np.argmax(dist))
    return out


def _fps_torch(xyz: torch.Tensor, npoint: int, starts: torch.Tensor) -> torch.Tensor:
    b, n, _ = xyz.shape
    out = torch.empty(b, npoint, dtype=torch.long, device=xyz.device)
    dist = torch.full((b, n), float("inf"), dtype=xyz.dtype, device=xyz.device)
    rows = torch.arange(b, device=xyz.device)
    far = starts
    for i in range(npoint):
        out[:, i] = far
        d = ((xyz - xyz[rows, far][:, None, :]) ** 2).sum(-1)
        torch.minimum(dist, d, out=dist)
        far = dist.argmax(-1)
    return out


# ---------------------------------------------------------------- grouping


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x[b, idx[b, ...]]``: values ``(B, *idx.shape[1:], C)`` of ``x`` (B, N, C) at the
    indices ``idx`` (B, ...) into N. Differentiable with respect to ``x``."""
    b, n, c = x.shape
    # whole rows by index_select: several times faster than torch.gather's per-element
    # indices on CPU
    offsets = torch.arange(b, device=idx.device).reshape(b, *([1] * (idx.dim() - 1))) * n
    rows = x.reshape(b * n, c).index_select(0, (idx + offsets).reshape(-1))
    return rows.reshape(*idx.shape, c)


def ball_query(
    xyz: torch.Tensor,
    centres: torch.Tensor,
    radius: float,
    nsample: int,
    backend: str = "auto",
) -> torch.Tensor:
    """Indices ``(B, S, nsample)`` into ``xyz`` (B, N, 3) of points within ``radius`` (m)
    of each of ``centres`` (B, S, 3), as PointNet++ groups them: the first ``nsample``
    such points in index order, the rest of the row filled with the first one found.

    A centre with no point in its ball (possible only for centres not taken from ``xyz``)
    gets its nearest point in every slot. Whether a point at exactly ``radius`` counts
    is unspecified (the two backends compute distances in different precisions).
    """
    _check_cloud("xyz", xyz)
    _check_cloud("centres", centres)
    if xyz.shape[0] != centres.shape[0]:
        raise ConfigError(
            f"ball_query: xyz and centres batch sizes differ ({xyz.shape[0]} vs {centres.shape[0]})"
        )
    if not radius > 0 or nsample < 1:
        raise ConfigError(f"ball_query: need radius > 0 and nsample >= 1, got {radius}, {nsample}")
    if _backend(backend, xyz, centres) == "cpu":
        pts, cen = _np32(xyz), _np32(centres)
        out = np.stack([_ball_kdtree(pts[i], cen[i], radius, nsample) for i in range(len(pts))])
        return torch.from_numpy(out).to(xyz.device)
    return _ball_torch(xyz.detach(), centres.detach(), radius, nsample)


def _ball_kdtree(pts: np.ndarray, cen: np.ndarray, radius: float, nsample: int) -> np.ndarray:
    tree = cKDTree(pts)
    lists = tree.query_ball_point(cen, radius, return_sorted=True, workers=torch.get_num_threads())
    lens = np.fromiter(map(len, lists), np.int64, len(lists))
    flat = np.fromiter(itertools.chain.from_iterable(lists), np.int64, int(lens.sum()))
    empty = lens == 0
    first = np.empty(len(lists), np.int64)
    starts = np.cumsum(lens) - lens
    first[~empty] = flat[starts[~empty]]
    if empty.any():
        first[empty] = tree.query(cen[empty], k=1)[1]
    out = np.repeat(first[:, None], nsample, axis=1)
    rank = np.arange(len(flat)) - np.repeat(starts, lens)
    keep = rank < nsample
    rows = np.repeat(np.arange(len(lists)), lens)
    out[rows[keep], rank[keep]] = flat[keep]
    return out


def _ball_torch(xyz: torch.Tensor, cen: torch.Tensor, radius: float, nsample: int) -> torch.Tensor:
    b, n, _ = xyz.shape
    s = cen.shape[1]
    k = min(nsample, n)
    arange = torch.arange(n, device=xyz.device)
    r2 = radius * radius
    step = max(1, _BLOCK // max(1, n * 3))
    out = torch.empty(b, s, nsample, dtype=torch.long, device=xyz.device)
    for lo in range(0, s, step):
        c = cen[:, lo : lo + step]
        d2 = ((c[:, :, None, :] - xyz[:, None, :, :]) ** 2).sum(-1)  # (B, s', N)
        # index where inside, N where outside: the k smallest are the first k inside
        key = torch.where(d2 <= r2, arange, n)
        first_k = torch.topk(key, k, dim=-1, largest=False, sorted=True).values
        first = first_k[..., :1]
        nearest = d2.argmin(-1, keepdim=True)
        first = torch.where(first == n, nearest, first)
        first_k = torch.where(first_k == n, first, first_k)
        if k < nsample:
            first_k = torch.cat([first_k, first.expand(-1, -1, nsample - k)], -1)
        out[:, lo : lo + step] = first_k
    return out


# ---------------------------------------------------------------- interpolation


def knn(query: torch.Tensor, ref: torch.Tensor, k: int, backend: str = "auto") -> torch.Tensor:
    """Indices ``(B, M, k)`` into ``ref`` (B, S, 3) of the ``k`` nearest points to each of
    ``query`` (B, M, 3), nearest first. ``k`` must be in [1, S]."""
    _check_cloud("query", query)
    _check_cloud("ref", ref)
    s = ref.shape[1]
    if query.shape[0] != ref.shape[0]:
        raise ConfigError(
            f"knn: query and ref batch sizes differ ({query.shape[0]} vs {ref.shape[0]})"
        )
    if not 1 <= k <= s:
        raise ConfigError(f"knn: k must be in [1, {s}], got {k}")
    if _backend(backend, query, ref) == "cpu":
        q, r = _np32(query), _np32(ref)
        out = np.stack(
            [
                cKDTree(r[i]).query(q[i], k=[*range(1, k + 1)], workers=torch.get_num_threads())[1]
                for i in range(len(q))
            ]
        )
        return torch.from_numpy(out.astype(np.int64)).to(query.device)
    query, ref = query.detach(), ref.detach()
    b, m, _ = query.shape
    out = torch.empty(b, m, k, dtype=torch.long, device=query.device)
    step = max(1, _BLOCK // max(1, s * 3))
    for lo in range(0, m, step):
        q = query[:, lo : lo + step]
        d2 = ((q[:, :, None, :] - ref[:, None, :, :]) ** 2).sum(-1)
        out[:, lo : lo + step] = torch.topk(d2, k, dim=-1, largest=False, sorted=True).indices
    return out


#: m^2; floor on a squared distance so a query on top of a source point takes its value
INTERP_EPS = 1e-10


def interpolate_features(
    xyz: torch.Tensor,
    src_xyz: torch.Tensor,
    src_feats: torch.Tensor,
    k: int = 3,
    backend: str = "auto",
) -> torch.Tensor:
    """Features ``(B, N, C)`` at points ``xyz`` (B, N, 3), the inverse squared-distance
    weighted mean over the ``k`` nearest of ``src_xyz`` (B, S, 3) of ``src_feats``
    (B, S, C): PointNet++'s feature propagation (p = 2, k = 3). ``k`` is clipped to S.
    Differentiable with respect to ``src_feats`` (the weights are not: they depend on
    coordinates only, as in PointNet++).
    """
    b, n, _ = xyz.shape
    s, c = src_feats.shape[1:]
    k = min(k, s)
    idx = knn(xyz, src_xyz, k, backend)  # (B, N, k)
    with torch.no_grad():
        d2 = ((gather_points(src_xyz, idx) - xyz[:, :, None, :]) ** 2).sum(-1)
        w = 1.0 / d2.clamp_min(INTERP_EPS)
        w = (w / w.sum(-1, keepdim=True)).to(src_feats.dtype)
        # the weighted mean as one sparse (B N, B S) matrix with k entries a row times the
        # stacked features: about 3x faster on CPU than gathering (B, N, k, C) and summing
        dev = xyz.device
        rows = torch.arange(b * n, device=dev).repeat_interleave(k)
        cols = (idx + torch.arange(b, device=dev)[:, None, None] * s).reshape(-1)
        weights = torch.sparse_coo_tensor(
            torch.stack([rows, cols]),
            w.reshape(-1),
            (b * n, b * s),
            device=dev,
            check_invariants=False,
        )
    return torch.sparse.mm(weights, src_feats.reshape(b * s, c)).reshape(b, n, c)
