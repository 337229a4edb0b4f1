"""``policy segment``: a frame from files in, masks, overlay and JSON out; bad input refused."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import trimesh
from conftest import box
from test_geometric_segmenter import scene
from typer.testing import CliRunner

from policy.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def frame_files(tmp_path_factory):
    """A red box, a blue box and a red cylinder on a table, as a camera driver gives them."""
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.08, sections=48)
    cyl.apply_translation([-0.1, 0.08, 0.04])
    meshes = {
        1: box([0.07, 0.07, 0.07], [0.0, -0.05, 0.035]),
        2: box([0.07, 0.07, 0.07], [0.14, -0.06, 0.035]),
        3: cyl,
    }
    v = scene(meshes, {1: "red", 2: "blue", 3: "red"}, target=(0.02, 0.0, 0.0))
    d = tmp_path_factory.mktemp("frame")
    cv2.imwrite(str(d / "rgb.png"), v.rgb[..., ::-1])
    cv2.imwrite(str(d / "depth.png"), np.round(v.depth * 1000).astype(np.uint16))
    K = v.K
    (d / "K.json").write_text(json.dumps(dict(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2])))
    return d, v


def args(d, prompt, out, *extra):
    return [
        "segment",
        "--rgb",
        str(d / "rgb.png"),
        "--depth",
        str(d / "depth.png"),
        "--intrinsics",
        str(d / "K.json"),
        "--prompt",
        prompt,
        "--out",
        str(out),
        *extra,
    ]


def test_segment_writes_masks_overlay_and_json(frame_files, tmp_path):
    d, v = frame_files
    res = runner.invoke(app, args(d, "the red box", tmp_path / "o", "--json"))
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["segmenter"] == "geometric" and len(doc["instances"]) == 1
    mask = cv2.imread(str(tmp_path / "o" / doc["instances"][0]["mask"]), cv2.IMREAD_UNCHANGED)
    assert mask.shape == v.depth.shape
    m, truth = mask > 0, v.seg == 1
    assert (m & truth).sum() / (m | truth).sum() > 0.8
    assert cv2.imread(str(tmp_path / "o" / "overlay.png")).shape[:2] == v.depth.shape
    saved = json.loads((tmp_path / "o" / "instances.json").read_text())
    assert saved["instances"][0]["attributes"]["colour"] == "red"


def test_plural_prompt_finds_every_match(frame_files, tmp_path):
    d, v = frame_files
    res = runner.invoke(app, args(d, "red objects", tmp_path / "o", "--json"))
    assert res.exit_code == 0, res.output
    assert len(json.loads(res.stdout)["instances"]) == 2


def test_nothing_matching_exits_1_and_still_writes(frame_files, tmp_path):
    d, _ = frame_files
    res = runner.invoke(app, args(d, "the green ball", tmp_path / "o"))
    assert res.exit_code == 1, res.output
    assert "nothing matches" in res.stderr
    assert json.loads((tmp_path / "o" / "instances.json").read_text())["instances"] == []


def test_depth_in_millimetres_as_float_is_refused_and_nothing_written(frame_files, tmp_path):
    d, v = frame_files
    np.save(tmp_path / "mm.npy", (v.depth * 1000).astype(np.float32))
    a = args(d, "all objects", tmp_path / "o")
    a[a.index("--depth") + 1] = str(tmp_path / "mm.npy")
    res = runner.invoke(app, a)
    assert res.exit_code == 2 and "millimetres" in res.stderr, res.output
    assert not (tmp_path / "o").exists()


def test_groundingdino_sam_without_weights_says_how_to_get_them(frame_files, tmp_path):
    d, _ = frame_files
    res = runner.invoke(
        app, args(d, "all objects", tmp_path / "o", "--segmenter", "groundingdino-sam")
    )
    assert res.exit_code == 2, res.output
    assert "--weights" in res.stderr and "geometric" in res.stderr
    assert "Traceback" not in res.output
