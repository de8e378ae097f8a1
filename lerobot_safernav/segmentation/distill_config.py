"""The settings of ``safernav-distill-segmenter`` (:mod:`lerobot_safernav.segmentation.distillation`),
apart from it so that the command line's defaults are read without importing torch."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot_safernav import schema


@dataclass
class DistillConfig:
    steps: int = 3000
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    eval_every: int = 250
    seed: int = 0
    input_size: tuple[int, int] = schema.DEFAULT_IMAGE_SIZE
    """(height, width) the network runs at: by default the policy's 64x85, the size SAFER-Nav reads its
    masks at (frames stored larger are resized in; the loss is taken at the stored size)."""
    val_fraction: float = 0.1
    """Held-out share when the dataset records no validation split."""
    context_frames: int = 6
    """Frames per window of the obstacle analysis (SAFER-Nav's context 5 + the current frame)."""
