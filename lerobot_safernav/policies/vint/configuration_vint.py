"""Configuration of the ``vint`` baseline policy: ViNT as published (Shah et al., CoRL 2023).

It shares the RGB-goal branch and its settings (``NavigationConfigMixin``) with SAFER-Nav, and the
data path (goals sampled as ViNT_Dataset does from LeRobot windows).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import PreTrainedConfig

from lerobot_safernav import schema
from lerobot_safernav.policies.configuration_navigation import (
    BatchNormMixin,
    NavigationConfigMixin,
    TokenTransformerMixin,
)


@dataclass
class ViNTDecoderMixin(TokenTransformerMixin):
    """ViNT's transformer f and its MLP to z, for the networks built on ``ViNTBackbone`` (``vint``,
    ``safernav``)."""

    decoder_output_layers: list[int] = field(default_factory=lambda: [256, 128, 64, 32])
    """MLP after f: 3584 -> 512 -> 256 -> 128 -> 64 -> 32 with ReLU, giving z in R^32 (§4.2)."""


@dataclass
class ViNTTrainingMixin:
    """ViNT's loss weight and optimization (released vint.yaml), shared by the policies trained with
    ViNT's loss (``vint``, ``gnm``)."""

    alpha: float = 0.5
    """Loss alpha * 1e-2 * MSE(distance) + (1 - alpha) * masked MSE(actions) (ViNT train_utils, vint.yaml)."""
    optimizer_lr: float = 5e-4
    """AdamW learning rate of ViNT's training (vint.yaml lr: 5e-4)."""
    optimizer_weight_decay: float = 0.01
    """ViNT's AdamW uses PyTorch's default weight decay."""
    optimizer_betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    """PyTorch's AdamW defaults, as ViNT's train.py."""
    optimizer_grad_clip_norm: float = 10.0
    """ViNT trains unclipped (clipping: False); a loose bound against spikes."""
    scheduler_warmup_steps: int = 500
    """Linear warm-up then cosine decay. ViNT warms up for 4 of 100 epochs; in steps that depends on
    the data, so set it to 4 percent of ``--steps`` to mirror it."""
    train_distance_head_only: bool = False
    """Fine-tune only the distance head (``dist_predictor``) of the loaded checkpoint (the type's
    initial-checkpoint field): the encoders, the MLP to z and the action head keep their weights and
    BatchNorm statistics, so the waypoints for a given goal stay exactly those of the checkpoint and only
    the topological localization, which reads the distances, changes. The loss is the distance term
    alone. Meant for retargeting a driving backbone's distances (e.g. with ``distance_at_episode_ends``);
    ``results/sim_study/gates/retrains`` compares such a fine-tune of the simulator study's backbone
    with a full retrain with ``distance_at_episode_ends`` in G2."""
    teacher_path: str | None = None
    """A trained policy folder (or Hub repo id) to distil from: its predicted waypoints become extra
    labels for every (context, goal) pair of a batch, dense where the expert's are sparse
    (``policies/teacher.py``). Any type whose network gives waypoints for a (context, goal) pair without
    masks (``gnm``, ``vint``), with the student's context size, image size, frame rate, metres per step
    and horizon (refused otherwise). Loaded frozen in eval mode, never saved with the student (a saved
    student loads without it, and loads it at its first loss: a resumed run). A local folder is
    recorded as its absolute path. None: no teacher, and the loss is ViNT's."""
    teacher_weight: float = 0.5
    """Weight of ``loss_teacher``, the waypoint MSE against the teacher's, in the loss: 0.5 is the weight
    ViNT's loss gives the expert's waypoints ((1 - alpha) at alpha 0.5), so a teacher label counts as
    much as an expert one. 0 logs ``loss_teacher`` and trains on the plain loss."""
    push_to_hub: bool = False
    """Upload the final checkpoint (needs ``--policy.repo_id``)."""


@PreTrainedConfig.register_subclass("vint")
@dataclass
class ViNTConfig(
    ViNTTrainingMixin, ViNTDecoderMixin, BatchNormMixin, NavigationConfigMixin, PreTrainedConfig
):
    """ViNT: EfficientNet-B0 observation and goal-fusion encoders, a 4-layer 4-head transformer, an MLP
    to a 32-d latent, a linear distance head and a linear action head (released vint.yaml)."""

    vint_checkpoint: str | None = None
    """Initialize from a released vint.pth, its safetensors conversion, or a ``vint`` checkpoint
    (folder or Hub repo id); strict: every tensor must match."""
    contexts_per_window: int = 8
    """ViNT's batch of 256 pairs from 16 loaded windows (``lerobot-train --batch_size=16``): 8 contexts
    per window x ``goals_per_context`` 2 (pair expansion, ``goal_sampling``), 1.8 encoder passes per pair
    instead of 7. 1 and 1 give one pair per window."""
    goals_per_context: int = 2
    """Goals drawn by ViNT's rule for each of a window's contexts."""

    def validate_features(self) -> None:
        self.validate_vint_features()
        # LeRobot gives a policy every observation feature of its dataset; ViNT reads no masks, and
        # ``uses_masks`` (what the runtime and the tools ask) is derived from the input features.
        self.input_features.pop(schema.MASK_KEY, None)
