"""Configuration of the ``nomad`` baseline policy: NoMaD as released (Sridhar et al., ICRA 2024).

NoMaD shares ViNT's two EfficientNet-B0 encoders (with GroupNorm instead of BatchNorm), its goal
sampling and data path (``NavigationConfigMixin``), and replaces ViNT's MLP and linear heads by a
goal-masking transformer with a mean pool, a distance MLP and a 1-D conditional U-Net that predicts
the noise of a DDPM over normalized waypoint steps. Every default is ``train/config/nomad.yaml``'s
(or ``data_config.yaml``'s for the action statistics).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from lerobot.configs import PreTrainedConfig

from lerobot_safernav import schema
from lerobot_safernav.policies.configuration_navigation import NavigationConfigMixin, TokenTransformerMixin


@PreTrainedConfig.register_subclass("nomad")
@dataclass
class NoMaDConfig(TokenTransformerMixin, NavigationConfigMixin, PreTrainedConfig):
    """NoMaD: context 3, 256-d tokens, 4 layers x 4 heads, 8 waypoints of (x, y), 10 DDPM steps."""

    # Configs written before the BatchNorm and ViNT MLP settings left ``NavigationConfigMixin`` hold
    # them (NoMaD's encoders have GroupNorms and it has no MLP to z).
    obsolete_fields = ("batch_norm_momentum", "decoder_output_layers")

    # Overrides of the shared ViNT settings (nomad.yaml).
    context_size: int | None = None
    """P: 4 RGB frames o_{t-3:t} (nomad.yaml context_size: 3). Not given: the initial checkpoint's, else 3."""
    image_width: int | None = None
    """NoMaD reads 96x96 frames (nomad.yaml image_size: [96, 96]). Not given: the initial checkpoint's,
    else 96."""
    image_height: int | None = None
    """Not given: the initial checkpoint's, else 96."""
    SETTING_DEFAULTS: ClassVar[dict[str, Any]] = {
        **NavigationConfigMixin.SETTING_DEFAULTS,
        "context_size": 3,
        "image_width": 96,
        "image_height": 96,
    }
    len_traj_pred: int = 8
    """8 waypoints of (x, y); no heading is learned (learn_angle: False). ``predict_action_chunk``
    returns (x, y, cos, sin) per waypoint, the heading that of the step towards it; ``select_action``
    the first 5 in the dataset's ``action`` layout."""
    obs_encoding_size: int = 256
    """Token size of the encoders and of the U-Net's condition (encoding_size: 256)."""
    min_action_distance: int = 3
    """The diffusion loss applies to goals 3 < offset < 20 steps ahead (action.min_dist_cat: 3)."""
    max_action_distance: int = 20
    """(action.max_dist_cat: 20)."""
    contexts_per_window: int = 8
    """NoMaD's batch of 256 pairs from 16 loaded windows (``lerobot-train --batch_size=16``): 8 contexts
    per window x ``goals_per_context`` 2 (pair expansion, ``goal_sampling``)."""
    goals_per_context: int = 2
    """Goals drawn by ViNT's rule for each of a window's contexts."""
    optimizer_lr: float = 1e-4
    """AdamW learning rate (nomad.yaml lr: 1e-4)."""
    optimizer_weight_decay: float = 0.01
    """PyTorch's AdamW default, which NoMaD's train.py keeps."""
    optimizer_betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    optimizer_grad_clip_norm: float = 10.0
    """NoMaD trains unclipped (clipping: False); a loose bound against spikes."""
    scheduler_warmup_steps: int = 500
    """Linear warm-up then cosine decay (nomad.yaml: 4 warm-up epochs of 100); set it to 4 percent of
    ``--steps`` to mirror that."""

    # NoMaD's own settings.
    goal_mask_prob: float = 0.5
    """Probability that a training sample's goal token is masked (goal-free exploration) (goal_mask_prob)."""
    alpha: float = 1e-4
    """loss = alpha * distance loss + (1 - alpha) * diffusion loss (nomad.yaml alpha: 1e-4)."""
    down_dims: list[int] = field(default_factory=lambda: [64, 128, 256])
    """Channels of the conditional U-Net's levels (down_dims)."""
    diffusion_step_embed_dim: int = 256
    """Sinusoidal timestep embedding width (diffusion_policy's ConditionalUnet1D default)."""
    kernel_size: int = 3
    """U-Net convolution kernel (ConditionalUnet1D default)."""
    n_groups: int = 8
    """GroupNorm groups in the U-Net blocks (ConditionalUnet1D default)."""
    use_film_scale_modulation: bool = False
    """FiLM with a scale as well as a bias (cond_predict_scale: False)."""
    num_diffusion_iters: int = 10
    """DDPM steps, in training and at inference (num_diffusion_iters: 10)."""
    beta_schedule: str = "squaredcos_cap_v2"
    """diffusers DDPMScheduler schedule, as NoMaD builds it."""
    clip_sample: bool = True
    """Clip the denoised sample to [-1, 1] at each step, as NoMaD's scheduler does."""
    action_stats_min: list[float] = field(default_factory=lambda: [-2.5, -4.0])
    """Per-step (dx, dy) minimum, in network units, mapped to -1 (data_config.yaml action_stats)."""
    action_stats_max: list[float] = field(default_factory=lambda: [5.0, 4.0])
    """Per-step (dx, dy) maximum, mapped to +1."""
    num_samples: int = 8
    """Trajectories sampled per decision at deployment; the first is followed (navigate.py --num-samples 8)."""
    ema_power: float = 0.75
    """EMA of the weights (diffusers EMAModel(power=0.75), as NoMaD's training); the EMA copy is what
    is saved and evaluated. Set ``use_ema=false`` to save the raw weights."""
    use_ema: bool = True
    """Keep the EMA copy (``NoMaDPolicy.update`` after each optimizer step)."""

    nomad_checkpoint: str | None = None
    """Initialize from the released ``nomad.pth`` (a raw state_dict), its safetensors conversion, or a
    ``nomad`` checkpoint folder / Hub repo id; strict: every tensor mapped or skipped by name."""
    push_to_hub: bool = False
    """Upload the final checkpoint (needs ``--policy.repo_id``)."""

    def validate_features(self) -> None:
        # The dataset's labels are 5-waypoint actions (chained to 8 in the policy), so the output size
        # is checked against the schema's horizon.
        self.validate_vint_features(label_waypoints=schema.HORIZON)
        self.input_features.pop(schema.MASK_KEY, None)  # NoMaD reads no masks
