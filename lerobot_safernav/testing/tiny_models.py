"""Tiny random-init OneFormer / SegFormer checkpoints, built offline, for tests, benchmarks and demos.

They have the real ``transformers`` architectures (so the real loading and inference code runs on
them) but a few hundred thousand parameters, and need no download. A random OneFormer tends to
give one class everywhere, which would make every mask trivially all-true or all-false; the builder
therefore restricts the class head to ADE20K floor (3) and wall (0), spreads and sharpens the
queries (see :func:`_sharpen`), and picks the first seed whose semantic maps on synthetic corridor
frames mix traversable and non-traversable pixels. The resulting model is deterministic for a given
``transformers``/``torch`` version.

``safernav-convert tiny-model DIR`` writes one for trying the CLI end to end.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lerobot_safernav.segmentation.base import ADE20K_TRAVERSABLE_IDS, traversable_from_semantic

ADE20K_NUM_LABELS = 150
TINY_PALETTE = (0, 3)  # wall (not traversable) and floor (traversable)
TINY_PROCESSOR_SIZE = {"shortest_edge": 64, "longest_edge": 128}
_MAX_SEEDS = 40
_MIN_MIXTURE = 0.05  # a "mixed" frame has 5%..95% traversable pixels
_MIN_MIXED_FRAMES = 1 / 3  # ... and at least a third of the calibration frames are mixed


def corridor_frames(num_frames: int, height: int = 48, width: int = 64, seed: int = 0) -> list[np.ndarray]:
    """Synthetic corridor-like RGB frames: a wall band on top, a floor below, a few box obstacles."""
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(num_frames):
        img = np.empty((height, width, 3), dtype=np.uint8)
        horizon = int(rng.integers(height // 3, 2 * height // 3))
        img[:horizon] = rng.integers(120, 255, 3)
        img[horizon:] = rng.integers(0, 120, 3)
        for _ in range(int(rng.integers(1, 4))):
            y, x = int(rng.integers(0, height - 4)), int(rng.integers(0, width - 4))
            h, w = int(rng.integers(4, height // 2)), int(rng.integers(4, width // 2))
            img[y : y + h, x : x + w] = rng.integers(0, 255, 3)
        noise = rng.integers(-12, 13, img.shape)
        frames.append(np.clip(img.astype(np.int16) + noise, 0, 255).astype(np.uint8))
    return frames


def _id2label() -> dict[int, str]:
    return {i: f"ade_{i}" for i in range(ADE20K_NUM_LABELS)}


def tiny_oneformer_config():
    from transformers import OneFormerConfig, SwinConfig

    backbone = SwinConfig(
        embed_dim=16,
        depths=[1, 1, 1, 1],
        num_heads=[1, 1, 2, 2],
        window_size=7,
        out_features=["stage1", "stage2", "stage3", "stage4"],
        drop_path_rate=0.0,
    )
    id2label = _id2label()
    return OneFormerConfig(
        backbone_config=backbone,
        num_labels=ADE20K_NUM_LABELS,
        id2label=id2label,
        label2id={v: k for k, v in id2label.items()},
        num_queries=10,
        hidden_dim=32,
        mask_dim=32,
        conv_dim=32,
        encoder_feedforward_dim=32,
        dim_feedforward=64,
        encoder_layers=1,
        decoder_layers=2,
        num_attention_heads=4,
        text_encoder_width=32,
        text_encoder_n_ctx=4,
        text_encoder_num_layers=1,
        text_encoder_vocab_size=99,
        is_training=False,
    )


def _encode(processor, frames: list[np.ndarray]) -> dict:
    from lerobot_safernav.segmentation.hf import semantic_task_inputs

    enc = processor(images=frames, task_inputs=["semantic"] * len(frames), return_tensors="pt")
    return {
        "pixel_values": enc["pixel_values"],
        "pixel_mask": enc["pixel_mask"],
        "task_inputs": semantic_task_inputs(len(frames)),
    }


def _sharpen(model, processor, calibration: list[np.ndarray], palette: tuple[int, ...]) -> None:
    """Make a random OneFormer's semantic maps vary across pixels and stay within ``palette``.

    At random init the 10 queries are near-identical (query embeddings have std 0.02) and the
    pixel decoder's mask features share a large common offset, so every query's mask covers the
    whole frame and one class wins everywhere. Centring and whitening the mask features on
    calibration frames, spreading the queries and sharpening class and mask heads fixes that.
    """
    import torch

    projection = model.model.pixel_level_module.decoder.mask_projection
    captured = {}
    hook = projection.register_forward_hook(lambda _m, _i, out: captured.setdefault("features", out.detach()))
    with torch.no_grad():
        model(**_encode(processor, calibration))
    hook.remove()
    features = captured["features"]
    mean, std = features.mean(dim=(0, 2, 3)), features.std(dim=(0, 2, 3))
    decoder = model.model.transformer_module.decoder
    with torch.no_grad():
        projection.bias.sub_(mean).div_(std)
        projection.weight.div_(std[:, None, None, None])
        model.model.transformer_module.queries_embedder.weight.mul_(50.0)
        decoder.class_embed.weight.mul_(50.0)
        outside = torch.ones(decoder.class_embed.out_features, dtype=torch.bool)
        outside[list(palette)] = False
        outside[-1] = False  # the null ("no object") class stays as initialised
        decoder.class_embed.bias[outside] -= 50.0
        for param in decoder.mask_embed.layers[-1].parameters():
            param.mul_(10.0)


def _mixed_frame_fraction(model, processor, frames: list[np.ndarray]) -> float:
    """Fraction of ``frames`` whose traversable share (default ADE ids) is within [5%, 95%]."""
    import torch

    with torch.no_grad():
        outputs = model(**_encode(processor, frames))
    maps = processor.post_process_semantic_segmentation(outputs, target_sizes=[f.shape[:2] for f in frames])
    shares = [traversable_from_semantic(m.numpy()).mean() for m in maps]
    return float(np.mean([_MIN_MIXTURE <= s <= 1 - _MIN_MIXTURE for s in shares]))


def build_tiny_oneformer(save_dir: str | Path, *, palette: tuple[int, ...] = TINY_PALETTE) -> Path:
    """Write a tiny random-init OneFormer (+ image processor) to ``save_dir``; returns the folder.

    Loadable by :class:`lerobot_safernav.segmentation.hf.OneFormerSegmenter` like a Hub checkpoint.
    """
    import torch
    from transformers import OneFormerForUniversalSegmentation, OneFormerImageProcessor

    save_dir = Path(save_dir)
    processor = OneFormerImageProcessor(
        size=dict(TINY_PROCESSOR_SIZE), num_labels=ADE20K_NUM_LABELS, ignore_index=255
    )
    calibration = corridor_frames(12, seed=1234)
    config = tiny_oneformer_config()
    for seed in range(_MAX_SEEDS):
        torch.manual_seed(seed)
        model = OneFormerForUniversalSegmentation(config).eval()
        _sharpen(model, processor, calibration, palette)
        if _mixed_frame_fraction(model, processor, calibration) >= _MIN_MIXED_FRAMES:
            model.save_pretrained(save_dir)
            processor.save_pretrained(save_dir)
            return save_dir
    raise RuntimeError(
        f"no seed in 0..{_MAX_SEEDS - 1} gave a tiny OneFormer whose masks mix classes {ADE20K_TRAVERSABLE_IDS} "
        "with others on the calibration frames"
    )


def build_tiny_segformer(save_dir: str | Path, *, seed: int = 0) -> Path:
    """Write a tiny random-init SegFormer (+ image processor, 64x64 input) to ``save_dir``."""
    import torch
    from transformers import SegformerConfig, SegformerForSemanticSegmentation, SegformerImageProcessor

    save_dir = Path(save_dir)
    id2label = _id2label()
    config = SegformerConfig(
        num_encoder_blocks=4,
        depths=[1, 1, 1, 1],
        sr_ratios=[8, 4, 2, 1],
        hidden_sizes=[8, 16, 32, 64],
        num_attention_heads=[1, 1, 2, 2],
        decoder_hidden_size=32,
        num_labels=ADE20K_NUM_LABELS,
        id2label=id2label,
        label2id={v: k for k, v in id2label.items()},
    )
    torch.manual_seed(seed)
    model = SegformerForSemanticSegmentation(config).eval()
    with torch.no_grad():  # spread the logits so the argmax varies across pixels
        model.decode_head.classifier.weight.mul_(20.0)
    model.save_pretrained(save_dir)
    SegformerImageProcessor(size={"height": 64, "width": 64}).save_pretrained(save_dir)
    return save_dir
