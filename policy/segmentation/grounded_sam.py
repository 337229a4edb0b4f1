"""The ``groundingdino-sam`` backend: Grounding DINO boxes for the prompt, SAM masks per box.

What was chosen, and why:

- Thresholds: ``SegmenterConfig.box_threshold`` 0.27 and ``text_threshold`` 0.3 by default,
  the values in the paper's public code. A query is kept when its best token probability
  exceeds the box threshold (as Grounding DINO does). It is named by the prompt phrase
  holding its most probable token, and dropped when that token's probability is not over
  the text threshold: such a box passed on ``[CLS]``/``.`` tokens alone and Grounding DINO
  would give it an empty label (its processor instead joins every token over the threshold
  into one label, "red mug blue box", useless with several phrases).
- Prompt: the paper's (and Grounding DINO's) convention: lower case, every phrase ends with
  ".", phrases separated by "." (``"red mug. blue box."``; a prompt's "," and ";" split
  phrases too); leading articles are dropped.
  A prompt made only of words like "all", "objects", "everything" (:data:`ALL_WORDS`)
  becomes the generic phrase ``"object."``, which is how "pick everything" is asked.
- SAM runs once per frame with all boxes batched (``input_boxes``), with multimask output;
  per box the mask with the highest predicted IoU is kept, up-sampled to the image size and
  binarised at SAM's logit 0. Instances under ``min_pixels`` pixels are dropped.
- ``score`` is the detector's box score (what the prompt names), ``box`` the detector's box
  clipped to the image; ``attributes`` keep SAM's predicted IoU (``sam_iou``), the phrase's
  token probability (``text_score``) and the normalised prompt.
- Weights are only read from disk (``local_files_only``): this backend never downloads.
  :mod:`policy.segmentation.random_models` writes random stand-ins for tests and timing.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from policy.segmentation.base import Instance, SegmentationError, SegmenterConfig, check_frame
from policy.segmentation.prompt import ALL_WORDS as PROMPT_ALL_WORDS

#: a prompt made only of these words (and articles) asks for every object: "object."
#: words that ask for every object: the prompt reader's (one list for every backend), plus
#: the glue of "all of them"
ALL_WORDS = PROMPT_ALL_WORDS | {"any", "of", "them"}
ARTICLES = frozenset({"a", "an", "the"})
GENERIC_PHRASE = "object"

WEIGHTS_HELP = (
    "On a machine with internet: "
    "`huggingface-cli download IDEA-Research/grounding-dino-tiny --local-dir W/grounding-dino` "
    "and `huggingface-cli download facebook/sam-vit-base --local-dir W/sam`, copy W here, "
    "then run with `--segmenter groundingdino-sam --weights W` (or `--weights DINO_DIR,SAM_DIR`). "
    "The `geometric` and `sim` segmenters need no weights."
)


def normalise_prompt(prompt: str) -> str:
    """The prompt as Grounding DINO expects it: ``"The red mug"`` -> ``"red mug."``,
    ``"All objects"`` -> ``"object."``, ``"mug, the box"`` -> ``"mug. box."`` (phrases are
    split at ``.`` ``,`` ``;`` and new lines, repeats dropped). Raises
    :class:`SegmentationError` when nothing is left."""
    phrases = []
    for raw in re.split(r"[.,;\n]+", prompt.lower()):
        words = re.sub(r"[^\w\s'-]+", " ", raw).split()
        while words and words[0] in ARTICLES:
            words = words[1:]
        if not words:
            continue
        if all(w in ALL_WORDS or w in ARTICLES for w in words):
            words = [GENERIC_PHRASE]
        phrase = " ".join(words)
        if phrase not in phrases:
            phrases.append(phrase)
    if not phrases:
        raise SegmentationError(
            f"prompt {prompt!r} names nothing: give an object phrase, e.g. 'red mug', "
            "'red mug. blue box' or 'all objects'"
        )
    return " ".join(p + "." for p in phrases)


def resolve_weights(weights: str | None) -> tuple[str, str]:
    """(Grounding DINO, SAM) locations from ``SegmenterConfig.weights``: a directory holding
    ``grounding-dino/`` and ``sam/``, or ``"DINO,SAM"`` (two directories or hub ids already
    in the local Hugging Face cache)."""
    if not weights:
        raise SegmentationError(f"--segmenter groundingdino-sam needs --weights. {WEIGHTS_HELP}")
    if "," in weights:
        parts = [p.strip() for p in weights.split(",")]
        if len(parts) != 2 or not all(parts):
            raise SegmentationError(
                f"--weights {weights!r}: give one directory, or two locations "
                f"'DINO_DIR_OR_ID,SAM_DIR_OR_ID'. {WEIGHTS_HELP}"
            )
        return parts[0], parts[1]
    root = Path(weights).expanduser()
    if not root.is_dir():
        raise SegmentationError(f"--weights {weights}: no such directory. {WEIGHTS_HELP}")
    missing = [d for d in ("grounding-dino", "sam") if not (root / d).is_dir()]
    if missing:
        raise SegmentationError(
            f"--weights {weights}: missing {', '.join(d + '/' for d in missing)} "
            f"(it must hold grounding-dino/ and sam/). {WEIGHTS_HELP}"
        )
    return str(root / "grounding-dino"), str(root / "sam")


def _device(name: str):
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise SegmentationError(
            "device cuda was asked for but torch sees no CUDA device: use device auto or cpu"
        )
    return torch.device(name)


class GroundedSamSegmenter:
    """Grounding DINO + SAM from local ``save_pretrained`` folders; models load once."""

    name = "groundingdino-sam"

    def __init__(self, cfg: SegmenterConfig):
        self.cfg = cfg
        dino_path, sam_path = resolve_weights(cfg.weights)
        try:
            import torch
            from transformers import (
                GroundingDinoForObjectDetection,
                GroundingDinoProcessor,
                SamModel,
                SamProcessor,
            )
        except ImportError as e:
            raise SegmentationError(
                f"the groundingdino-sam segmenter needs transformers ({e}): "
                "`pip install 'transformers>=4.50'`, or use --segmenter geometric"
            ) from e
        self._torch = torch
        self.device = _device(cfg.device)
        loaded = {}
        for key, title, path, classes in (
            (
                "dino",
                "Grounding DINO",
                dino_path,
                (GroundingDinoProcessor, GroundingDinoForObjectDetection),
            ),
            ("sam", "SAM", sam_path, (SamProcessor, SamModel)),
        ):
            try:
                processor = classes[0].from_pretrained(path, local_files_only=True)
                model = classes[1].from_pretrained(path, local_files_only=True)
            except (OSError, ValueError) as e:
                first = str(e).splitlines()[0] if str(e) else ""
                raise SegmentationError(
                    f"cannot load {title} from {path!r} ({type(e).__name__}: {first}); a hub id "
                    f"loads only from the local Hugging Face cache, nothing is downloaded. "
                    f"{WEIGHTS_HELP}"
                ) from e
            loaded[key] = (processor, model.to(self.device).eval())
        self._dino_processor, self._dino = loaded["dino"]
        self._sam_processor, self._sam = loaded["sam"]
        tok = self._dino_processor.tokenizer
        #: token ids at which Grounding DINO splits the prompt into phrases
        self._delimiters = {tok.cls_token_id, tok.sep_token_id, tok.pad_token_id}
        self._delimiters.add(tok.convert_tokens_to_ids("."))

    def segment(
        self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, prompt: str
    ) -> list[Instance]:
        """Instances the prompt names, best detector score first (depth is checked, unused)."""
        check_frame(rgb, depth, K)
        text = normalise_prompt(prompt)
        rgb = np.ascontiguousarray(rgb)
        with self._torch.inference_mode():
            boxes, scores, labels, text_scores = self._detect(rgb, text)
            if len(boxes) == 0:
                return []
            masks, ious = self._masks(rgb, boxes)
        keep = masks.reshape(len(masks), -1).sum(1) >= self.cfg.min_pixels
        order = [i for i in np.argsort(-scores, kind="stable") if keep[i]]
        return [
            Instance(
                masks[i],
                tuple(float(v) for v in boxes[i]),
                float(scores[i]),
                labels[i],
                {"sam_iou": float(ious[i]), "text_score": float(text_scores[i]), "prompt": text},
            )
            for i in order
        ]

    def _detect(self, rgb: np.ndarray, text: str):
        """Boxes (N, 4) pixels clipped to the image, scores (N,), labels (N,), text scores."""
        h, w = rgb.shape[:2]
        inputs = self._dino_processor(images=rgb, text=text, return_tensors="pt").to(self.device)
        outputs = self._dino(**inputs)
        result = self._dino_processor.post_process_grounded_object_detection(
            outputs,
            inputs["input_ids"],
            threshold=self.cfg.box_threshold,
            text_threshold=self.cfg.text_threshold,
            target_sizes=[(h, w)],
        )[0]
        boxes = result["boxes"].float().cpu().numpy().reshape(-1, 4)
        scores = result["scores"].float().cpu().numpy().reshape(-1)
        # named by its best phrase instead of the processor's joined label (module docstring)
        probs = outputs.logits[0].sigmoid().float().cpu().numpy()  # (queries, max_text_len)
        probs = probs[probs.max(-1) > self.cfg.box_threshold]  # the processor's keep rule
        if len(probs) != len(boxes):
            raise SegmentationError(
                f"internal: {len(boxes)} boxes but {len(probs)} kept queries; "
                "report this with the installed transformers version"
            )
        phrase_of_box, text_score = self._phrases(probs, inputs["input_ids"][0], text)
        boxes = np.clip(boxes, 0.0, [w, h, w, h])
        # a box squeezed to under a pixel by clipping lies outside the image: nothing to mask
        ok = (boxes[:, 2] - boxes[:, 0] >= 1.0) & (boxes[:, 3] - boxes[:, 1] >= 1.0)
        ok &= text_score > self.cfg.text_threshold
        return boxes[ok], scores[ok], [phrase_of_box[i] for i in np.flatnonzero(ok)], text_score[ok]

    def _phrases(self, probs: np.ndarray, input_ids, text: str) -> tuple[list[str], np.ndarray]:
        """Per box, the prompt phrase with the most probable token, and that probability.
        Phrases are the token runs between delimiters (``[CLS]``, ``.``, ``[SEP]``), in the
        order of ``text``'s phrases."""
        ids = input_ids.tolist()[: probs.shape[1]]
        spans, start = [], None
        for i, t in enumerate(ids):
            if t in self._delimiters:
                if start is not None:
                    spans.append((start, i))
                start = None
            elif start is None:
                start = i
        if start is not None:
            spans.append((start, len(ids)))
        names = [p.strip() for p in text.split(".") if p.strip()]
        if len(names) != len(spans):  # the prompt was cut at max_text_len
            tok = self._dino_processor.tokenizer
            names = [tok.decode(ids[a:b]).strip() for a, b in spans]
        if not spans or not len(probs):  # nothing kept (a phrase always has a token)
            return [text.rstrip(".")] * len(probs), probs.max(-1, initial=0.0)
        per_phrase = np.stack([probs[:, a:b].max(-1) for a, b in spans], axis=1)
        best = per_phrase.argmax(-1)
        return [names[j] for j in best], per_phrase[np.arange(len(best)), best]

    def _masks(self, rgb: np.ndarray, boxes: np.ndarray):
        """SAM's best mask per box, bool (N, H, W), and its predicted IoU (N,)."""
        torch = self._torch
        inputs = self._sam_processor(
            images=rgb, input_boxes=[boxes.tolist()], return_tensors="pt"
        ).to(self.device)
        out = self._sam(
            pixel_values=inputs["pixel_values"],
            input_boxes=inputs["input_boxes"].float(),
            multimask_output=True,
        )
        iou = out.iou_scores[0]  # (N, 3): SAM's own estimate of each candidate mask's IoU
        best = iou.argmax(-1)
        rows = torch.arange(len(best), device=best.device)
        low_res = out.pred_masks[0][rows, best][:, None]  # (N, 1, h, w) logits
        masks = self._sam_processor.post_process_masks(
            [low_res.float().cpu()],
            inputs["original_sizes"].cpu(),
            inputs["reshaped_input_sizes"].cpu(),
        )[0][:, 0]
        return masks.numpy().astype(bool), iou[rows, best].float().cpu().numpy()
