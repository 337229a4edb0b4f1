"""The pointnet policy: crops that cover the cloud, batched scoring equal to the network on
those crops, the layer end to end, the affordance picture, and bad checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from typer.testing import CliRunner

from policy.layer import LayerConfig, predict
from policy.observation import observation_from_view
from policy.pointnet import PointNetConfig, SetAbstractionConfig, build_model
from policy.pointnet.checkpoint import (
    CheckpointMismatchError,
    CheckpointNotFoundError,
    save_checkpoint,
)
from policy.pointnet.infer import SHIPPED_CHECKPOINT, InferenceConfig, PointNetScorer, crop_cover
from policy.policies import PointNetPolicy, get_policy
from sim.errors import ConfigError
from sim.suction.cup import load_cup

CUP = load_cup("bellows_15mm")
#: the small config's structure, narrower and sparser: what is tested is the plumbing
TINY = PointNetConfig(
    name="tiny",
    sa=(SetAbstractionConfig(128, 0.02, 16, (16,)), SetAbstractionConfig(32, 0.1, 16, (32,))),
    fp=((32,), (16,)),
    head=(16,),
)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    """A randomly initialised tiny network saved as a checkpoint trained on 6000-point crops."""
    path = tmp_path_factory.mktemp("pn") / "random.pt"
    model = build_model(TINY, seed=3)
    return save_checkpoint(path, model, CUP, "carmine", dataset=dict(points_per_crop=6000))


@pytest.fixture(scope="module")
def obs(box_and_sphere):
    _, view = box_and_sphere
    return observation_from_view(view, voxel=0.004)


def test_crop_cover_reads_every_target_from_a_crop_that_holds_it_inwardly():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.2, 0.2, (3000, 3)) * [1, 1, 0.1]
    targets = rng.choice(3000, 400, replace=False)
    k, interior = 500, 0.85
    cover = crop_cover(pts, targets, k, interior)
    tree = cKDTree(pts)
    assert len(cover.crops) > 1
    for crop in cover.crops:
        # each crop is the K nearest points of its centre (its first point)
        _, idx = tree.query(pts[crop[0]], k=k)
        assert set(idx) == set(crop)
    for t, target in enumerate(targets):
        crop = cover.crops[cover.crop_of[t]]
        assert crop[cover.slot[t]] == target
        r = np.linalg.norm(pts[crop] - pts[crop[0]], axis=1)
        assert r[cover.slot[t]] <= interior * r.max() + 1e-12


def test_small_cloud_is_one_crop_of_every_point():
    pts = np.random.default_rng(1).normal(size=(50, 3)) * 0.05
    cover = crop_cover(pts, np.array([3, 7]), 100, 0.5)
    assert len(cover.crops) == 1 and np.array_equal(cover.crops[0], np.arange(50))
    assert list(cover.slot) == [3, 7]


def test_batched_scores_equal_the_network_on_each_crop(ckpt, obs):
    scorer = PointNetScorer(ckpt, CUP, InferenceConfig(batch=3, device="cpu"))
    assert scorer.points == 6000  # the checkpoint's training crops
    assert len(obs) > 3 * scorer.points
    targets = np.arange(0, len(obs), 7)
    s = scorer.score_points(obs.points, obs.normals, targets)
    assert s.shape == (len(targets),) and np.all((s >= 0) & (s <= 1))
    cover = crop_cover(obs.points, np.arange(len(obs)), scorer.points, 0.85)
    model = scorer.checkpoint.model
    for t in (0, len(targets) // 2, len(targets) - 1):
        crop = cover.crops[cover.crop_of[targets[t]]]
        with torch.inference_mode():
            one = model(
                torch.from_numpy(obs.points[crop][None]), torch.from_numpy(obs.normals[crop][None])
            )[0]
        assert s[t] == pytest.approx(float(one[cover.slot[targets[t]]]), abs=1e-5)
    again = PointNetScorer(ckpt, CUP, InferenceConfig(batch=1, device="cpu"))
    np.testing.assert_allclose(again.score_points(obs.points, obs.normals, targets), s, atol=1e-5)


def test_pointnet_runs_the_whole_layer(ckpt, obs):
    bare = get_policy("pointnet", checkpoint=str(ckpt), device="cpu", lip_support=False)
    pred = predict(obs, bare, CUP, LayerConfig(per_object=16))
    assert pred.policy == "pointnet" and len(pred) > 0 and pred.n_best == 2
    assert np.all(np.diff(pred.scores[pred.n_best :]) <= 1e-6)
    aff = bare.affordance(obs, CUP)
    assert aff.shape == (len(obs),)
    np.testing.assert_allclose(aff[pred.index], pred.scores, atol=1e-5)


def test_pointnet_scores_0_where_the_lip_runs_off_the_object(ckpt, obs):
    """The default policy keeps the network's score where the cup's lip lies on its
    object's observed surface and gives 0 where a seal ray runs off it or onto another
    object, whatever the network says; the bare network scores those spots too."""
    from policy.layer import KEPT, candidate_points, poses, safety_margin
    from policy.surface import observed_geometry
    from sim.suction import seal

    cfg = LayerConfig(per_object=48)
    cand = poses(obs, candidate_points(obs, CUP, cfg), CUP.radius, cfg.ground_tol)
    cand = cand.subset(safety_margin(obs, cand, CUP, cfg) == KEPT)
    bare = get_policy("pointnet", checkpoint=str(ckpt), device="cpu", lip_support=False)
    net = bare.score(obs, cand, CUP)
    full = get_policy("pointnet", checkpoint=str(ckpt), device="cpu").score(obs, cand, CUP)
    why = seal.simsuction_seal(observed_geometry(obs, 1, cand.point_ids), cand.grasps, CUP).reason
    off = np.isin(why, (seal.MISS, seal.OTHER_OBJECT))
    assert off.any() and (~off).any(), "the scene should have candidates of both kinds"
    assert (net[off] > 0).any()  # the bare network does not see the boundary by itself
    np.testing.assert_array_equal(full[off], 0.0)
    np.testing.assert_allclose(full[~off], net[~off], atol=1e-6)


def test_bad_checkpoints_are_clear(tmp_path, ckpt, obs, monkeypatch):
    import policy.pointnet.infer as infer

    monkeypatch.setattr(infer, "SHIPPED_CHECKPOINT", tmp_path / "absent.pt")
    with pytest.raises(CheckpointNotFoundError, match="shipped checkpoint .* --checkpoint"):
        PointNetPolicy().scorer(CUP)
    with pytest.raises(CheckpointMismatchError, match="trained for cup"):
        PointNetPolicy(checkpoint=str(ckpt)).scorer(load_cup("bellows_25mm"))
    with pytest.raises(ConfigError, match="a checkpoint is for --policy pointnet"):
        get_policy("analytic", checkpoint=str(ckpt))
    from policy.evaluate import EvalConfig

    with pytest.raises(ConfigError, match="no pointnet among the policies"):
        EvalConfig(policies=("analytic",), checkpoint=str(ckpt))


def test_predict_cli_draws_the_affordance_map(ckpt, annotated_scene, tmp_path):
    from policy.cli import app

    out = tmp_path / "pics"
    res = CliRunner().invoke(
        app,
        [
            "predict",
            "--cloud",
            str(annotated_scene),
            "--policy",
            "pointnet",
            "--checkpoint",
            str(ckpt),
            "--device",
            "cpu",
            "--out",
            str(out),
            "--json",
        ],
    )
    assert res.exit_code in (0, 1), res.output
    doc = json.loads(res.stdout)
    assert doc["policy"] == "pointnet"
    assert (out / f"{annotated_scene.name}_pointnet_affordance.png").stat().st_size > 10_000
    bad = CliRunner().invoke(
        app,
        [
            "predict",
            "--cloud",
            str(annotated_scene),
            "--policy",
            "pointnet",
            "--checkpoint",
            str(tmp_path / "nope.pt"),
        ],
    )
    assert bad.exit_code == 2 and "no such file" in bad.output


@pytest.mark.skipif(
    not SHIPPED_CHECKPOINT.is_file(),
    reason="no checkpoint ships yet (issue 16): the ones trained so far fail this test",
)
def test_the_shipped_checkpoint_scores_a_box_top_above_its_edges(box_and_sphere):
    from policy.pointnet.checkpoint import load_checkpoint

    ck = load_checkpoint(SHIPPED_CHECKPOINT, expect_cup=CUP)  # loads, for the default cup
    assert ck.depth_model == "carmine" and ck.dataset["num_scenes"] >= 20
    meshes, view = box_and_sphere
    ob = observation_from_view(view, voxel=0.002)
    s = PointNetPolicy().affordance(ob, CUP)
    assert s.shape == (len(ob.points),) and np.all((s >= 0) & (s <= 1))
    p, box = ob.points, ob.instance == 1
    # the 10 x 10 cm top, 5 cm up: its middle (a cup fits), against its rim and sides
    top = box & (np.abs(p[:, 2] - 0.05) < 0.003)
    middle = top & (np.abs(p[:, :2]).max(1) < 0.03)
    edges = box & ~(top & (np.abs(p[:, :2]).max(1) < 0.042))
    assert middle.sum() > 100 and edges.sum() > 100
    assert np.median(s[middle]) > np.median(s[edges]) + 0.05, (
        np.median(s[middle]),
        np.median(s[edges]),
    )
