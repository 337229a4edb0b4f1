"""The policy layer: input checks, Darboux poses, safety margins, ranking."""

from __future__ import annotations

import numpy as np
import pytest

from policy.layer import (
    KEPT,
    NEAR_NEIGHBOUR,
    ON_GROUND,
    Candidates,
    LayerConfig,
    poses,
    rank,
    safety_margin,
)
from policy.observation import ObservationError, make_observation
from sim.errors import UnitsError
from sim.grasp import Grasps, frame_from_approach
from sim.suction.cup import load_cup

CUP = load_cup("bellows_15mm")


def plane(n=40, z=0.05, normal=(0.0, 0.0, 1.0), inst=1, centre=(0.0, 0.0)):
    g = np.linspace(-0.04, 0.04, n)
    x, y = np.meshgrid(g + centre[0], g + centre[1])
    pts = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)
    return pts, np.tile(normal, (len(pts), 1)), np.full(len(pts), inst)


def test_nonfinite_points_are_dropped_and_counted():
    pts, nrm, inst = plane()
    pts[:7] = np.nan
    pts[7, 2] = np.inf
    obs = make_observation(pts, nrm, inst)
    assert obs.dropped_nonfinite == 8 and len(obs) == len(pts) - 8
    assert np.all(np.isfinite(obs.points))


def test_empty_small_and_centimetre_clouds_are_refused():
    with pytest.raises(ObservationError, match="valid points"):
        make_observation(np.zeros((0, 3)))
    with pytest.raises(ObservationError, match="valid points"):
        make_observation(np.random.default_rng(0).random((10, 3)))
    pts, nrm, inst = plane()
    with pytest.raises(UnitsError, match="centimetres"):
        make_observation(pts * 100 * 10, nrm, inst)  # a 80 cm patch read as cm -> 80 m
    with pytest.raises(ObservationError, match="shape"):
        make_observation(np.zeros((100, 2)))


def test_missing_normals_are_estimated_towards_the_camera():
    pts, _, inst = plane()
    obs = make_observation(pts, None, inst, camera_position=[0, 0, 1.0])
    assert np.allclose(obs.normals[:, 2], 1.0, atol=1e-3)
    obs = make_observation(pts, None, inst, camera_position=[0, 0, -1.0])
    assert np.allclose(obs.normals[:, 2], -1.0, atol=1e-3)


def test_darboux_pose_of_a_plane_point_approaches_along_the_negative_normal():
    n = np.array([0.0, 0.6, 0.8])
    pts, _, inst = plane()
    # tilt the plane so its normal is n
    from sim.grasp import frame_from_approach as ffa

    r = ffa(n[None])[0]  # columns: n, t1, t2
    local = pts - [0, 0, 0.05]
    tilted = local[:, 0:1] * r[:, 1] + local[:, 1:2] * r[:, 2] + [0, 0, 0.05]
    obs = make_observation(tilted, np.tile(n, (len(pts), 1)), inst)
    cand = poses(obs, np.array([len(pts) // 2 + 20]), CUP.radius)
    a = cand.grasps.approach[0]
    assert np.allclose(a, -n, atol=1e-6)
    rot = cand.grasps.rotation[0]
    assert np.allclose(rot.T @ rot, np.eye(3), atol=1e-6) and np.linalg.det(rot) > 0


def test_safety_margin_removes_a_candidate_next_to_a_neighbour():
    p1, n1, i1 = plane(inst=1, centre=(0.01, 0.0))  # x in [-0.03, 0.05]
    # a second object whose edge (x = -0.04) lies 5 mm beyond the cup rim of the left
    # candidate (rim at x = -0.035) and far from the right one
    p2, n2, i2 = plane(inst=2, centre=(-0.08, 0.0))
    ground = plane(n=30, z=0.0, inst=0)
    ground = (ground[0] * 3, ground[1], ground[2])
    obs = make_observation(
        np.concatenate([p1, p2, ground[0]]),
        np.concatenate([n1, n2, ground[1]]),
        np.concatenate([i1, i2, ground[2]]),
    )
    top = frame_from_approach(np.tile([[0.0, 0.0, -1.0]], (3, 1)))
    g = Grasps([1, 1, 1], [[-0.02, 0, 0.05], [0.03, 0, 0.05], [0.02, 0.0, 0.001]], top)
    why = safety_margin(obs, Candidates(np.arange(3), g), CUP, LayerConfig(margin=0.01))
    assert why[0] == NEAR_NEIGHBOUR  # neighbour 5 mm outside the rim, margin 10 mm
    assert why[1] == KEPT  # 70 mm away
    assert why[2] == ON_GROUND
    # with a 2 mm margin the neighbour is out of reach
    why = safety_margin(obs, Candidates(np.arange(3), g), CUP, LayerConfig(margin=0.002))
    assert why[0] == KEPT


def _margin_scene(neighbour_z: float, neighbour_x: float):
    """A box top (object 1, z = 5 cm, x in [-0.03, 0.05]) and a neighbour patch (object 2)
    at height ``neighbour_z`` whose edge is at ``neighbour_x``; one top-down candidate on
    the box at x = -0.02 (cup rim at x = -0.035)."""
    p1, n1, i1 = plane(inst=1, centre=(0.01, 0.0))
    p2, n2, i2 = plane(inst=2, z=neighbour_z, centre=(neighbour_x - 0.04, 0.0))
    obs = make_observation(np.concatenate([p1, p2]), np.concatenate([n1, n2]), np.r_[i1, i2])
    top = frame_from_approach(np.array([[0.0, 0.0, -1.0]]))
    return obs, Candidates(np.arange(1), Grasps([1], [[-0.02, 0.0, 0.05]], top))


def test_a_neighbour_below_the_contact_plane_is_out_of_the_cups_way():
    """1 mm outside the rim but 1.5 cm lower: the cup comes down to the contact plane and
    never reaches it. Balls centred on the axis (the previous rule, radius = cup radius +
    margin = 2.5 cm) reached under the plane and dropped the candidate."""
    obs, cand = _margin_scene(neighbour_z=0.035, neighbour_x=-0.036)
    assert safety_margin(obs, cand, CUP, LayerConfig(margin=0.01))[0] == KEPT
    # level with the contact it is in the margin
    obs, cand = _margin_scene(neighbour_z=0.05, neighbour_x=-0.04)
    assert safety_margin(obs, cand, CUP, LayerConfig(margin=0.01))[0] == NEAR_NEIGHBOUR


def test_a_neighbour_beside_the_tool_drops_the_candidate():
    """A taller neighbour whose top (z = 12 cm) lies 2.5 cm from the axis: beside the rigid
    tool (radius 2 cm + 1 cm margin), 7 cm above the contact, outside the cup's cylinder
    (1.5 + 1 cm)."""
    obs, cand = _margin_scene(neighbour_z=0.12, neighbour_x=-0.045)
    assert safety_margin(obs, cand, CUP, LayerConfig(margin=0.01))[0] == NEAR_NEIGHBOUR
    # 4 cm from the axis it clears the tool
    obs, cand = _margin_scene(neighbour_z=0.12, neighbour_x=-0.06)
    assert safety_margin(obs, cand, CUP, LayerConfig(margin=0.01))[0] == KEPT


def test_ranking_best_per_object_then_next_best_deterministic():
    pos = np.array(
        [[0, 0, 0], [0.05, 0, 0], [0.001, 0, 0], [0.2, 0, 0], [0.25, 0, 0], [0.5, 0, 0]], float
    )
    oid = np.array([1, 1, 1, 2, 2, 3])
    scores = np.array([0.9, 0.8, 0.95, 0.7, 0.7, 0.1])
    g = Grasps(oid, pos, np.tile(np.eye(3), (6, 1, 1)))
    order, n_best = rank(g, scores, nms_radius=0.01)
    # 2 suppressed by 0 (1 mm apart)? no: 2 is better, so 0 is suppressed by 2
    assert n_best == 3
    assert list(order[:3]) == [2, 3, 5]  # best of objects 1, 2, 3 by score
    assert list(order[3:]) == [1, 4]  # next-best by score, ties by index; 0 suppressed
    again, _ = rank(g, scores, nms_radius=0.01)
    assert list(again) == list(order)
    order0, _ = rank(g, scores, nms_radius=0.0)
    assert 0 in order0
