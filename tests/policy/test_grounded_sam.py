"""The groundingdino-sam backend through its real loading path, with tiny random models.

Random weights detect arbitrary boxes, so thresholds are 0 and the tests check the contract
(shapes, types, order, bounds, errors), not what is found."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("transformers")

from policy.segmentation.base import (  # noqa: E402
    SegmentationError,
    SegmenterConfig,
    get_segmenter,
)
from policy.segmentation.grounded_sam import (  # noqa: E402
    GroundedSamSegmenter,
    normalise_prompt,
)
from policy.segmentation.random_models import write_random_models  # noqa: E402

H, W = 120, 160


@pytest.fixture(scope="session")
def weights(tmp_path_factory):
    return write_random_models(tmp_path_factory.mktemp("gdsam") / "w", size="tiny", seed=0)


def _cfg(weights, **kw) -> SegmenterConfig:
    kw = {"box_threshold": 0.0, "text_threshold": 0.0, "min_pixels": 1, **kw}
    return SegmenterConfig(name="groundingdino-sam", weights=str(weights), **kw)


@pytest.fixture(scope="session")
def segmenter(weights):
    return get_segmenter(_cfg(weights))


@pytest.fixture
def frame():
    rgb = np.full((H, W, 3), 128, np.uint8)
    rgb[40:80, 50:110] = (200, 30, 30)
    depth = np.full((H, W), 0.8, np.float32)
    K = np.array([[150.0, 0, (W - 1) / 2], [0, 150.0, (H - 1) / 2], [0, 0, 1]])
    return rgb, depth, K


def _check_instances(instances, max_count):
    assert 0 < len(instances) <= max_count
    scores = [i.score for i in instances]
    assert scores == sorted(scores, reverse=True)
    for inst in instances:
        assert inst.mask.shape == (H, W) and inst.mask.dtype == bool and inst.mask.any()
        x0, y0, x1, y1 = inst.box
        assert 0 <= x0 < x1 <= W and 0 <= y0 < y1 <= H
        assert 0.0 <= inst.score <= 1.0
        assert isinstance(inst.label, str) and inst.label
        assert inst.label == inst.label.strip().lower() and "." not in inst.label


def test_segments_a_frame_with_random_models(segmenter, frame):
    assert isinstance(segmenter, GroundedSamSegmenter) and segmenter.name == "groundingdino-sam"
    instances = segmenter.segment(*frame, "The red mug")
    # every instance comes from one detector query
    _check_instances(instances, segmenter._dino.config.num_queries)
    assert {i.label for i in instances} == {"red mug"}
    assert all(i.attributes["prompt"] == "red mug." for i in instances)


def test_each_box_is_named_by_one_prompt_phrase(segmenter, frame):
    instances = segmenter.segment(*frame, "red mug. Blue box")
    _check_instances(instances, segmenter._dino.config.num_queries)
    assert {i.label for i in instances} <= {"red mug", "blue box"}


def test_thresholds_and_min_pixels_drop_instances(weights, frame):
    assert GroundedSamSegmenter(_cfg(weights, box_threshold=1.0)).segment(*frame, "mug") == []
    assert GroundedSamSegmenter(_cfg(weights, text_threshold=1.0)).segment(*frame, "mug") == []
    huge = GroundedSamSegmenter(_cfg(weights, min_pixels=H * W + 1))
    assert huge.segment(*frame, "mug") == []


def test_two_path_weights_load_the_same_models(weights, segmenter, frame):
    two = GroundedSamSegmenter(_cfg(f"{weights}/grounding-dino,{weights}/sam"))
    a, b = segmenter.segment(*frame, "all objects"), two.segment(*frame, "all objects")
    assert [i.box for i in a] == [i.box for i in b]
    assert all(np.array_equal(x.mask, y.mask) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("weights_arg", [None, "/nonexistent/simsuction-weights"])
def test_missing_weights_say_how_to_get_them(weights_arg):
    with pytest.raises(SegmentationError) as err:
        GroundedSamSegmenter(SegmenterConfig(name="groundingdino-sam", weights=weights_arg))
    msg = str(err.value)
    assert "--weights" in msg and "geometric" in msg and "huggingface-cli download" in msg


def test_weights_dir_without_sam_is_refused(weights, tmp_path):
    (tmp_path / "grounding-dino").symlink_to(weights / "grounding-dino")
    with pytest.raises(SegmentationError, match="missing sam/"):
        GroundedSamSegmenter(_cfg(tmp_path))


def test_uncached_hub_id_is_refused_without_download():
    with pytest.raises(SegmentationError, match="nothing is downloaded"):
        GroundedSamSegmenter(_cfg("simsuction-tests/no-such-dino,simsuction-tests/no-such-sam"))


def test_inconsistent_frame_is_refused_before_the_models(segmenter, frame):
    rgb, depth, K = frame
    with pytest.raises(SegmentationError, match="register the depth"):
        segmenter.segment(rgb, depth[:, :-1], K, "mug")
    with pytest.raises(SegmentationError, match="names nothing"):
        segmenter.segment(rgb, depth, K, " . ?! ")


@pytest.mark.parametrize(
    "prompt, expected",
    [
        ("All objects", "object."),
        ("everything", "object."),
        ("all", "object."),
        ("all of the objects.", "object."),
        ("the red mug", "red mug."),
        ("A Red  Mug.", "red mug."),
        ("red mug. the blue box", "red mug. blue box."),
        ("red mug. red mug.", "red mug."),
        ("mug, box; Cup", "mug. box. cup."),
    ],
)
def test_prompt_normalisation(prompt, expected):
    assert normalise_prompt(prompt) == expected


@pytest.mark.parametrize("prompt", ["", "   ", "...", "the", "a."])
def test_empty_prompt_is_refused(prompt):
    with pytest.raises(SegmentationError, match="names nothing"):
        normalise_prompt(prompt)


def test_random_tokenizer_keeps_grounding_dino_delimiter_ids(segmenter):
    tok = segmenter._dino_processor.tokenizer
    ids = tok("red mug. a toaster?")["input_ids"]
    # Grounding DINO splits phrases at bert-base-uncased's ids for [CLS] [SEP] . ?
    assert ids[0] == 101 and ids[-1] == 102 and 1012 in ids and 1029 in ids
    assert tok.unk_token_id not in ids
