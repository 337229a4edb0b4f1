"""PointNet++ ops against brute-force numpy references on small seeded clouds."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policy.pointnet.ops import (
    ball_query,
    farthest_point_sample,
    gather_points,
    interpolate_features,
    knn,
)
from sim.errors import ConfigError

BACKENDS = ("torch", "cpu")


def cloud(seed: int, b: int = 2, n: int = 400) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.1, 0.1, (b, n, 3)).astype(np.float32)


def t(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a))


def fps_reference(pts: np.ndarray, npoint: int, start: int) -> np.ndarray:
    p = pts.astype(np.float64)
    chosen = [start]
    dist = np.full(len(p), np.inf)
    for _ in range(npoint - 1):
        dist = np.minimum(dist, ((p - p[chosen[-1]]) ** 2).sum(1))
        chosen.append(int(np.argmax(dist)))
    return np.array(chosen)


def ball_reference(pts: np.ndarray, centres: np.ndarray, r: float, k: int) -> np.ndarray:
    out = np.empty((len(centres), k), np.int64)
    for i, c in enumerate(centres.astype(np.float64)):
        d = np.linalg.norm(pts.astype(np.float64) - c, axis=1)
        inside = np.nonzero(d <= r)[0][:k]
        if len(inside) == 0:
            inside = np.array([np.argmin(d)])
        out[i] = np.r_[inside, np.full(k - len(inside), inside[0])]
    return out


def pairwise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a.astype(np.float64)[:, None] - b.astype(np.float64)[None], axis=-1)


@pytest.mark.parametrize("backend", BACKENDS)
def test_fps_matches_reference_and_spreads(backend):
    x = cloud(0)
    starts = torch.tensor([0, 17])
    got = farthest_point_sample(t(x), 64, start=starts, backend=backend).numpy()
    for i in range(2):
        want = fps_reference(x[i], 64, int(starts[i]))
        np.testing.assert_array_equal(got[i], want)
    # every sampled point is farther from the earlier ones than any later pick is from them
    d = pairwise(x[0][got[0]], x[0][got[0]])
    nearest_earlier = [d[j, :j].min() for j in range(1, 64)]
    assert np.all(np.diff(nearest_earlier) <= 1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_fps_deterministic_and_checked(backend):
    x = t(cloud(1))
    a = farthest_point_sample(x, 32, start=5, backend=backend)
    b = farthest_point_sample(x, 32, start=5, backend=backend)
    assert torch.equal(a, b) and a[0, 0] == 5 and a[1, 0] == 5
    assert len(set(a[0].tolist())) == 32
    assert not torch.equal(a, farthest_point_sample(x, 32, start=6, backend=backend))
    all_points = farthest_point_sample(x, 400, backend=backend)
    assert sorted(all_points[0].tolist()) == list(range(400))
    with pytest.raises(ConfigError, match="npoint"):
        farthest_point_sample(x, 401, backend=backend)
    with pytest.raises(ConfigError, match="start"):
        farthest_point_sample(x, 4, start=400, backend=backend)


def test_backend_checked():
    with pytest.raises(ConfigError, match="backend"):
        farthest_point_sample(t(cloud(0)), 4, backend="open3d")


def _radius_clear_of_distances(pts, centres, candidates):
    """The first radius at least 1e-6 m from every centre-point distance, so float32 and
    float64 agree on who is inside (a test on a boundary case would test rounding)."""
    d = np.stack([pairwise(c, p) for c, p in zip(centres, pts, strict=True)])
    return next(r for r in candidates if np.abs(d - r).min() > 1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_ball_query_matches_reference(backend):
    x = cloud(2)
    idx = farthest_point_sample(t(x), 50, backend="cpu")
    centres = gather_points(t(x), idx).numpy()
    r = _radius_clear_of_distances(x, centres, np.linspace(0.05, 0.051, 11))
    got = ball_query(t(x), t(centres), r, 16, backend=backend).numpy()
    for i in range(2):
        np.testing.assert_array_equal(got[i], ball_reference(x[i], centres[i], r, 16))
    # some balls hold fewer than 16 points (so padding was exercised), some more
    counts = (pairwise(centres[0], x[0]) <= r).sum(1)
    assert counts.min() < 16 < counts.max()


@pytest.mark.parametrize("backend", BACKENDS)
def test_ball_query_empty_ball_and_few_points(backend):
    x = cloud(3, b=1, n=20)
    far = np.array([[[0.5, 0.5, 0.5], [0.0, 0.0, 0.0]]], np.float32)  # first: no point near
    got = ball_query(t(x), t(far), 0.04, 32, backend=backend).numpy()
    nearest = np.argmin(pairwise(far[0], x[0])[0])
    assert np.all(got[0, 0] == nearest)
    np.testing.assert_array_equal(got[0, 1], ball_reference(x[0], far[0, 1:], 0.04, 32)[0])


@pytest.mark.parametrize("backend", BACKENDS)
def test_knn_matches_reference(backend):
    x = cloud(4)
    q = cloud(5, n=300)
    got = knn(t(q), t(x), 3, backend=backend).numpy()
    for i in range(2):
        want = np.argsort(pairwise(q[i], x[i]), axis=1, kind="stable")[:, :3]
        np.testing.assert_array_equal(got[i], want)
    with pytest.raises(ConfigError, match="k must be"):
        knn(t(q), t(x[:, :2]), 3, backend=backend)


def interpolate_reference(q, src, feats, k=3):
    d = pairwise(q, src)
    idx = np.argsort(d, axis=1)[:, :k]
    w = 1.0 / np.maximum(np.take_along_axis(d, idx, 1) ** 2, 1e-10)
    w /= w.sum(1, keepdims=True)
    return (feats[idx] * w[..., None]).sum(1)


@pytest.mark.parametrize("backend", BACKENDS)
def test_interpolation_matches_reference(backend):
    src = cloud(6, n=64)
    q = cloud(7, n=500)
    feats = np.random.default_rng(8).normal(size=(2, 64, 5)).astype(np.float32)
    got = interpolate_features(t(q), t(src), t(feats), backend=backend).numpy()
    for i in range(2):
        want = interpolate_reference(q[i], src[i], feats[i].astype(np.float64))
        np.testing.assert_allclose(got[i], want, rtol=1e-4, atol=1e-5)
    # a query on a source point takes that point's features
    on = interpolate_features(t(src[:, :10]), t(src), t(feats), backend=backend).numpy()
    np.testing.assert_allclose(on, feats[:, :10], atol=1e-5)
    # fewer than 3 source points: k is clipped, one source gives its features everywhere
    one = interpolate_features(t(q), t(src[:, :1]), t(feats[:, :1]), backend=backend).numpy()
    np.testing.assert_allclose(one, np.broadcast_to(feats[:, :1], one.shape), atol=1e-6)


def test_interpolation_gradient_is_the_weights_transpose():
    src = t(cloud(9, n=40))
    q = t(cloud(10, n=100))
    feats = torch.randn(2, 40, 4, dtype=torch.float32, requires_grad=True)
    up = torch.randn(2, 100, 4)
    (interpolate_features(q, src, feats) * up).sum().backward()
    # reference: the same weights as a dense (N, S) matrix W, so d/dfeats = W^T up
    want = np.zeros((2, 40, 4))
    for i in range(2):
        d = pairwise(q[i].numpy(), src[i].numpy())
        idx = np.argsort(d, axis=1)[:, :3]
        w = 1.0 / np.take_along_axis(d, idx, 1) ** 2
        w /= w.sum(1, keepdims=True)
        dense = np.zeros((100, 40))
        np.put_along_axis(dense, idx, w, 1)
        want[i] = dense.T @ up[i].numpy()
    np.testing.assert_allclose(feats.grad.numpy(), want, rtol=1e-4, atol=1e-5)


def test_gather_points_values_and_gradient():
    x = torch.randn(2, 10, 3, requires_grad=True)
    idx = torch.tensor([[[0, 0], [9, 3]], [[5, 5], [5, 1]]])
    out = gather_points(x, idx)
    assert out.shape == (2, 2, 2, 3)
    xs = x.detach().numpy()
    np.testing.assert_array_equal(out.detach().numpy(), np.stack([xs[0][idx[0]], xs[1][idx[1]]]))
    out.sum().backward()
    # each gradient row counts how often its point was gathered
    assert x.grad[0, 0, 0] == 2 and x.grad[1, 5, 0] == 3 and x.grad[1, 0, 0] == 0


@pytest.mark.gpu
def test_cuda_matches_cpu():
    x = t(cloud(11, n=2000))
    xc = x.cuda()
    idx = farthest_point_sample(x, 128)
    assert torch.equal(farthest_point_sample(xc, 128).cpu(), idx)
    centres = gather_points(x, idx)
    ball = ball_query(x, centres, 0.03, 32)
    assert (ball_query(xc, centres.cuda(), 0.03, 32).cpu() == ball).float().mean() > 0.999
    feats = torch.randn(2, 128, 8)
    np.testing.assert_allclose(
        interpolate_features(xc, centres.cuda(), feats.cuda()).cpu().numpy(),
        interpolate_features(x, centres, feats).numpy(),
        atol=1e-4,
    )
