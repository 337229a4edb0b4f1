"""The PointNet++ network: it learns, it is deterministic, it runs any config on any
cloud, its inputs are checked; its checkpoints round-trip and refuse what is wrong."""

from __future__ import annotations

import dataclasses
import io
import json

import numpy as np
import pytest
import torch

from policy.pointnet import (
    PAPER,
    SMALL,
    PointNetConfig,
    SetAbstractionConfig,
    build_model,
    get_config,
    score_loss,
)
from policy.pointnet.checkpoint import (
    FORMAT,
    CheckpointCorruptError,
    CheckpointError,
    CheckpointMismatchError,
    CheckpointNotFoundError,
    CheckpointStateError,
    CheckpointVersionError,
    TrainingState,
    load_checkpoint,
    save_checkpoint,
)
from policy.pointnet.model import PointNetInputError, PointNetUnitsError
from sim.errors import ConfigError, UnitsError
from sim.suction.cup import load_cup


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    # the development machine's 2 cores are shared with long jobs; torch's thread pool
    # on busy cores is several times slower than one thread
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def boxes_cloud(seed: int, n: int = 2000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` points (m) of a 30 cm ground square with two boxes on it: xyz, normals, and
    labels 1 on the boxes' top faces, 0 on their sides and on the ground."""
    rng = np.random.default_rng(seed)
    boxes: list[np.ndarray] = []  # (cx, cy, sx, sy, h)
    while len(boxes) < 2:
        b = np.r_[rng.uniform(-0.09, 0.09, 2), rng.uniform(0.04, 0.1, 2), rng.uniform(0.03, 0.08)]
        if all(np.any(np.abs(b[:2] - o[:2]) > (b[2:4] + o[2:4]) / 2 + 0.01) for o in boxes):
            boxes.append(b)
    m = 4 * n  # oversample every face, then keep n points at random
    pts, nrm, lab = [], [], []
    g = np.c_[rng.uniform(-0.15, 0.15, (m, 2)), np.zeros(m)]
    free = np.ones(m, bool)
    for cx, cy, sx, sy, _ in boxes:
        free &= (np.abs(g[:, 0] - cx) > sx / 2) | (np.abs(g[:, 1] - cy) > sy / 2)
    pts.append(g[free])
    nrm.append(np.tile([0.0, 0.0, 1.0], (free.sum(), 1)))
    lab.append(np.zeros(free.sum()))
    for cx, cy, sx, sy, h in boxes:
        k = int(m * sx * sy / 0.09)
        u, v = rng.uniform(-0.5, 0.5, (2, k))
        pts.append(np.c_[cx + u * sx, cy + v * sy, np.full(k, h)])
        nrm.append(np.tile([0.0, 0.0, 1.0], (k, 1)))
        lab.append(np.ones(k))
        for axis, size, other in ((0, sx, sy), (1, sy, sx)):
            for sign in (-1.0, 1.0):
                k = int(m * other * h / 0.09)
                u, v = rng.uniform(-0.5, 0.5, (2, k))
                p = np.empty((k, 3))
                p[:, axis] = (cx, cy)[axis] + sign * size / 2
                p[:, 1 - axis] = (cx, cy)[1 - axis] + u * other
                p[:, 2] = (v + 0.5) * h
                normal = np.zeros(3)
                normal[axis] = sign
                pts.append(p)
                nrm.append(np.tile(normal, (k, 1)))
                lab.append(np.zeros(k))
    p, nn, lb = (np.concatenate(a) for a in (pts, nrm, lab))
    keep = rng.choice(len(p), n, replace=False)
    return p[keep].astype(np.float32), nn[keep].astype(np.float32), lb[keep].astype(np.float32)


def batch(seeds, n=2000):
    clouds = [boxes_cloud(s, n) for s in seeds]
    return tuple(torch.from_numpy(np.stack([c[i] for c in clouds])) for i in range(3))


@pytest.fixture(scope="module")
def trained_small():
    """The ``small`` network after 30 full-batch Adam steps on three box clouds."""
    xyz, normals, labels = batch(range(3))
    model = build_model("small", seed=0)
    opt = torch.optim.Adam(model.parameters(), lr=5e-3)
    model.train()
    for _ in range(30):
        opt.zero_grad()
        loss = score_loss(model(xyz, normals), labels)
        loss.backward()
        opt.step()
    return model.eval(), opt, (xyz, normals, labels)


def test_small_network_overfits_box_tops(trained_small):
    model, _, (xyz, normals, labels) = trained_small
    with torch.no_grad():
        scores = model(xyz, normals)
    baseline = float(((labels - labels.mean()) ** 2).mean())  # predicting the label mean
    assert 0.03 < float(labels.mean()) < 0.3  # a dataset where the mean is a real baseline
    loss = float(score_loss(scores, labels))
    assert loss < 0.3 * baseline, (loss, baseline)
    # and the tops score above the rest on every cloud
    for s, lab in zip(scores, labels, strict=True):
        assert float(s[lab == 1].mean()) > 0.5 > float(s[lab == 0].mean())


def test_seed_gives_identical_predictions():
    xyz, normals, _ = batch([7], n=1500)
    a, b = build_model("small", seed=3).eval(), build_model("small", seed=3).eval()
    for k, v in a.state_dict().items():
        assert torch.equal(v, b.state_dict()[k]), k
    with torch.no_grad():
        pa, pb = a(xyz, normals), b(xyz, normals)
        pc = build_model("small", seed=4).eval()(xyz, normals)
    assert torch.equal(pa, pb)
    assert not torch.allclose(pa, pc)
    assert pa.shape == (1, 1500) and float(pa.min()) >= 0 and float(pa.max()) <= 1


def test_predictions_ignore_where_the_cloud_is(trained_small):
    model, _, (xyz, normals, _) = trained_small
    with torch.no_grad():
        here = model(xyz[:1], normals[:1])
        there = model(xyz[:1] + torch.tensor([1.5, -2.0, 0.7]), normals[:1])
        # normals of any length are made unit length
        longer = model(xyz[:1], 3.0 * normals[:1])
    # float32 rounding of the shifted coordinates moves a few points across a ball's
    # boundary; an uncentred network would change everywhere
    diff = (here - there).abs()
    assert float(diff.max()) < 5e-3 and float((diff > 1e-4).float().mean()) < 0.01
    torch.testing.assert_close(here, longer, atol=1e-5, rtol=0)


def test_paper_config_runs_on_a_small_cloud_with_clipped_npoint():
    xyz, normals, _ = batch([5], n=3000)
    model = build_model("paper", seed=0).eval()
    seen = []
    for sa in model.sa:
        sa.register_forward_hook(lambda mod, inp, out: seen.append(out[0].shape[1]))
    with torch.no_grad():
        scores = model(xyz, normals)
    assert scores.shape == (1, 3000) and torch.all((scores >= 0) & (scores <= 1))
    assert seen == [3000, 1024, 256]  # SA npoint = min(npoint, points given)
    # a cloud smaller than every level still runs (small: 512 / 256 / 64 centres)
    tiny = build_model("small", seed=0).eval()
    with torch.no_grad():
        assert tiny(xyz[:, :10], normals[:, :10]).shape == (1, 10)


def test_inputs_are_checked():
    model = build_model("small", seed=0).eval()
    xyz, normals, _ = batch([1], n=500)
    with pytest.raises(PointNetUnitsError, match="centimetres") as e:
        model(xyz * 100.0, normals)
    assert isinstance(e.value, UnitsError) and isinstance(e.value, ConfigError)
    bad = xyz.clone()
    bad[0, 3, 1] = float("nan")
    with pytest.raises(PointNetInputError, match="finite"):
        model(bad, normals)
    with pytest.raises(PointNetInputError, match="shape"):
        model(xyz, normals[:, :-1])
    with pytest.raises(PointNetInputError, match=r"\(B, N, 3\)"):
        model(xyz[0], normals[0])


def test_score_loss_is_mse():
    s = torch.tensor([[0.2, 0.9, 0.5]])
    y = torch.tensor([[0.0, 1.0, 1.0]])
    assert float(score_loss(s, y)) == pytest.approx((0.04 + 0.01 + 0.25) / 3)
    with pytest.raises(PointNetInputError):
        score_loss(s, y[:, :2])


def test_score_loss_counts_only_tested_points_over_the_whole_batch():
    s = torch.tensor([[0.2, 0.9, 0.5], [0.3, 0.1, 0.7]])
    y = torch.tensor([[0.0, 1.0, 1.0], [1.0, 0.0, 0.0]])
    tested = torch.tensor([[True, False, True], [False, False, True]])
    # squared errors of the tested points over all six points
    assert float(score_loss(s, y, tested)) == pytest.approx((0.04 + 0.25 + 0.49) / 6)
    # an untested point's score moves nothing, a tested one's does
    s2 = s.clone()
    s2[0, 1] = 0.0
    assert float(score_loss(s2, y, tested)) == float(score_loss(s, y, tested))
    s2[0, 0] = 0.9
    assert float(score_loss(s2, y, tested)) > float(score_loss(s, y, tested))
    with pytest.raises(PointNetInputError, match="tested mask"):
        score_loss(s, y, tested[:, :2])


def test_configs_validate_and_round_trip():
    assert get_config("paper") is PAPER and get_config("small") is SMALL
    assert [sa.npoint for sa in PAPER.sa] == [5120, 1024, 256]
    assert [sa.radius for sa in PAPER.sa] == [0.02, 0.08, 0.2]
    assert PAPER.fp == ((1024, 1024), (512, 512), (256, 256, 256))
    for cfg in (PAPER, SMALL):
        assert PointNetConfig.from_dict(cfg.to_dict()) == cfg
        # a JSON record has lists where the config has tuples
        from_json = PointNetConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
        assert from_json == cfg and hash(from_json) == hash(cfg)
    with pytest.raises(ConfigError, match="unknown"):
        get_config("large")
    with pytest.raises(ConfigError, match="feature propagation"):
        dataclasses.replace(SMALL, fp=SMALL.fp[:2])
    with pytest.raises(ConfigError, match="metres"):
        dataclasses.replace(SMALL, sa=(SetAbstractionConfig(512, 2.0, 32, (32,)), *SMALL.sa[1:]))


# ---------------------------------------------------------------- checkpoints


@pytest.fixture(scope="module")
def saved(trained_small, tmp_path_factory):
    model, opt, _ = trained_small
    path = tmp_path_factory.mktemp("ckpt") / "small.pt"
    save_checkpoint(
        path,
        model,
        load_cup("bellows_15mm"),
        "carmine",
        dataset=dict(scenes=[1, 2, 3], crops=20000, seed=5),
        training=TrainingState(epoch=3, step=30, optimizer=opt.state_dict()),
    )
    return path


def test_checkpoint_round_trip(saved, trained_small):
    model, opt, (xyz, normals, _) = trained_small
    ck = load_checkpoint(saved, expect_config="small", expect_cup="bellows_15mm")
    assert ck.config == SMALL and ck.cup == load_cup("bellows_15mm")
    assert ck.depth_model == "carmine"
    assert ck.dataset == dict(scenes=[1, 2, 3], crops=20000, seed=5)
    assert (ck.training.epoch, ck.training.step) == (3, 30)
    assert not ck.model.training
    with torch.no_grad():
        assert torch.equal(ck.model(xyz, normals), model(xyz, normals))
    # the optimizer resumes where it stood
    resumed = torch.optim.Adam(ck.model.parameters(), lr=5e-3)
    resumed.load_state_dict(ck.training.optimizer)
    s0, s1 = opt.state_dict()["state"][0], resumed.state_dict()["state"][0]
    assert torch.equal(s0["exp_avg"], s1["exp_avg"]) and s0["step"] == s1["step"]


def _payload(path) -> dict:
    return torch.load(path, weights_only=True)


def _write(path, payload) -> None:
    buf = io.BytesIO()
    torch.save(payload, buf)
    path.write_bytes(buf.getvalue())


def test_bad_checkpoints_are_refused(saved, tmp_path):
    with pytest.raises(CheckpointNotFoundError, match="no such file"):
        load_checkpoint(tmp_path / "none.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(saved.read_bytes()[: saved.stat().st_size // 2])
    with pytest.raises(CheckpointCorruptError, match="truncated"):
        load_checkpoint(truncated)
    text = tmp_path / "notes.pt"
    text.write_text("not a checkpoint at all\n")
    with pytest.raises(CheckpointCorruptError):
        load_checkpoint(text)
    plain = tmp_path / "plain.pt"
    _write(plain, dict(weights=torch.zeros(3)))
    with pytest.raises(CheckpointCorruptError, match="not a sim-suction PointNet checkpoint"):
        load_checkpoint(plain)
    newer = tmp_path / "newer.pt"
    _write(newer, {**_payload(saved), "format": "sim-suction-pointnet/99"})
    with pytest.raises(CheckpointVersionError, match=FORMAT):
        load_checkpoint(newer)
    with pytest.raises(CheckpointMismatchError, match="paper"):
        load_checkpoint(saved, expect_config="paper")
    with pytest.raises(CheckpointMismatchError, match="radius"):
        load_checkpoint(saved, expect_cup="bellows_25mm")
    edited = tmp_path / "edited.pt"
    p = _payload(saved)
    key = next(k for k in p["state_dict"] if k.endswith("linear.weight"))
    p["state_dict"][key] = p["state_dict"][key][:, :-1]
    _write(edited, p)
    with pytest.raises(CheckpointStateError, match="do not fit"):
        load_checkpoint(edited)
    p = _payload(saved)
    del p["state_dict"][key]
    _write(edited, p)
    with pytest.raises(CheckpointStateError, match="Missing"):
        load_checkpoint(edited)
    assert issubclass(CheckpointError, ConfigError)


def test_failed_save_leaves_the_previous_file(saved, trained_small, tmp_path):
    model = trained_small[0]
    path = tmp_path / "keep.pt"
    path.write_bytes(saved.read_bytes())
    before = path.read_bytes()
    with pytest.raises(ConfigError, match=r"dataset\[.bad.\] is a function"):
        save_checkpoint(path, model, load_cup(), "ideal", dataset=dict(bad=lambda: 0))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["keep.pt"]  # no temporary left
    with pytest.raises(ConfigError, match=r"dataset\['n'\] is a float64"):
        save_checkpoint(path, model, load_cup(), "ideal", dataset=dict(n=np.float64(2.0)))
    with pytest.raises(ConfigError, match="depth-model"):
        save_checkpoint(path, model, load_cup(), "kinect")
