"""PointNet++ timings: the ops' backends, inference on 20k points, training throughput.

Targets (2 cores): ``small`` inference on 20 000 points <= 0.5 s. The cloud is a synthetic
tabletop crop (a 35 cm ground square with boxes, about 2.5 mm point spacing, the density
of a fused depth cloud), the size of a training crop. Torch threads: 2 unless told; the
load average is printed because a busy machine inflates every row (most of all with
2 threads, whose pool waits on busy cores). Times are medians; a slow row stops repeating
after ``--budget`` seconds and says how many runs it had.

Run: .venv/bin/python benchmarks/bench_pointnet.py [--threads 2] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import torch

from policy.pointnet import build_model, score_loss
from policy.pointnet.ops import ball_query, farthest_point_sample, gather_points, knn


def tabletop(n: int, seed: int = 0, batch: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """``batch`` clouds of ``n`` points (m) with normals: ground and five boxes."""
    rng = np.random.default_rng(seed)
    out_p, out_n = [], []
    for _ in range(batch):
        boxes = np.c_[rng.uniform(-0.12, 0.12, (5, 2)), rng.uniform(0.03, 0.08, (5, 3))]
        p = [np.c_[rng.uniform(-0.175, 0.175, (n, 2)), np.zeros(n)]]
        nn = [np.tile([0.0, 0.0, 1.0], (n, 1))]
        for cx, cy, sx, sy, h in boxes:
            m = n // 8
            u, v = rng.uniform(-0.5, 0.5, (2, m))
            p.append(np.c_[cx + u * sx, cy + v * sy, np.full(m, h)])
            nn.append(np.tile([0.0, 0.0, 1.0], (m, 1)))
            p.append(np.c_[np.full(m, cx + sx / 2), cy + u * sy, (v + 0.5) * h])
            nn.append(np.tile([1.0, 0.0, 0.0], (m, 1)))
        pts, nrm = np.concatenate(p), np.concatenate(nn)
        keep = rng.choice(len(pts), n, replace=False)
        out_p.append(pts[keep])
        out_n.append(nrm[keep])
    return (torch.from_numpy(np.stack(a).astype(np.float32)) for a in (out_p, out_n))


def timed(fn, repeats: int, budget: float, sync=lambda: None) -> tuple[float, int]:
    """Median seconds of ``fn()`` over up to ``repeats`` runs (fewer past ``budget`` s)."""
    ts: list[float] = []
    while len(ts) < repeats and (not ts or sum(ts) < budget):
        sync()
        t = time.perf_counter()
        fn()
        sync()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), len(ts)


def row(name: str, res: tuple[float, int] | None, extra: str = "") -> None:
    if res is None:
        print(f"{name:<58}{'--':>10}  {extra}")
        return
    t, runs = res
    print(f"{name:<58}{t:>9.3f}s  (n={runs}) {extra}")


def ops_table(args) -> None:
    xyz, _ = tabletop(20000)
    print("\nops on 20 000 points (backend 'cpu' = numpy / scipy cKDTree; 'auto' on CPU)")
    for backend in ("torch", "cpu"):
        row(
            f"farthest point sample 1024, {backend}",
            timed(
                lambda b=backend: farthest_point_sample(xyz, 1024, backend=b),
                args.repeats,
                args.budget,
            ),
        )
    try:
        import open3d as o3d

        pc = o3d.t.geometry.PointCloud(o3d.core.Tensor(xyz[0].numpy()))
        row(
            "farthest point sample 1024, open3d t.geometry",
            timed(lambda: pc.farthest_point_down_sample(1024), args.repeats, args.budget),
        )
    except ImportError:
        row("farthest point sample 1024, open3d t.geometry", None, "open3d not installed")
    centres = gather_points(xyz, farthest_point_sample(xyz, 1024))
    for backend in ("torch", "cpu"):
        row(
            f"ball query r 0.02 m, 32 of each of 1024 centres, {backend}",
            timed(
                lambda b=backend: ball_query(xyz, centres, 0.02, 32, backend=b),
                args.repeats,
                args.budget,
            ),
        )
    for s in (1024, 5120):
        ref = gather_points(xyz, farthest_point_sample(xyz, s))
        for backend in ("torch", "cpu"):
            row(
                f"3-NN of 20 000 points among {s}, {backend}",
                timed(
                    lambda b=backend, r=ref: knn(xyz, r, 3, backend=b), args.repeats, args.budget
                ),
            )


def inference_table(args, threads: list[int]) -> None:
    xyz, normals = tabletop(20000)
    print("\ninference, 20 000 points, batch 1, eval mode")
    for name in ("small", "paper"):
        model = build_model(name, seed=0).eval()
        for th in threads:
            torch.set_num_threads(th)
            with torch.inference_mode():
                model(xyz, normals)  # warm-up
                res = timed(lambda m=model: m(xyz, normals), args.repeats, args.budget)
            row(f"{name}, CPU, {th} thread(s)", res)
        if torch.cuda.is_available():
            dev = torch.device("cuda")
            m = model.to(dev)
            xc, nc = xyz.to(dev), normals.to(dev)
            with torch.inference_mode():
                m(xc, nc)
                res = timed(
                    lambda m=m, xc=xc, nc=nc: m(xc, nc),
                    args.repeats,
                    args.budget,
                    torch.cuda.synchronize,
                )
            row(f"{name}, CUDA {torch.cuda.get_device_name()}", res)
    torch.set_num_threads(args.threads)


def policy_table(args, threads: list[int]) -> None:
    """The pointnet policy's scorer: the cloud cut into K-nearest crops (the checkpoint's
    training crops, here 10 000) and run in batches; a random ``small`` network."""
    import tempfile
    from pathlib import Path

    from policy.pointnet.checkpoint import save_checkpoint
    from policy.pointnet.infer import InferenceConfig, PointNetScorer, crop_cover
    from sim.suction.cup import load_cup

    cup = load_cup()
    with tempfile.TemporaryDirectory() as tmp:
        path = save_checkpoint(
            Path(tmp) / "bench.pt",
            build_model("small", seed=0),
            cup,
            "carmine",
            dataset=dict(points_per_crop=10_000),
        )
        print("\npointnet policy scorer ('small', crops of 10 000 points, batch 4), CPU")
        for n in (20_000, 40_000):
            xyz, normals = tabletop(n, seed=2)
            pts, nrm = xyz[0].numpy(), normals[0].numpy()
            crops = len(crop_cover(pts, np.arange(n), 10_000, InferenceConfig().interior).crops)
            for th in threads:
                torch.set_num_threads(th)
                scorer = PointNetScorer(path, cup, InferenceConfig(device="cpu"))
                scorer.score_points(pts, nrm)  # warm-up
                res = timed(
                    lambda s=scorer, p=pts, q=nrm: s.score_points(p, q), args.repeats, args.budget
                )
                row(f"every point of {n} ({crops} crops), {th} thread(s)", res)
    torch.set_num_threads(args.threads)


def training_table(args, threads: list[int]) -> None:
    xyz, normals = tabletop(20000, seed=1, batch=args.batch)
    labels = (xyz[..., 2] > 0.01).float()
    model = build_model("small", seed=0).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)

    def step():
        opt.zero_grad()
        score_loss(model(xyz, normals), labels).backward()
        opt.step()

    print(f"\ntraining 'small', batch {args.batch} x 20 000 points, Adam, CPU")
    for th in threads:
        torch.set_num_threads(th)
        step()  # warm-up
        t, runs = timed(step, args.repeats, args.budget)
        row(f"seconds per step, {th} thread(s)", (t, runs), f"-> {args.batch / t:.2f} samples/s")
    torch.set_num_threads(args.threads)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--budget", type=float, default=30.0, help="seconds before a row stops repeating"
    )
    ap.add_argument("--batch", type=int, default=4, help="training batch (20k-point crops)")
    ap.add_argument("--skip-ops", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(
        f"torch {torch.__version__}, {args.threads} thread(s), {os.cpu_count()} CPUs, "
        f"load average {load}, CUDA {'yes' if torch.cuda.is_available() else 'no'}"
    )
    if not args.skip_ops:
        ops_table(args)
    threads = sorted({args.threads, 1}, reverse=True)  # 1 thread: what a busy machine allows
    inference_table(args, threads)
    policy_table(args, threads)
    training_table(args, threads)
    print(f"\nload average at the end {', '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
