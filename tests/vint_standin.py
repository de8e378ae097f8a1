"""Write a checkpoint with the same pickle structure and tensors layout as the released ``vint.pth``.

ViNT's training loop saves ``{"epoch", "model", "optimizer", "avg_total_test_loss",
"scheduler"}`` with the whole ``ViNT`` module pickled. Pickle records classes by import
path, so to produce such a file without ViNT's code we build stand-in classes, register
them under the real paths (``vint_train.models.vint.vint.ViNT``,
``efficientnet_pytorch.model.EfficientNet``, ``efficientnet_pytorch.utils.*``,
``warmup_scheduler.scheduler.GradualWarmupScheduler``, ...) in ``sys.modules`` only while
saving, and remove them again, so whatever loads the file afterwards cannot resolve them.

The stand-in ViNT has the released config (context 5, 4 layers, 4 heads, encoding 512,
early fusion, 5 waypoints with angles): 799 state_dict tensors, like ``vint.pth``.
The encoders reuse our own EfficientNet-B0 layers (same tensor names as efficientnet_pytorch)
with their classes relabelled to efficientnet_pytorch's, plus the ``_fc`` head and the
``GlobalParams``/``BlockArgs`` namedtuples that efficientnet_pytorch objects carry.
"""

from __future__ import annotations

import collections
import math
import sys
import types
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch
from torch import nn

from lerobot_safernav.networks import efficientnet as ours

STANDIN_MODULE_NAMES: tuple[str, ...] = (
    "vint_train",
    "vint_train.models",
    "vint_train.models.vint",
    "vint_train.models.vint.vint",
    "vint_train.models.vint.self_attention",
    "efficientnet_pytorch",
    "efficientnet_pytorch.model",
    "efficientnet_pytorch.utils",
    "warmup_scheduler",
    "warmup_scheduler.scheduler",
)

RELEASED_NUM_TENSORS = 799  # len(vint.pth's ViNT state_dict)


def sinusoidal_positions(seq_len: int, d_model: int) -> torch.Tensor:
    """(1, seq_len, d_model): sin on even, cos on odd dims, base 10000 (ViNT's PositionalEncoding)."""
    position = torch.arange(seq_len, dtype=torch.float32).unsqueeze(1)
    div_term = torch.exp(torch.arange(0, d_model, 2, dtype=torch.float32) * (-math.log(10000.0) / d_model))
    table = torch.zeros(seq_len, d_model)
    table[:, 0::2] = torch.sin(position * div_term)
    table[:, 1::2] = torch.cos(position * div_term)
    return table.unsqueeze(0)


def _make_standin_classes() -> SimpleNamespace:
    """Fresh stand-in classes (new objects on every call: nothing is shared between tests)."""
    GlobalParams = collections.namedtuple(
        "GlobalParams",
        [
            "width_coefficient",
            "depth_coefficient",
            "image_size",
            "dropout_rate",
            "num_classes",
            "batch_norm_momentum",
            "batch_norm_epsilon",
            "drop_connect_rate",
            "depth_divisor",
            "min_depth",
            "include_top",
        ],
    )
    BlockArgs = collections.namedtuple(
        "BlockArgs",
        [
            "num_repeat",
            "kernel_size",
            "stride",
            "expand_ratio",
            "input_filters",
            "output_filters",
            "se_ratio",
            "id_skip",
        ],
    )

    class Conv2dStaticSamePadding(ours.StaticSamePadConv2d):
        pass

    class MemoryEfficientSwish(nn.SiLU):
        pass

    class MBConvBlock(ours.MBConvBlock):
        pass

    relabel = {
        ours.StaticSamePadConv2d: Conv2dStaticSamePadding,
        ours.MBConvBlock: MBConvBlock,
        nn.SiLU: MemoryEfficientSwish,
    }

    class EfficientNet(ours.EfficientNetB0):
        def __init__(self, in_channels: int) -> None:
            super().__init__(in_channels)
            self._fc = nn.Linear(ours.NUM_FEATURES, 1000)
            self._global_params = GlobalParams(1.0, 1.0, 224, 0.2, 1000, 0.99, 1e-3, 0.2, 8, None, True)
            self._blocks_args = [
                BlockArgs(
                    s.num_repeat,
                    s.kernel_size,
                    [s.stride],
                    s.expand_ratio,
                    s.in_channels,
                    s.out_channels,
                    0.25,
                    True,
                )
                for s in ours.B0_STAGES
            ]
            # Same layout, so switching the class only changes the path pickle records.
            for module in self.modules():
                if type(module) in relabel:
                    module.__class__ = relabel[type(module)]

    class PositionalEncoding(nn.Module):
        def __init__(self, d_model: int, max_seq_len: int) -> None:
            super().__init__()
            self.register_buffer("pos_enc", sinusoidal_positions(max_seq_len, d_model))

    class MultiLayerDecoder(nn.Module):
        def __init__(
            self,
            embed_dim: int,
            seq_len: int,
            output_layers: list[int],
            nhead: int,
            num_layers: int,
            ff_dim_factor: int,
        ) -> None:
            super().__init__()
            self.positional_encoding = PositionalEncoding(embed_dim, max_seq_len=seq_len)
            self.sa_layer = nn.TransformerEncoderLayer(
                d_model=embed_dim,
                nhead=nhead,
                dim_feedforward=ff_dim_factor * embed_dim,
                activation="gelu",
                batch_first=True,
                norm_first=True,
            )
            # enable_nested_tensor=False only silences torch's norm_first warning; no tensors change.
            self.sa_decoder = nn.TransformerEncoder(
                self.sa_layer, num_layers=num_layers, enable_nested_tensor=False
            )
            widths = [seq_len * embed_dim, embed_dim, *output_layers]
            self.output_layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))

    class ViNT(nn.Module):
        def __init__(
            self,
            context_size: int = 5,
            len_traj_pred: int = 5,
            obs_encoding_size: int = 512,
            mha_num_attention_heads: int = 4,
            mha_num_attention_layers: int = 4,
            mha_ff_dim_factor: int = 4,
        ) -> None:
            super().__init__()
            self.context_size = context_size
            self.len_trajectory_pred = len_traj_pred
            self.learn_angle = True
            self.num_action_params = 4
            self.obs_encoding_size = obs_encoding_size
            self.obs_encoder = EfficientNet(in_channels=3)
            self.num_obs_features = ours.NUM_FEATURES
            self.goal_encoder = EfficientNet(in_channels=6)
            self.num_goal_features = ours.NUM_FEATURES
            self.compress_obs_enc = nn.Linear(ours.NUM_FEATURES, obs_encoding_size)
            self.compress_goal_enc = nn.Linear(ours.NUM_FEATURES, obs_encoding_size)
            self.decoder = MultiLayerDecoder(
                embed_dim=obs_encoding_size,
                seq_len=context_size + 2,
                output_layers=[256, 128, 64, 32],
                nhead=mha_num_attention_heads,
                num_layers=mha_num_attention_layers,
                ff_dim_factor=mha_ff_dim_factor,
            )
            self.dist_predictor = nn.Sequential(nn.Linear(32, 1))
            self.action_predictor = nn.Sequential(nn.Linear(32, len_traj_pred * self.num_action_params))

    class GradualWarmupScheduler:
        def __init__(
            self,
            optimizer: torch.optim.Optimizer,
            multiplier: float,
            total_epoch: int,
            after_scheduler: object,
        ) -> None:
            self.optimizer = optimizer
            self.multiplier = multiplier
            self.total_epoch = total_epoch
            self.after_scheduler = after_scheduler
            self.finished = False
            self.base_lrs = [group["lr"] for group in optimizer.param_groups]
            self.last_epoch = 0

    return SimpleNamespace(
        **{
            c.__name__: c
            for c in (
                GlobalParams,
                BlockArgs,
                Conv2dStaticSamePadding,
                MemoryEfficientSwish,
                MBConvBlock,
                EfficientNet,
                PositionalEncoding,
                MultiLayerDecoder,
                ViNT,
                GradualWarmupScheduler,
            )
        }
    )


_CLASS_HOMES = {
    "GlobalParams": "efficientnet_pytorch.utils",
    "BlockArgs": "efficientnet_pytorch.utils",
    "Conv2dStaticSamePadding": "efficientnet_pytorch.utils",
    "MemoryEfficientSwish": "efficientnet_pytorch.utils",
    "MBConvBlock": "efficientnet_pytorch.model",
    "EfficientNet": "efficientnet_pytorch.model",
    "PositionalEncoding": "vint_train.models.vint.self_attention",
    "MultiLayerDecoder": "vint_train.models.vint.self_attention",
    "ViNT": "vint_train.models.vint.vint",
    "GradualWarmupScheduler": "warmup_scheduler.scheduler",
}


@contextmanager
def standin_modules_registered() -> Iterator[SimpleNamespace]:
    """Register fresh stand-in classes under ViNT's import paths; restore sys.modules on exit.

    Real modules of the same names (efficientnet_pytorch is installed for tests) are put back.
    """
    saved = {name: sys.modules[name] for name in STANDIN_MODULE_NAMES if name in sys.modules}
    classes = _make_standin_classes()
    modules = {name: types.ModuleType(name) for name in STANDIN_MODULE_NAMES}
    for name, module in modules.items():
        parent, _, child = name.rpartition(".")
        if parent:
            setattr(modules[parent], child, module)
    for class_name, home in _CLASS_HOMES.items():
        cls = getattr(classes, class_name)
        cls.__module__ = home
        cls.__qualname__ = class_name
        setattr(modules[home], class_name, cls)
    sys.modules.update(modules)
    try:
        yield classes
    finally:
        for name in STANDIN_MODULE_NAMES:
            sys.modules.pop(name, None)
        sys.modules.update(saved)


def _fill_buffers_with_distinct_values(model: nn.Module, gen: torch.Generator) -> None:
    # Default BN stats are 0/1 and num_batches_tracked is 0: give the bit-identity check
    # values that a loader could not reproduce by accident.
    for name, buffer in model.named_buffers():
        if name.endswith("num_batches_tracked"):
            buffer.fill_(1234)
        elif name.endswith("running_var"):
            buffer.copy_(0.5 + torch.rand(buffer.shape, generator=gen))
        elif name.endswith("running_mean"):
            buffer.copy_(torch.randn(buffer.shape, generator=gen))


def write_released_format_checkpoint(
    path: str | Path, *, num_layers: int = 4, data_parallel: bool = False, seed: int = 0
) -> dict[str, torch.Tensor]:
    """Save a released-format ViNT checkpoint to ``path``; return its model's state_dict (copies).

    The stand-in modules are gone from ``sys.modules`` when this returns.
    """
    torch.manual_seed(seed)
    with standin_modules_registered() as classes:
        vint = classes.ViNT(mha_num_attention_layers=num_layers)
        _fill_buffers_with_distinct_values(vint, torch.Generator().manual_seed(seed))
        original = {k: v.detach().clone() for k, v in vint.state_dict().items()}
        optimizer = torch.optim.AdamW(vint.parameters(), lr=5e-4)
        cosine = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=100)
        checkpoint = {
            "epoch": 3,
            "model": nn.DataParallel(vint) if data_parallel else vint,
            "optimizer": optimizer,
            "avg_total_test_loss": np.float64(1.5),
            "scheduler": classes.GradualWarmupScheduler(
                optimizer, multiplier=1, total_epoch=4, after_scheduler=cosine
            ),
        }
        torch.save(checkpoint, path)
    return original
