"""ViNT's RGB-goal branch, shared by the ``vint`` and ``safernav`` policies; its frame and goal
encoders (:class:`FrameGoalEncoders`) are also the base of NoMaD's vision encoder.

Module and parameter names follow ViNT's ``vint_train.models.vint.ViNT`` so the released
checkpoint's tensors load 1:1 (``obs_encoder.*``, ``goal_encoder.*``, ``compress_obs_enc.*``,
``compress_goal_enc.*``, ``decoder.positional_encoding.pos_enc``, ``decoder.sa_decoder.layers.N.*``,
``decoder.output_layers.N.*``). ViNT's unused duplicate ``decoder.sa_layer`` and the EfficientNet
classifier heads ``_fc`` are not built; the importer skips them by name.

The forward is split so that deployment can cache per-frame work: ``encode_frames`` (one
observation token per frame), ``encode_goals`` (one goal-fusion token per (current, goal) pair) and
``decode`` (transformer + MLP to z).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from lerobot_safernav.networks.image_encoders import make_image_encoder


def sinusoidal_encoding(length: int, dim: int) -> Tensor:
    """(length, dim) sinusoidal positional encoding: sin on even, cos on odd dimensions, base 10000."""
    position = torch.arange(length, dtype=torch.float32)[:, None]
    frequency = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    encoding = torch.zeros(length, dim)
    encoding[:, 0::2] = torch.sin(position * frequency)
    encoding[:, 1::2] = torch.cos(position * frequency)
    return encoding


class PositionalEncoding(nn.Module):
    """Adds a fixed sinusoidal encoding; kept as the persistent buffer ``pos_enc`` (1, L, d) because
    ViNT's checkpoint stores it."""

    def __init__(self, dim: int, max_len: int):
        super().__init__()
        self.register_buffer("pos_enc", sinusoidal_encoding(max_len, dim)[None])

    def forward(self, tokens: Tensor) -> Tensor:
        return tokens + self.pos_enc[:, : tokens.shape[1]]


def pre_norm_encoder(
    dim: int, heads: int, layers: int, ff_factor: int, dropout: float
) -> nn.TransformerEncoder:
    """Pre-norm GELU transformer encoder, batch first: ViNT's f and the segmentation transformer."""
    layer = nn.TransformerEncoderLayer(
        d_model=dim,
        nhead=heads,
        dim_feedforward=ff_factor * dim,
        dropout=dropout,
        activation="gelu",
        batch_first=True,
        norm_first=True,
    )
    # Nested-tensor fast path only applies to post-norm layers; disabling it silences the warning.
    return nn.TransformerEncoder(layer, num_layers=layers, enable_nested_tensor=False)


class ViNTDecoder(nn.Module):
    """ViNT's MultiLayerDecoder: positional encoding, transformer f, then flatten and an MLP with a
    ReLU after every layer, the last (32-d) included, as in ViNT."""

    def __init__(
        self,
        dim: int,
        seq_len: int,
        output_layers: list[int],
        heads: int,
        layers: int,
        ff_factor: int,
        dropout: float,
    ):
        super().__init__()
        self.positional_encoding = PositionalEncoding(dim, seq_len)
        self.sa_decoder = pre_norm_encoder(dim, heads, layers, ff_factor, dropout)
        sizes = [seq_len * dim, dim, *output_layers]
        self.output_layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))

    def forward(self, tokens: Tensor) -> Tensor:
        x = self.sa_decoder(self.positional_encoding(tokens)).flatten(start_dim=1)
        for layer in self.output_layers:
            x = F.relu(layer(x))
        return x


class FrameGoalEncoders(nn.Module):
    """ViNT's two EfficientNet-B0 encoders and their projections to ``dim``: psi, one token per frame,
    and phi, one token per (current frame, goal) pair fused on channels. Shared by ViNT's backbone and
    NoMaD's vision encoder (which swaps the BatchNorms for GroupNorms), with the checkpoints' names."""

    def __init__(self, config, dim: int, *, group_norm: bool = False):
        super().__init__()
        self.context_size = config.context_size
        self.obs_encoder = make_image_encoder(config.image_encoder, 3, config.encoder_dropout)
        self.goal_encoder = make_image_encoder(config.image_encoder, 6, config.encoder_dropout)
        for encoder in (self.obs_encoder, self.goal_encoder):
            if group_norm:
                encoder.use_group_norm()
            else:
                encoder.set_batch_norm_momentum(config.batch_norm_momentum)
            encoder.use_channels_last(config.channels_last)
        self.compress_obs_enc = nn.Linear(self.obs_encoder.num_features, dim)
        self.compress_goal_enc = nn.Linear(self.goal_encoder.num_features, dim)

    def encode_frames(self, frames: Tensor) -> Tensor:
        """psi: (N, 3, H, W) normalized frames -> (N, d) observation tokens."""
        return self.compress_obs_enc(self.obs_encoder.pooled_features(frames))

    def encode_goals(self, current: Tensor, goal: Tensor) -> Tensor:
        """phi: early fusion of the current frame and the goal stacked on channels -> (N, d)."""
        return self.compress_goal_enc(self.goal_encoder.pooled_features(torch.cat([current, goal], dim=1)))

    def context_tokens(self, context: Tensor, goal: Tensor) -> tuple[Tensor, Tensor]:
        """(B, P+1, 3, H, W) context (oldest first) and (B, 3, H, W) goal -> observation tokens
        (B, P+1, d) and goal tokens (B, d)."""
        batch, frames = context.shape[:2]
        obs_tokens = self.encode_frames(context.flatten(0, 1)).reshape(batch, frames, -1)
        return obs_tokens, self.encode_goals(context[:, -1], goal)


class ViNTBackbone(FrameGoalEncoders):
    """Observation encoder psi, goal-fusion encoder phi and transformer f with its MLP to z (§4.2)."""

    def __init__(self, config):
        dim = config.obs_encoding_size
        super().__init__(config, dim)
        self.decoder = ViNTDecoder(
            dim=dim,
            seq_len=config.context_size + 2,
            output_layers=list(config.decoder_output_layers),
            heads=config.mha_num_attention_heads,
            layers=config.mha_num_attention_layers,
            ff_factor=config.mha_ff_dim_factor,
            dropout=config.mha_dropout,
        )

    @property
    def latent_dim(self) -> int:
        return self.decoder.output_layers[-1].out_features

    def decode(self, obs_tokens: Tensor, goal_tokens: Tensor) -> Tensor:
        """f + MLP: (B, P+1, d) observation tokens (oldest first) and (B, d) goal tokens -> z (B, 32)."""
        return self.decoder(torch.cat([obs_tokens, goal_tokens[:, None]], dim=1))

    def forward(self, context: Tensor, goal: Tensor) -> Tensor:
        """(B, P+1, 3, H, W) context (oldest first) and (B, 3, H, W) goal -> z (B, 32)."""
        return self.decode(*self.context_tokens(context, goal))


def waypoints_from_head(raw: Tensor, horizon: int) -> Tensor:
    """Head output (B, H*4) -> (B, H, 4) waypoints: positions by cumulative sum of the predicted
    steps, headings l2-normalized (ViNT; §4.2)."""
    steps = raw.reshape(raw.shape[0], horizon, 4)
    return torch.cat([torch.cumsum(steps[..., :2], dim=1), F.normalize(steps[..., 2:], dim=-1)], dim=-1)


def normalized_labels(actions: Tensor, metric_waypoint_spacing: float) -> Tensor:
    """Metric (B, H, 4) waypoints -> the network's units (positions / spacing), as ViNT's ``normalize``."""
    return torch.cat([actions[..., :2] / metric_waypoint_spacing, actions[..., 2:]], dim=-1)


def metric_waypoints(actions: Tensor, metric_waypoint_spacing: float) -> Tensor:
    """Inverse of :func:`normalized_labels`."""
    return torch.cat([actions[..., :2] * metric_waypoint_spacing, actions[..., 2:]], dim=-1)
