"""The settings of ``safernav-distill-segmenter`` (:mod:`lerobot_safernav.segmentation.distillation`)
and ``safernav-distill-depth`` (:mod:`lerobot_safernav.segmentation.depth_distillation`), apart from
them so that the command lines' defaults are read without importing torch."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot_safernav import schema


@dataclass
class DistillTrainingConfig:
    """The training sizes and the split both distillations take (``parse_distill_args``' options)."""

    steps: int = 3000
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    eval_every: int = 250
    seed: int = 0
    input_size: tuple[int, int] = schema.DEFAULT_IMAGE_SIZE
    """(height, width) the network runs at: by default the policy's 64x85 (frames stored larger are
    resized in; the loss is taken at the stored size, where SAFER-Nav reads its masks and the
    benchmark's CARE its depth)."""
    val_fraction: float = 0.1
    """Held-out share when the dataset records no validation split."""


@dataclass
class DistillConfig(DistillTrainingConfig):
    context_frames: int = 6
    """Frames per window of the obstacle analysis (SAFER-Nav's context 5 + the current frame)."""


MIN_DEPTH_M = 0.05
MAX_DEPTH_M = 20.0
"""Predicted ranges are clamped to [MIN_DEPTH_M, MAX_DEPTH_M]; rays that hit nothing (no ceiling)
are trained as MAX_DEPTH_M, far beyond CARE's 1-1.2 m proximity threshold."""


@dataclass
class DepthDistillConfig(DistillTrainingConfig):
    min_depth: float = MIN_DEPTH_M
    max_depth: float = MAX_DEPTH_M
