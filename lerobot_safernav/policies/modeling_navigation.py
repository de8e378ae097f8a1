"""What every navigation policy of the package is: :class:`NavigationPolicy`, the LeRobot policy base
``safernav``, ``vint``, ``gnm`` and ``nomad`` derive from, and :class:`NavigationModel`, the interface their
networks give to the policy and to the deployment runtime's incremental encoder.

A policy type adds its network (``make_model``), its loss (``loss_terms``, assembled in its own
modeling file), the network on a batch's pairs when it is not z then the heads (``training_outputs``)
and, if it blends a second action path, its blend weight (``blend_weight``). The constructor, the
LeRobot plumbing, the training step (``forward``: ViNT's goal sampling from LeRobot windows under
batch-seeded randomness, then those two), the pieces a ``training_outputs`` is made of
(:func:`pair_tokens`, :func:`pair_latent`, :func:`context_seg_tokens`, :class:`FrozenParts`), the
inference state (context history, blending hysteresis) and ``select_action`` are written once here;
the deployment ``Navigator`` runs the same state and blending over its incremental encoder.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from lerobot_safernav import schema
from lerobot_safernav.networks.vint_backbone import metric_waypoints
from lerobot_safernav.policies.configuration_navigation import HUB_DOWNLOAD_ARGS, load_policy_config
from lerobot_safernav.policies.policy_common import (
    ContextHistory,
    ModelCardMixin,
    TrainingInputs,
    apply_cpu_threads,
    apply_dataset_settings,
    batch_seeded_randomness,
    calls_per_context_frame,
    training_inputs,
    update_training_metrics,
)
from lerobot_safernav.policies.registry import policy_spec
from lerobot_safernav.safety.blending import blend_actions


@dataclass
class NavigationOutput:
    """A navigation network's outputs, in network units (positions / metric_waypoint_spacing)."""

    distance: Tensor  # (B, 1) temporal distance to the goal, in steps
    action: Tensor  # (B, H, 4) main waypoints (x, y, cos, sin)
    seg_action: Tensor | None = None  # (B, H, 4) a second, blended action path (SAFER-Nav's seg-only branch)
    z: Tensor | None = None  # (B, d_z) the latent the heads read
    seg_tokens: Tensor | None = None  # (C, T*G, d) refined segmentation tokens of the C contexts (SAFER-Nav)
    samples: Tensor | None = None  # (B, S, H, 4) sampled trajectories, ``action`` the first (NoMaD)

    def rows(self, index: Tensor) -> NavigationOutput:
        """The outputs of rows ``index``; ``seg_tokens``, which a context's rows may share, are left out."""
        return NavigationOutput(
            *(None if t is None else t[index] for t in (self.distance, self.action, self.seg_action, self.z)),
            samples=None if self.samples is None else self.samples[index],
        )

    @staticmethod
    def cat(parts: Sequence[NavigationOutput]) -> NavigationOutput:
        """Row-wise concatenation of ``parts`` (``seg_tokens`` left out)."""

        def joined(name):
            tensors = [getattr(p, name) for p in parts]
            return None if tensors[0] is None else torch.cat(tensors)

        return NavigationOutput(
            joined("distance"), joined("action"), joined("seg_action"), joined("z"), samples=joined("samples")
        )


@dataclass
class InferenceState:
    """What inference keeps between calls: the context history and the blending hysteresis.

    A policy's ``select_action`` keeps one (``NavigationPolicy.inference``); each deployment
    ``Navigator`` keeps its own, made by the same policy, so one policy can drive several robots."""

    history: ContextHistory
    gamma_prev: Tensor | None = None  # the last blend weight (None after a reset)


@runtime_checkable
class NavigationModel(Protocol):
    """What the policy and the incremental encoder (``deploy.encoder_cache``) need from a network.

    Per-frame work is split from per-goal work, so that deployment encodes each frame once and all
    candidate goals in one batch; a network with another head (e.g. a diffusion head sampling
    waypoints from z) implements the same methods. Inputs are normalized: RGB (N, 3, H, W) with
    ImageNet statistics, masks (N, 1, H, W) in {0, 1}.
    """

    uses_masks: bool

    def encode_observations(self, frames: Tensor) -> Tensor:
        """(N, 3, H, W) frames -> (N, d) observation tokens, one per frame."""

    def encode_goals(self, current: Tensor, goals: Tensor) -> Tensor:
        """(N, 3, H, W) current frames and (N, 3, H, W) goal images -> (N, d) goal tokens."""

    def decode(self, obs_tokens: Tensor, goal_tokens: Tensor) -> Tensor:
        """(B, T, d) context tokens (oldest first) and (B, d) goal tokens -> (B, d_z) latent."""

    def encode_masks(self, masks: Tensor) -> Tensor:
        """(N, 1, H, W) masks -> (N, G, d) per-frame segmentation tokens (masks-reading networks only)."""

    def refine_masks(self, frame_tokens: Tensor) -> Tensor:
        """(B, T, G, d) per-frame segmentation tokens -> (B, T*G, d) (masks-reading networks only)."""

    def heads(self, z: Tensor, seg_tokens: Tensor | None = None) -> NavigationOutput:
        """Everything after the latent: distance and action(s)."""

    def forward(self, context: Tensor, goal: Tensor, masks: Tensor | None = None) -> NavigationOutput:
        """(B, T, 3, H, W) context, (B, 3, H, W) goal, (B, T, 1, H, W) masks (or None)."""


class ViNTBackboneParts:
    """The ``NavigationModel`` methods of a network built on ``self.backbone``, a ``ViNTBackbone``."""

    def encode_observations(self, frames: Tensor) -> Tensor:
        return self.backbone.encode_frames(frames)

    def encode_goals(self, current: Tensor, goals: Tensor) -> Tensor:
        return self.backbone.encode_goals(current, goals)

    def decode(self, obs_tokens: Tensor, goal_tokens: Tensor) -> Tensor:
        return self.backbone.decode(obs_tokens, goal_tokens)


def pair_tokens(
    model: NavigationModel, inputs: TrainingInputs, frame_tokens: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """(N, P+1, d) observation tokens and (N, d) goal tokens of every pair of ``inputs``: each window
    frame encoded once for all the contexts that read it (or its token taken from ``frame_tokens``,
    (B, F, d), e.g. cached ones), each pair's goal fusion once."""
    if frame_tokens is None:
        windows, frames = inputs.frames.shape[:2]
        frame_tokens = model.encode_observations(inputs.frames.flatten(0, 1)).reshape(windows, frames, -1)
    obs_tokens = frame_tokens[inputs.goals.window[:, None], inputs.context_slots()]
    return obs_tokens, model.encode_goals(inputs.current, inputs.goal)


def pair_latent(model: NavigationModel, inputs: TrainingInputs, frame_tokens: Tensor | None = None) -> Tensor:
    """(N, d_z) latent of every pair (:func:`pair_tokens`, then ``decode``)."""
    return model.decode(*pair_tokens(model, inputs, frame_tokens))


def context_seg_tokens(model: NavigationModel, inputs: TrainingInputs) -> Tensor:
    """(B*C, T*G, d) refined segmentation tokens of every context, window-major: each window mask
    encoded once, each context refined once. The pairs are laid out context by context
    (``goal_sampling.sample_goals``), so a context's tokens serve its ``goals_per_context``
    consecutive pairs as they are (``heads``)."""
    windows, frames = inputs.window_masks.shape[:2]
    per_frame = model.encode_masks(inputs.window_masks.flatten(0, 1))
    per_frame = per_frame.reshape(windows, frames, *per_frame.shape[1:])
    contexts = per_frame[:, inputs.per_context_slots()].flatten(0, 1)  # (B*C, T, G, d)
    return model.refine_masks(contexts)


class FrozenParts:
    """The parts of a policy's network that do not train (``safernav``'s frozen backbone, everything
    below z of ``vint`` / ``gnm`` with ``train_distance_head_only``): no gradients, eval mode kept by
    ``NavigationPolicy.train`` (frozen means frozen BatchNorm statistics and no dropout or drop-connect
    too), and a forward through them without a graph (:meth:`no_grad`)."""

    def __init__(self) -> None:
        self.modules: list[nn.Module] = []

    def add(self, module: nn.Module) -> None:
        module.requires_grad_(False)
        self.modules.append(module)

    def eval(self) -> None:
        for module in self.modules:
            module.eval()

    def no_grad(self) -> AbstractContextManager:
        """``torch.no_grad()`` when anything is frozen, for a forward through the frozen parts alone."""
        return torch.no_grad() if self.modules else nullcontext()


class NavigationPolicy(ModelCardMixin, PreTrainedPolicy):
    """A goal-conditioned navigation policy on LeRobot datasets of the package's schema.

    Training batches hold LeRobot's frame window (``goal_sampling``), inference batches the current
    frame, its mask (when the policy reads masks) and the goal image (``observation.goal_image``).
    Actions are metric waypoints in the robot frame: ``predict_action_chunk`` -> (B, H, 4),
    ``select_action`` -> (B, H*4), the dataset's flattened ``action``.
    """

    # PreTrainedPolicy requires both on every subclass; the policy types set their own (this base is
    # never registered as a type).
    config_class = PreTrainedConfig
    name = "navigation"
    method_summary = ""  # one sentence for the model card

    def __init__(self, config, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        self.frozen = FrozenParts()
        config.validate_features()
        config.validate_settings()
        apply_cpu_threads(config)
        if dataset_meta is not None:
            apply_dataset_settings(dataset_meta, config)
            self.check_dataset(dataset_meta)
            # deployment makes camera frames into frames of this size before the processor's resize
            config.stored_image_size = [int(n) for n in dataset_meta.features[schema.IMAGE_KEY]["shape"][:2]]
        self.check_config(config)
        self.config = config
        self.model = self.make_model(config)
        initial_checkpoint = getattr(config, policy_spec(self.name).initial_checkpoint_field)
        if initial_checkpoint:
            self.load_initial_checkpoint(initial_checkpoint)
        self.training_metrics: dict[str, float] = {}
        self.reset()

    # ----- what a policy type writes (make_model, load_initial_checkpoint and loss_terms it must) -----
    def make_model(self, config) -> nn.Module:
        raise NotImplementedError

    def load_initial_checkpoint(self, source: str) -> None:
        """Initialize from ``source``, the value of the type's initial-checkpoint field
        (``policies/registry.py``; strictly, see ``checkpoints/vint_import.py``)."""
        raise NotImplementedError

    def check_dataset(self, dataset_meta) -> None:
        """Refuse a training dataset this policy cannot learn from (beyond the shared checks)."""

    def check_config(self, config) -> None:
        """Refuse a configuration this policy cannot train sensibly."""

    def training_outputs(self, inputs: TrainingInputs, batch: dict[str, Tensor]) -> Any:
        """The network on a training batch's (context, goal) pairs, what ``loss_terms`` reads: here z of
        every pair (without a graph through the frozen parts) and the heads on it. A network that reads
        masks, or a loss that needs other outputs (NoMaD's noise prediction), writes its own."""
        with self.frozen.no_grad():
            z = pair_latent(self.model, inputs)
        return self.model.heads(z)

    def loss_terms(self, out: Any, inputs: TrainingInputs) -> dict[str, Tensor]:
        """The loss (key ``loss``) and its parts, as 0-d tensors, from ``training_outputs``."""
        raise NotImplementedError

    def extra_metrics(self) -> dict[str, float]:
        """Logged beside the loss terms (``safernav``: the frozen token cache's hit rate)."""
        return {}

    def blend_weight(self, masks: Tensor | None, gamma_prev: Tensor | None) -> Tensor | None:
        """The weight of ``seg_action`` for (B, T, 1, H, W) context masks, given the previous one
        (None after a reset); pure, the caller keeps the state. None: no blending."""
        return None

    def inference_model(self) -> nn.Module:
        """The network deployment runs (``deploy.Navigator``): the trained one, unless a policy keeps
        another copy for inference (``nomad``: its EMA)."""
        return self.model

    # ----- LeRobot plumbing -----
    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config=None, **kwargs):
        """LeRobot's, with the config read by ``load_policy_config`` (which drops the fields an older
        version of the type saved and never used)."""
        if config is None:
            hub = {k: kwargs[k] for k in HUB_DOWNLOAD_ARGS if k in kwargs}
            config = load_policy_config(pretrained_name_or_path, **hub)
        return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)

    def get_optim_params(self):
        return [p for p in self.parameters() if p.requires_grad]

    def train(self, mode: bool = True):
        super().train(mode)
        self.frozen.eval()
        return self

    def new_inference_state(self, calls_per_frame: int | None = None) -> InferenceState:
        """An empty :class:`InferenceState`; ``calls_per_frame`` inference calls per context frame (None:
        from ``config.inference_rate_hz``)."""
        if calls_per_frame is None:
            calls_per_frame = calls_per_context_frame(self.config.inference_rate_hz, self.config.fps)
        return InferenceState(ContextHistory(self.config.context_size, calls_per_frame))

    def reset(self) -> None:
        self.inference = self.new_inference_state()
        self.last_distance: Tensor | None = None
        self.last_samples: Tensor | None = None

    @property
    def history(self) -> ContextHistory:
        """``select_action``'s context history."""
        return self.inference.history

    @property
    def last_gamma(self) -> Tensor | None:
        """``select_action``'s last blend weight."""
        return self.inference.gamma_prev

    # ----- training -----
    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """One training step's loss: the batch's windows as (context, goal) pairs, the network on them
        (``training_outputs``), the type's loss (``loss_terms``), and the terms logged."""
        with batch_seeded_randomness(batch):
            inputs = training_inputs(batch, self.config)
            out = self.training_outputs(inputs, batch)
        terms = self.loss_terms(out, inputs)
        info = {k: v.item() for k, v in terms.items()}
        info.update(self.extra_metrics())
        if self.training:
            self.training_metrics = update_training_metrics(self.training_metrics, info)
        return terms["loss"], info

    # ----- inference -----
    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """(B, H, 4) metric waypoints (blended, when the policy blends) for the current history and
        ``observation.goal_image``; sampled trajectories, for a policy that samples, in ``last_samples``."""
        uses_masks = self.config.uses_masks
        self.history.push((batch[schema.IMAGE_KEY], *([batch[schema.MASK_KEY]] if uses_masks else [])))
        stacked = self.history.stacked()
        masks = stacked[1] if uses_masks else None
        out = self.inference_model()(stacked[0], batch[schema.GOAL_IMAGE_KEY], masks)
        self.last_distance = out.distance[:, 0]
        spacing = self.config.metric_waypoint_spacing
        self.last_samples = None if out.samples is None else metric_waypoints(out.samples, spacing)
        return metric_waypoints(self.blend(out, masks), spacing)

    def blend(
        self, out: NavigationOutput, masks: Tensor | None, state: InferenceState | None = None
    ) -> Tensor:
        """The main action, blended with ``seg_action`` by ``blend_weight`` with the hysteresis of
        ``state`` (default: ``select_action``'s) (§4.6); updates that state. (B, T, 1, H, W) ``masks``
        with B = 1 give one weight for every row of ``out`` (a robot's candidate goals)."""
        if out.seg_action is None:
            return out.action
        state = self.inference if state is None else state
        state.gamma_prev = self.blend_weight(masks, state.gamma_prev)
        return blend_actions(out.action, out.seg_action, state.gamma_prev)

    @property
    def action_waypoints(self) -> int:
        """Waypoints of the ``action`` output feature (the dataset's layout, which ``lerobot-eval`` and
        the simulator env read): ``len_traj_pred`` or fewer (NoMaD predicts 8, the dataset holds 5)."""
        return self.config.output_features[schema.ACTION_KEY].shape[0] // schema.WAYPOINT_DIM

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """(B, action_waypoints * 4): the first ``action_waypoints`` waypoints of
        ``predict_action_chunk``, flattened as the dataset's ``action``."""
        return self.predict_action_chunk(batch)[:, : self.action_waypoints].flatten(1)
