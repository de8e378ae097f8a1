"""GNM as a LeRobot policy (``configuration_gnm``): a second from-scratch baseline beside ViNT, and
the one whose early fusion learns the waypoints within a 2-core CPU's training budget.

The network fuses frames before encoding them, so it has no per-frame work to cache: its
``NavigationModel`` observation and goal "tokens" are the normalized pixels themselves (flattened),
and ``decode`` runs both encoders. That keeps one inference path: the policy's ``select_action``, the
deployment ``Navigator`` and the simulator run GNM exactly as they run ViNT.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lerobot_safernav.networks.image_encoders import make_image_encoder
from lerobot_safernav.policies.gnm.configuration_gnm import GNMConfig
from lerobot_safernav.policies.modeling_navigation import NavigationOutput
from lerobot_safernav.policies.vint.modeling_vint import ViNTHeads, ViNTPolicy


def relu_mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers between ``sizes``, each followed by a ReLU (GNM's projections and latent MLP)."""
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers)


class GNMModel(ViNTHeads, nn.Module):
    """GNM on normalized inputs: (B, P+1, 3, H, W) context and (B, 3, H, W) goal -> distance (B, 1),
    waypoints (B, H, 4) and z (B, 32)."""

    network_name = "GNM"

    def __init__(self, config: GNMConfig):
        super().__init__()
        self.context_size = config.context_size
        self.frame_shape = (3, config.image_height, config.image_width)
        frames = config.context_size + 1
        self.obs_encoder = make_image_encoder(config.image_encoder, 3 * frames, config.encoder_dropout)
        self.goal_encoder = make_image_encoder(config.image_encoder, 3 * (frames + 1), config.encoder_dropout)
        for encoder in (self.obs_encoder, self.goal_encoder):
            encoder.set_batch_norm_momentum(config.batch_norm_momentum).use_channels_last(
                config.channels_last
            )
        self.compress_observation = relu_mlp([self.obs_encoder.num_features, config.obs_encoding_size])
        self.compress_goal = relu_mlp([self.goal_encoder.num_features, config.goal_encoding_size])
        self.linear_layers = relu_mlp(
            [config.obs_encoding_size + config.goal_encoding_size, *config.latent_layers]
        )
        self.build_heads(config.latent_layers[-1], config.len_traj_pred)

    # ----- NavigationModel: pixels are the per-frame "tokens" (see the module docstring) -----
    def encode_observations(self, frames: Tensor) -> Tensor:
        return frames.flatten(start_dim=1)

    def encode_goals(self, current: Tensor, goals: Tensor) -> Tensor:
        return goals.flatten(start_dim=1)

    def decode(self, obs_tokens: Tensor, goal_tokens: Tensor) -> Tensor:
        """(B, P+1, 3HW) context pixels (oldest first) and (B, 3HW) goal pixels -> z (B, 32)."""
        batch = obs_tokens.shape[0]
        context = obs_tokens.reshape(batch, -1, *self.frame_shape[1:])  # frames stacked on channels
        goal = goal_tokens.reshape(batch, *self.frame_shape)
        obs = self.compress_observation(self.obs_encoder.pooled_features(context))
        fused = self.compress_goal(self.goal_encoder.pooled_features(torch.cat([context, goal], dim=1)))
        return self.linear_layers(torch.cat([obs, fused], dim=1))

    def forward(self, context: Tensor, goal: Tensor, masks: Tensor | None = None) -> NavigationOutput:
        tokens = self.encode_observations(context.flatten(0, 1)).reshape(
            context.shape[0], context.shape[1], -1
        )
        return self.heads(self.decode(tokens, self.encode_goals(context[:, -1], goal)))


class GNMPolicy(ViNTPolicy):
    """GNM trained with ViNT's loss and goal sampling on the package's datasets (masks are ignored)."""

    config_class = GNMConfig
    name = "gnm"
    method_summary = "GNM (ViNT's early-fusion predecessor)"

    def make_model(self, config: GNMConfig) -> GNMModel:
        return GNMModel(config)

    def load_initial_checkpoint(self, source: str) -> None:
        from lerobot_safernav.checkpoints.vint_import import start_from_policy_checkpoint

        start_from_policy_checkpoint(self.model, self.config, source, "gnm")
