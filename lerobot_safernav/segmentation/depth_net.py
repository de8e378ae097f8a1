"""A small monocular depth network distilled in the simulator: the camera-only depth CARE reads.

CARE (Kim et al.) estimates depth from the RGB frame with UniDepthV2; the benchmark's ``+care`` rows
read the simulator's exact range image instead. This network, trained by ``safernav-distill-depth``
(:mod:`depth_distillation`) on a simulated dataset's frames and their exact depth, gives the
``+care-camera`` rows a depth estimated from the frame alone, so CARE's dependence on its depth
estimate shows up in the benchmark.

* :class:`MonocularDepthNet`: torchvision's LR-ASPP MobileNetV3-Large (random init, the floor
  segmenter's architecture) with one output channel, the log of the range along each pixel's ray
  [m], at a fixed input size, with ``huggingface_hub``'s ``PyTorchModelHubMixin`` (a trained one is
  a ``config.json`` + ``model.safetensors`` folder, loadable by path or Hub id).
* :class:`DistilledDepth`: the depth backend of the benchmark (``--depth distilled:PATH_OR_HUB_ID``):
  (H, W, 3) uint8 frames in, (H, W) float32 ranges at the frame's size out.
"""

from __future__ import annotations

import math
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
    _check_images,
    model_unavailable_message,
    resolve_device,
)
from lerobot_safernav.segmentation.distill_config import MAX_DEPTH_M, MIN_DEPTH_M  # noqa: F401 (re-exported)
from lerobot_safernav.segmentation.floor_segmenter import frames_to_tensor

ARCHITECTURES = ("lraspp_mobilenet_v3_large",)
METRICS_FILE = "depth_distillation.json"  # the held-out report, written next to the weights

DEPTH_SPEC_KINDS = ("distilled",)


class MonocularDepthNet(
    nn.Module,
    PyTorchModelHubMixin,
    library_name="lerobot-safernav",
    tags=["robotics", "navigation", "monocular-depth", "safernav", "care"],
):
    """RGB in [0, 1] (B, 3, H, W) at any size -> log range (B, 1, H, W) at that size
    (:meth:`depth` gives the clamped range in metres).

    ``input_height`` x ``input_width`` is the size the network runs at; ``teacher`` records where its
    training depth came from (the simulator's exact range image)."""

    def __init__(
        self,
        input_height: int = 64,
        input_width: int = 85,
        architecture: str = "lraspp_mobilenet_v3_large",
        min_depth: float = MIN_DEPTH_M,
        max_depth: float = MAX_DEPTH_M,
        teacher: dict | None = None,
    ) -> None:
        super().__init__()
        if architecture not in ARCHITECTURES:
            raise ValueError(f"architecture must be one of {ARCHITECTURES}, got {architecture!r}")
        if min(input_height, input_width) < 32:
            raise ValueError(
                f"input size {input_height}x{input_width} is too small: MobileNetV3 downsamples by 16 (need >= 32)"
            )
        if not 0 < min_depth < max_depth:
            raise ValueError(f"need 0 < min_depth < max_depth, got {min_depth}, {max_depth}")
        from torchvision.models.segmentation import lraspp_mobilenet_v3_large

        self.input_size = (int(input_height), int(input_width))
        self.min_depth, self.max_depth = float(min_depth), float(max_depth)
        self.teacher = teacher
        self.net = lraspp_mobilenet_v3_large(weights=None, weights_backbone=None, num_classes=1)
        for module in self.net.modules():
            # as in FloorSegmenterNet: a short distillation needs running statistics that follow the data
            if isinstance(module, nn.BatchNorm2d):
                module.momentum = 0.1
        # Start at a 2 m range everywhere (the order of a corridor's depths), not at exp(0) = 1 m.
        for head in (self.net.classifier.low_classifier, self.net.classifier.high_classifier):
            nn.init.constant_(head.bias, 0.5 * math.log(2.0))
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, rgb: Tensor) -> Tensor:
        size = rgb.shape[-2:]
        x = resize_frames(rgb, *self.input_size, "bilinear")  # a no-op at the input size
        log_depth = self.net((x - self.mean) / self.std)["out"]
        if tuple(size) != self.input_size:
            log_depth = F.interpolate(log_depth, size=tuple(size), mode="bilinear", align_corners=False)
        return log_depth

    def depth(self, rgb: Tensor) -> Tensor:
        """(B, H, W) range along each pixel's ray [m], clamped to [min_depth, max_depth]."""
        return self(rgb)[:, 0].clamp(math.log(self.min_depth), math.log(self.max_depth)).exp()


class DistilledDepth:
    """The depth backend of a :class:`MonocularDepthNet` folder or Hub id."""

    backend = "distilled"

    def __init__(
        self,
        model_id: str,
        *,
        revision: str | None = None,
        device: str | None = None,
        batch_size: int = 8,
        model: MonocularDepthNet | None = None,
    ) -> None:
        self.model_id = str(model_id)
        self.revision = revision
        self.device = resolve_device(device)
        self.batch_size = int(batch_size)
        self.model = (model if model is not None else load_depth_net(model_id, revision)).to(self.device)
        self.model.eval()

    def depth_maps(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        """(H, W) float32 range images [m] of (H, W, 3) uint8 frames, each at its frame's size."""
        images = _check_images(images)
        out: list[np.ndarray] = []
        for start in range(0, len(images), self.batch_size):
            batch = images[start : start + self.batch_size]
            groups = [batch] if len({im.shape[:2] for im in batch}) == 1 else [[im] for im in batch]
            for group in groups:
                with torch.inference_mode():
                    depth = self.model.depth(frames_to_tensor(group).to(self.device))
                out.extend(d for d in depth.float().cpu().numpy())
        return out

    def provenance(self) -> dict[str, Any]:
        return {
            "backend": self.backend,
            "model_id": self.model_id,
            "revision": self.revision,
            "input_size": list(self.model.input_size),
            "teacher": self.model.teacher or {},
        }


def load_depth_net(model_id: str | Path, revision: str | None = None) -> MonocularDepthNet:
    """``MonocularDepthNet.from_pretrained`` with one clear error for a missing folder or an offline Hub."""
    path = Path(model_id)
    if path.exists() and not (path / "model.safetensors").is_file():
        raise ModelNotAvailableError(
            f"{path} is not a distilled depth network folder (no model.safetensors; "
            "make one with safernav-distill-depth)"
        )
    try:
        return MonocularDepthNet.from_pretrained(str(model_id), revision=revision)
    except (OSError, ValueError) as err:
        if path.exists():
            raise
        raise ModelNotAvailableError(model_unavailable_message("distilled", str(model_id), err)) from err


def make_depth_source(spec: str, *, device: str | None = None, batch_size: int = 1) -> DistilledDepth:
    """The depth backend of ``spec``: ``distilled:PATH_OR_HUB_ID`` (a ``safernav-distill-depth`` folder)."""
    kind, _, arg = spec.partition(":")
    kind, arg = kind.strip().lower(), arg.strip()
    if kind not in DEPTH_SPEC_KINDS or not arg:
        raise ValueError(
            f"depth spec {spec!r}: expected distilled:PATH_OR_HUB_ID (a safernav-distill-depth folder)"
        )
    return DistilledDepth(arg, device=device, batch_size=batch_size)
