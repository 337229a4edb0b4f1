"""`policy train`: crops are K-nearest balls with labels aligned and a rigid augmentation,
the validation split is by scene and deterministic, a 2-epoch run writes its CSV, curve and
a loadable checkpoint, a resumed run ends on the uninterrupted run's weights, and bad data
is refused with messages that say what to do."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from policy.cli import app
from policy.pointnet.checkpoint import load_checkpoint
from policy.pointnet.data import (
    MAX_TILT,
    SceneCrops,
    TrainDataError,
    find_scenes,
    split_by_scene,
)
from policy.pointnet.train import METRIC_FIELDS, TrainConfig, train
from sim.depth_model import sensing_record
from sim.errors import ConfigError
from sim.scene_dir import FORMAT_VERSION, scene_name
from sim.suction.cup import load_cup


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    # the development machine's 2 cores are shared with long jobs
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def boxes_scene(seed: int, n: int = 1500):
    """A 30 cm ground square with two boxes: points (m), normals, labels (1 on the boxes'
    top faces, 0 elsewhere)."""
    rng = np.random.default_rng(seed)
    pts, nrm, lab = [], [], []
    g = np.c_[rng.uniform(-0.15, 0.15, (n, 2)), np.zeros(n)]
    for cx in (-0.07, 0.07):
        g = g[(np.abs(g[:, 0] - cx) > 0.03) | (np.abs(g[:, 1]) > 0.03)]
    pts.append(g)
    nrm.append(np.tile([0.0, 0.0, 1.0], (len(g), 1)))
    lab.append(np.zeros(len(g)))
    for cx in (-0.07, 0.07):
        h = rng.uniform(0.03, 0.08)
        u = rng.uniform(-0.03, 0.03, (n // 4, 2))
        pts.append(np.c_[cx + u[:, 0], u[:, 1], np.full(len(u), h)])
        nrm.append(np.tile([0.0, 0.0, 1.0], (len(u), 1)))
        lab.append(np.ones(len(u)))
        v = rng.uniform(-0.03, 0.03, n // 8)
        w = rng.uniform(0.0, h, n // 8)
        pts.append(np.c_[np.full(len(v), cx + 0.03), v, w])  # one side face, facing +x
        nrm.append(np.tile([1.0, 0.0, 0.0], (len(v), 1)))
        lab.append(np.zeros(len(v)))
    return (np.concatenate(a).astype(np.float32) for a in (pts, nrm, lab))


def write_fake_scene(root, seed: int, cup="bellows_15mm", labels: bool = True):
    """A scene directory in the real format (docs/dataset.md, sim.scene_dir's readers)."""
    d = root / scene_name(seed)
    d.mkdir(parents=True)
    p, nr, lb = boxes_scene(seed)
    seg = np.where(p[:, 2] > 0, np.where(p[:, 0] < 0, 1, 2), 0).astype(np.int32)
    # a checked candidate at every box point (passing on the tops), none on the ground:
    # the boxes are tested, the ground is not
    box = seg > 0
    n_box = int(box.sum())
    np.savez_compressed(
        d / "grasps.npz",
        object_id=seg[box],
        position=p[box].astype(np.float64),
        rotation=np.tile(np.eye(3), (n_box, 1, 1)),
        q=lb[box].astype(np.int8),
    )
    np.savez_compressed(
        d / "cloud.npz",
        points=p,
        normals=nr,
        seg=seg,
        rgb=np.full((len(p), 3), 128, np.uint8),
        view=np.zeros(len(p), np.int16),
    )
    if labels:
        np.savez_compressed(d / "labels.npz", score=lb)
    meta = dict(
        version=FORMAT_VERSION,
        seed=seed,
        objects=[],
        cup=load_cup(cup).to_dict(),
        sensing=sensing_record("ideal"),
        generator=dict(depth_model="ideal"),
    )
    (d / "scene.json").write_text(json.dumps(meta))
    return d


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("dataset")
    for s in range(3):
        write_fake_scene(root, s)
    return root


def cfg_for(data_dir, out, **kw) -> TrainConfig:
    base = dict(
        data=(str(data_dir),),
        out=str(out),
        config="small",
        epochs=2,
        batch=2,
        points=256,
        val_fraction=0.34,
        seed=3,
    )
    return TrainConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def two_epochs(data_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("run_a") / "a.pt"
    return train(cfg_for(data_dir, out), progress=False)


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ---------------------------------------------------------------- crops


def test_crop_is_a_nearest_ball_with_aligned_labels(data_dir):
    scenes = find_scenes([data_dir])
    ds = SceneCrops(scenes.scenes, points=200, seed=5, augment=False, cup=scenes.cup)
    pts, nrm, lab = boxes_scene(0)
    for i in range(len(ds)):
        it = ds[i]
        xyz = it["xyz"].numpy()
        assert xyz.shape == (200, 3) and it["labels"].shape == (200,)
        assert len(np.unique(xyz, axis=0)) == 200  # no repeats: the cloud is larger
        # labels by construction: 1 exactly on the boxes' top faces (up normal, above ground)
        top = (it["normals"][:, 2].numpy() > 0.99) & (xyz[:, 2] > 1e-6)
        np.testing.assert_array_equal(it["labels"].numpy(), top.astype(np.float32))
        # tested: the boxes, where candidates were checked; the ground had none
        np.testing.assert_array_equal(it["tested"].numpy(), xyz[:, 2] > 1e-6)
    # the crop of scene 0 is the 200 points nearest one of its own points
    it = ds[0]
    xyz = it["xyz"].numpy().astype(np.float64)
    inside = {tuple(p) for p in it["xyz"].numpy()}
    outside = pts[[tuple(p) not in inside for p in pts]].astype(np.float64)
    assert len(outside) == len(pts) - 200

    def is_ball_centre(c):
        return np.linalg.norm(xyz - c, axis=1).max() <= np.linalg.norm(outside - c, axis=1).min()

    assert any(is_ball_centre(c) for c in xyz)


def test_crop_reproducible_by_seed_epoch_index(data_dir):
    scenes = find_scenes([data_dir])
    a = SceneCrops(scenes.scenes, points=128, seed=1, cup=scenes.cup)
    b = SceneCrops(scenes.scenes, points=128, seed=1, cup=scenes.cup)
    for key in ("xyz", "normals", "labels", "tested"):
        assert torch.equal(a[2][key], b[2][key])
    b.set_epoch(1)
    assert not torch.equal(a[2]["xyz"], b[2]["xyz"])


def test_augmentation_is_rotation_small_tilt_and_scale(data_dir):
    scenes = find_scenes([data_dir])
    plain = SceneCrops(scenes.scenes, points=150, seed=9, augment=False, cup=scenes.cup)
    aug = SceneCrops(scenes.scenes, points=150, seed=9, augment=True, cup=scenes.cup)
    yaws = []
    for epoch in range(6):
        plain.set_epoch(epoch)
        aug.set_epoch(epoch)
        p, q = plain[1], aug[1]  # same draw: the same centre and points, then augmented
        x, y = p["xyz"].double().numpy(), q["xyz"].double().numpy()
        np.testing.assert_array_equal(p["labels"], q["labels"])
        # rigid up to one uniform scale in [0.9, 1.1]
        dx = np.linalg.norm(x[1:] - x[0], axis=1)
        dy = np.linalg.norm(y[1:] - y[0], axis=1)
        ratio = dy[dx > 1e-3] / dx[dx > 1e-3]
        assert 0.9 - 1e-5 <= ratio.mean() <= 1.1 + 1e-5
        np.testing.assert_allclose(ratio, ratio.mean(), rtol=1e-4)
        # normals rotated by the same rotation, unit, tilted from z by <= 5 degrees
        n0, n1 = p["normals"].double().numpy(), q["normals"].double().numpy()
        np.testing.assert_allclose(np.linalg.norm(n1, axis=1), 1.0, atol=1e-5)
        up = n1[n0[:, 2] > 0.99]
        assert len(up) and np.all(up[:, 2] >= math.cos(MAX_TILT) - 1e-5)
        # one rotation maps the scaled, centred points and the normals (Kabsch)
        cen = (x - x.mean(0)) * ratio.mean()
        src, dst = np.r_[cen / 0.01, n0], np.r_[(y - y.mean(0)) / 0.01, n1]
        u, _, vt = np.linalg.svd(src.T @ dst)
        rmat = (u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt).T
        np.testing.assert_allclose(src @ rmat.T, dst, atol=1e-3)
        assert rmat[2, 2] >= math.cos(MAX_TILT) - 1e-6  # its z axis tilted <= 5 degrees
        yaws.append(math.atan2(rmat[1, 0], rmat[0, 0]))
    assert np.ptp(yaws) > 0.5  # the yaw varies (uniform over the circle)


def test_small_cloud_gives_all_points_repeated(data_dir):
    scenes = find_scenes([data_dir])
    ds = SceneCrops(scenes.scenes[:1], points=5000, seed=0, augment=False, cup=scenes.cup)
    n = len(next(boxes_scene(0)))
    it = ds[0]
    assert it["xyz"].shape == (5000, 3)
    assert len(np.unique(it["xyz"].numpy(), axis=0)) == n


# ---------------------------------------------------------------- split


def test_split_by_scene_is_deterministic_and_disjoint():
    ids = [f"d/scene_{i:06d}" for i in range(20)]
    tr, va = split_by_scene(ids, 0.25, seed=4)
    assert len(va) == 5 and sorted(tr + va) == ids and not set(tr) & set(va)
    assert split_by_scene(ids[::-1], 0.25, seed=4) == (tr, va)  # order of ids irrelevant
    assert split_by_scene(ids, 0.25, seed=5)[1] != va
    assert split_by_scene(ids, 0.0, seed=4) == (ids, [])
    assert len(split_by_scene(ids[:3], 0.01, seed=0)[1]) == 1  # at least one scene held out
    with pytest.raises(TrainDataError, match="at least 2"):
        split_by_scene(ids[:1], 0.2, seed=0)


# ---------------------------------------------------------------- training


def test_two_epochs_write_csv_curve_and_checkpoint(two_epochs, data_dir):
    res = two_epochs
    rows = read_csv(res.metrics_csv)
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert list(rows[0]) == list(METRIC_FIELDS)
    # 2 training scenes, batch 2: one step per epoch
    assert [int(r["step"]) for r in rows] == [1, 2] and res.steps == 2
    assert all(math.isfinite(float(r["val_mse"])) for r in rows)
    assert 0.0 <= float(rows[-1]["val_precision"]) <= 1.0
    with open(res.loss_png, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    ck = load_checkpoint(res.checkpoint, expect_config="small", expect_cup="bellows_15mm")
    assert ck.training.epoch == 2 and ck.training.step == 2
    assert ck.depth_model == "ideal"
    ds = ck.dataset
    all_ids = [f"{data_dir.name}/{scene_name(s)}" for s in range(3)]
    assert ds["num_scenes"] == 3 and ds["dirs"] == [str(data_dir)]
    assert len(ds["val_scenes"]) == 1 and list(res.val_scenes) == ds["val_scenes"]
    assert sorted(ds["train_scenes"] + ds["val_scenes"]) == all_ids
    assert not set(ds["train_scenes"]) & set(ds["val_scenes"])
    # the val split is the one split_by_scene gives for the run's seed and fraction
    assert split_by_scene(all_ids, 0.34, 3)[1] == ds["val_scenes"]
    # the best checkpoint is the epoch of the lowest validation MSE, without optimizer state
    best = load_checkpoint(res.best_checkpoint)
    assert best.training.epoch == 1 + int(np.argmin([float(r["val_mse"]) for r in rows]))
    assert best.training.optimizer is None


def test_saved_batchnorm_statistics_are_measured_after_training(two_epochs, data_dir):
    # the checkpoint's statistics are the population's, measured with frozen weights after
    # the last epoch (2 training scenes, batch 2: one batch), not training's running
    # averages (which would have counted one batch per step: 2)
    ck = load_checkpoint(two_epochs.checkpoint)
    bns = [m for m in ck.model.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    assert bns and all(int(m.num_batches_tracked) == 1 for m in bns)


def test_population_statistics_make_eval_mode_score_as_training_did(data_dir):
    from policy.pointnet.distributed import context_from_env
    from policy.pointnet.model import build_model
    from policy.pointnet.train import population_bn_stats

    scenes = find_scenes([data_dir])
    ds = SceneCrops(list(scenes.scenes), points=256, seed=0, crops_per_scene=2, cup=scenes.cup)
    cfg = cfg_for(data_dir, data_dir / "unused.pt", batch=4)
    model = build_model("small", seed=0).double()
    with torch.no_grad():  # running statistics far from the data's, as after a few steps
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.running_mean.fill_(0.5)
                m.running_var.fill_(3.0)
    b = ds.batch(range(4))
    x, n = b["xyz"].double(), b["normals"].double()
    model.train()
    model.dropout.eval()
    with torch.no_grad():
        trained = model(x, n)  # batch statistics, dropout off
    model.eval()
    with torch.no_grad():
        stale = model(x, n)
    population_bn_stats(model, ds, np.arange(4), cfg, context_from_env("cpu"), "cpu")
    model.eval()
    with torch.no_grad():
        measured = model(x, n)
    # the statistics of this one batch: eval mode gives what training mode gave (up to
    # the running variance's n/(n-1), n as small as 64 rows in the coarsest level)
    err, err_stale = (float((y - trained).abs().max()) for y in (measured, stale))
    assert err < 1e-2 and err_stale > 10 * err, (err, err_stale)
    assert all(
        m.momentum is not None for m in model.modules() if isinstance(m, torch.nn.BatchNorm1d)
    )


def test_resume_gives_the_uninterrupted_weights(two_epochs, data_dir, tmp_path):
    out = tmp_path / "b.pt"
    first = train(cfg_for(data_dir, out, epochs=1), progress=False)
    assert first.epoch == 1 and len(read_csv(first.metrics_csv)) == 1
    res = train(cfg_for(data_dir, out, epochs=2, resume=True), progress=False)
    assert res.resumed_from == 1 and res.epochs_run == 1 and res.steps == 2
    a = load_checkpoint(two_epochs.checkpoint).model.state_dict()
    b = load_checkpoint(out).model.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    ra, rb = read_csv(two_epochs.metrics_csv), read_csv(res.metrics_csv)
    assert [r["epoch"] for r in rb] == ["1", "2"]
    for x, y in zip(ra, rb, strict=True):
        assert x["train_loss"] == y["train_loss"] and x["val_mse"] == y["val_mse"]
    # a different seed is a different run: resuming it with another seed is refused
    with pytest.raises(ConfigError, match="seed"):
        train(cfg_for(data_dir, out, epochs=3, resume=True, seed=4), progress=False)
    # an existing checkpoint is never overwritten without --resume
    with pytest.raises(ConfigError, match="--resume"):
        train(cfg_for(data_dir, out), progress=False)


# ---------------------------------------------------------------- refusals


def test_bad_data_is_refused_clearly(tmp_path):
    with pytest.raises(TrainDataError, match="--data"):
        find_scenes([])
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(TrainDataError, match="no scene directories"):
        find_scenes([empty])
    with pytest.raises(TrainDataError, match="no such folder"):
        find_scenes([tmp_path / "missing"])
    unl = tmp_path / "unlabelled"
    write_fake_scene(unl, 0)
    bad = write_fake_scene(unl, 1, labels=False)
    with pytest.raises(TrainDataError, match=r"no labels\.npz") as e:
        find_scenes([unl])
    assert str(bad) in str(e.value) and "sim dataset" in str(e.value)
    mixed = tmp_path / "mixed"
    write_fake_scene(mixed, 0)
    write_fake_scene(mixed, 1, cup="bellows_25mm")
    with pytest.raises(TrainDataError, match="mixed cups"):
        find_scenes([mixed])
    with pytest.raises(TrainDataError, match="no labels"):
        train(cfg_for(unl, tmp_path / "x.pt"), progress=False)
    assert not (tmp_path / "x.pt").exists()
    with pytest.raises(ConfigError, match="--config"):
        cfg_for(unl, tmp_path / "x.pt", config="huge")
    with pytest.raises(ConfigError, match="--loss-points"):
        cfg_for(unl, tmp_path / "x.pt", loss_points="some")
    with pytest.raises(ConfigError, match="--labels 'any': use one of nearest, within"):
        cfg_for(unl, tmp_path / "x.pt", labels="any")
    with pytest.raises(ConfigError, match="--crop-centres"):
        cfg_for(unl, tmp_path / "x.pt", crop_centres="box")


def test_cli_json_smoke(data_dir, tmp_path):
    out = tmp_path / "cli.pt"
    args = ["train", "--data", str(data_dir), "--out", str(out), "--epochs", "1"]
    args += ["--points", "1000", "--batch", "2", "--json"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["epoch"] == 1 and doc["checkpoint"] == str(out) and out.is_file()
    assert math.isfinite(doc["last"]["val_mse"])
    empty = tmp_path / "empty"
    empty.mkdir()
    r = CliRunner().invoke(app, ["train", "--data", str(empty), "--out", str(tmp_path / "y.pt")])
    assert r.exit_code == 2 and "no scene directories" in r.output


# ---------------------------------------------------------------- several processes

DDP_STEP = r"""
import sys
import numpy as np
import torch
import torch.distributed as dist
from dataclasses import replace
from policy.pointnet import SMALL, build_model, score_loss
from policy.pointnet.distributed import context_from_env

torch.set_num_threads(1)
ctx = context_from_env("cpu")
batch = torch.load(sys.argv[1])
cfg = replace(SMALL, name="nodrop", dropout=0.0)
model = build_model(cfg, seed=5).double().train()
net = torch.nn.parallel.DistributedDataParallel(model)
mine = list(range(ctx.rank, len(batch["xyz"]), ctx.world))
scores = net(batch["xyz"][mine], batch["normals"][mine])
loss = score_loss(scores, batch["labels"][mine], batch["tested"][mine])
loss.backward()
if ctx.rank == 0:
    grads = {k: p.grad for k, p in model.named_parameters()}
    stats = {k: v for k, v in model.state_dict().items() if "running" in k}
    torch.save(dict(grads=grads, stats=stats), sys.argv[2])
dist.destroy_process_group()
"""


def _torchrun(tmp_path, *args, timeout=600):
    import os
    import subprocess
    import sys

    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2"]
    return subprocess.run(
        [*cmd, *map(str, args)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_two_process_step_gives_the_one_process_gradient(data_dir, tmp_path):
    from dataclasses import replace

    from policy.pointnet import SMALL, build_model, score_loss

    scenes = find_scenes([data_dir])
    ds = SceneCrops(list(scenes.scenes), points=256, seed=1, cup=scenes.cup)
    batch = ds.batch([0, 1, 2, 1])
    # the shards count different numbers of tested points: a loss averaged over each
    # shard's own tested points would give another gradient than the whole batch's
    counts = batch["tested"].sum(1)
    assert counts[0::2].sum() != counts[1::2].sum()
    # float64: in float32 the rounding of a sum split over processes (1e-5 after a BN)
    # can flip a near-tie of a max-pool, which routes a gradient elsewhere
    batch = {k: v.double() if v.is_floating_point() else v for k, v in batch.items()}
    torch.save(batch, tmp_path / "batch.pt")
    (tmp_path / "step.py").write_text(DDP_STEP)
    r = _torchrun(tmp_path, tmp_path / "step.py", tmp_path / "batch.pt", tmp_path / "ddp.pt")
    assert r.returncode == 0, r.stderr[-3000:]
    ddp = torch.load(tmp_path / "ddp.pt")
    cfg = replace(SMALL, name="nodrop", dropout=0.0)
    model = build_model(cfg, seed=5).double().train()
    score_loss(model(batch["xyz"], batch["normals"]), batch["labels"], batch["tested"]).backward()
    for k, p in model.named_parameters():
        torch.testing.assert_close(ddp["grads"][k], p.grad, rtol=1e-7, atol=1e-10, msg=k)
    for k, v in model.state_dict().items():
        if "running" in k:  # BatchNorm saw the whole batch, not a shard of it
            torch.testing.assert_close(ddp["stats"][k], v, rtol=1e-7, atol=1e-10, msg=k)
    # and a shard alone gives another gradient: the comparison can fail
    other = build_model(cfg, seed=5).double().train()
    half = {k: v[::2] for k, v in batch.items()}
    score_loss(other(half["xyz"], half["normals"]), half["labels"], half["tested"]).backward()
    assert not all(
        torch.allclose(a.grad, b.grad, rtol=1e-7, atol=1e-10)
        for a, b in zip(other.parameters(), model.parameters(), strict=True)
    )


@pytest.mark.slow
def test_policy_train_runs_under_torchrun(data_dir, tmp_path):
    import shutil
    import sys
    from pathlib import Path

    exe = Path(sys.executable).with_name("policy")
    exe = exe if exe.is_file() else Path(shutil.which("policy"))
    out = tmp_path / "ddp_run.pt"
    args = ["train", "--data", data_dir, "--out", out, "--epochs", "1", "--points", "128"]
    r = _torchrun(tmp_path, exe, *args, "--batch", "2", "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    ck = load_checkpoint(out)
    assert ck.training.epoch == 1 and ck.training.step == 1  # 2 training scenes, 1 batch
    rows = read_csv(out.with_name("ddp_run_metrics.csv"))
    assert len(rows) == 1  # rank 0 alone writes
    odd = _torchrun(tmp_path, exe, *args[:4], tmp_path / "odd.pt", *args[5:], "--batch", "3")
    assert odd.returncode != 0 and "multiple of 2" in odd.stdout + odd.stderr


def test_crops_are_centred_on_tested_points_unless_asked_otherwise(data_dir):
    scenes = find_scenes([data_dir])
    on_tested = SceneCrops(scenes.scenes, points=200, seed=4, augment=False, cup=scenes.cup)
    anywhere = SceneCrops(
        scenes.scenes, points=200, seed=4, augment=False, cup=scenes.cup, centres="any"
    )
    # the nearest point to a crop's centre is the centre itself: tested (a box) for every
    # crop of the default; the ground (untested, most of each scene) centres some of "any"
    first = {"tested": [], "any": []}
    for epoch in range(8):
        for name, ds in (("tested", on_tested), ("any", anywhere)):
            ds.set_epoch(epoch)
            first[name] += [bool(ds[i]["tested"][0]) for i in range(len(ds))]
    assert all(first["tested"])
    assert not all(first["any"]) and any(first["any"])
    with pytest.raises(ConfigError, match="--crop-centres"):
        SceneCrops(scenes.scenes, points=200, cup=scenes.cup, centres="objects")


# ---------------------------------------------------------------- single-view crops


def test_single_view_crops_are_the_policy_observation_labelled_by_the_dataset_rule(
    annotated_scene,
):
    from policy.observation import observation_from_scene
    from policy.pointnet.data import load_view_cloud
    from sim.files import load_npz

    scenes = find_scenes([annotated_scene])
    cup = scenes.cup
    pts, nrm, lab, tested = load_view_cloud(annotated_scene, 1, cup, rule="within")
    obs = observation_from_scene(annotated_scene, 1)
    np.testing.assert_array_equal(pts, obs.points)  # what the policy sees, not the fused cloud
    np.testing.assert_array_equal(nrm, obs.normals)
    g = load_npz(annotated_scene / "grasps.npz")
    good = g["q"] == 1
    assert good.any() and 0 < lab.mean() < 1
    # a point is 1 exactly when a passing candidate of its own object lies within the radius
    rng = np.random.default_rng(0)
    for i in rng.choice(len(pts), 300, replace=False):
        own = good & (g["object_id"] == obs.instance[i])
        d = np.linalg.norm(g["position"][own] - pts[i], axis=1) if own.any() else np.inf
        assert lab[i] == float(np.min(d) <= cup.radius)
        # tested exactly when any checked candidate of its own object lies within it
        mine = g["object_id"] == obs.instance[i]
        d = np.linalg.norm(g["position"][mine] - pts[i], axis=1) if mine.any() else np.inf
        assert tested[i] == (np.min(d) <= cup.radius)
    assert 0 < tested.mean() < 1 and np.all(tested[lab == 1])
    # the default rule: the verdict of the nearest checked candidate of its own object
    _, _, near, tested_n = load_view_cloud(annotated_scene, 1, cup)
    np.testing.assert_array_equal(tested_n, tested)
    for i in rng.choice(np.nonzero(tested)[0], 300):
        mine = g["object_id"] == obs.instance[i]
        d = np.linalg.norm(g["position"][mine] - pts[i], axis=1)
        assert near[i] == float(good[mine][np.argmin(d)])
    assert np.all(near <= lab)  # a nearest pass is within the radius too
    with pytest.raises(ConfigError, match="--labels"):
        load_view_cloud(annotated_scene, 1, cup, rule="any")
    ds = SceneCrops(list(scenes.scenes), points=500, seed=2, clouds="single", cup=cup)
    item = ds[0]
    assert item["xyz"].shape == (500, 3) and set(np.unique(item["labels"].numpy())) <= {0.0, 1.0}
    # the crops of an epoch share the scene's view of that epoch: one observation each
    ds4 = SceneCrops(
        list(scenes.scenes), points=500, seed=2, clouds="single", cup=cup, crops_per_scene=4
    )
    [ds4[i] for i in range(4)]
    assert len(ds4._cache) == 1
    with pytest.raises(ConfigError, match="--clouds"):
        SceneCrops(list(scenes.scenes), points=500, clouds="both", cup=cup)
