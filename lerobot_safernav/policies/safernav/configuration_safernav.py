"""Configuration of the SAFER-Nav policy.

Every number of the paper (G. Ko, G. Lee, C. Nam, *SAFER-Nav: Enhancing Safety for Visual Robot
Navigation via Segmentation-Aware Fine-Tuning*) is a default here, under the name the paper gives
it; the section of the paper is cited in each docstring. Values the paper does not give say "not
given in the paper" and explain the choice.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import PreTrainedConfig
from lerobot.configs.types import FeatureType

from lerobot_safernav import schema
from lerobot_safernav.policies.configuration_navigation import BatchNormMixin, NavigationConfigMixin
from lerobot_safernav.policies.vint.configuration_vint import ViNTDecoderMixin

# Paper §4.5: 30 epochs over ~145k HuRoN samples at batch 64, with a 3-epoch warm-up.
HURON_TRAIN_SAMPLES = 145_000
PAPER_BATCH_SIZE = 64
PAPER_EPOCHS = 30
PAPER_WARMUP_EPOCHS = 3
STEPS_PER_EPOCH = -(-HURON_TRAIN_SAMPLES // PAPER_BATCH_SIZE)  # ceil: 2266
PAPER_TRAINING_STEPS = PAPER_EPOCHS * STEPS_PER_EPOCH  # 67,980
PAPER_WARMUP_STEPS = PAPER_WARMUP_EPOCHS * STEPS_PER_EPOCH  # 6,798
BACKBONES = {"vint": "ViNT", "gnm": "GNM"}  # ``backbone`` values and the names messages give them


@PreTrainedConfig.register_subclass("safernav")
@dataclass
class SaferNavConfig(ViNTDecoderMixin, BatchNormMixin, NavigationConfigMixin, PreTrainedConfig):
    """SAFER-Nav: segmentation-aware fine-tuning of ViNT (paper §4).

    Inputs: 6 RGB frames, a goal image and the 6 aligned binary traversability masks.
    Outputs: temporal distance to the goal and 5 waypoints, blended at inference with a
    segmentation-only avoidance branch.
    """

    # --- The frozen RGB-goal backbone (§4.2) ---
    backbone: str = "vint"
    """The network SAFER-Nav's branches sit on: ``vint``, the paper's ViNT (``networks/vint_backbone``),
    or ``gnm``, GNM's early-fusion encoders and MLP to z (``networks/gnm_backbone``). GNM is not in the
    paper; it is the backbone that learns to drive when trained from scratch on a CPU, where ViNT's
    late fusion does not (``results/training/README.md``), so the simulator study can compare
    SAFER-Nav with a baseline that reaches its goals. Everything after z is the paper's either way."""
    gnm_obs_encoding_size: int = 1024
    """With ``backbone='gnm'``: GNM's observation encoding width (the ``gnm`` policy's ``obs_encoding_size``)."""
    gnm_goal_encoding_size: int = 1024
    """With ``backbone='gnm'``: GNM's goal encoding width (the ``gnm`` policy's ``goal_encoding_size``)."""
    gnm_latent_layers: list[int] = field(default_factory=lambda: [256, 32])
    """With ``backbone='gnm'``: GNM's MLP to z (the ``gnm`` policy's ``latent_layers``)."""

    # --- Segmentation branch (§4.2 Segmentation branch) ---
    seg_mask_channels: int = 2
    """Masks enter as two-channel one-hot tensors (traversable, non-traversable) (§4.1)."""
    seg_adapter_channels: int = 3
    """The 1x1 adapter maps 2 -> 3 channels for EfficientNet-B0 input (§4.2); Kaiming-uniform init (§4.5)."""
    seg_grid_size: int = 2
    """The segmentation encoder keeps the 2x2 grid of its final feature map: 4 tokens per frame,
    6 x 4 = 24 tokens (§4.2). On a 64x85 input ViNT's EfficientNet-B0 gives exactly 2x2."""
    seg_cell_batch_norm: bool = False
    """Not in the paper: standardize each grid cell's encoder channels over the batch (a BatchNorm over
    the 4 cells x channels of a frame) before the projection to 512. A randomly initialized encoder on
    masks gives cell features whose input-dependent part is small against their constant part;
    gradient descent then fits only the mean (the branch stays at the mean predictor of the safe target
    even on its training data), while a ridge regression on the same features, standardized, fits it. Off by
    default (the paper's branch starts from a pretrained encoder); the simulator study turns it on
    (results/training/diagnostics/seg_branch)."""
    seg_transformer_layers: int = 2
    """2-layer pre-norm transformer encoder with GELU and a final LayerNorm over the 24 tokens (§4.2)."""
    seg_transformer_heads: int = 4
    """Heads of the segmentation transformer: not given in the paper; 4, as the RGB transformer."""
    seg_transformer_ff_dim_factor: int = 4
    """Feed-forward width of the segmentation transformer: not given in the paper; 4x, as ViNT's."""
    seg_transformer_dropout: float = 0.1
    """Dropout in the segmentation transformer: not given in the paper; PyTorch's default, as ViNT's f."""
    init_seg_encoder_from_obs_encoder: bool = True
    """The segmentation encoder starts from the observation encoder's weights (§4.2, §4.5). ViNT's
    backbone only: GNM's observation encoder reads the stacked context (3 (P + 1) channels), not one
    frame, so with ``backbone='gnm'`` the segmentation encoder keeps its own initialization."""

    # --- Segmentation-to-action mechanisms (§4.3) ---
    bridge_num_heads: int = 4
    """Heads of the direct-path attention (z projected to a 512-d query over the 24 tokens):
    not given in the paper; 4."""
    seg_query_num_heads: int = 4
    """Heads of the seg-only branch's learnable-query attention: not given in the paper; 4."""
    seg_action_hidden_dims: list[int] = field(default_factory=lambda: [256, 128])
    """Seg-only action MLP 512 -> 256 -> 128 -> 20 with LayerNorm, ReLU, dropout (§4.3)."""
    action_head_hidden_dims: list[int] = field(default_factory=lambda: [64, 128])
    """Main action head 32 -> 64 -> 128 -> 20 with LayerNorm, ReLU, dropout (§4.2)."""
    head_dropout: float = 0.1
    """Dropout p = 0.1 in the action heads (§4.2, §4.3)."""
    use_direct_path: bool = True
    """Ablation switch (§5.4): the residual attention bridge from the 24 tokens into z."""
    use_seg_only_branch: bool = True
    """Ablation switch (§5.4): the seg-only branch, its safe-target loss and the inference blending."""

    # --- Training objective (§4.4) ---
    lambda_d: float = 0.005
    """Weight of L_dist (§4.5)."""
    lambda_a: float = 0.5
    """Weight of the perspective-weighted L_action (§4.5)."""
    lambda_s: float = 0.3
    """Weight of L_safe (§4.5)."""
    perspective_strength: float = 3.0
    """Row weight w(y) = exp(3.0 * y / R): bottom rows count ~e^3 = 20x the top rows (§4.4)."""
    obstacle_loss_scale: float = 2.0
    """Per-sample action-loss weight 1 + 2 rho, in [1, 3] (§4.4)."""
    floor_region_start: float = 0.5
    """Obstacle analysis (rho, free space, bands) uses the image rows from this fraction of the height
    down. Not given in the paper. With a level camera the rows above the horizon are walls and ceiling,
    never floor; counting them would make rho >= ~0.2 in any corridor and pin the blend weight at
    gamma_max. 0.0 gives the literal whole-image formula."""

    # --- Safe target (§4.4 Safe target loss) ---
    safe_beta: float = 0.5
    """beta in dy_avoid = -sign(d_free) * beta * s_speed * c_free (§4.4)."""
    safe_dead_zone: float = 0.05
    """No avoidance when |d_free| < 0.05 (§4.4)."""
    safe_speed_reference: float = 0.5
    """s_speed = clamp(v_GT / 0.5, 0.5, 1.5) (§4.4); v_GT in m/s, from the ground-truth waypoints
    (the unit is not given in the paper)."""
    safe_speed_clamp: list[float] = field(default_factory=lambda: [0.5, 1.5])
    """Bounds of s_speed (§4.4)."""
    safe_free_reference: float = 0.3
    """c_free = clamp(|d_free| / 0.3, 0.3, 1.0) (§4.4)."""
    safe_free_clamp: list[float] = field(default_factory=lambda: [0.3, 1.0])
    """Bounds of c_free (§4.4)."""
    safe_num_bands: int = 4
    """Obstacles are detected over 4 horizontal bands (§4.4); band 0 is the farthest."""
    safe_band_thresholds: list[float] = field(default_factory=lambda: [0.6, 0.45, 0.3, 0.2])
    """Per-band obstacle fractions above which a band detects an obstacle, far to near. Not given in
    the paper: far bands see the corridor's end walls and need a higher fraction."""
    safe_far_bands: int = 2
    """How many of the bands (counted from the far end) are far-field: not given in the paper; 2 of 4."""
    safe_far_persistence: int = 2
    """Far-field bands must detect in at least 2 of the 6 frames (§4.4)."""
    safe_band_center_fraction: float = 0.6
    """Band analysis is restricted to the central 60 percent of the width (§4.4)."""
    safe_override_center_fraction: float = 0.3
    """An obstacle in the central 30 percent of the width triggers the central override (§4.4)."""
    safe_override_threshold: float = 0.25
    """Perspective-weighted obstacle fraction of the central 30 percent above which the override acts.
    Not given in the paper."""
    safe_override_reference: float = 0.3
    """The override's confidence term, clamp(central fraction / 0.3, 0.3, 1.0), replaces c_free and
    bypasses the dead zone (the paper says only "a separate confidence term overrides the lateral
    estimate"; this form is ours and mirrors c_free). A dead-centre obstacle leaves d_free ~ 0; the
    tie goes to the left."""
    safe_lateral_clamp: float = 0.8
    """The safe target's lateral steps dy^(h) + dy_avoid are clamped to [-0.8, 0.8] (normalized units,
    i.e. steps of the data's spacing) (§4.4). The paper's waypoints are per-step (dx, dy), so the clamp
    bounds each step; it only limits how much of the offset a step receives and never moves a waypoint
    against the avoidance direction (``safe_target.safe_target_actions``)."""
    hinge_margin: float = 0.05
    """mu of the directional hinge L_dir (§4.4), on each predicted lateral step."""
    hinge_weight: float = 0.5
    """Weight of L_dir inside L_safe (§4.4). L_dir is active only for samples that require avoidance
    and is averaged like the other terms over the batch (its valid samples), so a sample's weight does
    not grow when few samples of a batch avoid (our reading; the paper gives no normalization)."""

    # --- Inference blending (§4.6) ---
    blend_eta: float = 2.0
    """eta in gamma_now = clamp(eta * rho, 0, gamma_max) (§4.6)."""
    blend_gamma_max: float = 0.3
    """gamma_max, also gamma_now when a multi-band obstacle is detected (§4.6)."""
    blend_delta: float = 0.7
    """Hysteresis gamma = max(gamma_now, delta * gamma_prev) (§4.6)."""

    # --- Training (§4.5) ---
    freeze_backbone: bool = True
    """Observation encoder, goal-fusion encoder and RGB transformer (with its MLP to z) stay frozen:
    no gradient, eval mode (BatchNorm statistics, dropout), run under no_grad (§4.5)."""
    freeze_seg_encoder: bool = False
    """Not in the paper (§4.5 trains the whole segmentation branch): the 1x1 adapter's and the
    segmentation encoder's weights stay at their initialization; their BatchNorm statistics still follow
    the batches, and the projection, transformer and heads train. With ``seg_cell_batch_norm`` on a
    randomly initialized encoder, an encoder that trains (even at a lower learning rate) shifts
    the standardized cells between batches and evaluation and the held-out safe-target error leaves the
    mean predictor's only to come back above it; a frozen one keeps falling
    (results/training/diagnostics/seg_branch). Also skips the encoder's backward pass."""
    vint_checkpoint: str | None = None
    """The backbone's weights. ``backbone='vint'``: a released vint.pth, its safetensors conversion, or a
    ``vint`` policy checkpoint (folder or Hub repo id); the backbone loads strictly and the observation
    encoder is copied into the segmentation encoder (§4.5). ``backbone='gnm'``: a ``gnm`` policy
    checkpoint (folder or Hub repo id), its encoders and MLP to z loaded strictly, its heads skipped."""
    cache_frozen_tokens: bool = True
    """With ``freeze_backbone``, keep each dataset frame's observation token psi(o) after its first encoding
    and reuse it (``frozen_tokens``): exact, since the frozen backbone is deterministic, and each frame is
    then encoded once instead of once per window that holds it in its context; hits are verified by pixel
    checksums and the cache is cleared when the backbone's weights change. ViNT's backbone only: GNM encodes
    no frame on its own (its tokens are the pixels), so there is nothing to cache."""
    allow_random_backbone: bool = False
    """With ``freeze_backbone`` and no ``vint_checkpoint`` the new branches would train on a frozen,
    randomly initialized ViNT, which cannot navigate; the policy refuses that unless this is set
    (tests, throughput benchmarks)."""
    allow_unrecorded_masks: bool = False
    """Training refuses a dataset whose masks are placeholders (``safernav-convert --segmenter none``)
    and, unless this is set, one that does not record what produced its masks (``schema.mask_source_of``)."""
    optimizer_lr: float = 1e-4
    """AdamW learning rate (§4.5)."""
    optimizer_betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    """AdamW betas: not given in the paper; PyTorch's defaults."""
    optimizer_weight_decay: float = 0.01
    """AdamW weight decay: not given in the paper; PyTorch's AdamW default (ViNT's train.py uses it)."""
    optimizer_grad_clip_norm: float = 10.0
    """Gradient clipping: not given in the paper (ViNT trains unclipped); a loose bound against spikes."""
    scheduler_warmup_steps: int = PAPER_WARMUP_STEPS
    """Linear warm-up, then cosine decay to 0 over the remaining steps (§4.5). The paper gives 3 of 30
    epochs; in steps: 3 * ceil(145,000 / 64) = 6,798 (and 30 epochs = 67,980 ``--steps``)."""

    push_to_hub: bool = False
    """Upload the final checkpoint with ``--policy.repo_id`` (LeRobot's default is True; off here so a
    run without a repo id does not fail at the end)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.backbone not in BACKBONES:
            raise ValueError(f"backbone='{self.backbone}' is not one of {list(BACKBONES)}")
        if len(self.safe_band_thresholds) != self.safe_num_bands:
            raise ValueError(
                f"safe_band_thresholds has {len(self.safe_band_thresholds)} values for "
                f"safe_num_bands={self.safe_num_bands}"
            )
        if not 0 <= self.safe_far_bands <= self.safe_num_bands:
            raise ValueError(f"safe_far_bands={self.safe_far_bands} must be within 0..{self.safe_num_bands}")
        if not 0.0 <= self.floor_region_start < 1.0:
            raise ValueError(f"floor_region_start={self.floor_region_start} must be in [0, 1)")

    def validate_features(self) -> None:
        self.validate_vint_features()
        mask = self.input_features.get(schema.MASK_KEY)
        if mask is None or mask.type is not FeatureType.VISUAL:
            raise ValueError(
                f"safernav needs the visual input feature '{schema.MASK_KEY}' (traversability masks), "
                f"got {sorted(self.input_features)}"
            )
