"""What a policy sees comes from the sensor alone, and the ray-based policies survive a
structured-light camera's depth (issue 11)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import trimesh

from policy.layer import LayerConfig, poses, predict
from policy.observation import (
    IDEAL,
    SensorModel,
    make_observation,
    normals_from_depth,
    observation_from_scene,
    observation_from_view,
)
from policy.policies import AnalyticPolicy, get_policy, slope_tolerance
from policy.surface import observed_geometry
from sim.camera import View
from sim.cloud import backproject
from sim.depth_model import apply_depth_model
from sim.grasp import Grasps
from sim.scene_dir import read_scene
from sim.suction import seal
from sim.suction.cup import load_cup
from sim.suction.geometry import SceneGeometry
from tests.policy.conftest import box, raycast_view

CUP = load_cup("bellows_15mm")
CARMINE = SensorModel("carmine")


def _sense(view: View, seed: int) -> View:
    """``view`` as the Carmine model delivers it (depth only; masks stay)."""
    normals_cam = view.normals @ view.cam_to_world[:3, :3]
    rng = np.random.default_rng(seed)
    depth = apply_depth_model(view.depth, view.K, rng, normals_cam, view.rgb)
    return View(view.rgb, depth, view.seg, view.normals, view.K, view.cam_to_world)


def _carmine_copy(scene, dest):
    """A copy of a scene directory whose saved views carry Carmine depth and colour (the
    lead's ``sense_views``), recorded as such in scene.json; labels untouched."""
    from sim.depth_model import sensing_record
    from sim.scene_dir import sense_views

    out = shutil.copytree(scene, dest)
    rec = read_scene(out)
    views = [rec.view(i) for i in range(len(rec.view_paths()))]
    sense_views(views, np.random.default_rng([rec.meta["seed"], 2]))
    for p, v in zip(rec.view_paths(), views, strict=True):
        z = dict(np.load(p))
        z.update(depth=v.depth, rgb=v.rgb)
        np.savez_compressed(p, **z)
    meta = json.loads((out / "scene.json").read_text())
    meta["sensing"] = sensing_record("carmine")
    (out / "scene.json").write_text(json.dumps(meta))
    return out


@pytest.fixture(scope="module")
def carmine_scene(annotated_scene, tmp_path_factory):
    return _carmine_copy(annotated_scene, tmp_path_factory.mktemp("carmine") / "scene")


def test_sensor_model_comes_from_the_scene_record():
    from sim.depth_model import CarmineDepthConfig, sensing_record
    from sim.errors import ConfigError

    assert (
        SensorModel.from_sensing(None) is IDEAL
        and SensorModel.from_sensing(sensing_record("ideal")).exact
    )
    carmine = SensorModel.from_sensing(sensing_record("carmine"))
    assert carmine == CARMINE and carmine.depth == CarmineDepthConfig()
    z = np.array([0.6, 1.2])
    np.testing.assert_allclose(carmine.sigma(z), CarmineDepthConfig().sigma_measured(z))
    assert not IDEAL.sigma(z).any()
    with pytest.raises(ConfigError, match="use one of ideal, carmine"):
        SensorModel("kinect")


def _same(a, b):
    assert len(a) == len(b)
    for f in ("points", "normals", "instance", "rgb"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


@pytest.mark.parametrize("which", ["ideal", "carmine"])
def test_scene_views_are_observed_without_their_saved_normals(
    which, annotated_scene, carmine_scene, tmp_path
):
    scene = annotated_scene if which == "ideal" else carmine_scene
    garbage = shutil.copytree(scene, tmp_path / "garbage")
    rng = np.random.default_rng(0)
    for p in read_scene(garbage).view_paths():
        z = dict(np.load(p))
        z["normals"] = rng.normal(size=z["normals"].shape).astype(z["normals"].dtype)
        np.savez_compressed(p, **z)
    a, b = observation_from_scene(scene, 0), observation_from_scene(garbage, 0)
    _same(a, b)
    assert a.sensor.name == which
    # the normals are the depth image's, facing the camera
    to_cam = a.camera_position - a.points
    assert np.mean(np.sum(a.normals * to_cam, axis=1) > 0) > 0.999


def _grooved_plate():
    """A 20 x 20 cm plate, 1.5 cm thick, with a 5 mm deep, 4 mm wide groove along x at
    y = 0, seen from 0.7 m through the Carmine's focal length (570 px; the noise model's
    disparity steps depend on it), on a 320 x 240 window that holds the plate."""
    parts = [
        box([0.2, 0.2, 0.01], [0, 0, 0.005]),
        box([0.2, 0.098, 0.005], [0, 0.051, 0.0125]),
        box([0.2, 0.098, 0.005], [0, -0.051, 0.0125]),
    ]
    plate = trimesh.util.concatenate(parts)
    return raycast_view({1: plate}, [0.05, -0.15, 0.7], [0.0, 0.0, 0.0], 320, 240, 570.34)


@pytest.fixture(scope="module")
def plate():
    exact = _grooved_plate()
    return exact, _sense(exact, seed=3)


def _strain(obs, points):
    """Sim-Suction seal of candidates at the observed points nearest ``points``, judged as
    the analytic policy judges it."""
    idx = [int(np.argmin(np.linalg.norm(obs.points - p, axis=1))) for p in points]
    cand = poses(obs, np.array(idx), CUP.radius)
    geom = observed_geometry(obs, 1, cand.point_ids)
    return seal.simsuction_seal(geom, cand.grasps, CUP, slope_tolerance(obs, cand))


def test_noisy_plane_seals_while_a_groove_and_an_edge_do_not(plate):
    exact, noisy = plate
    flat = [[0.0, 0.06, 0.015], [0.04, -0.055, 0.015], [-0.05, 0.05, 0.015]]
    groove = [[0.0, 0.006, 0.015], [0.03, -0.006, 0.015]]  # the cup's rings cross it
    edge = [[0.092, 0.05, 0.015]]  # the plate's rim: the lip hangs over the table
    # read as exact depth, the Carmine's millimetre noise breaks every seal
    raw = _strain(observation_from_view(noisy, voxel=0.0, sensor=IDEAL), flat)
    assert not raw.ok.any() and (raw.reason == seal.DEFORMED).all()
    obs = observation_from_view(noisy, voxel=0.0, sensor=CARMINE)
    res = _strain(obs, flat + groove + edge)
    assert res.ok[:3].all(), res.reason
    assert (res.max_strain[:3] < 0.25 * CUP.deformation_threshold).all(), res.max_strain
    assert (res.reason[3:5] == seal.DEFORMED).all(), res.reason
    assert not res.ok[5]
    # the same verdicts on the exact surface
    ex = _strain(observation_from_view(exact, voxel=0.0), flat + groove + edge)
    assert ex.ok.tolist() == [True] * 3 + [False] * 3


def test_the_estimated_surface_resolves_what_the_sensor_says(plate):
    exact, noisy = plate
    obs = observation_from_view(noisy, voxel=0.0, sensor=CARMINE)
    est, truth = obs.view.depth, exact.depth
    # away from the plate's rim and the groove's walls
    _, v = np.mgrid[0 : truth.shape[0], 0 : truth.shape[1]]
    pts, _ = backproject(truth, exact.K, exact.cam_to_world)
    p = pts.reshape(*truth.shape, 3)
    inner = (
        (est > 0)
        & (np.abs(p[..., 0]) < 0.08)
        & (np.abs(p[..., 1]) < 0.08)
        & (np.abs(p[..., 1]) > 0.01)
        & (exact.seg == 1)
    )
    err = (est - truth)[inner]
    raw = (noisy.depth - truth)[inner & (noisy.depth > 0)]
    assert inner.sum() > 10000
    assert np.std(err) < np.std(raw) / 3
    assert abs(np.mean(err)) < 2e-4  # no bias: a plane fit, not a blur towards the camera
    # the sigma each pixel carries is the scatter actually left (within a factor 1.5)
    ratio = np.std(err / obs.surface.sigma[inner])
    assert 0.67 < ratio < 1.5, ratio


def test_ideal_depth_scores_are_unchanged(box_and_sphere):
    """The scores recorded before the sensor-aware surface (normals from the depth image
    already): exact depth takes the same path as before, bit for bit."""
    _, view = box_and_sphere
    obs = observation_from_view(view, voxel=0.0)
    assert obs.sensor.exact and not obs.surface.sigma.any()
    np.testing.assert_array_equal(obs.view.depth, view.depth)
    want = {
        "analytic": [0.954404, 0.921309, 0.896666, 0.892462, 0.87824, 0.861113],
        "baseline": [0.999564, 0.933498, 0.999552, 0.999527, 0.999503, 0.999485],
        "dexnet": [0.599999, 0.0, 0.599999, 0.599999, 0.599999, 0.599999],
    }
    for name, top in want.items():
        pred = predict(obs, get_policy(name), CUP, LayerConfig(per_object=24))
        assert len(pred) == 28
        # 1e-5: the recorded digits move with the libraries' versions (numpy 2.4.6, scipy
        # 1.17.1, trimesh 5.2.5 on a fresh set-up moved two analytic scores by 9e-6);
        # the sensor-aware surface changing exact depth moves them by far more
        np.testing.assert_allclose(pred.scores[:6], top, atol=1e-5, err_msg=name)


def test_ideal_scene_view_is_what_its_depth_image_gives(annotated_scene):
    """On a real (ideal) scene the observation is the back-projected depth with its own
    normals, nothing filtered: what the policies saw before the sensor-aware surface."""
    obs = observation_from_scene(annotated_scene, 0)
    v = read_scene(annotated_scene).view(0)
    pts, valid = backproject(v.depth, v.K, v.cam_to_world)
    nrm = normals_from_depth(v.depth, v.K, v.cam_to_world).reshape(-1, 3)
    crop = obs.crop
    valid &= np.all((pts >= crop[0]) & (pts <= crop[1]), axis=1)
    ref = make_observation(
        pts[valid],
        nrm[valid],
        v.seg.reshape(-1)[valid],
        v.rgb.reshape(-1, 3)[valid],
        camera_position=v.cam_to_world[:3, 3],
        voxel=0.002,
    )
    _same(obs, ref)
    np.testing.assert_array_equal(obs.view.depth, v.depth)


def test_carmine_frame_of_a_real_scene_has_sealing_grasps(carmine_scene):
    obs = observation_from_scene(carmine_scene, 0)
    assert obs.sensor.name == "carmine" and obs.surface.sigma.max() > 0
    for name in ("analytic", "dexnet"):
        pred = predict(obs, get_policy(name), CUP, LayerConfig(per_object=16))
        assert len(pred) and pred.scores[0] > 0.5, name
        assert (pred.scores > 0).sum() >= 3, name


def _ball(seed: int):
    """An 8 cm ball on a table seen from 0.7 m above through the Carmine's focal length,
    exact and as the Carmine model delivers it."""
    ball = trimesh.creation.icosphere(subdivisions=5, radius=0.04)
    ball.apply_translation([0.0, 0.0, 0.04])
    meshes = {0: box([0.4, 0.4, 0.01], [0, 0, -0.005]), 1: ball}
    exact = raycast_view(meshes, [0.05, -0.05, 0.7], [0.0, 0.0, 0.0], 320, 240, 570.34)
    return exact, _sense(exact, seed)


@pytest.mark.parametrize("seed", [0, 1])
def test_dexnet_seals_on_a_noisy_ball_as_on_the_exact_one(seed):
    """The frame found dead in Table IV: on a small convex object every chord of the
    8-spring pyramid lies a fraction of a millimetre under the surface, so that the
    sensor's noise alone made every cone 'collide' with it (0 of 16 sealed before)."""
    exact, noisy = _ball(seed)
    sealing = []
    for view, sensor in ((exact, IDEAL), (noisy, CARMINE)):
        obs = observation_from_view(view, voxel=0.0, sensor=sensor)
        pred = predict(obs, get_policy("dexnet"), CUP, LayerConfig(per_object=16))
        on_ball = pred.grasps.object_id == 1
        assert on_ball.sum() == 16
        sealing.append(int((pred.scores[on_ball] > 0.5).sum()))
    assert sealing[0] >= 6 and sealing[1] >= sealing[0] - 3, sealing


def test_small_dropouts_inside_a_surface_are_filled_and_shadows_are_not(plate):
    exact, noisy = plate
    depth = noisy.depth.copy()
    seg = exact.seg
    ys, xs = np.nonzero(seg == 1)
    cy, cx = int(np.median(ys)), int(np.median(xs))
    depth[cy + 30 : cy + 33, cx - 40 : cx - 37] = 0  # a 3 x 3 dropout on the plate
    depth[cy + 30 : cy + 35, cx + 40 : cx + 45] = 0  # 5 x 5: more than max_hole_px
    # a 3 x 3 hole on the plate's rim, half on the table: a shadow, not a dropout
    rim = int(xs.max())
    depth[cy - 1 : cy + 2, rim - 1 : rim + 2] = 0
    from policy.surface import DepthFilterConfig, estimate_surface

    est = estimate_surface(depth, exact.K, seg, CARMINE)
    filled = est.depth[cy + 30 : cy + 33, cx - 40 : cx - 37]
    truth = exact.depth[cy + 30 : cy + 33, cx - 40 : cx - 37]
    assert (filled > 0).all()
    np.testing.assert_allclose(filled, truth, atol=3 * est.sigma.max())
    assert (est.depth[cy + 31 : cy + 34, cx + 41 : cx + 44] == 0).all()
    assert (est.depth[cy - 1 : cy + 2, rim - 1 : rim + 2] == 0).all()
    none = estimate_surface(depth, exact.K, seg, CARMINE, DepthFilterConfig(max_hole_px=0))
    assert (none.depth[cy + 31, cx - 39] == 0).all()


def _lying_bottle(r: float = 0.04, h: float = 0.12) -> trimesh.Trimesh:
    """The generator's bottle without its neck: a body of radius ``r`` and a cone shoulder
    (height 1.2 r, so it meets the body at a 40 degree crease), lying along +x on z = 0
    with the crease at x = h / 2."""
    body = trimesh.creation.cylinder(radius=r, height=h, sections=128)
    body.apply_translation([0, 0, h / 2])
    shoulder = trimesh.creation.cone(radius=0.999 * r, height=1.2 * r, sections=128)
    shoulder.apply_translation([0, 0, h - 0.001])
    m = trimesh.boolean.union([body, shoulder])
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    m.apply_translation([-h / 2, 0, r])
    return m


def _sensed_bottle(seed: int, spots) -> tuple:
    """The lying bottle seen by a Carmine (noise ``seed``), candidates at the observed
    points nearest ``spots``, and the true seal of the same cups cast along their approach
    onto the exact meshes."""
    bottle = _lying_bottle()
    ground = box([0.4, 0.4, 0.01], [0, 0, -0.005])
    exact = raycast_view({1: bottle, 2: ground}, [0.0, -0.15, 0.75], [0, 0, 0], 320, 240, 570.34)
    obs = observation_from_view(_sense(exact, seed), voxel=0.0, sensor=CARMINE)
    idx = [int(np.argmin(np.linalg.norm(obs.points - p, axis=1))) for p in spots]
    cand = poses(obs, np.array(idx), CUP.radius)
    g = cand.grasps
    a = g.rotation[:, :, 0]
    true_geom = SceneGeometry({1: bottle, 2: ground})
    hits = true_geom.cast(g.position - 0.03 * a, a)
    on_truth = Grasps(g.object_id, g.position + (hits.t[:, None] - 0.03) * a, g.rotation)
    return obs, cand, seal.simsuction_seal(true_geom, on_truth, CUP)


@pytest.mark.parametrize("seed", [3, 4])
def test_a_bottles_shoulder_rounded_off_by_the_estimate_is_no_grasp(seed):
    """Level-2 no seals (issue 17): grasps on a bottle's body within a lip radius of its
    shoulder fail on the true mesh (strain 0.3-0.5), but the Carmine estimate rounds the
    40 degree crease over its fitting window, so the analytic policy's seal, with its
    noise allowance, passed them. The lip's hits depart from their quadric by more than
    the estimate's noise explains there (:data:`policy.policies.ROUGH_SIGMAS`): now they
    score 0, and the body away from the shoulder still seals."""
    # on the body's top line: 8 cm and 6 cm from the crease, then 10 and 12 mm from it
    spots = [[-0.02, 0, 0.08], [0.0, 0, 0.08], [0.05, 0, 0.08], [0.048, 0, 0.08]]
    obs, cand, truth = _sensed_bottle(seed, spots)
    assert truth.ok.tolist() == [True, True, False, False], truth.max_strain
    before = AnalyticPolicy(rough_sigmas=np.inf).score(obs, cand, CUP)
    assert (before > 0.5).all(), before  # what the policy believed without the test
    now = AnalyticPolicy().score(obs, cand, CUP)
    assert (now[:2] > 0.5).all() and (now[2:] == 0).all(), now


@pytest.mark.parametrize("seed", [5, 6])
def test_a_shoulder_just_past_the_lip_is_judged_on_a_wider_ring(seed):
    """The lip 14 mm from the bottle's shoulder (its 15 mm radius crossing the crease by
    1 mm) fails on the true mesh, but the estimate spreads the crease into a gentle bend
    that a quadric over the lip's hits still fits: with the roughness judged on the lip alone
    (``rough_margin=0``, the default) it passes. Judged on a ring 3 mm wider
    (``rough_margin=0.003``) it scores 0, while the body 22 mm and more from the shoulder
    still seals."""
    spots = [[0.0, 0, 0.08], [0.038, 0, 0.08], [0.046, 0, 0.08]]  # 60, 22, 14 mm off
    obs, cand, truth = _sensed_bottle(seed, spots)
    assert truth.ok.tolist() == [True, True, False], truth.max_strain
    lip_only = AnalyticPolicy(rough_margin=0.0).score(obs, cand, CUP)
    assert (lip_only > 0.5).all(), lip_only
    wider = AnalyticPolicy(rough_margin=0.003).score(obs, cand, CUP)
    assert (wider[:2] > 0.5).all() and wider[2] == 0, wider
