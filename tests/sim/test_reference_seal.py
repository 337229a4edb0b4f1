"""The reference lip model on hand-made meshes whose verdict is known by construction.

Plates are 1 cm thick on the ground (top at z = 1 cm); features are cut with manifold
booleans. Lip widths are the defaults: 1.5 mm (1.5 cm cup), 2.5 mm (2.5 cm cup)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from sim.errors import ConfigError
from sim.grasp import Grasps, frame_from_approach
from sim.suction import reference as ref
from sim.suction.cup import load_cup
from sim.suction.geometry import SceneGeometry

TOP = 0.01
CUPS = {name: load_cup(name) for name in ("bellows_15mm", "bellows_25mm")}
BOTH = pytest.mark.parametrize("cup", list(CUPS.values()), ids=list(CUPS))


def box(ext, centre) -> trimesh.Trimesh:
    b = trimesh.creation.box(extents=ext)
    b.apply_translation(centre)
    return b


def plate(size=0.06, x=0.0) -> trimesh.Trimesh:
    return box([size, size, TOP], [x, 0, TOP / 2])


def rod(radius, z0, z1, x=0.0, y=0.0, sections=64) -> trimesh.Trimesh:
    """Vertical cylinder from z0 to z1."""
    c = trimesh.creation.cylinder(radius=radius, height=z1 - z0, sections=sections)
    c.apply_translation([x, y, (z0 + z1) / 2])
    return c


def lying_cylinder(radius, length, axis_z) -> trimesh.Trimesh:
    """Cylinder with its axis along y at height ``axis_z``; fine facets (720)."""
    c = trimesh.creation.cylinder(radius=radius, height=length, sections=720)
    c.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    c.apply_translation([0, 0, axis_z])
    return c


def cut(mesh, tool) -> trimesh.Trimesh:
    return trimesh.boolean.difference([mesh, tool], engine="manifold")


def join(mesh, tool) -> trimesh.Trimesh:
    return trimesh.boolean.union([mesh, tool], engine="manifold")


def grasps(points, approach=(0.0, 0.0, -1.0), oid=1) -> Grasps:
    points = np.atleast_2d(np.asarray(points, float))
    a = np.tile(np.asarray(approach, float), (len(points), 1))
    return Grasps(np.full(len(points), oid), points, frame_from_approach(a))


def judge(meshes, points, cup, cfg=ref.ReferenceConfig(), **kw):
    return ref.reference_seal(SceneGeometry(meshes), grasps(points, **kw), cup, cfg)


def lip_outer(cup) -> float:
    w, _, _, _ = ref.ReferenceConfig().resolve(cup)
    return cup.radius + w / 2


# --- flat and tilted ---------------------------------------------------------------------


@BOTH
def test_flat_plate_seals_square_and_tilted(cup):
    tilt = np.radians(10.0)
    approaches = [(0.0, 0.0, -1.0), (0.0, math.sin(tilt), -math.cos(tilt))]
    for a in approaches:
        r = judge({1: plate()}, [0, 0, TOP], cup, approach=a)
        assert r.reason[0] == ref.OK and r.ok[0]
        # the lip plane matches the surface plane whatever the tilt: nothing to conform
        assert r.conform[0] < 1e-5 and r.gap[0] < 1e-5
        assert np.isnan(r.leak_angle[0])


# --- holes -------------------------------------------------------------------------------


@BOTH
def test_through_hole_in_the_chamber_leaks_one_outside_the_lip_does_not(cup):
    r_in = cup.radius - (lip_outer(cup) - cup.radius)
    hole_at = {  # hole centre x for a cup at the origin
        "centre": 0.0,
        "inside the inner edge": r_in - 0.001 - 0.0003,  # its edge 0.3 mm inside the lip
        "5 mm outside the lip": lip_outer(cup) + 0.005 + 0.001,
    }
    verdicts = {}
    for name, x in hole_at.items():
        mesh = cut(plate(0.12), rod(0.001, -0.01, 0.02, x=x))
        r = judge({1: mesh}, [0, 0, TOP], cup)
        verdicts[name] = int(r.reason[0])
    assert verdicts == {
        "centre": ref.THROUGH_HOLE,
        "inside the inner edge": ref.THROUGH_HOLE,
        "5 mm outside the lip": ref.OK,
    }


def test_hole_on_the_lip_is_covered_only_by_a_lip_wider_than_it():
    # a 2 mm hole centred on the lip circle: the 2.5 mm lip of the 2.5 cm cup covers it,
    # the 1.5 mm lip of the 1.5 cm cup does not (air enters outside the lip, comes up inside)
    out = {}
    for name, cup in CUPS.items():
        mesh = cut(plate(0.12), rod(0.001, -0.01, 0.02, x=cup.radius, sections=128))
        r = judge({1: mesh}, [0, 0, TOP], cup)
        out[name] = int(r.reason[0])
        if r.reason[0] == ref.CHANNEL:
            assert abs(r.leak_angle[0]) < np.radians(3)  # the hole sits at angle 0
    assert out == {"bellows_15mm": ref.CHANNEL, "bellows_25mm": ref.OK}


# --- grooves -----------------------------------------------------------------------------


@BOTH
@pytest.mark.parametrize("lip_slope", [0.1, 0.25, 0.5, 1.4])
def test_groove_across_the_cup_fails_for_any_lip_slope(cup, lip_slope):
    # 3 mm wide, 2 mm deep, vertical walls, along y through the centre: it crosses the lip
    # at +-90 deg; a lip cannot fold into the corners of vertical walls whatever its slope.
    # A lip soft enough to dive deeper than its axial compliance fails on that first.
    mesh = cut(plate(), box([0.003, 0.08, 0.004], [0, 0, TOP]))
    cfg = ref.ReferenceConfig(lip_slope=lip_slope)
    r = judge({1: mesh}, [0, 0, TOP], cup, cfg)
    compliance = cfg.resolve(cup)[2]
    conformed = r.conform[0] <= compliance
    assert r.reason[0] == (ref.CHANNEL if conformed else ref.NOT_CONFORMED) and not r.ok[0]
    if conformed:
        # inside the groove where it leaves the chamber (the lip's inner edge); a lip that
        # follows the floor leaves two corner channels, one along each wall
        r_in = 2 * cup.radius - lip_outer(cup)
        assert abs(math.cos(r.leak_angle[0])) < (0.02 if lip_slope < 1 else 0.0015 / r_in)
        assert 0.0 < r.gap[0] <= 0.002 + 1e-6  # never more than the groove is deep
        # the lip bridges the groove, 1.5 mm to its walls, by at most tan(slope) * 1.5 mm
        assert r.gap[0] > 0.002 - math.tan(lip_slope) * 0.0015 - 2e-4
        # the dip it needs: about that bridge, far below its compliance
        assert r.conform[0] < min(math.tan(lip_slope) * 0.0015, 0.002) + 2e-4
    else:
        assert lip_slope >= 1.0  # only a lip that follows the groove to its floor


@BOTH
def test_groove_ending_inside_the_chamber_or_shallower_than_fill_seals(cup):
    short = cut(plate(), box([0.003, 0.016, 0.004], [0, 0, TOP]))  # y in [-8, 8] mm
    shallow = cut(plate(), box([0.003, 0.08, 0.0002], [0, 0, TOP]))  # 0.1 mm < fill
    for mesh in (short, shallow):
        r = judge({1: mesh}, [0, 0, TOP], cup)
        assert r.reason[0] == ref.OK


def test_lip_follows_a_trough_gentler_than_its_slope_and_bridges_a_steeper_one():
    # a concave cylindrical trough along y: radius 13 mm, 1 mm deep, 10 mm wide; its walls
    # are at most 0.42 steep (0.39 along the lip), so a lip bending 0.55 (0.5 rad) follows
    # it and one bending 0.1 leaves a ~0.5 mm tunnel at its bottom
    cup = CUPS["bellows_15mm"]
    trough = cut(plate(), lying_cylinder(0.013, 0.08, TOP + 0.012))
    soft = judge({1: trough}, [0, 0, TOP], cup, ref.ReferenceConfig(lip_slope=0.5))
    stiff = judge({1: trough}, [0, 0, TOP], cup, ref.ReferenceConfig(lip_slope=0.1))
    assert soft.reason[0] == ref.OK and soft.gap[0] < 1.5e-4
    assert soft.conform[0] == pytest.approx(0.001, abs=5e-5)  # it follows the 1 mm dip
    assert stiff.reason[0] == ref.CHANNEL and 3e-4 < stiff.gap[0] < 7e-4


# --- interior features -------------------------------------------------------------------


@BOTH
def test_tall_post_lifts_the_lip_off_a_low_bump_does_not(cup):
    post = join(plate(), rod(0.002, TOP - 0.001, TOP + 0.003))  # 3 mm high
    bump = join(plate(), rod(0.002, TOP - 0.001, TOP + 0.0003))  # 0.3 mm high
    r_post = judge({1: post}, [0, 0, TOP], cup)
    r_bump = judge({1: bump}, [0, 0, TOP], cup)
    assert r_post.reason[0] == ref.LIFTED_OFF
    assert r_bump.reason[0] == ref.OK


# --- two parts ---------------------------------------------------------------------------


@BOTH
def test_seam_between_touching_plates_leaks_a_cup_on_one_plate_does_not(cup):
    meshes = {1: plate(x=-0.03), 2: plate(x=0.03)}  # touching along x = 0
    r = judge(meshes, [[-0.003, 0, TOP], [-0.03, 0, TOP]], cup)
    assert list(r.reason) == [ref.SEAM, ref.OK]
    # the seam x = 0 crosses the lip (centred 3 mm away) near +-90 deg
    assert abs(abs(r.leak_angle[0]) - np.pi / 2) < np.radians(15)


def test_target_not_under_the_cup_is_a_miss():
    cup = CUPS["bellows_15mm"]
    r = judge({1: plate()}, [0.1, 0, 0.0], cup)  # on the ground beside the plate
    assert r.reason[0] == ref.MISS and not r.ok[0]
    geom = SceneGeometry({1: plate()}, ground_z=None)
    r = ref.reference_seal(geom, grasps([0.1, 0, 0.0]), cup)  # nothing at all below
    assert r.reason[0] == ref.MISS


# --- curvature ---------------------------------------------------------------------------


@BOTH
def test_large_cylinder_seals_with_the_analytic_lip_deflection(cup):
    rc = 0.2
    r = judge({1: lying_cylinder(rc, 0.1, rc)}, [0, 0, 2 * rc], cup)
    assert r.reason[0] == ref.OK
    # the lip, stiff across its width, rests on its inner edge (the convex surface's high
    # side) and bends down by what the cylinder falls between its crown and its sides
    r_in = 2 * cup.radius - lip_outer(cup)
    truth = rc - math.sqrt(rc * rc - r_in * r_in)
    assert r.conform[0] == pytest.approx(truth, rel=0.02)


@BOTH
def test_small_cylinder_does_not_seal(cup):
    rc = 0.02
    r = judge({1: lying_cylinder(rc, 0.1, rc)}, [0, 0, 2 * rc], cup)
    assert r.reason[0] in (ref.NOT_CONFORMED, ref.CHANNEL)
    assert r.conform[0] > ref.ReferenceConfig().resolve(cup)[2]


# --- contract ----------------------------------------------------------------------------


def test_results_are_deterministic_and_independent_of_batching():
    cup = CUPS["bellows_25mm"]
    geom = SceneGeometry({1: cut(plate(0.12), box([0.003, 0.2, 0.004], [0.02, 0, TOP]))})
    rng = np.random.default_rng(7)
    pts = np.column_stack([rng.uniform(-0.03, 0.03, 12), rng.uniform(-0.03, 0.03, 12)])
    a = rng.normal([0, 0, -1], 0.1, (12, 3))
    g = Grasps(np.ones(12), np.column_stack([pts, np.full(12, TOP)]), frame_from_approach(a))
    whole = ref.reference_seal(geom, g, cup)
    again = ref.reference_seal(geom, g, cup)
    one_by_one = ref.reference_seal(geom, g, cup, max_rays=1)  # one grasp per cast
    assert len(set(whole.reason.tolist())) > 1  # the groove splits the batch
    for other in (again, one_by_one):
        for f in ("ok", "reason", "gap", "conform", "leak_angle"):
            np.testing.assert_array_equal(getattr(whole, f), getattr(other, f))
    assert np.array_equal(whole.ok, whole.reason == ref.OK)
    assert set(whole.reason.tolist()) <= set(ref.REASONS)


def test_empty_batch():
    r = ref.reference_seal(
        SceneGeometry({1: plate()}), grasps(np.zeros((0, 3))), CUPS["bellows_15mm"]
    )
    assert r.ok.shape == r.reason.shape == r.gap.shape == (0,)


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"pitch": 0.0}, "pitch"),
        ({"pitch": 0.2}, "metres"),
        ({"fill": -1e-4}, "fill"),
        ({"lip_slope": math.pi / 2}, "lip_slope"),
        ({"lip_width": float("nan")}, "lip_width"),
        ({"n_angles": 10}, "n_angles"),
        ({"n_angles": True}, "n_angles"),
        ({"axial_compliance": "1mm"}, "axial_compliance"),
        ({"margin": -0.001}, "margin"),
    ],
)
def test_bad_settings_raise_config_error(kwargs, word):
    with pytest.raises(ConfigError, match=word):
        ref.ReferenceConfig(**kwargs)


def test_inconsistent_cup_or_grasp_raises_config_error():
    geom = SceneGeometry({1: plate()})
    with pytest.raises(ConfigError, match="lip_width"):
        ref.reference_seal(
            geom, grasps([0, 0, TOP]), CUPS["bellows_15mm"], ref.ReferenceConfig(lip_width=0.02)
        )
    with pytest.raises(ConfigError, match="object ids"):
        ref.reference_seal(geom, grasps([0, 0, TOP], oid=0), CUPS["bellows_15mm"])


# --- the lip's building blocks against brute force ---------------------------------------


def test_slope_envelope_is_the_lowest_periodic_profile_of_bounded_slope():
    rng = np.random.default_rng(3)
    h = rng.normal(0, 1e-3, (4, 50))
    h[0, 10:14] = -np.inf  # misses stay bridged, never -inf in the lip
    step = 2e-4
    env = ref._slope_envelope(h, step)
    i = np.arange(50)
    dist = np.abs(i[:, None] - i[None, :])
    dist = np.minimum(dist, 50 - dist)  # around the ring
    truth = (h[:, None, :] - step * dist[None]).max(axis=2)
    np.testing.assert_allclose(env, truth, atol=1e-12)
    assert np.all(env >= h - 1e-12) and np.all(np.abs(np.diff(env, axis=1)) <= step + 1e-12)


def test_channels_close_the_ring_and_need_4_connected_runs():
    g = np.zeros((3, 8, 3), bool)
    g[0, 7, :2] = g[0, 0, 1:] = True  # inner edge at angle 7, across angle 0 to the outer edge
    g[1, [0, 1, 2], [0, 1, 2]] = True  # corner-to-corner only: no passage for air
    g[2, 7, :2] = g[2, 1, 1:] = True  # two half-channels one sample apart: no passage
    at, _ = ref._channels(g)
    assert at.any(axis=1).tolist() == [True, False, False]
    assert np.flatnonzero(at[0]).tolist() == [7]
