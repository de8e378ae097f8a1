"""EfficientNet-B0 as ViNT uses it, written for this project.

ViNT builds its two image encoders with ``efficientnet_pytorch`` 0.7.1
(``EfficientNet.from_name("efficientnet-b0", in_channels=3 or 6)``). We do not depend on
that package at run time:

* it has been unmaintained since 2021;
* its default activation, ``MemoryEfficientSwish``, is a custom ``autograd.Function``
  that blocks tracing / ``torch.export`` and is slower than ``nn.SiLU``.

This module keeps efficientnet_pytorch's module layout and attribute names
(``_conv_stem``, ``_bn0``, ``_blocks.N._expand_conv`` ... ``_conv_head``, ``_bn1``), so the
encoder tensors of ``vint.pth`` load 1:1, and ``tests/test_efficientnet.py`` checks it
numerically against efficientnet_pytorch (a test-only dependency).

Behaviour that matters for matching ViNT:

* every convolution uses TensorFlow-style "same" padding computed once for a
  ``image_size_for_padding`` (224) square input, whatever the real input size
  (efficientnet_pytorch's ``Conv2dStaticSamePadding``). At ViNT's 64x85 (HxW) input this
  drops odd columns and gives a 2x2 grid, where symmetric or dynamic padding gives 2x3;
* BatchNorm ``eps=1e-3``, ``momentum=0.01`` (PyTorch convention; TF's 0.99);
* squeeze-excite on every block, drop-connect (stochastic depth) on residual blocks in
  training mode with rate ``0.2 * block_idx / 16``;
* the ``_fc`` classifier is left out: ViNT only uses the pooled 1280-d feature
  (``_avg_pooling`` then ``_dropout``), and the checkpoint importer skips ``_fc.*``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

# efficientnet_pytorch's GlobalParams for B0: batch_norm_momentum=0.99 is TF's convention
# (weight of the old running value); PyTorch's momentum is the weight of the new batch.
BN_MOMENTUM = 1.0 - 0.99
BN_EPS = 1e-3
SE_RATIO = 0.25
NUM_FEATURES = 1280
STEM_CHANNELS = 32


class StageSpec(NamedTuple):
    """One row of EfficientNet-B0's block table (width and depth multipliers are 1.0)."""

    num_repeat: int
    kernel_size: int
    stride: int
    expand_ratio: int
    in_channels: int
    out_channels: int


B0_STAGES: tuple[StageSpec, ...] = (
    StageSpec(1, 3, 1, 1, 32, 16),
    StageSpec(2, 3, 2, 6, 16, 24),
    StageSpec(2, 5, 2, 6, 24, 40),
    StageSpec(3, 3, 2, 6, 40, 80),
    StageSpec(3, 5, 1, 6, 80, 112),
    StageSpec(4, 5, 2, 6, 112, 192),
    StageSpec(1, 3, 1, 6, 192, 320),
)


def same_padding_for_size(size: int, kernel_size: int, stride: int) -> tuple[int, int]:
    """(before, after) zero padding that makes a conv output ``ceil(size / stride)``.

    TensorFlow's "SAME" rule: the odd pixel of padding goes after (right/bottom).
    """
    out = math.ceil(size / stride)
    total = max((out - 1) * stride + kernel_size - size, 0)
    return total // 2, total - total // 2


def output_size_after_stride(size: int, stride: int) -> int:
    """Spatial size after a "same"-padded conv of this stride."""
    return math.ceil(size / stride)


class StaticSamePadConv2d(nn.Conv2d):
    """Conv2d preceded by a fixed zero padding computed for ``padding_for_size`` input.

    The padding is fixed at construction (not recomputed from the real input), which is
    what makes ViNT's 64x85 input produce a 2x2 grid. ``static_padding`` is a module (not
    a parameter) so the state_dict holds only ``weight``/``bias``, as in efficientnet_pytorch.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int,
        *,
        padding_for_size: int,
        stride: int = 1,
        groups: int = 1,
        bias: bool = False,
    ) -> None:
        super().__init__(
            in_channels, out_channels, kernel_size, stride=stride, padding=0, groups=groups, bias=bias
        )
        before, after = same_padding_for_size(padding_for_size, kernel_size, stride)
        # Square input, so height and width get the same padding.
        pad = (before, after, before, after)
        self.static_padding: nn.Module = nn.ZeroPad2d(pad) if any(pad) else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(self.static_padding(x))


def make_batch_norm(num_features: int) -> nn.BatchNorm2d:
    return nn.BatchNorm2d(num_features, eps=BN_EPS, momentum=BN_MOMENTUM)


def make_swish() -> nn.Module:
    # nn.SiLU computes x * sigmoid(x), the same maths as efficientnet_pytorch's
    # MemoryEfficientSwish, but with a fused kernel that is faster and traceable/exportable.
    return nn.SiLU()


def drop_connect(x: torch.Tensor, drop_rate: float, training: bool) -> torch.Tensor:
    """Stochastic depth: zero a whole sample's residual branch with probability ``drop_rate``.

    Survivors are scaled by ``1 / (1 - drop_rate)`` so the expectation is unchanged. The
    draw (one ``torch.rand`` of shape ``(B, 1, 1, 1)``) and the arithmetic
    (``x / keep * mask``) follow efficientnet_pytorch, so seeded runs of both agree.
    """
    if not training or drop_rate == 0.0:
        return x
    keep_prob = 1.0 - drop_rate
    mask = torch.floor(keep_prob + torch.rand((x.shape[0], 1, 1, 1), dtype=x.dtype, device=x.device))
    return x / keep_prob * mask


class MBConvBlock(nn.Module):
    """Mobile inverted bottleneck: expand 1x1 -> depthwise kxk -> squeeze-excite -> project 1x1.

    Attribute names follow efficientnet_pytorch (``_expand_conv``, ``_bn0``,
    ``_depthwise_conv``, ``_bn1``, ``_se_reduce``, ``_se_expand``, ``_project_conv``,
    ``_bn2``); blocks with ``expand_ratio == 1`` have no ``_expand_conv``/``_bn0``.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        *,
        kernel_size: int,
        stride: int,
        expand_ratio: int,
        input_size_for_padding: int,
        drop_connect_rate: float,
    ) -> None:
        super().__init__()
        hidden = in_channels * expand_ratio
        # Squeeze width is a fraction of the block's input width, not of the expanded width.
        squeezed = max(1, int(in_channels * SE_RATIO))
        size = input_size_for_padding
        self.has_expansion = expand_ratio != 1
        if self.has_expansion:
            self._expand_conv = StaticSamePadConv2d(in_channels, hidden, 1, padding_for_size=size)
            self._bn0 = make_batch_norm(hidden)
        self._depthwise_conv = StaticSamePadConv2d(
            hidden, hidden, kernel_size, padding_for_size=size, stride=stride, groups=hidden
        )
        self._bn1 = make_batch_norm(hidden)
        self._se_reduce = StaticSamePadConv2d(hidden, squeezed, 1, padding_for_size=1, bias=True)
        self._se_expand = StaticSamePadConv2d(squeezed, hidden, 1, padding_for_size=1, bias=True)
        self._project_conv = StaticSamePadConv2d(
            hidden, out_channels, 1, padding_for_size=output_size_after_stride(size, stride)
        )
        self._bn2 = make_batch_norm(out_channels)
        self._swish = make_swish()
        # Stochastic depth only ever drops a residual branch; B0 has no "noskip" blocks.
        self.has_residual = stride == 1 and in_channels == out_channels
        self.drop_connect_rate = drop_connect_rate

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        x = inputs
        if self.has_expansion:
            x = self._swish(self._bn0(self._expand_conv(x)))
        x = self._swish(self._bn1(self._depthwise_conv(x)))
        gate = self._se_expand(self._swish(self._se_reduce(F.adaptive_avg_pool2d(x, 1))))
        x = torch.sigmoid(gate) * x
        x = self._bn2(self._project_conv(x))
        if self.has_residual:
            x = drop_connect(x, self.drop_connect_rate, self.training) + inputs
        return x


def block_drop_connect_rate(base_rate: float, block_idx: int, num_blocks: int) -> float:
    """Linearly increasing stochastic-depth rate; block 0 never drops.

    Same float expression as efficientnet_pytorch (``rate * (idx / n)``), so the keep
    probabilities, and hence seeded training outputs, agree bit for bit.
    """
    return base_rate * (float(block_idx) / num_blocks)


def build_b0_blocks(image_size_for_padding: int, drop_connect_rate: float) -> nn.ModuleList:
    """The 16 MBConv blocks of B0, each padded for the feature size it sees at 224 input."""
    specs: list[tuple[StageSpec, int, int]] = []  # (stage, in_channels, stride) per block
    for stage in B0_STAGES:
        specs.append((stage, stage.in_channels, stage.stride))
        specs.extend((stage, stage.out_channels, 1) for _ in range(stage.num_repeat - 1))

    blocks = nn.ModuleList()
    size = output_size_after_stride(image_size_for_padding, 2)  # after the stride-2 stem
    for idx, (stage, in_channels, stride) in enumerate(specs):
        blocks.append(
            MBConvBlock(
                in_channels,
                stage.out_channels,
                kernel_size=stage.kernel_size,
                stride=stride,
                expand_ratio=stage.expand_ratio,
                input_size_for_padding=size,
                drop_connect_rate=block_drop_connect_rate(drop_connect_rate, idx, len(specs)),
            )
        )
        size = output_size_after_stride(size, stride)
    return blocks


class EfficientNetB0(nn.Module):
    """EfficientNet-B0 feature extractor with efficientnet_pytorch's state_dict layout (no ``_fc``).

    Args:
        in_channels: 3 for ViNT's observation encoder, 6 for its early-fusion goal encoder
            (current frame stacked with the goal image).
        image_size_for_padding: square input size the static "same" paddings are computed
            for. Keep 224 to reproduce ViNT; it is not the size of the real input.
        drop_connect_rate: stochastic-depth rate of the last block (0.2 in B0).
        dropout_rate: dropout on the pooled feature (0.2 in B0, applied by ViNT).
    """

    num_features = NUM_FEATURES
    map_channels = NUM_FEATURES

    def __init__(
        self,
        in_channels: int = 3,
        image_size_for_padding: int = 224,
        *,
        drop_connect_rate: float = 0.2,
        dropout_rate: float = 0.2,
    ) -> None:
        super().__init__()
        self._conv_stem = StaticSamePadConv2d(
            in_channels, STEM_CHANNELS, 3, padding_for_size=image_size_for_padding, stride=2
        )
        self._bn0 = make_batch_norm(STEM_CHANNELS)
        self._blocks = build_b0_blocks(image_size_for_padding, drop_connect_rate)
        last_channels = B0_STAGES[-1].out_channels
        self._conv_head = StaticSamePadConv2d(last_channels, NUM_FEATURES, 1, padding_for_size=1)
        self._bn1 = make_batch_norm(NUM_FEATURES)
        self._avg_pooling = nn.AdaptiveAvgPool2d(1)
        self._dropout = nn.Dropout(dropout_rate)
        self._swish = make_swish()
        self.channels_last = False  # see use_channels_last

    def set_batch_norm_momentum(self, momentum: float) -> EfficientNetB0:
        """PyTorch momentum of every BatchNorm (0.01 is efficientnet_pytorch's, i.e. TF's 0.99)."""
        for module in self.modules():
            if isinstance(module, nn.BatchNorm2d):
                module.momentum = momentum
        return self

    def use_group_norm(self, features_per_group: int = 16) -> EfficientNetB0:
        """Replace every BatchNorm by ``GroupNorm(num_features // features_per_group, num_features)``, as
        NoMaD's ``replace_bn_with_gn`` does (batch statistics do not suit its EMA and diffusion
        training). The modules keep their names, so NoMaD's ``weight``/``bias`` tensors load 1:1."""
        for parent in list(self.modules()):
            for name, child in list(parent.named_children()):
                if isinstance(child, nn.BatchNorm2d):
                    groups = child.num_features // features_per_group
                    setattr(parent, name, nn.GroupNorm(groups, child.num_features))
        return self

    def use_channels_last(self, enabled: bool = True) -> EfficientNetB0:
        """Feed the convolutions channels-last (NHWC) inputs, so every activation is NHWC, which oneDNN
        (CPU) and cuDNN (GPU) convolutions run faster than NCHW (``bench/bench_train.py`` compares the
        two); the outputs equal the NCHW ones to float rounding. The weights keep their default layout:
        checkpoints stay as they are, and LeRobot saves optimizer states with safetensors, which refuses
        non-contiguous tensors."""
        self.channels_last = enabled
        return self

    def extract_features(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) images -> (B, 1280, h, w) feature map; 64x85 gives h, w = 2, 2."""
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        x = self._swish(self._bn0(self._conv_stem(x)))
        for block in self._blocks:
            x = block(x)
        return self._swish(self._bn1(self._conv_head(x)))

    def pooled_features(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, 1280): global average pool then dropout, as ViNT's encoders do."""
        pooled = self._avg_pooling(self.extract_features(x)).flatten(start_dim=1)
        return self._dropout(pooled)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.extract_features(x)
