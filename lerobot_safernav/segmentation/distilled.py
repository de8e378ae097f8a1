"""What the two distilled networks and their backends share.

:class:`~lerobot_safernav.segmentation.floor_segmenter.FloorSegmenterNet` (traversable logit) and
:class:`~lerobot_safernav.segmentation.depth_net.MonocularDepthNet` (log range) are both
torchvision's LR-ASPP MobileNetV3-Large, randomly initialized, with one output channel at a fixed
input size (:class:`DistilledNet`), saved as a ``config.json`` + ``model.safetensors`` folder that
:meth:`DistilledNet.load` reads by path or Hub id. Their backends (``DistilledSegmenter``,
``DistilledDepth``) load, batch and describe them the same way (:class:`DistilledBackend`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from lerobot_safernav.policies.processor_navigation import IMAGENET_MEAN, IMAGENET_STD, resize_frames
from lerobot_safernav.segmentation.base import (
    ModelNotAvailableError,
    _check_images,
    model_unavailable_message,
    resolve_device,
)

ARCHITECTURES = ("lraspp_mobilenet_v3_large",)


def frames_to_tensor(images: Sequence[np.ndarray]) -> Tensor:
    """Same-size (H, W, 3) uint8 frames -> (B, 3, H, W) float in [0, 1]."""
    return torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float().div_(255.0)


class DistilledNet(nn.Module):
    """RGB in [0, 1] (B, 3, H, W) at any size -> one output channel (B, 1, H, W) at that size, computed
    at ``input_height`` x ``input_width`` (the frames are resized to it, the output back).

    ``teacher`` records where the training targets came from. A subclass adds
    ``huggingface_hub``'s ``PyTorchModelHubMixin`` and names its folder for :meth:`load`'s errors."""

    folder_kind: ClassVar[str]
    """What :meth:`load` calls a folder of this network ("distilled segmenter")."""
    command: ClassVar[str]
    """The command that makes such a folder."""

    def __init__(
        self,
        input_height: int,
        input_width: int,
        architecture: str,
        teacher: dict | None,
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
        # No pretrained weights: nothing can be downloaded at run time, and the targets are the dataset's.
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
        out = self.net((x - self.mean) / self.std)["out"]
        if tuple(size) != self.input_size:
            out = F.interpolate(out, size=tuple(size), mode="bilinear", align_corners=False)
        return out

    @classmethod
    def load(cls, model_id: str | Path, revision: str | None = None):
        """``from_pretrained`` with one clear error for a missing folder or an offline Hub."""
        path = Path(model_id)
        if path.exists() and not (path / "model.safetensors").is_file():
            raise ModelNotAvailableError(
                f"{path} is not a {cls.folder_kind} folder (no model.safetensors; make one with {cls.command})"
            )
        try:
            return cls.from_pretrained(str(model_id), revision=revision)
        except (OSError, ValueError) as err:
            if path.exists():
                raise
            raise ModelNotAvailableError(model_unavailable_message("distilled", str(model_id), err)) from err


class DistilledBackend:
    """The backend of a :class:`DistilledNet` folder or Hub id (``net_class``), or of ``model``."""

    backend = "distilled"
    net_class: ClassVar[type[DistilledNet]]

    def __init__(
        self,
        model_id: str,
        *,
        revision: str | None = None,
        device: str | None = None,
        batch_size: int = 8,
        model: DistilledNet | None = None,
    ) -> None:
        self.model_id = str(model_id)
        self.revision = revision
        self.device = resolve_device(device)
        self.batch_size = int(batch_size)
        self.model = (model if model is not None else self.net_class.load(model_id, revision)).to(self.device)
        self.model.eval()

    def _per_frame(
        self, images: Sequence[np.ndarray], output: Callable[[Tensor], Tensor]
    ) -> list[np.ndarray]:
        """``output`` ((B, 3, H, W) frames on the device -> (B, H, W)) of each (H, W, 3) uint8 frame, as
        numpy, batch by batch: one forward per batch of one frame size, else one per frame."""
        images = _check_images(images)
        out: list[np.ndarray] = []
        for start in range(0, len(images), self.batch_size):
            batch = images[start : start + self.batch_size]
            groups = [batch] if len({im.shape[:2] for im in batch}) == 1 else [[im] for im in batch]
            for group in groups:
                with torch.inference_mode():
                    result = output(frames_to_tensor(group).to(self.device))
                out.extend(r for r in result.cpu().numpy())
        return out

    def provenance(self) -> dict[str, Any]:
        return {"backend": self.backend, "model_id": self.model_id, "revision": self.revision}
