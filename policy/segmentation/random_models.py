"""Randomly initialised Grounding DINO and SAM models, built offline, saved like real weights.

:func:`write_random_models` writes ``out_dir/grounding-dino/`` and ``out_dir/sam/`` exactly as
``save_pretrained`` writes downloaded checkpoints (model, image processor, tokenizer), so the
``groundingdino-sam`` backend is exercised through its real loading path on machines that
cannot download weights. The detections of random models are meaningless: ``tiny`` is for
tests (a few MB, loads and runs in about a second), ``full`` has the real architectures'
default sizes (Grounding DINO Swin-T + BERT-base, SAM ViT-B) and is for timing only.

The tokenizer is a small WordPiece vocabulary that keeps bert-base-uncased's ids for the
tokens Grounding DINO treats specially (``[CLS]`` 101, ``[SEP]`` 102, ``.`` 1012, ``?`` 1029:
the model splits the prompt into phrases at these ids), plus single letters and ``##``
continuations so that any lower-case ASCII prompt tokenises without ``[UNK]``.
"""

from __future__ import annotations

import string
from pathlib import Path

#: whole words the vocabulary holds (anything else is spelt with letters and ## pieces)
WORDS = (
    "object objects all everything thing things item items a an the red green blue yellow "
    "orange purple black white grey gray brown pink box boxes mug cup can bottle ball banana "
    "apple bowl block cylinder sphere cube toy tool small large big tall flat round and of on"
).split()


def _vocab() -> dict[str, int]:
    """bert-base-uncased's ids for the special tokens and ASCII punctuation, then words."""
    tokens = ["[PAD]"] + [f"[unused{i}]" for i in range(99)] + ["[UNK]", "[CLS]", "[SEP]"]
    tokens += ["[MASK]"] + [f"[unused{i}]" for i in range(99, 99 + 999 - 104)]
    # ids 999..1029 are "!" .. "?" in bert-base-uncased, "." at 1012 and "?" at 1029
    tokens += [chr(c) for c in range(ord("!"), ord("?") + 1)]
    assert tokens.index(".") == 1012 and tokens.index("?") == 1029 and tokens.index("[SEP]") == 102
    tokens += [c for c in string.ascii_lowercase] + [f"##{c}" for c in string.ascii_lowercase]
    tokens += [f"##{c}" for c in string.digits]
    tokens += [w for w in WORDS if w not in tokens]
    return {t: i for i, t in enumerate(tokens)}


def _grounding_dino(size: str, vocab_size: int):
    from transformers import BertConfig, GroundingDinoConfig, SwinConfig

    if size == "full":
        # the library defaults are IDEA-Research/grounding-dino-tiny: Swin-T + BERT-base
        return GroundingDinoConfig(
            text_config=BertConfig(vocab_size=vocab_size), disable_custom_kernels=True
        )
    swin = SwinConfig(
        image_size=64,
        patch_size=4,
        embed_dim=16,
        depths=[1, 1, 1, 1],
        num_heads=[1, 1, 2, 2],
        window_size=4,
        mlp_ratio=2.0,
        out_indices=[2, 3, 4],
    )
    bert = BertConfig(
        vocab_size=vocab_size,
        hidden_size=32,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=64,
        max_position_embeddings=256,
    )
    return GroundingDinoConfig(
        backbone_config=swin,
        text_config=bert,
        num_queries=10,
        d_model=32,
        encoder_layers=1,
        decoder_layers=2,  # the decoder refines boxes layer to layer: fewer than 2 fails
        encoder_ffn_dim=64,
        decoder_ffn_dim=64,
        encoder_attention_heads=2,
        decoder_attention_heads=2,
        encoder_n_points=2,
        decoder_n_points=2,
        disable_custom_kernels=True,
    )


def _sam(size: str):
    from transformers import (
        SamConfig,
        SamMaskDecoderConfig,
        SamPromptEncoderConfig,
        SamVisionConfig,
    )

    # SamVisionConfig's default initializer_range (1e-10) leaves a random encoder's
    # activations so small that CPU arithmetic drops into denormals, 3-10x slower than real
    # weights run: initialise at the usual 0.02 instead
    if size == "full":  # otherwise the library defaults, which are facebook/sam-vit-base
        return SamConfig(vision_config=SamVisionConfig(initializer_range=0.02))
    return SamConfig(
        vision_config=SamVisionConfig(
            initializer_range=0.02,
            image_size=64,
            patch_size=8,
            hidden_size=32,
            output_channels=32,
            num_hidden_layers=2,
            num_attention_heads=2,
            window_size=4,
            global_attn_indexes=[1],
            num_pos_feats=16,  # 2 * num_pos_feats must equal the prompt encoder's width
            mlp_dim=64,
        ),
        prompt_encoder_config=SamPromptEncoderConfig(
            hidden_size=32, image_size=64, patch_size=8, mask_input_channels=4
        ),
        mask_decoder_config=SamMaskDecoderConfig(
            hidden_size=32,
            mlp_dim=64,
            num_hidden_layers=2,
            num_attention_heads=2,
            iou_head_hidden_dim=32,
        ),
    )


def write_random_models(out_dir: str | Path, size: str = "tiny", seed: int = 0) -> Path:
    """Write random Grounding DINO and SAM checkpoints to ``out_dir/grounding-dino`` and
    ``out_dir/sam`` and return ``out_dir`` (pass it as ``--weights``).

    ``size`` is ``tiny`` (tests) or ``full`` (the real architectures' sizes, for timing).
    The same ``seed`` gives the same weights."""
    if size not in ("tiny", "full"):
        raise ValueError(f"size must be 'tiny' or 'full', got {size!r}")
    import torch
    from transformers import (
        BertTokenizer,
        GroundingDinoForObjectDetection,
        GroundingDinoImageProcessorPil,
        GroundingDinoProcessor,
        SamImageProcessorPil,
        SamModel,
        SamProcessor,
    )

    out = Path(out_dir)
    vocab = _vocab()
    tokenizer = BertTokenizer(vocab=vocab, do_lower_case=True, model_max_length=256)
    tiny = size == "tiny"

    torch.manual_seed(seed)
    dino = GroundingDinoForObjectDetection(_grounding_dino(size, len(vocab))).eval()
    dino_images = GroundingDinoImageProcessorPil(
        **({"size": {"shortest_edge": 64, "longest_edge": 96}} if tiny else {})
    )
    dino.save_pretrained(out / "grounding-dino")
    GroundingDinoProcessor(dino_images, tokenizer).save_pretrained(out / "grounding-dino")

    torch.manual_seed(seed + 1)
    sam = SamModel(_sam(size)).eval()
    sam_images = SamImageProcessorPil(
        **(
            {
                "size": {"longest_edge": 64},
                "pad_size": {"height": 64, "width": 64},
                "mask_size": {"longest_edge": 16},
                "mask_pad_size": {"height": 16, "width": 16},
            }
            if tiny
            else {}
        )
    )
    sam.save_pretrained(out / "sam")
    SamProcessor(sam_images).save_pretrained(out / "sam")
    return out
