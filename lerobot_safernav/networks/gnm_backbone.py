"""GNM's encoders and MLP to z, shared by the ``gnm`` policy and SAFER-Nav's ``backbone='gnm'``.

GNM (Shah et al., ICRA 2023) fuses before it encodes: the P + 1 context frames stacked on channels go
through one encoder, the context with the goal through a second, each is projected with a ReLU, and
an MLP with ReLUs maps the two to z. Trained from scratch on a CPU, its early fusion learns the
waypoints where ViNT's late fusion does not (``results/training/README.md``), which is why SAFER-Nav
can sit on it as well as on ViNT.

Module names are the ``gnm`` policy's (``obs_encoder``, ``goal_encoder``, ``compress_observation``,
``compress_goal``, ``linear_layers``), so a ``gnm`` checkpoint's tensors fill this module 1:1.

The network has no per-frame work to cache, so its observation and goal "tokens" (the
``encode_frames`` / ``encode_goals`` / ``decode`` split that ViNT's backbone has for deployment) are
the normalized pixels themselves, flattened; ``decode`` runs both encoders.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lerobot_safernav.networks.image_encoders import make_image_encoder


def relu_mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers between ``sizes``, each followed by a ReLU (GNM's projections and latent MLP)."""
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers)


class GNMBackbone(nn.Module):
    """(B, P+1, 3, H, W) context and (B, 3, H, W) goal -> z (B, latent_layers[-1]).

    ``config`` gives the encoder (``image_encoder``, ``encoder_dropout``, ``batch_norm_momentum``,
    ``channels_last``) and the frames (``context_size``, ``image_height``, ``image_width``); the widths
    are arguments because SAFER-Nav's ``obs_encoding_size`` is its token width, not GNM's."""

    def __init__(self, config, obs_encoding_size: int, goal_encoding_size: int, latent_layers: list[int]):
        super().__init__()
        self.frame_shape = (3, config.image_height, config.image_width)
        frames = config.context_size + 1
        self.obs_encoder = make_image_encoder(config.image_encoder, 3 * frames, config.encoder_dropout)
        self.goal_encoder = make_image_encoder(config.image_encoder, 3 * (frames + 1), config.encoder_dropout)
        for encoder in (self.obs_encoder, self.goal_encoder):
            encoder.set_batch_norm_momentum(config.batch_norm_momentum).use_channels_last(
                config.channels_last
            )
        self.compress_observation = relu_mlp([self.obs_encoder.num_features, obs_encoding_size])
        self.compress_goal = relu_mlp([self.goal_encoder.num_features, goal_encoding_size])
        self.linear_layers = relu_mlp([obs_encoding_size + goal_encoding_size, *latent_layers])

    @property
    def latent_dim(self) -> int:
        return self.linear_layers[-2].out_features

    def encode_frames(self, frames: Tensor) -> Tensor:
        """(N, 3, H, W) normalized frames -> (N, 3HW): the pixels are the per-frame "tokens"."""
        return frames.flatten(start_dim=1)

    def encode_goals(self, current: Tensor, goals: Tensor) -> Tensor:
        """(N, 3, H, W) goals -> (N, 3HW); the fusion with the context happens in ``decode``."""
        return goals.flatten(start_dim=1)

    def decode(self, obs_tokens: Tensor, goal_tokens: Tensor) -> Tensor:
        """(B, P+1, 3HW) context pixels (oldest first) and (B, 3HW) goal pixels -> z."""
        batch = obs_tokens.shape[0]
        context = obs_tokens.reshape(batch, -1, *self.frame_shape[1:])  # frames stacked on channels
        goal = goal_tokens.reshape(batch, *self.frame_shape)
        obs = self.compress_observation(self.obs_encoder.pooled_features(context))
        fused = self.compress_goal(self.goal_encoder.pooled_features(torch.cat([context, goal], dim=1)))
        return self.linear_layers(torch.cat([obs, fused], dim=1))

    def forward(self, context: Tensor, goal: Tensor) -> Tensor:
        batch, frames = context.shape[:2]
        tokens = self.encode_frames(context.flatten(0, 1)).reshape(batch, frames, -1)
        return self.decode(tokens, self.encode_goals(context[:, -1], goal))
