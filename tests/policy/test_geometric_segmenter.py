"""The ``geometric`` segmenter: instances from RGB-D alone, support surfaces removed, the
prompt matched on measured colour and shape (ray-cast scenes with known truth)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import box, raycast_view

from policy.segmentation import SegmenterConfig, get_segmenter, label_image
from policy.segmentation.base import SegmentationError
from sim.objects.procedural import COLOURS

TABLE = 100  # seg id of the table in these scenes


def coloured(view, colours: dict[int, str]):
    """The view with each object in its palette colour, shaded by a light over the camera."""
    light = view.cam_to_world[:3, 2] * -1
    shade = 0.55 + 0.45 * np.clip(np.abs(view.normals @ light), 0, 1)
    rgb = np.full((*view.depth.shape, 3), 90.0)
    for oid, name in colours.items():
        m = view.seg == oid
        rgb[m] = np.asarray(COLOURS[name][:3]) * 255 * shade[m, None]
    view.rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    return view


def table():
    return box([0.9, 0.9, 0.02], [0.0, 0.0, -0.01])


def scene(meshes: dict, colours: dict, eye=(0.45, -0.3, 0.55), target=(0.03, 0.0, 0.0)):
    """A 640 x 480 view (the Fetch head camera's size and focal length) of the meshes on a
    table, 0.75 m away by default."""
    meshes = {TABLE: table(), **meshes}
    v = raycast_view(meshes, eye=eye, target=target, w=640, h=480, f=570.0)
    return coloured(v, {TABLE: "white", **colours})


def iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def best_iou(instances, truth_mask):
    return max((iou(i.mask, truth_mask) for i in instances), default=0.0)


@pytest.fixture(scope="module")
def geometric():
    return get_segmenter(SegmenterConfig("geometric"))


@pytest.fixture(scope="module")
def two_touching_grey_boxes():
    """Two grey boxes face to face (5 and 8 cm tall, 2 cm offset): only geometry (the
    height step, the concave corner where they meet) tells them apart."""
    a = box([0.06, 0.06, 0.05], [0.0, 0.0, 0.025])
    b = box([0.06, 0.06, 0.08], [0.06, 0.02, 0.04])
    return scene({1: a, 2: b}, {1: "grey", 2: "grey"})


def test_two_touching_boxes_on_a_plane_are_two_instances(geometric, two_touching_grey_boxes):
    v = two_touching_grey_boxes
    inst = geometric.segment(v.rgb, v.depth, v.K, "all objects")
    assert len(inst) == 2, [i.label for i in inst]
    for oid in (1, 2):
        assert best_iou(inst, v.seg == oid) > 0.8
    # the table (the support plane) is no instance
    lab = label_image(inst, v.depth.shape)
    assert (lab[v.seg == TABLE] > 0).mean() < 0.01


def test_flush_boxes_of_two_colours_are_two_instances(geometric):
    """Side by side with coplanar faces and the same height: only colour separates them."""
    a = box([0.06, 0.06, 0.06], [0.0, 0.0, 0.03])
    b = box([0.06, 0.06, 0.06], [0.06, 0.0, 0.03])
    v = scene({1: a, 2: b}, {1: "red", 2: "blue"})
    inst = geometric.segment(v.rgb, v.depth, v.K, "all objects")
    assert len(inst) == 2
    for oid in (1, 2):
        assert best_iou(inst, v.seg == oid) > 0.8


def test_touching_boxes_survive_carmine_depth(geometric, two_touching_grey_boxes):
    from sim.depth_model import apply_depth_model

    v = two_touching_grey_boxes
    n_cam = v.normals @ v.cam_to_world[:3, :3]
    depth = apply_depth_model(v.depth, v.K, np.random.default_rng(0), n_cam, v.rgb)
    inst = geometric.segment(v.rgb, depth, v.K, "all objects")
    assert len(inst) == 2
    for oid in (1, 2):
        assert best_iou(inst, v.seg == oid) > 0.7


def test_a_box_in_a_bin_is_the_only_instance(geometric):
    wall, h, inner = 0.01, 0.10, 0.32
    parts = [box([inner + 2 * wall, inner + 2 * wall, wall], [0, 0, wall / 2])]
    for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        ext = [wall, inner + 2 * wall, h] if sx else [inner + 2 * wall, wall, h]
        parts.append(box(ext, [sx * (inner + wall) / 2, sy * (inner + wall) / 2, h / 2 + wall]))
    bin_mesh = trimesh.util.concatenate(parts)
    obj = box([0.07, 0.05, 0.04], [0.03, 0.02, wall + 0.02])
    v = scene({50: bin_mesh, 1: obj}, {50: "grey", 1: "orange"}, eye=(0.35, -0.25, 0.7))
    inst = geometric.segment(v.rgb, v.depth, v.K, "all objects")
    assert len(inst) == 1, [(i.label, int(i.mask.sum())) for i in inst]
    assert iou(inst[0].mask, v.seg == 1) > 0.8


def test_a_box_level_with_the_bins_rim_keeps_its_top(geometric):
    """A box as tall as the bin, touching its wall: its top is level with the rim and joins
    it into one plane region. That region spans the bin both ways, but a ring fills little
    of its hull: only the rim's thin strip is support, and the box keeps its top (the
    previous rule removed the top with the rim)."""
    wall, h, inner = 0.01, 0.10, 0.32
    parts = [box([inner + 2 * wall, inner + 2 * wall, wall], [0, 0, wall / 2])]
    for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        ext = [wall, inner + 2 * wall, h] if sx else [inner + 2 * wall, wall, h]
        parts.append(box(ext, [sx * (inner + wall) / 2, sy * (inner + wall) / 2, h / 2 + wall]))
    bin_mesh = trimesh.util.concatenate(parts)
    x = inner / 2 - 0.04  # the box's +x face on the bin's +x wall
    obj = box([0.08, 0.08, h], [x, 0.0, wall + h / 2])
    v = scene({50: bin_mesh, 1: obj}, {50: "grey", 1: "grey"}, eye=(0.35, -0.25, 0.7))
    inst = geometric.segment(v.rgb, v.depth, v.K, "all objects")
    assert len(inst) == 1, [(i.label, int(i.mask.sum())) for i in inst]
    top = (v.seg == 1) & (np.abs(v.normals[..., 2]) > 0.99)  # the box's level top
    assert top.sum() > 500
    assert (inst[0].mask & top).sum() > 0.8 * top.sum()
    again = geometric.segment(v.rgb, v.depth, v.K, "all objects")  # seeded RANSAC
    assert [np.array_equal(a.mask, b.mask) for a, b in zip(inst, again, strict=True)] == [True]


def test_a_plane_through_a_dish_nearly_level_with_the_floor_leaves_the_dish(geometric):
    """A shallow dish (sim.objects.procedural's bowl: 2 cm tall) on a bin's floor lies in
    the noise band of a plane 2 deg off the floor through it, whose fragments span the bin
    and bound the scene: RANSAC proposed such a plane in a level-2 bin and the dish went
    to the support (twin, scene 1000, the last frame: 2059 of its 2297 pixels). The
    dish's inside faces up to 50 deg from the plane and lies off it on average, so only
    the floor's fragments are support; without those two rules a third of the dish is."""
    import dataclasses

    from scipy import ndimage

    from policy.segmentation.geometric import (
        GeometricConfig,
        GeometricSegmenter,
        _facing,
        _normals,
        _points,
        _share,
        _smooth_depth,
    )
    from sim.objects.procedural import bowl

    wall, h, inner = 0.01, 0.12, 0.38
    parts = [box([inner + 2 * wall, inner + 2 * wall, wall], [0, 0, wall / 2])]
    for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        ext = [wall, inner + 2 * wall, h] if sx else [inner + 2 * wall, wall, h]
        parts.append(box(ext, [sx * (inner + wall) / 2, sy * (inner + wall) / 2, h / 2 + wall]))
    dish = bowl(np.random.default_rng(0))
    dish.apply_translation([0.0, 0.0, wall - dish.bounds[0, 2]])
    v = scene(
        {50: trimesh.util.concatenate(parts), 1: dish},
        {50: "grey", 1: "white"},
        eye=(-0.42, 0.02, 0.67),
        target=(0.0, 0.0, 0.0),
    )
    pts = _points(v.depth, v.K)
    valid = v.depth > 0
    normals = _normals(_points(_smooth_depth(v.depth), v.K), valid, 3)
    # the plane: the floor tilted 2 deg about the x axis, through the dish 30 % up its height
    tilt = np.radians(2.0)
    n_w = np.array([0.0, -np.sin(tilt), np.cos(tilt)])
    c = np.array([0.0, 0.0, wall + 0.3 * (dish.bounds[1, 2] - wall)])
    R, t = v.cam_to_world[:3, :3], v.cam_to_world[:3, 3]
    n = R.T @ n_w
    d = float(n_w @ (t - c))
    tol = 0.005 + 0.004 * pts[..., 2] ** 2
    band = np.abs(pts.reshape(-1, 3) @ n + d).reshape(valid.shape) < tol
    regions, k = ndimage.label(valid & band)
    sizes = np.bincount(regions.ravel(), minlength=k + 1)
    on_dish = v.seg == 1
    assert (on_dish & band).sum() > 0.3 * on_dish.sum()  # a third of the dish is in its band
    off = dataclasses.replace(GeometricConfig(), min_facing=0.0, fragment_offset=np.inf)
    taken = {}
    for name, seg in (("rules", geometric), ("no rules", GeometricSegmenter(geo=off))):
        support = np.zeros(valid.shape, bool)
        share = _share(_facing(normals, n, seg.geo.plane_normal_deg), regions, k)
        assert seg._bounding(pts, valid, regions, sizes, n, d, tol, False, support, share)
        taken[name] = (support & on_dish).sum() / on_dish.sum()
    assert taken["rules"] < 0.02 and taken["no rules"] > 0.3, taken


@pytest.fixture(scope="module")
def distractors():
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.08, sections=48)
    cyl.apply_translation([-0.1, 0.08, 0.04])
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.035)
    ball.apply_translation([0.1, 0.1, 0.035])
    meshes = {
        1: box([0.07, 0.07, 0.07], [0.0, -0.05, 0.035]),  # red box
        2: box([0.07, 0.07, 0.07], [0.14, -0.06, 0.035]),  # blue box
        3: cyl,  # red cylinder
        4: ball,  # green ball
    }
    return scene(meshes, {1: "red", 2: "blue", 3: "red", 4: "green"}, target=(0.02, 0.0, 0.0))


def test_the_red_box_is_found_among_distractors(geometric, distractors):
    v = distractors
    inst = geometric.segment(v.rgb, v.depth, v.K, "the red box")
    assert len(inst) == 1
    assert iou(inst[0].mask, v.seg == 1) > 0.8


def test_crimson_cube_finds_the_red_box(geometric, distractors):
    v = distractors
    inst = geometric.segment(v.rgb, v.depth, v.K, "crimson cube")
    assert inst and iou(inst[0].mask, v.seg == 1) > 0.8


def test_a_prompt_that_matches_nothing_returns_no_instance(geometric, distractors):
    v = distractors
    assert geometric.segment(v.rgb, v.depth, v.K, "the purple box") == []


def test_every_object_is_found_for_all_objects(geometric, distractors):
    v = distractors
    inst = geometric.segment(v.rgb, v.depth, v.K, "all objects")
    assert len(inst) == 4
    for oid in (1, 2, 3, 4):
        assert best_iou(inst, v.seg == oid) > 0.7


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda r, d, K: (r[:-1], d, K), "register"),
        (lambda r, d, K: (r, d * 1000.0, K), "millimetres"),
        (lambda r, d, K: (r, np.where(d > 0, np.nan, 0.0), K), "NaN"),
        (lambda r, d, K: (r, (d * 1000).astype(np.uint16), K), "millimetres"),
    ],
)
def test_bad_frames_are_refused_with_the_reason(geometric, distractors, change, words):
    v = distractors
    rgb, depth, K = change(v.rgb, v.depth.astype(np.float32), v.K)
    with pytest.raises(SegmentationError, match=words):
        geometric.segment(rgb, depth, K, "all objects")


def test_an_empty_prompt_is_refused(geometric, distractors):
    from sim.errors import ConfigError

    v = distractors
    with pytest.raises(ConfigError, match="empty"):
        geometric.segment(v.rgb, v.depth, v.K, "  ")
