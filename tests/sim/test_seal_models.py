"""Seal and collision checks on hand-made geometry whose answer is known."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from sim.grasp import Grasps, frame_from_approach
from sim.suction import collision_check as cc
from sim.suction import seal
from sim.suction.collision_check import q_collision
from sim.suction.cup import load_cup
from sim.suction.geometry import SceneGeometry

CUP = load_cup("bellows_15mm")


def box(ext, centre):
    b = trimesh.creation.box(extents=ext)
    b.apply_translation(centre)
    return b


def top_grasp(x, y, z, oid=1):
    return Grasps([oid], [[x, y, z]], frame_from_approach(np.array([[0.0, 0.0, -1.0]])))


def both(geom, g, **kw):
    return seal.simsuction_seal(geom, g, CUP), seal.dexnet_seal(geom, g, CUP, **kw)


def test_flat_box_top_passes_both_models():
    geom = SceneGeometry({1: box([0.1, 0.1, 0.05], [0, 0, 0.025])})
    ss, dn = both(geom, top_grasp(0, 0, 0.05))
    assert ss.ok[0] and dn.ok[0]
    assert ss.max_strain[0] < 1e-3


def test_groove_between_dexnet_vertices_fools_dexnet_only():
    block = box([0.1, 0.1, 0.05], [0, 0, 0.025])
    groove = box([0.1, 0.003, 0.005], [0, 0, 0.05])
    groove.apply_transform(
        trimesh.transformations.rotation_matrix(np.pi / 8, [0, 0, 1])
    )  # 22.5 deg: between vertices
    grooved = trimesh.boolean.difference([block, groove], engine="manifold")
    geom = SceneGeometry({1: grooved})
    ss, dn = both(geom, top_grasp(0, 0, 0.05))
    assert not ss.ok[0] and ss.reason[0] == seal.DEFORMED
    assert dn.ok[0]  # the paper's Fig. 6a false positive


def test_hole_under_the_cup_fails_simsuction_and_dexnet_interior_option():
    block = box([0.1, 0.1, 0.05], [0, 0, 0.025])
    hole = trimesh.creation.cylinder(radius=0.004, height=0.2)
    geom = SceneGeometry({1: trimesh.boolean.difference([block, hole], engine="manifold")})
    g = top_grasp(0, 0, 0.05)
    ss, dn = both(geom, g)
    assert not ss.ok[0] and ss.reason[0] in (seal.MISS, seal.OTHER_OBJECT, seal.DEFORMED)
    assert dn.ok[0]  # only the perimeter is seen by default
    assert not seal.dexnet_seal(geom, g, CUP, check_interior=True).ok[0]


def test_cup_straddling_two_touching_boxes_fails_simsuction():
    geom = SceneGeometry(
        {1: box([0.06, 0.1, 0.05], [-0.03, 0, 0.025]), 2: box([0.06, 0.1, 0.05], [0.03, 0, 0.025])}
    )
    ss = seal.simsuction_seal(geom, top_grasp(-0.005, 0, 0.05), CUP)
    assert not ss.ok[0] and ss.reason[0] == seal.OTHER_OBJECT


def test_edge_candidate_fails():
    geom = SceneGeometry({1: box([0.1, 0.1, 0.05], [0, 0, 0.025])})
    ss, dn = both(geom, top_grasp(0.045, 0, 0.05))
    assert not ss.ok[0]
    assert not dn.ok[0]


def test_tilted_plane_strain_follows_the_cosine():
    geom = SceneGeometry({1: box([0.1, 0.1, 0.05], [0, 0, 0.025])})
    for deg, expect in ((10, True), (35, False)):
        a = np.array([[np.sin(np.radians(deg)), 0.0, -np.cos(np.radians(deg))]])
        g = Grasps([1], [[0, 0, 0.05]], frame_from_approach(a))
        r = seal.simsuction_seal(geom, g, CUP)
        assert r.ok[0] == expect
        assert r.max_strain[0] == pytest.approx(1 / np.cos(np.radians(deg)) - 1, rel=0.05)


def test_batched_result_matches_single_candidates():
    geom = SceneGeometry({1: box([0.1, 0.1, 0.05], [0, 0, 0.025])})
    xs = np.linspace(-0.049, 0.049, 9)
    g = Grasps(
        np.ones(9),
        np.stack([xs, np.zeros(9), np.full(9, 0.05)], 1),
        frame_from_approach(np.tile([[0.0, 0, -1]], (9, 1))),
    )
    batch = seal.simsuction_seal(geom, g, CUP).ok
    single = [seal.simsuction_seal(geom, g.subset([i]), CUP).ok[0] for i in range(9)]
    assert list(batch) == single
    assert batch[4] and not batch[0] and not batch[-1]


def test_tool_intersecting_a_neighbour_fails_collision():
    low = box([0.1, 0.1, 0.03], [0, 0, 0.015])
    geom_free = SceneGeometry({1: low})
    tower = box([0.04, 0.04, 0.2], [0.0, 0.0, 0.15])  # stands above the grasp point, not touching
    geom_blocked = SceneGeometry({1: low, 2: tower})
    g = top_grasp(0, 0, 0.03)
    assert q_collision(geom_free, g, CUP)[0]
    assert not q_collision(geom_blocked, g, CUP)[0]
    side = box([0.04, 0.04, 0.2], [0.035, 0, 0.131])  # swallows part of the tool outline whole
    assert not q_collision(SceneGeometry({1: low, 2: side}), g, CUP)[0]
    far = box([0.04, 0.04, 0.2], [0.2, 0, 0.13])
    assert q_collision(SceneGeometry({1: low, 2: far}), g, CUP)[0]
    assert cc.collision_check(geom_blocked, g, CUP).reason[0] == cc.HITS_OTHER


def test_collision_reasons_tell_ground_from_neighbour():
    low = box([0.1, 0.1, 0.03], [0, 0, 0.015])
    # a side grasp 1 cm above the ground: the 2 cm tool outline reaches into the ground
    side = Grasps([1], [[0.05, 0.0, 0.01]], frame_from_approach(np.array([[-1.0, 0.0, 0.0]])))
    r = cc.collision_check(SceneGeometry({1: low}), side, CUP)
    assert not r.ok[0] and r.reason[0] == cc.HITS_GROUND
    up = top_grasp(0, 0, 0.03)
    r = cc.collision_check(SceneGeometry({1: low}), up, CUP)
    assert r.ok[0] and r.reason[0] == cc.OK


def _bowl(r_in: float, wall: float = 0.006):
    """A spherical bowl open at the top (as sim.objects.procedural's), its centre at
    ``r_in + wall`` above the ground."""
    outer = trimesh.creation.icosphere(subdivisions=5, radius=r_in + wall)
    inner = trimesh.creation.icosphere(subdivisions=5, radius=r_in)
    cut = box([4 * r_in, 4 * r_in, 2 * r_in], [0, 0, 0.35 * (r_in + wall) + r_in])
    bowl = trimesh.boolean.difference([outer, inner, cut], engine="manifold")
    bowl.apply_translation([0, 0, r_in + wall])
    return bowl


@pytest.mark.parametrize("r_in", [0.044, 0.049, 0.069])
def test_the_cup_rests_on_its_lip_inside_a_bowl(r_in):
    """Inside a bowl the lip ring touches before the contact point (a sag of 1.6 to 2.6 mm
    for these radii): the bellows stand off by that much, they do not hit the bowl. The
    2 mm clearance alone put the bellows inside every bowl of under 56 mm radius."""
    z = 0.006  # the bowl's inside bottom, its centre at r_in + 0.006
    g = top_grasp(0, 0, z)
    geom = SceneGeometry({1: _bowl(r_in)})
    r = cc.collision_check(geom, g, CUP)
    assert r.ok[0], cc.REASONS[int(r.reason[0])]
    assert seal.simsuction_seal(geom, g, CUP).ok[0]  # and the lip seals there
    # tilted 25 deg onto the bowl's side, along its normal: still free
    n = np.array([np.sin(np.radians(25)), 0.0, -np.cos(np.radians(25))])
    side = Grasps([1], [[0, 0, z + r_in] + r_in * n], frame_from_approach(n[None]))
    assert cc.collision_check(geom, side, CUP).ok[0]


def test_a_well_narrower_than_the_tool_still_collides():
    """The lip fits a 18 mm well's flat bottom, the 20 mm tool behind it does not: resting
    on the lip must not excuse the tool hitting the target's own walls."""
    block = box([0.1, 0.1, 0.06], [0, 0, 0.03])
    for radius, depth, ok in ((0.018, 0.04, False), (0.03, 0.04, True), (0.018, 0.015, True)):
        well = trimesh.creation.cylinder(radius=radius, height=2 * depth, sections=64)
        well.apply_translation([0, 0, 0.06])
        geom = SceneGeometry({1: trimesh.boolean.difference([block, well], engine="manifold")})
        r = cc.collision_check(geom, top_grasp(0, 0, 0.06 - depth), CUP)
        assert r.ok[0] == ok, (radius, depth, cc.REASONS[int(r.reason[0])])
        if not ok:
            assert r.reason[0] == cc.HITS_TARGET


@pytest.mark.parametrize("deg, ok", [(5.0, True), (12.0, False)])
def test_a_cup_tilted_against_a_flat_top_rests_on_its_mean_not_its_high_side(deg, ok):
    """Tilted against the surface one side of the lip ring is higher (15 mm x tan 12 deg =
    3.2 mm): the bellows swing to conform up to the 2 mm clearance, not beyond; resting
    on the high side would pass any tilt (it let misaligned cone grasps through)."""
    low = box([0.1, 0.1, 0.03], [0, 0, 0.015])
    a = np.array([[np.sin(np.radians(deg)), 0.0, -np.cos(np.radians(deg))]])
    g = Grasps([1], [[0, 0, 0.03]], frame_from_approach(a))
    r = cc.collision_check(SceneGeometry({1: low}), g, CUP)
    assert r.ok[0] == ok
    if not ok:
        assert r.reason[0] == cc.HITS_TARGET


def test_a_neighbour_under_the_lip_is_not_a_rest():
    """Only the target lifts the lip: a neighbour's edge rising under the ring is the
    bellows striking it."""
    low = box([0.1, 0.1, 0.03], [0, 0, 0.015])
    step = box([0.05, 0.1, 0.035], [0.037, 0, 0.0175])  # 5 mm above the target, under the lip
    r = cc.collision_check(SceneGeometry({1: low, 2: step}), top_grasp(0, 0, 0.03), CUP)
    assert not r.ok[0] and r.reason[0] == cc.HITS_OTHER


def test_sealable_spots_tell_a_free_top_from_a_rod_and_a_covered_box():
    """The twin oracle's static bound for why an object was left: a free box top seals,
    a rod narrower than the cup does not (whatever side is up), nor a box whose top is
    covered by a plate lying on it."""
    from sim.annotate import sealable_spots

    cup = load_cup("bellows_15mm")
    rod = trimesh.creation.cylinder(radius=0.006, height=0.12)
    rod.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    rod.apply_translation([0.2, 0, 0.006])
    geom = SceneGeometry(
        {
            1: box([0.08, 0.08, 0.05], [0, 0, 0.025]),
            2: rod,
            3: box([0.06, 0.06, 0.04], [-0.2, 0, 0.02]),
            4: box([0.1, 0.1, 0.004], [-0.2, 0, 0.042]),  # a plate over box 3
        }
    )
    n = sealable_spots(geom, cup, [1, 2, 3])
    assert n[1] >= 4, n  # the top's middle, every half cup radius
    assert n[2] == 0 and n[3] == 0, n
    assert sealable_spots(geom, cup, [4])[4] > 0  # the plate itself is a fine top


def _lying_cylinder(radius):
    c = trimesh.creation.cylinder(radius=radius, height=0.2, sections=256)
    c.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    return c


def test_a_noise_allowance_still_judges_the_tilt_and_curvature_under_the_whole_lip():
    """With a slope allowance for sensor noise (0.45 of edge ratio, about what the Carmine
    leaves at 1 m), edge-by-edge reading lets a 16 mm rod and a cup 26 degrees off a plane
    pass; both fail exactly, and they still fail with the allowance because their slope is
    the same over the whole ring (the fitted quadric). A 4 cm rod and a 10 degree tilt pass
    either way, and so does millimetre-scale noise on a plane."""
    tol = np.array([0.45], np.float32)
    rod = SceneGeometry({1: _lying_cylinder(0.016)})
    g = top_grasp(0, 0, 0.016)
    exact, noisy = seal.simsuction_seal(rod, g, CUP), seal.simsuction_seal(rod, g, CUP, tol)
    assert not exact.ok[0] and not noisy.ok[0], (exact.max_strain, noisy.max_strain)
    # the edge-by-edge part alone is within the allowance: only the smooth part fails it
    edge_ratio = np.sqrt((1 + exact.max_strain[0]) ** 2 - 1)
    assert edge_ratio - tol[0] < np.sqrt((1 + CUP.deformation_threshold) ** 2 - 1)
    wide = SceneGeometry({1: _lying_cylinder(0.04)})
    assert seal.simsuction_seal(wide, top_grasp(0, 0, 0.04), CUP, tol).ok[0]
    plate = SceneGeometry({1: box([0.2, 0.2, 0.02], [0, 0, 0.01])})
    for deg, sealed in ((10, True), (26, False)):
        t = np.radians(deg)
        a = np.array([[np.sin(t), 0.0, -np.cos(t)]])
        tilted = Grasps([1], [[0.0, 0.0, 0.02]], frame_from_approach(a))
        assert seal.simsuction_seal(plate, tilted, CUP, tol).ok[0] == sealed, deg
        assert seal.simsuction_seal(plate, tilted, CUP).ok[0] == sealed, deg
    # a plane meshed every 1.6 mm (a Carmine pixel at 1 m) with 0.2 mm of noise per vertex
    # (about the estimated surface's): the noise breaks the exact reading, not the fit
    bumpy = _noisy_plane(2e-4)
    g = top_grasp(0, 0, 0.02)
    assert not seal.simsuction_seal(bumpy, g, CUP).ok[0]
    res = seal.simsuction_seal(bumpy, g, CUP, tol)
    assert res.ok[0] and res.max_strain[0] < 0.1 * CUP.deformation_threshold, res.max_strain
    t = bumpy.cast_rays(seal.seal_rays(g, CUP)).t.reshape(1, CUP.rings, CUP.vertices)
    assert seal.smooth_ratio(t, CUP)[0] < 0.05
    assert seal.smooth_ratio(np.zeros((1, CUP.rings, CUP.vertices)), CUP)[0] == 0.0


def _creased_sheet(deg: float, step: float = 0.0005) -> SceneGeometry:
    """A sheet at z = 0.02 for x < 0 that bends down by ``deg`` at x = 0 (a sharp crease,
    like a bottle's shoulder meeting its body), meshed every ``step`` m."""
    xs = np.arange(-0.05, 0.05 + 1e-9, step)
    n = len(xs)
    z = 0.02 - np.maximum(xs, 0.0) * np.tan(np.radians(deg))
    vx, vy = np.meshgrid(xs, xs)
    v = np.stack([vx.ravel(), vy.ravel(), np.tile(z, n)], axis=1)
    i = np.arange(n - 1)
    q = (i[:, None] * n + i[None, :]).ravel()
    faces = np.concatenate([np.stack([q, q + 1, q + n + 1], 1), np.stack([q, q + n + 1, q + n], 1)])
    return SceneGeometry({1: trimesh.Trimesh(v, faces, process=False)})


def _noisy_plane(sigma: float, seed: int = 0) -> SceneGeometry:
    """A plane at z = 0.02 meshed every 1.6 mm with ``sigma`` m of noise per vertex."""
    rng = np.random.default_rng(seed)
    n = 63
    xs = np.linspace(-0.05, 0.05, n)
    vx, vy = np.meshgrid(xs, xs)
    v = np.stack([vx.ravel(), vy.ravel(), 0.02 + rng.normal(0, sigma, vx.size)], axis=1)
    i = np.arange(n - 1)
    q = (i[:, None] * n + i[None, :]).ravel()
    faces = np.concatenate([np.stack([q, q + 1, q + n + 1], 1), np.stack([q, q + n + 1, q + n], 1)])
    return SceneGeometry({1: trimesh.Trimesh(v, faces, process=False)})


def test_a_crease_under_the_lip_that_the_noise_allowance_hides_fails_as_rough():
    """A 40 degree crease 10 mm from the cup's centre, the cup square to the near side:
    the far side's slope breaks the seal exactly; with a slope allowance for noise (0.45,
    the Carmine's at 1 m) the edges pass and the fitted quadric averages the crease into
    a gentle curve, so the allowance alone lets it pass. The hits' departure from that
    quadric (0.4 mm) is more than a 0.3 mm roughness allowance explains: ROUGH. Smooth
    surfaces keep their verdicts under the same allowance: a 4 cm rod (curved but a
    quadric), and a plane with 0.2 mm of noise per vertex."""
    tol, rough = np.array([0.45], np.float32), np.array([3e-4])
    sheet = _creased_sheet(40.0)
    g = top_grasp(-0.01, 0, 0.02)
    exact = seal.simsuction_seal(sheet, g, CUP)
    assert not exact.ok[0] and exact.reason[0] == seal.DEFORMED, exact.max_strain
    assert seal.simsuction_seal(sheet, g, CUP, tol).ok[0]
    res = seal.simsuction_seal(sheet, g, CUP, tol, rough)
    assert not res.ok[0] and res.reason[0] == seal.ROUGH
    t = sheet.cast_rays(seal.seal_rays(g, CUP)).t.reshape(1, CUP.rings, CUP.vertices)
    assert 3.5e-4 < seal.quadric_residual(t, CUP)[0] < 4.5e-4
    # a cup far enough from the crease that its lip stays on the flat side
    assert seal.simsuction_seal(sheet, top_grasp(-0.02, 0, 0.02), CUP, tol, rough).ok[0]
    wide = SceneGeometry({1: _lying_cylinder(0.04)})
    assert seal.simsuction_seal(wide, top_grasp(0, 0, 0.04), CUP, tol, rough).ok[0]
    bumpy = _noisy_plane(2e-4)
    res = seal.simsuction_seal(bumpy, top_grasp(0, 0, 0.02), CUP, tol, rough)
    assert res.ok[0], res.reason
    # any quadric is fitted exactly: nothing is left of a paraboloid's hits
    r2 = np.repeat((np.arange(1, CUP.rings + 1) / CUP.rings) ** 2, CUP.vertices)
    t = (0.015 + 0.003 * r2).reshape(1, CUP.rings, CUP.vertices)
    assert seal.quadric_residual(t, CUP)[0] < 1e-9


def test_lip_roughness_of_a_wider_ring_sees_a_crease_just_past_the_lip():
    """A 40 degree crease 16.5 mm from the cup's centre: the 15 mm lip lies on the flat
    side (residual 0), a ring 3 mm wider crosses the crease by 1.5 mm and departs from its
    quadric. Past the sheet's end, a wider ring that falls to the ground below is rough; one
    that hits nothing there reads 0 (the miss is the seal model's)."""
    sheet = _creased_sheet(40.0)
    g = top_grasp(-0.0165, 0, 0.02)
    assert seal.lip_roughness(sheet, g, CUP)[0] < 1e-6
    wide = replace(CUP, radius=CUP.radius + 0.003)
    assert seal.lip_roughness(sheet, g, wide)[0] > 2e-5
    at_end = top_grasp(-0.0335, 0, 0.02)  # the lip ends 1.5 mm short of the sheet's end
    assert seal.lip_roughness(sheet, at_end, CUP)[0] < 1e-6
    assert seal.lip_roughness(sheet, at_end, wide)[0] > 1e-3
    floating = SceneGeometry(dict(sheet.meshes), ground_z=None)
    assert seal.lip_roughness(floating, at_end, wide)[0] == 0.0
    assert len(seal.lip_roughness(sheet, g.subset(np.zeros(0, int)), CUP)) == 0
