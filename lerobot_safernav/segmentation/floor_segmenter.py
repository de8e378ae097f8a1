"""A small floor segmenter distilled from a dataset's own masks, fast enough for a CPU robot.

The paper labels floor with OneFormer on a laptop GPU; on a small CPU an architecture-sized OneFormer,
and even SegFormer-B0, is too slow for the 4 Hz control loop (``bench/bench_deploy.py
--full-size-segmenters`` times them; ``results/deploy/``). SAFER-Nav needs only the binary
traversability mask at the policy's 64x85 input, so a small network trained on the (RGB, teacher mask)
pairs a converted dataset already holds (``safernav-distill-segmenter``, :mod:`distillation`) can
stand in for the teacher.

* :class:`FloorSegmenterNet`: torchvision's LR-ASPP MobileNetV3-Large (randomly initialized, one
  output channel: the traversable logit) at a fixed input size, with ``huggingface_hub``'s
  ``PyTorchModelHubMixin``, so a trained one is a Hub-compatible folder (``config.json`` +
  ``model.safetensors``) that ``from_pretrained`` loads by path or Hub id and ``push_to_hub`` uploads.
* :class:`DistilledSegmenter`: the :class:`~lerobot_safernav.segmentation.base.Segmenter` backend
  (``--segmenter distilled:PATH_OR_HUB_ID``) the conversion, the ``Navigator``, the replay, the ROS 2
  node and the simulator benchmark use. It resizes each frame to the network's input size, as the
  network was trained, and the logit map back to the frame's size.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from huggingface_hub import PyTorchModelHubMixin
from torch import Tensor, nn
from torch.nn import functional as F

from lerobot_safernav.policies.processor_navigation import IMAGENET_MEAN, IMAGENET_STD, resize_frames
from lerobot_safernav.segmentation.base import (
    ModelNotAvailableError,
    SegmentationError,
    _check_images,
    model_unavailable_message,
    resolve_device,
)

ARCHITECTURES = ("lraspp_mobilenet_v3_large",)
METRICS_FILE = "distillation.json"  # the held-out report, written next to the weights


class FloorSegmenterNet(
    nn.Module,
    PyTorchModelHubMixin,
    library_name="lerobot-safernav",
    tags=["robotics", "navigation", "traversability", "semantic-segmentation", "safernav"],
):
    """RGB in [0, 1] (B, 3, H, W) at any size -> traversable logits (B, 1, H, W) at that size.

    ``input_height`` x ``input_width`` is the size the network runs at (the frames are resized to it);
    ``teacher`` records the mask source it was distilled from (the dataset's ``mask_source``)."""

    def __init__(
        self,
        input_height: int = 64,
        input_width: int = 85,
        architecture: str = "lraspp_mobilenet_v3_large",
        teacher: dict | None = None,
    ) -> None:
        super().__init__()
        if architecture not in ARCHITECTURES:
            raise ValueError(f"architecture must be one of {ARCHITECTURES}, got {architecture!r}")
        if min(input_height, input_width) < 32:
            raise ValueError(
                f"input size {input_height}x{input_width} is too small: MobileNetV3 downsamples by 16 (need >= 32)"
            )
        from torchvision.models.segmentation import lraspp_mobilenet_v3_large

        self.input_size = (int(input_height), int(input_width))
        self.teacher = teacher
        # No pretrained weights: nothing can be downloaded at run time, and the masks are binary floor.
        self.net = lraspp_mobilenet_v3_large(weights=None, weights_backbone=None, num_classes=1)
        for module in self.net.modules():
            # torchvision's MobileNetV3 momentum (0.01) suits ImageNet-long schedules; a distillation of a
            # few thousand steps would evaluate with running statistics still near their initial values.
            if isinstance(module, nn.BatchNorm2d):
                module.momentum = 0.1
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, rgb: Tensor) -> Tensor:
        size = rgb.shape[-2:]
        x = resize_frames(rgb, *self.input_size, "bilinear")  # a no-op at the input size
        logits = self.net((x - self.mean) / self.std)["out"]
        if tuple(size) != self.input_size:
            logits = F.interpolate(logits, size=tuple(size), mode="bilinear", align_corners=False)
        return logits


def frames_to_tensor(images: Sequence[np.ndarray]) -> Tensor:
    """Same-size (H, W, 3) uint8 frames -> (B, 3, H, W) float in [0, 1]."""
    return torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float().div_(255.0)


class DistilledSegmenter:
    """The Segmenter backend of a :class:`FloorSegmenterNet` folder or Hub id."""

    backend = "distilled"

    def __init__(
        self,
        model_id: str,
        *,
        revision: str | None = None,
        device: str | None = None,
        batch_size: int = 8,
        model: FloorSegmenterNet | None = None,
    ) -> None:
        self.model_id = str(model_id)
        self.revision = revision
        self.device = resolve_device(device)
        self.batch_size = int(batch_size)
        self.model = (model if model is not None else load_floor_segmenter(model_id, revision)).to(
            self.device
        )
        self.model.eval()

    def traversable_masks(
        self, images: Sequence[np.ndarray], keys: Sequence[str] | None = None
    ) -> list[np.ndarray]:
        images = _check_images(images)
        out: list[np.ndarray] = []
        for start in range(0, len(images), self.batch_size):
            batch = images[start : start + self.batch_size]
            sizes = {im.shape[:2] for im in batch}
            groups = [batch] if len(sizes) == 1 else [[im] for im in batch]  # one size per forward
            for group in groups:
                with torch.inference_mode():
                    logits = self.model(frames_to_tensor(group).to(self.device))
                out.extend(m for m in (logits[:, 0] > 0).cpu().numpy())
        return out

    def semantic_maps(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        raise SegmentationError(
            f"{self.model_id} is a distilled floor segmenter: it predicts traversability only, no ADE20K "
            "classes (use traversable_masks)"
        )

    def provenance(self) -> dict[str, Any]:
        teacher = self.model.teacher or {}
        return {
            "backend": self.backend,
            "model_id": self.model_id,
            "revision": self.revision,
            "class_ids": None,
            "label_space": "binary traversability distilled from "
            + str(teacher.get("backend", "an unrecorded teacher")),
            "teacher": teacher,
        }


def load_floor_segmenter(model_id: str | Path, revision: str | None = None) -> FloorSegmenterNet:
    """``FloorSegmenterNet.from_pretrained`` with one clear error for a missing folder or an offline Hub."""
    path = Path(model_id)
    if path.exists() and not (path / "model.safetensors").is_file():
        raise ModelNotAvailableError(
            f"{path} is not a distilled segmenter folder (no model.safetensors; "
            "make one with safernav-distill-segmenter)"
        )
    try:
        return FloorSegmenterNet.from_pretrained(str(model_id), revision=revision)
    except (OSError, ValueError) as err:
        if path.exists():
            raise
        raise ModelNotAvailableError(model_unavailable_message("distilled", str(model_id), err)) from err


def read_distillation_report(folder: str | Path) -> dict | None:
    """The held-out report saved with a distilled segmenter (None when absent)."""
    path = Path(folder) / METRICS_FILE
    return json.loads(path.read_text()) if path.is_file() else None
