"""The image encoders a navigation network can be built on, behind one interface.

``efficientnet-b0`` (the default) is ViNT's and the paper's encoder, with the released checkpoints'
tensor names (``efficientnet.py``). ``mobilenet-v3-small`` is torchvision's MobileNetV3-Small, randomly
initialized, for training from scratch where EfficientNet-B0 is too slow (a 2-core CPU); no released
ViNT or NoMaD weights exist for it, so it serves networks trained in this package only.

Both give ``extract_features`` (B, C, h, w), ``pooled_features`` (B, C) after ViNT's dropout, and
``num_features`` C, and take the same BatchNorm / GroupNorm / channels-last settings.
"""

from __future__ import annotations

import torch
from torch import nn
from torchvision.models import mobilenet_v3_small

from lerobot_safernav.networks.efficientnet import EfficientNetB0

IMAGE_ENCODERS = ("efficientnet-b0", "mobilenet-v3-small")


class MobileNetV3SmallEncoder(nn.Module):
    """torchvision's MobileNetV3-Small feature layers (576 channels, stride 32) with a stem for
    ``in_channels`` inputs, a global average pool and dropout."""

    num_features = 576

    def __init__(self, in_channels: int = 3, dropout_rate: float = 0.2) -> None:
        super().__init__()
        self.features = mobilenet_v3_small(weights=None).features
        if in_channels != 3:
            stem = self.features[0][0]
            self.features[0][0] = nn.Conv2d(
                in_channels,
                stem.out_channels,
                stem.kernel_size,
                stride=stem.stride,
                padding=stem.padding,
                bias=False,
            )
        self._avg_pooling = nn.AdaptiveAvgPool2d(1)
        self._dropout = nn.Dropout(dropout_rate)
        self.channels_last = False

    def set_batch_norm_momentum(self, momentum: float) -> MobileNetV3SmallEncoder:
        for module in self.modules():
            if isinstance(module, nn.BatchNorm2d):
                module.momentum = momentum
        return self

    def use_group_norm(self, features_per_group: int = 16) -> MobileNetV3SmallEncoder:
        """Every BatchNorm becomes a GroupNorm of about ``features_per_group`` channels per group (the
        largest group count at most channels / features_per_group that divides the channels, as
        MobileNet's widths are not all multiples of 16)."""
        for parent in list(self.modules()):
            for name, child in list(parent.named_children()):
                if isinstance(child, nn.BatchNorm2d):
                    channels = child.num_features
                    groups = max(1, channels // features_per_group)
                    while channels % groups:
                        groups -= 1
                    setattr(parent, name, nn.GroupNorm(groups, channels))
        return self

    def use_channels_last(self, enabled: bool = True) -> MobileNetV3SmallEncoder:
        self.channels_last = enabled
        return self

    def extract_features(self, x: torch.Tensor) -> torch.Tensor:
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.features(x)

    def pooled_features(self, x: torch.Tensor) -> torch.Tensor:
        return self._dropout(self._avg_pooling(self.extract_features(x)).flatten(start_dim=1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.extract_features(x)


def make_image_encoder(name: str, in_channels: int, dropout_rate: float) -> nn.Module:
    """The encoder ``name`` (one of :data:`IMAGE_ENCODERS`) for ``in_channels`` inputs."""
    if name == "efficientnet-b0":
        return EfficientNetB0(in_channels=in_channels, dropout_rate=dropout_rate)
    if name == "mobilenet-v3-small":
        return MobileNetV3SmallEncoder(in_channels=in_channels, dropout_rate=dropout_rate)
    raise ValueError(f"image_encoder must be one of {IMAGE_ENCODERS}, got {name!r}")
