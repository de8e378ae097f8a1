"""ViNT as a LeRobot policy: the baseline every comparison of the paper needs.

The network is the shared ``ViNTBackbone`` plus ViNT's linear heads, with the checkpoint's names
(``dist_predictor.0``, ``action_predictor.0``), so the released weights load 1:1.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lerobot.policies.pretrained import PreTrainedPolicy

from lerobot_safernav import schema
from lerobot_safernav.configuration_vint import ViNTConfig
from lerobot_safernav.policy_common import (
    ContextHistory,
    batch_seeded_randomness,
    check_dataset_matches_config,
    masked_mean,
    ModelCardMixin,
    training_inputs,
    update_training_metrics,
    vint_masked_mean,
)
from lerobot_safernav.vint_backbone import ViNTBackbone, metric_waypoints, waypoints_from_head


class ViNTModel(nn.Module):
    """ViNT's network on normalized inputs: z -> distance (B, 1) and waypoints (B, H, 4)."""

    def __init__(self, config: ViNTConfig):
        super().__init__()
        self.horizon = config.len_traj_pred
        self.backbone = ViNTBackbone(config)
        latent = self.backbone.latent_dim
        self.dist_predictor = nn.Sequential(nn.Linear(latent, 1))
        self.action_predictor = nn.Sequential(nn.Linear(latent, self.horizon * 4))

    def heads(self, z: Tensor) -> tuple[Tensor, Tensor]:
        return self.dist_predictor(z), waypoints_from_head(self.action_predictor(z), self.horizon)

    def forward(self, context: Tensor, goal: Tensor) -> tuple[Tensor, Tensor]:
        return self.heads(self.backbone(context, goal))


class ViNTPolicy(ModelCardMixin, PreTrainedPolicy):
    """ViNT trained with its own loss on SAFER-Nav datasets (masks are ignored)."""

    config_class = ViNTConfig
    name = "vint"

    def __init__(self, config: ViNTConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        if dataset_meta is not None:
            check_dataset_matches_config(dataset_meta, config)
        self.config = config
        self.model = ViNTModel(config)
        if config.vint_checkpoint:
            from lerobot_safernav.vint_import import start_vint_from_checkpoint

            start_vint_from_checkpoint(self.model, config)
        self.training_metrics: dict[str, float] = {}
        self.reset()

    def get_optim_params(self):
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        self.history = ContextHistory(self.config)
        self.last_distance: Tensor | None = None

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        cfg = self.config
        with batch_seeded_randomness(batch):
            inputs = training_inputs(batch, cfg)
            distance, action = self.model(inputs.context, inputs.goal)
        loss_dist = masked_mean((distance[:, 0] - inputs.goals.distance) ** 2, inputs.goals.valid.float())
        action_error = ((action - inputs.labels) ** 2).mean(dim=(1, 2))
        loss_action = vint_masked_mean(action_error, inputs.goals.action_mask.float())
        total = cfg.alpha * 1e-2 * loss_dist + (1 - cfg.alpha) * loss_action
        info = {
            "loss": total.item(),
            "loss_dist": loss_dist.item(),
            "loss_action": loss_action.item(),
            "valid_fraction": inputs.goals.valid.float().mean().item(),
        }
        if self.training:
            self.training_metrics = update_training_metrics(self.training_metrics, info)
        return total, info

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """(B, 5, 4) metric waypoints for the current history and ``observation.goal_image``."""
        self.history.push(batch[schema.IMAGE_KEY])
        (rgb,) = self.history.stacked()
        distance, action = self.model(rgb, batch[schema.GOAL_IMAGE_KEY])
        self.last_distance = distance[:, 0]
        return metric_waypoints(action, self.config.metric_waypoint_spacing)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        return self.predict_action_chunk(batch).flatten(1)
