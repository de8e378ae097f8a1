"""NoMaD as a LeRobot policy: the paper's diffusion baseline (Sridhar et al., ICRA 2024).

The network has the released ``nomad.pth``'s module names (``vision_encoder.*``, ``noise_pred_net.*``,
``dist_pred_net.network.*``). Its pieces come from where they are kept: ViNT's encoders
(``vint_backbone.FrameGoalEncoders``, GroupNorm instead of BatchNorm), LeRobot's port of
diffusion_policy's ``ConditionalUnet1D`` (``DiffusionConditionalUnet1d``; ``nomad_import`` maps the
released names onto it) and diffusers' ``DDPMScheduler``. Written here: NoMaD's goal-masking mean pool,
its action normalization and its loss.

Actions: the network denoises the 8 per-step (dx, dy) of a trajectory, in ViNT's units (metres /
``metric_waypoint_spacing``) mapped to [-1, 1] with NoMaD's action statistics; waypoints are their
cumulative sum. Training draws, per sample, whether the goal token is masked (probability 0.5), a
diffusion timestep and the noise; inference samples ``num_samples`` trajectories per decision and
follows the first, as NoMaD's ``navigate.py`` does.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from types import SimpleNamespace

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from lerobot_safernav import schema
from lerobot_safernav.networks.vint_backbone import (
    FrameGoalEncoders,
    PositionalEncoding,
    pre_norm_encoder,
)
from lerobot_safernav.policies.modeling_navigation import NavigationOutput, NavigationPolicy, pair_tokens
from lerobot_safernav.policies.nomad.configuration_nomad import NoMaDConfig
from lerobot_safernav.policies.policy_common import TrainingInputs, masked_mean, vint_masked_mean


class NoMaDVisionEncoder(FrameGoalEncoders):
    """NoMaD_ViNT: ViNT's encoders (GroupNorm), a transformer over the P+1 observation tokens and the
    goal token, and a mean pool; the goal token can be masked per sample (goal-free exploration)."""

    def __init__(self, config: NoMaDConfig):
        dim = config.obs_encoding_size
        super().__init__(config, dim, group_norm=True)
        self.positional_encoding = PositionalEncoding(dim, config.context_size + 2)
        self.sa_encoder = pre_norm_encoder(
            dim,
            config.mha_num_attention_heads,
            config.mha_num_attention_layers,
            config.mha_ff_dim_factor,
            config.mha_dropout,
        )

    def decode(self, obs_tokens: Tensor, goal_tokens: Tensor, goal_mask: Tensor | None = None) -> Tensor:
        """(B, P+1, d) observation tokens and (B, d) goal tokens -> the (B, d) condition. Where
        ``goal_mask`` is True the goal token is a padding key and left out of the mean, which NoMaD
        writes as a mean over all tokens with the others weighted (P+2)/(P+1)."""
        tokens = self.positional_encoding(torch.cat([obs_tokens, goal_tokens[:, None]], dim=1))
        if goal_mask is None:
            return self.sa_encoder(tokens).mean(dim=1)
        padding = torch.zeros(tokens.shape[:2], dtype=torch.bool, device=tokens.device)
        padding[:, -1] = goal_mask
        encoded = self.sa_encoder(tokens, src_key_padding_mask=padding)
        keep = (~padding).to(encoded.dtype)
        weights = keep * (tokens.shape[1] / keep.sum(dim=1, keepdim=True))
        return (encoded * weights[..., None]).mean(dim=1)


class DistanceHead(nn.Module):
    """NoMaD's DenseNetwork: d -> d/4 -> d/16 -> 1 with ReLUs."""

    def __init__(self, dim: int):
        super().__init__()
        self.network = nn.Sequential(
            nn.Linear(dim, dim // 4),
            nn.ReLU(),
            nn.Linear(dim // 4, dim // 16),
            nn.ReLU(),
            nn.Linear(dim // 16, 1),
        )

    def forward(self, cond: Tensor) -> Tensor:
        return self.network(cond)


def conditional_unet(config: NoMaDConfig) -> nn.Module:
    """LeRobot's ``DiffusionConditionalUnet1d`` with NoMaD's sizes: 2-d steps, a ``obs_encoding_size``
    global condition, ``down_dims`` 64/128/256. It reads only these fields of a diffusion config."""
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionConditionalUnet1d

    unet_config = SimpleNamespace(
        action_feature=SimpleNamespace(shape=(2,)),
        diffusion_step_embed_dim=config.diffusion_step_embed_dim,
        down_dims=tuple(config.down_dims),
        kernel_size=config.kernel_size,
        n_groups=config.n_groups,
        use_film_scale_modulation=config.use_film_scale_modulation,
        gradient_checkpointing=False,
    )
    return DiffusionConditionalUnet1d(unet_config, global_cond_dim=config.obs_encoding_size)


def make_noise_scheduler(config: NoMaDConfig):
    from diffusers import DDPMScheduler

    return DDPMScheduler(
        num_train_timesteps=config.num_diffusion_iters,
        beta_schedule=config.beta_schedule,
        clip_sample=config.clip_sample,
        prediction_type="epsilon",
    )


def normalize_steps(steps: Tensor, low: Tensor, high: Tensor) -> Tensor:
    """Per-step (dx, dy) -> [-1, 1] with NoMaD's min/max statistics (``normalize_data``)."""
    return (steps - low) / (high - low) * 2 - 1


def unnormalize_steps(normalized: Tensor, low: Tensor, high: Tensor) -> Tensor:
    return (normalized + 1) / 2 * (high - low) + low


def waypoints_from_steps(steps: Tensor) -> Tensor:
    """(B, H, 2) per-step (dx, dy) -> (B, H, 4) waypoints: positions by cumulative sum (``get_action``),
    the heading of each waypoint the direction of the step that reached it (NoMaD predicts none; a
    standing step keeps the heading straight ahead)."""
    positions = torch.cumsum(steps, dim=1)
    length = steps.norm(dim=-1, keepdim=True)
    straight = torch.tensor([1.0, 0.0], dtype=steps.dtype, device=steps.device)
    heading = torch.where(length > 1e-6, steps / length.clamp(min=1e-6), straight)
    return torch.cat([positions, heading], dim=-1)


@dataclass
class NoMaDTrainingOutput:
    """What one training forward drew and predicted (all per sample)."""

    distance: Tensor  # (B, 1)
    noise: Tensor  # (B, H, 2)
    noise_pred: Tensor  # (B, H, 2)
    goal_mask: Tensor  # (B,) bool: goal token masked


class NoMaDModel(nn.Module):
    """NoMaD's network on normalized inputs; a ``NavigationModel`` without masks whose action head
    samples (``heads`` draws one trajectory per sample from the global RNG)."""

    uses_masks = False
    # Its action head is a DDPM sampling loop: deployment samples for the followed topomap node only
    # (``deploy.encoder_cache.IncrementalEncoder.candidates_batch``), as navigate.py does.
    samples_actions = True

    def __init__(self, config: NoMaDConfig):
        super().__init__()
        self.config = config
        self.horizon = config.len_traj_pred
        self.vision_encoder = NoMaDVisionEncoder(config)
        self.noise_pred_net = conditional_unet(config)
        self.dist_pred_net = DistanceHead(config.obs_encoding_size)
        self.noise_scheduler = make_noise_scheduler(config)
        self.register_buffer("action_min", torch.tensor(config.action_stats_min), persistent=False)
        self.register_buffer("action_max", torch.tensor(config.action_stats_max), persistent=False)

    # NavigationModel: per-frame and per-goal work apart, for incremental deployment.
    def encode_observations(self, frames: Tensor) -> Tensor:
        return self.vision_encoder.encode_frames(frames)

    def encode_goals(self, current: Tensor, goals: Tensor) -> Tensor:
        return self.vision_encoder.encode_goals(current, goals)

    def decode(self, obs_tokens: Tensor, goal_tokens: Tensor) -> Tensor:
        return self.vision_encoder.decode(obs_tokens, goal_tokens)

    def encode_masks(self, masks: Tensor) -> Tensor:
        raise TypeError("NoMaD reads no traversability masks")

    refine_masks = encode_masks

    def predict_noise(self, noisy_steps: Tensor, timesteps: Tensor, cond: Tensor) -> Tensor:
        """epsilon for (B, H, 2) noisy normalized steps at (B,) timesteps, given (B, d) conditions."""
        # As floats of the condition's dtype: LeRobot's sinusoidal embedding multiplies them with float32
        # frequencies, so integer timesteps would pin the U-Net to float32.
        timesteps = timesteps.expand(noisy_steps.shape[0]).to(cond.dtype)
        return self.noise_pred_net(noisy_steps, timesteps, global_cond=cond)

    def sample_steps(self, cond: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Denoise Gaussian noise into (B, H, 2) per-step (dx, dy) in network units, one trajectory per
        condition, with ``num_diffusion_iters`` DDPM steps (navigate.py's loop)."""
        scheduler = self.noise_scheduler
        scheduler.set_timesteps(self.config.num_diffusion_iters)
        sample = torch.randn(
            (cond.shape[0], self.horizon, 2), generator=generator, device=cond.device, dtype=cond.dtype
        )
        for t in scheduler.timesteps:
            timestep = t.to(cond.device).reshape(1)
            noise = self.predict_noise(sample, timestep, cond)
            sample = scheduler.step(noise, t, sample, generator=generator).prev_sample
        return unnormalize_steps(sample, self.action_min, self.action_max)

    def distance(self, z: Tensor) -> Tensor:
        """(B, 1) temporal distances from (B, d) conditions, without sampling trajectories."""
        return self.dist_pred_net(z)

    def heads(self, z: Tensor, seg_tokens: Tensor | None = None) -> NavigationOutput:
        """Distance and ``num_samples`` trajectories per condition, in one denoising batch; the action
        is the first sample (navigate.py follows ``naction[0]``; NoMaD + CARE chooses among them)."""
        samples = self.config.num_samples
        steps = self.sample_steps(z.repeat_interleave(samples, dim=0))
        trajectories = waypoints_from_steps(steps).reshape(z.shape[0], samples, self.horizon, 4)
        return NavigationOutput(
            distance=self.distance(z), action=trajectories[:, 0], z=z, samples=trajectories
        )

    def forward(self, context: Tensor, goal: Tensor, masks: Tensor | None = None) -> NavigationOutput:
        return self.heads(self.decode(*self.vision_encoder.context_tokens(context, goal)))

    def training_forward(
        self, obs_tokens: Tensor, goal_tokens: Tensor, labels: Tensor, goal_mask_prob: float
    ) -> NoMaDTrainingOutput:
        """One training draw (``train_nomad``) for (B, P+1, d) observation and (B, d) goal tokens:
        goal masks, timesteps and noise for the labels' steps."""
        batch, device = obs_tokens.shape[0], obs_tokens.device
        goal_mask = torch.rand(batch, device=device) < goal_mask_prob
        cond = self.vision_encoder.decode(obs_tokens, goal_tokens, goal_mask)
        positions = labels[..., :2]
        steps = torch.diff(positions, dim=1, prepend=torch.zeros_like(positions[:, :1]))  # get_delta
        clean = normalize_steps(steps, self.action_min, self.action_max)
        noise = torch.randn_like(clean)
        timesteps = torch.randint(0, self.noise_scheduler.config.num_train_timesteps, (batch,), device=device)
        noisy = self.noise_scheduler.add_noise(clean, noise, timesteps)
        return NoMaDTrainingOutput(
            distance=self.dist_pred_net(cond),
            noise=noise,
            noise_pred=self.predict_noise(noisy, timesteps, cond),
            goal_mask=goal_mask,
        )


def ema_decay(updates_done: int, power: float, max_decay: float = 0.9999) -> float:
    """The decay of the EMA update that follows ``updates_done`` earlier ones: 1 - (1 + step)^-power
    with step = updates_done - 1, 0 for the first two, at most 0.9999 (diffusers 0.11.1's EMAModel,
    which NoMaD's deployment environment pins and its training used)."""
    step = max(0, updates_done - 1)
    if step <= 0:
        return 0.0
    return min(max_decay, max(0.0, 1 - (1 + step) ** -power))


class NoMaDPolicy(NavigationPolicy):
    """NoMaD trained with its own loss and EMA on the package's datasets (masks are ignored)."""

    config_class = NoMaDConfig
    name = "nomad"
    method_summary = "NoMaD as released (goal-masked diffusion policy)"

    def __init__(self, config: NoMaDConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config, dataset_stats=dataset_stats, dataset_meta=dataset_meta, **kwargs)
        # The EMA copy is a submodule, so LeRobot saves and resumes it with the weights; the number of
        # updates is a buffer for the same reason (the decay depends on it).
        self.ema = copy.deepcopy(self.model).requires_grad_(False) if config.use_ema else None
        self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))

    def make_model(self, config: NoMaDConfig) -> NoMaDModel:
        return NoMaDModel(config)

    def load_initial_checkpoint(self, source: str) -> None:
        from lerobot_safernav.checkpoints.nomad_import import load_nomad_weights

        load_nomad_weights(self.model, self.config, source)

    def check_dataset(self, dataset_meta) -> None:
        height, width = tuple(dataset_meta.features[schema.IMAGE_KEY]["shape"])[:2]
        if height < self.config.image_height or width < self.config.image_width:
            raise ValueError(
                f"dataset '{dataset_meta.repo_id}' stores {width}x{height} frames, smaller than NoMaD's "
                f"{self.config.image_width}x{self.config.image_height} input; write it at the default stored "
                "size, 128x96 (safernav-convert without --image-size, or safernav-sim generate without "
                "--height/--width)"
            )

    def inference_model(self) -> NoMaDModel:
        return self.ema if self.ema is not None else self.model

    @torch.no_grad()
    def update(self) -> None:
        """LeRobot calls this after every optimizer step: the EMA of the weights (buffers copied)."""
        if self.ema is None:
            return
        decay = ema_decay(int(self.ema_updates), self.config.ema_power)
        self.ema_updates += 1
        for ema_param, param in zip(self.ema.parameters(), self.model.parameters(), strict=True):
            ema_param.mul_(decay).add_(param.detach(), alpha=1 - decay)
        for ema_buffer, buffer in zip(self.ema.buffers(), self.model.buffers(), strict=True):
            ema_buffer.copy_(buffer)

    def training_outputs(self, inputs: TrainingInputs, batch: dict[str, Tensor]) -> NoMaDTrainingOutput:
        """The encoders on every pair, then one training draw (goal masks, timesteps, noise)."""
        obs_tokens, goal_tokens = pair_tokens(self.model, inputs)
        return self.model.training_forward(obs_tokens, goal_tokens, inputs.labels, self.config.goal_mask_prob)

    def loss_terms(self, out: NoMaDTrainingOutput, inputs: TrainingInputs) -> dict[str, Tensor]:
        """``train_nomad``'s loss: alpha * distance + (1 - alpha) * masked noise MSE.

        As released, the distance MSE is reduced over the batch before NoMaD's goal-mask weighting is
        applied, so it scales the mean by mean(1 - mask) / (0.01 + mean(1 - mask)) instead of leaving
        out the masked samples; kept so, over the valid samples (ViNT's index has only those)."""
        goals, cfg = inputs.goals, self.config
        valid = goals.valid.float()
        loss_dist = masked_mean((out.distance[:, 0] - goals.distance) ** 2, valid)
        unmasked = (~out.goal_mask).float()
        loss_dist = loss_dist * unmasked.mean() / (1e-2 + unmasked.mean())
        noise_error = F.mse_loss(out.noise_pred, out.noise, reduction="none").mean(dim=(1, 2))
        loss_diffusion = vint_masked_mean(noise_error, goals.action_mask.float())
        return {
            "loss": cfg.alpha * loss_dist + (1 - cfg.alpha) * loss_diffusion,
            "loss_dist": loss_dist,
            "loss_diffusion": loss_diffusion,
            "goal_masked_fraction": out.goal_mask.float().mean(),
            "valid_fraction": valid.mean(),
        }
