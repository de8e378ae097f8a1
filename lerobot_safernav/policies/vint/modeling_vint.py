"""ViNT as a LeRobot policy: the baseline every comparison of the paper needs.

The network is the shared ``ViNTBackbone`` plus ViNT's linear heads, with the checkpoint's names
(``dist_predictor.0``, ``action_predictor.0``), so the released weights load 1:1. The policy is the
shared ``NavigationPolicy`` (its training step: z of every pair, then the heads) with ViNT's loss,
``ViNTPolicy.loss_terms`` (plus, with ``teacher_path``, a waypoint term against a trained teacher's
predictions: ``policies/teacher.py``); it reads no masks and does not blend.
"""

from __future__ import annotations

from torch import Tensor, nn

from lerobot_safernav.networks.vint_backbone import ViNTBackbone, waypoints_from_head
from lerobot_safernav.policies.modeling_navigation import (
    NavigationOutput,
    NavigationPolicy,
    ViNTBackboneParts,
)
from lerobot_safernav.policies.policy_common import TrainingInputs, masked_mean, vint_masked_mean
from lerobot_safernav.policies.registry import policy_spec
from lerobot_safernav.policies.teacher import Teacher, recorded_source
from lerobot_safernav.policies.vint.configuration_vint import ViNTConfig


class ViNTHeads:
    """ViNT's linear heads on z with the checkpoint's names (``dist_predictor.0``,
    ``action_predictor.0``), for the networks that read no masks (``vint``, ``gnm``)."""

    uses_masks = False
    network_name = "ViNT"

    def build_heads(self, latent: int, horizon: int) -> None:
        self.horizon = horizon
        self.dist_predictor = nn.Sequential(nn.Linear(latent, 1))
        self.action_predictor = nn.Sequential(nn.Linear(latent, horizon * 4))

    def encode_masks(self, masks: Tensor) -> Tensor:
        raise TypeError(f"{self.network_name} reads no traversability masks")

    def refine_masks(self, frame_tokens: Tensor) -> Tensor:
        raise TypeError(f"{self.network_name} reads no traversability masks")

    def heads(self, z: Tensor, seg_tokens: Tensor | None = None) -> NavigationOutput:
        return NavigationOutput(
            distance=self.dist_predictor(z),
            action=waypoints_from_head(self.action_predictor(z), self.horizon),
            z=z,
        )


class ViNTModel(ViNTHeads, ViNTBackboneParts, nn.Module):
    """ViNT's network on normalized inputs: z -> distance (B, 1) and waypoints (B, H, 4); a
    ``NavigationModel`` without masks."""

    def __init__(self, config: ViNTConfig):
        super().__init__()
        self.backbone = ViNTBackbone(config)
        self.build_heads(self.backbone.latent_dim, config.len_traj_pred)

    def forward(self, context: Tensor, goal: Tensor, masks: Tensor | None = None) -> NavigationOutput:
        return self.heads(self.backbone(context, goal))


class ViNTPolicy(NavigationPolicy):
    """ViNT trained with its own loss on the package's datasets (masks are ignored)."""

    config_class = ViNTConfig
    name = "vint"
    method_summary = "ViNT as published"

    def __init__(self, config, dataset_stats=None, dataset_meta=None, load_teacher=True, **kwargs):
        """``load_teacher=False`` (``from_pretrained``) leaves ``teacher_path`` to the first loss."""
        super().__init__(config, dataset_stats, dataset_meta, **kwargs)
        if config.train_distance_head_only:
            # Everything but the distance head keeps its weights and BatchNorm statistics, so the
            # waypoints stay the checkpoint's; the head is one Linear, which eval mode leaves alike.
            self.frozen.add(self.model)
            self.model.dist_predictor.requires_grad_(True)
        # A plain attribute, not a module: the teacher stays out of the state dict and the optimizer.
        self.teacher: Teacher | None = None
        if config.teacher_path and load_teacher:
            self.load_teacher()

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, **kwargs):
        """The base's, with the teacher of a saved student loaded at its first loss rather than here: a
        saved student is evaluated and driven without it, and a resumed run loads it then."""
        kwargs.setdefault("load_teacher", False)
        return super().from_pretrained(pretrained_name_or_path, **kwargs)

    def load_teacher(self) -> Teacher:
        """The teacher of ``teacher_path`` (loaded and checked once, its source recorded in the config)."""
        if self.teacher is None:
            self.config.teacher_path = recorded_source(self.config.teacher_path)
            self.teacher = Teacher.load(self.config.teacher_path, self.config)
        return self.teacher

    def make_model(self, config: ViNTConfig) -> ViNTModel:
        return ViNTModel(config)

    def check_config(self, config) -> None:
        field = policy_spec(self.name).initial_checkpoint_field
        if config.train_distance_head_only and not (getattr(config, field) or config.initialized_from):
            raise ValueError(
                f"{self.name}: train_distance_head_only fine-tunes the distance head of loaded weights, but "
                f"none were given; pass --policy.{field}=<{self.name} policy folder or Hub id>"
            )
        if config.teacher_path and config.train_distance_head_only:
            raise ValueError(
                f"{self.name}: --policy.teacher_path distils waypoints, but train_distance_head_only keeps the "
                "action head frozen; drop one of them"
            )
        if config.teacher_weight < 0:
            raise ValueError(f"{self.name}: teacher_weight must be at least 0, got {config.teacher_weight}")

    def load_initial_checkpoint(self, source: str) -> None:
        from lerobot_safernav.checkpoints.vint_import import start_vint_from_checkpoint

        start_vint_from_checkpoint(self.model, self.config, source)

    def loss_terms(self, out: NavigationOutput, inputs: TrainingInputs) -> dict[str, Tensor]:
        """ViNT's loss: alpha * 1e-2 * MSE(distance) + (1 - alpha) * masked MSE(actions) (the distance
        term alone with ``train_distance_head_only``: the action head does not train); with
        ``teacher_path``, + ``teacher_weight`` * ``loss_teacher``, the same waypoint MSE against the
        teacher's waypoints averaged over every pair."""
        goals, cfg = inputs.goals, self.config
        loss_dist = masked_mean((out.distance[:, 0] - goals.distance) ** 2, goals.valid.float())
        action_error = ((out.action - inputs.labels) ** 2).mean(dim=(1, 2))
        loss_action = vint_masked_mean(action_error, goals.action_mask.float())
        action_term = 0.0 if cfg.train_distance_head_only else (1 - cfg.alpha) * loss_action
        terms = {
            "loss": cfg.alpha * 1e-2 * loss_dist + action_term,
            "loss_dist": loss_dist,
            "loss_action": loss_action,
            "valid_fraction": goals.valid.float().mean(),
        }
        if cfg.teacher_path:
            # The expert labels the positive goals within the action range of full-horizon contexts
            # (``action_mask``); the teacher labels every pair: those too, negatives, goals beyond the
            # range or behind, contexts at episode starts and ends.
            teacher_action = self.load_teacher().waypoints(inputs)
            terms["loss_teacher"] = ((out.action - teacher_action) ** 2).mean()
            if cfg.teacher_weight:
                terms["loss"] = terms["loss"] + cfg.teacher_weight * terms["loss_teacher"]
        return terms
