"""SAFER-Nav network and LeRobot policy (paper §4).

``SaferNavModel`` is the network: ViNT's RGB-goal branch (frozen), the segmentation branch, the
direct path into z, the segmentation-only action branch and the heads. ``SaferNavPolicy`` adds to
the shared ``NavigationPolicy`` what is SAFER-Nav's: the frozen backbone (with its tokens cached
per dataset frame), the loss of §4.4 and the blend weight of §4.6.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from lerobot_safernav import schema
from lerobot_safernav.networks.gnm_backbone import GNMBackbone
from lerobot_safernav.networks.image_encoders import make_image_encoder
from lerobot_safernav.networks.vint_backbone import (
    ViNTBackbone,
    pre_norm_encoder,
    sinusoidal_encoding,
    waypoints_from_head,
)
from lerobot_safernav.policies.goal_sampling import GoalSample
from lerobot_safernav.policies.modeling_navigation import (
    NavigationOutput,
    NavigationPolicy,
    ViNTBackboneParts,
    context_seg_tokens,
    pair_latent,
)
from lerobot_safernav.policies.policy_common import TrainingInputs, masked_mean, vint_masked_mean
from lerobot_safernav.policies.safernav.configuration_safernav import BACKBONES, SaferNavConfig
from lerobot_safernav.policies.safernav.frozen_tokens import DatasetFrameTokens, window_frame_indices
from lerobot_safernav.safety.blending import hysteresis_blend_weight, instantaneous_blend_weight
from lerobot_safernav.safety.safe_target import (
    SafeTargetParams,
    analyze_obstacles,
    directional_hinge,
    obstacle_loss_weight,
    safe_target,
)


def mlp_head(in_dim: int, hidden: list[int], out_dim: int, dropout: float) -> nn.Sequential:
    """Linear -> LayerNorm -> ReLU -> Dropout per hidden layer, then a Linear output (§4.2, §4.3)."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), nn.LayerNorm(width), nn.ReLU(), nn.Dropout(dropout)]
        in_dim = width
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


def one_hot_masks(traversable: Tensor) -> Tensor:
    """(N, 1, H, W) binary traversability -> (N, 2, H, W) one-hot (traversable, non-traversable) (§4.1)."""
    return torch.cat([traversable, 1.0 - traversable], dim=1)


class SegmentationBranch(nn.Module):
    """Masks -> 24 spatio-temporal tokens (§4.2 Segmentation branch).

    1x1 adapter (2 -> 3 channels), EfficientNet-B0 keeping its 2x2 grid (4 tokens per frame), optionally
    each cell's channels standardized over the batch (``seg_cell_batch_norm``), 1280 -> 512 projection,
    a sinusoidal temporal encoding shared by a frame's 4 tokens plus a learnable spatial embedding shared
    by all frames, a 2-layer pre-norm GELU transformer and a final LayerNorm.
    """

    def __init__(self, config: SaferNavConfig):
        super().__init__()
        dim = config.obs_encoding_size
        self.num_frames = config.context_size + 1
        self.grid_size = config.seg_grid_size
        self.grid_tokens = config.seg_grid_size**2
        self.pool_to_grid = config.image_encoder != "efficientnet-b0"
        self.adapter = nn.Conv2d(config.seg_mask_channels, config.seg_adapter_channels, kernel_size=1)
        nn.init.kaiming_uniform_(self.adapter.weight, nonlinearity="relu")
        nn.init.zeros_(self.adapter.bias)
        self.encoder = make_image_encoder(
            config.image_encoder, config.seg_adapter_channels, config.encoder_dropout
        )
        self.encoder.set_batch_norm_momentum(config.batch_norm_momentum).use_channels_last(
            config.channels_last
        )
        # momentum as the encoder's BatchNorms (set_batch_norm_momentum), so eval statistics keep up alike
        self.cell_norm = (
            nn.BatchNorm1d(self.grid_tokens * self.encoder.map_channels, momentum=config.batch_norm_momentum)
            if config.seg_cell_batch_norm
            else None
        )
        self.projection = nn.Linear(self.encoder.map_channels, dim)
        self.register_buffer("temporal_encoding", sinusoidal_encoding(self.num_frames, dim), persistent=False)
        self.spatial_embedding = nn.Parameter(torch.randn(self.grid_tokens, dim) * 0.02)
        self.transformer = pre_norm_encoder(
            dim,
            config.seg_transformer_heads,
            config.seg_transformer_layers,
            config.seg_transformer_ff_dim_factor,
            config.seg_transformer_dropout,
        )
        self.final_norm = nn.LayerNorm(dim)

    def encode_frames(self, traversable: Tensor) -> Tensor:
        """(N, 1, H, W) masks -> (N, 4, 512) grid tokens, row-major over the 2x2 grid."""
        features = self.encoder.extract_features(self.adapter(one_hot_masks(traversable)))
        grid = self.grid_size
        if self.pool_to_grid and features.shape[-2] >= grid and features.shape[-1] >= grid:
            # encoders other than ViNT's padding-for-224 EfficientNet keep a wider map at 64x85 (2x3)
            features = F.adaptive_avg_pool2d(features, grid)
        if features.shape[-2] * features.shape[-1] != self.grid_tokens:
            raise ValueError(
                f"segmentation encoder gives a {tuple(features.shape[-2:])} grid on input "
                f"{tuple(traversable.shape[-2:])}; seg_grid_size expects {self.grid_tokens} tokens per frame"
            )
        cells = features.flatten(2).transpose(1, 2)
        if self.cell_norm is not None:
            cells = self.cell_norm(cells.flatten(1)).reshape(cells.shape)
        return self.projection(cells)

    def refine(self, frame_tokens: Tensor) -> Tensor:
        """(B, T, 4, 512) per-frame tokens (oldest first) -> (B, T*4, 512) refined tokens."""
        tokens = frame_tokens + self.temporal_encoding[None, :, None] + self.spatial_embedding[None, None]
        return self.final_norm(self.transformer(tokens.flatten(1, 2)))

    def forward(self, traversable: Tensor) -> Tensor:
        """(B, T, 1, H, W) masks -> (B, T*4, 512)."""
        batch, frames = traversable.shape[:2]
        return self.refine(
            self.encode_frames(traversable.flatten(0, 1)).reshape(batch, frames, self.grid_tokens, -1)
        )


class DirectPathBridge(nn.Module):
    """z -> 512-d query over the 24 tokens -> 32, residual + LayerNorm (§4.3 Direct path)."""

    def __init__(self, latent_dim: int, token_dim: int, heads: int):
        super().__init__()
        self.query = nn.Linear(latent_dim, token_dim)
        self.attention = nn.MultiheadAttention(token_dim, heads, batch_first=True)
        self.out = nn.Linear(token_dim, latent_dim)
        self.norm = nn.LayerNorm(latent_dim)

    def forward(self, z: Tensor, tokens: Tensor) -> Tensor:
        """(N, 32) latents and (C, 24, 512) tokens, N = C * k: each context's token sequence serves k
        consecutive rows of z (its goals; k = 1: one sequence per latent). The k rows attend as k queries
        of one sequence: the same attention as k copies of it, with its keys and values projected once."""
        queries = self.query(z).reshape(tokens.shape[0], rows_per_context(z, tokens), -1)
        attended, _ = self.attention(queries, tokens, tokens, need_weights=False)
        return self.norm(z + self.out(attended.reshape(z.shape[0], -1)))


def rows_per_context(z: Tensor, tokens: Tensor) -> int:
    """k of N = C * k rows of ``z`` per token sequence (the layout ``SaferNavModel.heads`` reads)."""
    if z.shape[0] % tokens.shape[0]:
        raise ValueError(
            f"{z.shape[0]} latents cannot share {tokens.shape[0]} token sequences: each sequence serves "
            "the same number of consecutive latents"
        )
    return z.shape[0] // tokens.shape[0]


class SegOnlyActionBranch(nn.Module):
    """A learnable query attends over the 24 tokens; an MLP 512 -> 256 -> 128 -> 20 decodes the pooled
    vector into waypoints supervised by the safe target (§4.3 Segmentation-only action branch)."""

    def __init__(self, config: SaferNavConfig):
        super().__init__()
        dim = config.obs_encoding_size
        self.horizon = config.len_traj_pred
        self.query = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        self.attention = nn.MultiheadAttention(dim, config.seg_query_num_heads, batch_first=True)
        self.head = mlp_head(dim, list(config.seg_action_hidden_dims), self.horizon * 4, config.head_dropout)

    def forward(self, tokens: Tensor) -> Tensor:
        pooled, _ = self.attention(
            self.query.expand(tokens.shape[0], -1, -1), tokens, tokens, need_weights=False
        )
        return waypoints_from_head(self.head(pooled[:, 0]), self.horizon)


def make_backbone(config: SaferNavConfig) -> ViNTBackbone | GNMBackbone:
    """The RGB-goal network of ``config.backbone``: ViNT's (the paper's) or GNM's (its widths from the
    ``gnm_*`` fields), each with the module names of its own policy's checkpoints."""
    if config.backbone == "gnm":
        return GNMBackbone(
            config,
            config.gnm_obs_encoding_size,
            config.gnm_goal_encoding_size,
            list(config.gnm_latent_layers),
        )
    return ViNTBackbone(config)


SaferNavOutput = NavigationOutput  # SAFER-Nav's outputs are the shared type, under the policy's name


class SaferNavModel(ViNTBackboneParts, nn.Module):
    """The SAFER-Nav network on normalized inputs (§4.2, §4.3); a ``NavigationModel``."""

    uses_masks = True

    def __init__(self, config: SaferNavConfig):
        super().__init__()
        self.config = config
        self.backbone = make_backbone(config)
        latent = self.backbone.latent_dim
        self.seg_branch = SegmentationBranch(config)
        if config.init_seg_encoder_from_obs_encoder and config.backbone == "vint":
            self.init_seg_encoder_from_obs_encoder()
        self.bridge = (
            DirectPathBridge(latent, config.obs_encoding_size, config.bridge_num_heads)
            if config.use_direct_path
            else None
        )
        self.seg_action_branch = SegOnlyActionBranch(config) if config.use_seg_only_branch else None
        self.dist_head = nn.Linear(latent, 1)
        self.action_head = mlp_head(
            latent, list(config.action_head_hidden_dims), config.len_traj_pred * 4, config.head_dropout
        )

    def init_seg_encoder_from_obs_encoder(self) -> None:
        """The segmentation encoder starts equal to the observation encoder (§4.2)."""
        self.seg_branch.encoder.load_state_dict(self.backbone.obs_encoder.state_dict())

    def backbone_latent(self, context: Tensor, goal: Tensor) -> Tensor:
        if self.config.freeze_backbone:
            with torch.no_grad():
                return self.backbone(context, goal)
        return self.backbone(context, goal)

    # ----- NavigationModel (with ViNTBackboneParts): per-frame and per-goal parts, for the incremental encoder -----
    def encode_masks(self, masks: Tensor) -> Tensor:
        return self.seg_branch.encode_frames(masks)

    def refine_masks(self, frame_tokens: Tensor) -> Tensor:
        return self.seg_branch.refine(frame_tokens)

    def heads(self, z: Tensor, seg_tokens: Tensor | None = None) -> NavigationOutput:
        """Everything after z and the 24 tokens; shared by the full forward, training and incremental
        inference. (N, d_z) ``z`` and (C, 24, d) ``seg_tokens`` with N = C * k: a context's tokens serve
        its k consecutive rows of z (its goals in training, a robot's candidate goals in deployment), so
        the work on the tokens alone (the bridge's keys and values, the segmentation-only branch) runs
        once per context."""
        per_context = rows_per_context(z, seg_tokens)
        if self.bridge is not None:
            z = self.bridge(z, seg_tokens)
        seg_action = self.seg_action_branch(seg_tokens) if self.seg_action_branch is not None else None
        if seg_action is not None and per_context > 1:
            seg_action = seg_action.repeat_interleave(per_context, dim=0)
        return NavigationOutput(
            distance=self.dist_head(z),
            action=waypoints_from_head(self.action_head(z), self.config.len_traj_pred),
            seg_action=seg_action,
            z=z,
            seg_tokens=seg_tokens,
        )

    def forward(self, context: Tensor, goal: Tensor, masks: Tensor | None = None) -> NavigationOutput:
        """(B, 6, 3, H, W) RGB context, (B, 3, H, W) goal, (B, 6, 1, H, W) binary masks."""
        if masks is None:
            raise ValueError("the SAFER-Nav network needs the context's traversability masks")
        return self.heads(self.backbone_latent(context, goal), self.seg_branch(masks))


def check_backbone_source(config: SaferNavConfig) -> None:
    """Refuse to train the new branches on a frozen backbone that was never loaded from a checkpoint (§4.5)."""
    if (
        config.freeze_backbone
        and not config.vint_checkpoint
        and not config.initialized_from
        and not config.allow_random_backbone
    ):
        sources = {
            "vint": "<vint.safetensors | vint.pth | vint policy folder or Hub id>",
            "gnm": "<gnm policy folder or Hub id>",
        }
        name = BACKBONES[config.backbone]
        raise ValueError(
            f"safernav freezes the {name} backbone (freeze_backbone=true, paper §4.5) but no {name} weights were "
            f"given, so it would train on a random frozen backbone; pass --policy.vint_checkpoint="
            f"{sources[config.backbone]}, or --policy.freeze_backbone=false to train everything, or "
            "--policy.allow_random_backbone=true if a random backbone is really meant (tests, benchmarks)"
        )


def safernav_loss_terms(
    out: NavigationOutput,
    labels: Tensor,
    goals: GoalSample,
    masks: Tensor,
    config: SaferNavConfig,
    params: SafeTargetParams,
) -> dict[str, Tensor]:
    """L_total = lambda_d L_dist + lambda_a L_action + lambda_s L_safe and its parts (§4.4), as 0-d tensors.

    ``labels`` (B, H, 4) ground-truth waypoints in network units, ``masks`` (B, T, 1, H, W) the context's
    binary traversability. Averages run over the samples with a full context and horizon
    (``goals.valid``); L_action over ViNT's action mask (positive goals 1..9) with ViNT's normalization,
    each sample weighted by 1 + 2 rho; L_dir over the valid samples with the required-avoidance mask as
    a factor (``hinge_weight`` docstring).
    """
    valid = goals.valid.float()
    analysis = analyze_obstacles(masks[:, :, 0], params)
    loss_dist = masked_mean((out.distance[:, 0] - goals.distance) ** 2, valid)
    sample_weight = obstacle_loss_weight(analysis.rho, config.obstacle_loss_scale)
    action_error = ((out.action - labels) ** 2).mean(dim=(1, 2))
    loss_action = vint_masked_mean(sample_weight * action_error, goals.action_mask.float())
    terms = {
        "loss_dist": loss_dist,
        "loss_action": loss_action,
        "rho_mean": masked_mean(analysis.rho, valid),
        "valid_fraction": valid.mean(),
    }
    total = config.lambda_d * loss_dist + config.lambda_a * loss_action
    if out.seg_action is not None:
        target, offset, required = safe_target(
            labels, analysis, params, config.metric_waypoint_spacing, config.fps, config.safe_lateral_clamp
        )
        safe_mse = masked_mean(((out.seg_action - target) ** 2).mean(dim=(1, 2)), valid)
        hinge = masked_mean(
            directional_hinge(out.seg_action, offset, config.hinge_margin) * required.float(), valid
        )
        loss_safe = safe_mse + config.hinge_weight * hinge
        total = total + config.lambda_s * loss_safe
        terms.update(
            loss_safe=loss_safe,
            loss_safe_mse=safe_mse,
            loss_dir=hinge,
            avoid_fraction=masked_mean(required.float(), valid),
        )
    terms["loss"] = total
    return terms


class SaferNavPolicy(NavigationPolicy):
    """SAFER-Nav as a LeRobot policy (see ``NavigationPolicy`` for batches and outputs): the frozen ViNT
    backbone, the segmentation branch and its two paths into the actions, the safe-target loss and the
    inference-time blending with hysteresis (§4)."""

    config_class = SaferNavConfig
    name = "safernav"

    @property
    def method_summary(self) -> str:
        backbone = BACKBONES[self.config.backbone] + (
            "" if self.config.backbone == "vint" else " (not the paper's ViNT)"
        )
        return (
            f"a frozen {backbone} backbone with a trainable segmentation branch over binary traversability masks, "
            "a direct attention path into the latent, a segmentation-only avoidance branch trained on an online "
            "safe target, and inference-time blending with hysteresis"
        )

    def check_dataset(self, dataset_meta) -> None:
        schema.require_real_masks(
            dataset_meta.features,
            f"dataset '{dataset_meta.repo_id}'",
            allow_unrecorded=self.config.allow_unrecorded_masks,
        )

    def check_config(self, config: SaferNavConfig) -> None:
        check_backbone_source(config)

    def make_model(self, config: SaferNavConfig) -> SaferNavModel:
        self.safe_params = SafeTargetParams.from_config(config)
        model = SaferNavModel(config)
        use_cache = config.freeze_backbone and config.cache_frozen_tokens and config.backbone == "vint"
        self.frame_tokens = DatasetFrameTokens(config.obs_encoding_size) if use_cache else None
        if config.freeze_backbone:
            self.frozen.add(model.backbone)
        if config.freeze_seg_encoder:
            # Weights only, not FrozenParts: their BatchNorm statistics follow the batches (the setting's doc).
            model.seg_branch.adapter.requires_grad_(False)
            model.seg_branch.encoder.requires_grad_(False)
        return model

    def load_initial_checkpoint(self, source: str) -> None:
        from lerobot_safernav.checkpoints.vint_import import start_safernav_from_gnm, start_safernav_from_vint

        if self.config.backbone == "gnm":
            start_safernav_from_gnm(self.model, self.config, source)
        else:
            start_safernav_from_vint(self.model, self.config, source)

    # ----- training -----
    def training_outputs(self, inputs: TrainingInputs, batch: dict[str, Tensor]) -> NavigationOutput:
        """SAFER-Nav on every pair: z from the backbone (no graph when it is frozen, §4.5; its frame
        tokens from the cache when it has them), then the contexts' segmentation tokens (after z: the
        random draws' order of the first version), then the bridge and heads."""
        with self.frozen.no_grad():
            z = pair_latent(self.model, inputs, self.cached_frame_tokens(inputs, batch))
        seg_tokens = context_seg_tokens(self.model, inputs)
        return self.model.heads(z, seg_tokens)

    def loss_terms(self, out: NavigationOutput, inputs: TrainingInputs) -> dict[str, Tensor]:
        """L_total of §4.4 on the pairs' labels, goals and context masks (:func:`safernav_loss_terms`)."""
        return safernav_loss_terms(
            out, inputs.labels, inputs.goals, inputs.masks, self.config, self.safe_params
        )

    def extra_metrics(self) -> dict[str, float]:
        tokens = self.frame_tokens
        if tokens is None or not tokens.hits + tokens.misses:
            return {}
        return {"token_hit_rate": tokens.hits / (tokens.hits + tokens.misses)}

    def cached_frame_tokens(self, inputs: TrainingInputs, batch: dict[str, Tensor]) -> Tensor | None:
        """(B, F, d) frozen psi(o) of every window frame from ``frame_tokens`` when the batch says which
        dataset frames it holds (LeRobot's ``index``): the same tokens as encoding them. None: no cache."""
        if self.frame_tokens is None or "index" not in batch:
            return None
        backbone = self.model.backbone
        windows, frames = inputs.frames.shape[:2]
        with torch.no_grad():
            indices = window_frame_indices(
                batch["index"], batch[f"{schema.IMAGE_KEY}_is_pad"][:, :frames], self.config.context_size
            )
            tokens = self.frame_tokens.tokens_for(
                inputs.frames.flatten(0, 1), indices.flatten(), backbone.encode_frames, backbone
            )
        return tokens.reshape(windows, frames, -1)

    # ----- inference -----
    def blend_weight(self, masks: Tensor | None, gamma_prev: Tensor | None) -> Tensor:
        """gamma (§4.6) for (B, T, 1, H, W) context masks: gamma_now from this frame's obstacle analysis
        with hysteresis over ``gamma_prev`` (None after a reset). Pure: the caller keeps the state."""
        cfg = self.config
        analysis = analyze_obstacles(masks[:, :, 0], self.safe_params)
        gamma_now = instantaneous_blend_weight(
            analysis.rho, analysis.detected, cfg.blend_eta, cfg.blend_gamma_max
        )
        return hysteresis_blend_weight(gamma_now, gamma_prev, cfg.blend_delta)
