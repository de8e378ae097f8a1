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
from typing import Any

import numpy as np
from huggingface_hub import PyTorchModelHubMixin
from torch import Tensor, nn

from lerobot_safernav.segmentation.distill_config import MAX_DEPTH_M, MIN_DEPTH_M  # noqa: F401 (re-exported)
from lerobot_safernav.segmentation.distilled import DistilledBackend, DistilledNet

METRICS_FILE = "depth_distillation.json"  # the held-out report, written next to the weights

DEPTH_SPEC_KINDS = ("distilled",)


class MonocularDepthNet(
    DistilledNet,
    PyTorchModelHubMixin,
    library_name="lerobot-safernav",
    tags=["robotics", "navigation", "monocular-depth", "safernav", "care"],
):
    """RGB in [0, 1] (B, 3, H, W) at any size -> log range (B, 1, H, W) at that size
    (:meth:`depth` gives the clamped range in metres).

    ``input_height`` x ``input_width`` is the size the network runs at; ``teacher`` records where its
    training depth came from (the simulator's exact range image)."""

    folder_kind = "distilled depth network"
    command = "safernav-distill-depth"

    def __init__(
        self,
        input_height: int = 64,
        input_width: int = 85,
        architecture: str = "lraspp_mobilenet_v3_large",
        min_depth: float = MIN_DEPTH_M,
        max_depth: float = MAX_DEPTH_M,
        teacher: dict | None = None,
    ) -> None:
        super().__init__(input_height, input_width, architecture, teacher)
        if not 0 < min_depth < max_depth:
            raise ValueError(f"need 0 < min_depth < max_depth, got {min_depth}, {max_depth}")
        self.min_depth, self.max_depth = float(min_depth), float(max_depth)
        # Start at a 2 m range everywhere (the order of a corridor's depths), not at exp(0) = 1 m.
        for head in (self.net.classifier.low_classifier, self.net.classifier.high_classifier):
            nn.init.constant_(head.bias, 0.5 * math.log(2.0))

    def depth(self, rgb: Tensor) -> Tensor:
        """(B, H, W) range along each pixel's ray [m], clamped to [min_depth, max_depth]."""
        return self(rgb)[:, 0].clamp(math.log(self.min_depth), math.log(self.max_depth)).exp()


class DistilledDepth(DistilledBackend):
    """The depth backend of a :class:`MonocularDepthNet` folder or Hub id."""

    net_class = MonocularDepthNet

    def depth_maps(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        """(H, W) float32 range images [m] of (H, W, 3) uint8 frames, each at its frame's size."""
        return self._per_frame(images, lambda rgb: self.model.depth(rgb).float())

    def provenance(self) -> dict[str, Any]:
        return {
            **super().provenance(),
            "input_size": list(self.model.input_size),
            "teacher": self.model.teacher or {},
        }


def make_depth_source(spec: str, *, device: str | None = None, batch_size: int = 1) -> DistilledDepth:
    """The depth backend of ``spec``: ``distilled:PATH_OR_HUB_ID`` (a ``safernav-distill-depth`` folder)."""
    kind, _, arg = spec.partition(":")
    kind, arg = kind.strip().lower(), arg.strip()
    if kind not in DEPTH_SPEC_KINDS or not arg:
        raise ValueError(
            f"depth spec {spec!r}: expected distilled:PATH_OR_HUB_ID (a safernav-distill-depth folder)"
        )
    return DistilledDepth(arg, device=device, batch_size=batch_size)
