"""The image encoders a navigation network can be built on, behind one interface.

``efficientnet-b0`` (the default) is ViNT's and the paper's encoder, with the released checkpoints'
tensor names (``efficientnet.py``). ``mobilenet-v3-small`` is torchvision's MobileNetV3-Small, randomly
initialized, for training from scratch where EfficientNet-B0 is too slow (a small CPU).
``mobilenet-v2`` is torchvision's MobileNetV2, GNM's encoder (``policies/gnm``). ``conv4`` is a
four-layer strided CNN whose 4x6 feature map is flattened, not averaged: the encoder with which a
network trained from scratch on a CPU learns the waypoints (``results/training/README.md``). No released
ViNT or NoMaD weights exist for the last two, so they serve networks trained in this package only.

All give ``extract_features`` (B, C, h, w) with ``map_channels`` C, ``pooled_features`` (B, F) after
ViNT's dropout with ``num_features`` F, and take the same BatchNorm / GroupNorm / channels-last settings.
"""

from __future__ import annotations

import torch
from torch import nn
from torchvision.models import mobilenet_v2, mobilenet_v3_small

from lerobot_safernav.networks.efficientnet import EfficientNetB0
from lerobot_safernav.networks.encoder_names import IMAGE_ENCODERS


class _NormSettings:
    """BatchNorm momentum, BatchNorm -> GroupNorm and channels-last, shared by the torchvision-style
    encoders (EfficientNet-B0 keeps the released checkpoint's own implementation)."""

    channels_last = False

    def set_batch_norm_momentum(self, momentum: float):
        for module in self.modules():
            if isinstance(module, nn.BatchNorm2d):
                module.momentum = momentum
        return self

    def use_group_norm(self, features_per_group: int = 16):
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

    def use_channels_last(self, enabled: bool = True):
        self.channels_last = enabled
        return self

    def extract_features(self, x: torch.Tensor) -> torch.Tensor:
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.features(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.extract_features(x)


def with_stem_for(features: nn.Sequential, in_channels: int) -> nn.Sequential:
    """torchvision MobileNet ``features`` whose first convolution takes ``in_channels`` channels."""
    if in_channels != 3:
        stem = features[0][0]
        features[0][0] = nn.Conv2d(
            in_channels,
            stem.out_channels,
            stem.kernel_size,
            stride=stem.stride,
            padding=stem.padding,
            bias=False,
        )
    return features


class _TorchvisionMobileNet(_NormSettings, nn.Module):
    """A torchvision MobileNet's feature layers with a stem for ``in_channels`` inputs, a global
    average pool and dropout; subclasses name the network and its output channels."""

    num_features = 0
    map_channels = 0

    @staticmethod
    def build_features() -> nn.Sequential:
        raise NotImplementedError

    def __init__(self, in_channels: int = 3, dropout_rate: float = 0.2) -> None:
        super().__init__()
        self.features = with_stem_for(self.build_features(), in_channels)
        self._avg_pooling = nn.AdaptiveAvgPool2d(1)
        self._dropout = nn.Dropout(dropout_rate)

    def pooled_features(self, x: torch.Tensor) -> torch.Tensor:
        return self._dropout(self._avg_pooling(self.extract_features(x)).flatten(start_dim=1))


class MobileNetV3SmallEncoder(_TorchvisionMobileNet):
    """torchvision's MobileNetV3-Small (576 channels, stride 32), random init."""

    num_features = map_channels = 576

    @staticmethod
    def build_features() -> nn.Sequential:
        return mobilenet_v3_small(weights=None).features


class MobileNetV2Encoder(_TorchvisionMobileNet):
    """torchvision's MobileNetV2 (1280 channels, stride 32), random init: GNM's encoder, whose stem
    takes the frames GNM stacks on channels."""

    num_features = map_channels = 1280

    @staticmethod
    def build_features() -> nn.Sequential:
        return mobilenet_v2(weights=None).features


class Conv4Encoder(_NormSettings, nn.Module):
    """Four 5x5/3x3 stride-2 convolutions with ReLU (32, 64, 96, 128 channels, no normalization: the
    configuration of the runs in ``results/training/README.md``), the map resized to 4x6 (the map of a 64x85
    frame, so a no-op at ViNT's input size) and flattened into a linear layer to ``num_features``.

    Written here because no maintained library defines a CNN this small: on a CPU the per-frame encoder is
    most of a navigation network's cost (``bench/bench_train.py``), and a flattened map keeps where the
    corridor's walls and openings are, which the waypoints depend on (an average pool keeps only what is
    there).
    """

    num_features = 256
    map_channels = 128
    map_size = (4, 6)

    def __init__(self, in_channels: int = 3, dropout_rate: float = 0.2) -> None:
        super().__init__()
        widths = (32, 64, 96, 128)
        layers, channels = [], in_channels
        for i, width in enumerate(widths):
            kernel = 5 if i == 0 else 3
            layers += [
                nn.Conv2d(channels, width, kernel, stride=2, padding=kernel // 2),
                nn.ReLU(inplace=True),
            ]
            channels = width
        self.features = nn.Sequential(*layers)
        self._map_pooling = nn.AdaptiveAvgPool2d(self.map_size)
        self._fc = nn.Linear(self.map_channels * self.map_size[0] * self.map_size[1], self.num_features)
        self._dropout = nn.Dropout(dropout_rate)

    def pooled_features(self, x: torch.Tensor) -> torch.Tensor:
        flat = self._map_pooling(self.extract_features(x)).flatten(start_dim=1)
        return self._dropout(torch.relu(self._fc(flat)))


ENCODER_CLASSES: dict[str, type[nn.Module]] = {
    "efficientnet-b0": EfficientNetB0,
    "mobilenet-v3-small": MobileNetV3SmallEncoder,
    "mobilenet-v2": MobileNetV2Encoder,
    "conv4": Conv4Encoder,
}
"""The class of each name of :data:`IMAGE_ENCODERS` (``encoder_names``, which configurations read)."""


def make_image_encoder(name: str, in_channels: int, dropout_rate: float) -> nn.Module:
    """The encoder ``name`` (one of :data:`IMAGE_ENCODERS`) for ``in_channels`` inputs."""
    if name not in ENCODER_CLASSES:
        raise ValueError(f"image_encoder must be one of {IMAGE_ENCODERS}, got {name!r}")
    return ENCODER_CLASSES[name](in_channels=in_channels, dropout_rate=dropout_rate)
