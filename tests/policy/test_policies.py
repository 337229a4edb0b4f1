"""The three training-free policies on geometry whose answer is known, and Dex-Net's wrench
model against a numerical QP."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from policy.layer import LayerConfig, poses, predict
from policy.observation import observation_from_view
from policy.policies import get_policy
from policy.wrench import resists
from sim.suction.cup import load_cup

CUP = load_cup("bellows_15mm")


@pytest.fixture(scope="module")
def obs(box_and_sphere):
    _, view = box_and_sphere
    return observation_from_view(view, voxel=0.0)


def nearest(obs, p):
    return int(np.argmin(np.linalg.norm(obs.points - np.asarray(p), axis=1)))


@pytest.mark.parametrize("name", ["analytic", "baseline", "dexnet"])
def test_flat_box_top_beats_box_edge_and_sphere_side(obs, name):
    top = nearest(obs, [0.0, 0.0, 0.05])
    edge = nearest(obs, [0.05, 0.0, 0.05])  # on the box's top edge
    side = nearest(obs, [0.12 + 0.03 * np.sin(0.9), 0.0, 0.03 + 0.03 * np.cos(0.9)])
    cand = poses(obs, np.array([top, edge, side]), CUP.radius)
    order = [int(np.nonzero(cand.index == i)[0][0]) for i in (top, edge, side)]
    s = get_policy(name).score(obs, cand, CUP)[order]
    assert s[0] > s[1] and s[0] > s[2], s
    assert s[0] > 0.5


def test_predict_ranks_one_best_grasp_per_object_on_the_box_top(obs):
    pred = predict(obs, get_policy("analytic"), CUP, LayerConfig(per_object=24))
    assert pred.n_best == 2 and set(pred.grasps.object_id[:2]) == {1, 2}
    best_box = int(np.nonzero(pred.grasps.object_id[:2] == 1)[0][0])
    assert abs(pred.grasps.position[best_box, 2] - 0.05) < 1e-3  # on the top face
    assert np.allclose(pred.grasps.approach[best_box], [0, 0, -1], atol=1e-3)
    assert np.all(np.diff(pred.scores[pred.n_best :]) <= 1e-9)  # next-best by score


def test_per_object_stage_counts_add_up_and_say_why_an_object_got_nothing(obs):
    from policy.layer import no_grasp_reason

    pred = predict(obs, get_policy("analytic"), CUP, LayerConfig(per_object=24, min_score=0.9))
    per = pred.per_object
    assert set(per) == {1, 2}
    for k in ("candidates", "on_ground", "near_neighbour", "below_min_score"):
        assert sum(c[k] for c in per.values()) == pred.counts[k], k
    assert sum(c["ranked"] for c in per.values()) >= len(pred)  # ranked before the NMS
    ranked = set(pred.grasps.object_id.tolist())
    for oid, c in per.items():
        assert (c["ranked"] > 0) == (oid in ranked)
    # a seal on noisy depth never scores a perfect 1: nothing passes, and the reason says so
    none = predict(obs, get_policy("analytic"), CUP, LayerConfig(per_object=24, min_score=1.0))
    assert len(none) == 0
    assert all("below the minimum score" in no_grasp_reason(c) for c in none.per_object.values())
    wide = predict(obs, get_policy("analytic"), CUP, LayerConfig(per_object=24, margin=0.5))
    dropped = [c for c in wide.per_object.values() if c["ranked"] == 0]
    assert dropped  # the box: every candidate has the sphere within half a metre
    assert all("dropped by the safety margins" in no_grasp_reason(c) for c in dropped)


def _qp_residual(w, r, mu, V, kappa):
    """min ||a + w||^2 over the suction contact wrench set, by SLSQP."""
    s3, s2 = np.sqrt(3), np.sqrt(2)
    lim = np.pi * r * kappa

    def cons(a):
        fx, fy, fz, tx, ty, tz = a
        fn = fz + V
        return np.array(
            [
                fn,
                mu * fn - s3 * fx,
                mu * fn + s3 * fx,
                mu * fn - s3 * fy,
                mu * fn + s3 * fy,
                r * mu * fn - s3 * tz,
                r * mu * fn + s3 * tz,
                lim - s2 * tx,
                lim + s2 * tx,
                lim - s2 * ty,
                lim + s2 * ty,
            ]
        )

    res = minimize(
        lambda a: np.sum((a + w) ** 2),
        np.zeros(6),
        constraints=[{"type": "ineq", "fun": cons}],
        method="SLSQP",
        options=dict(ftol=1e-14, maxiter=500),
    )
    return res.fun


def test_closed_form_wrench_resistance_matches_the_qp():
    rng = np.random.default_rng(3)
    r, mu, V, kappa = 0.015, 0.5, 250.0, 0.005
    n_yes = n_no = 0
    for _ in range(60):
        w = rng.normal(0, 1, 6) * [30, 30, 200, 1e-4, 1e-4, 0.5]
        closed = bool(resists(w, r, mu, V, kappa))
        q = _qp_residual(w, r, mu, V, kappa)
        if q < 1e-14:  # the QP reaches zero: resisted
            assert closed, w
            n_yes += 1
        elif q > 1e-9:  # clearly outside the wrench set (in between: solver tolerance)
            assert not closed, w
            n_no += 1
    assert n_yes >= 10 and n_no >= 10  # both outcomes are exercised


def test_weight_under_the_cup_is_resisted_and_an_offset_one_is_not():
    from policy.wrench import gravity_wrench
    from sim.grasp import frame_from_approach

    rot = frame_from_approach(np.array([[0.0, 0.0, -1.0]]))[0]
    p = np.array([0.0, 0.0, 0.1])
    below = gravity_wrench(rot, p, p - [0, 0, 0.03], 0.5)
    aside = gravity_wrench(rot, p, p + [0.03, 0, -0.03], 0.5)
    assert resists(below, 0.015, 0.5, 250.0, 0.005)
    assert not resists(aside, 0.015, 0.5, 250.0, 0.005)
