"""Pieces the navigation policies share: training inputs from LeRobot windows, the inference context
history (which the deployment ``Navigator`` keeps too), masked losses and the dataset check."""

from __future__ import annotations

import logging
import os
import zlib
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass

import torch
from torch import Tensor

from lerobot_safernav import schema
from lerobot_safernav.networks.vint_backbone import normalized_labels
from lerobot_safernav.policies.goal_sampling import (
    GoalSample,
    action_offsets,
    gather_goal_frames,
    sample_goals,
)


@dataclass
class TrainingInputs:
    """A training batch as (context, goal) pairs over the windows' frames (``goal_sampling``).

    The frames every context of a window reads are kept once per window (``frames``), so a network
    can encode each of them once; ``context`` and ``context_masks`` give the per-pair view."""

    frames: Tensor  # (B, F, 3, H, W) normalized RGB of the windows' context frames, oldest first
    window_masks: Tensor | None  # (B, F, 1, H, W) binary traversability, when the batch has masks
    goal: Tensor  # (N, 3, H, W) the goal image of each pair
    labels: Tensor  # (N, H, 4) waypoints in network units
    goals: GoalSample  # per pair: labels, masks, and which window and context it comes from
    context_size: int
    context_stride: int = 1
    contexts_per_window: int = 1

    def context_slots(self) -> Tensor:
        """(N, P+1) indices into ``frames`` of each pair's context, oldest first."""
        start = self.goals.context * self.context_stride
        return start[:, None] + torch.arange(self.context_size + 1, device=start.device)

    def per_context_slots(self) -> Tensor:
        """(C, P+1) indices into ``frames`` of the C contexts of a window."""
        starts = torch.arange(self.contexts_per_window, device=self.frames.device) * self.context_stride
        return starts[:, None] + torch.arange(self.context_size + 1, device=self.frames.device)

    @property
    def context(self) -> Tensor:
        """(N, P+1, 3, H, W) each pair's context frames."""
        return self.frames[self.goals.window[:, None], self.context_slots()]

    @property
    def current(self) -> Tensor:
        """(N, 3, H, W) each pair's current frame (the last of its context)."""
        return self.frames[self.goals.window, self.goals.context * self.context_stride + self.context_size]

    @property
    def masks(self) -> Tensor | None:
        """(N, P+1, 1, H, W) each pair's context masks (None without masks)."""
        if self.window_masks is None:
            return None
        return self.window_masks[self.goals.window[:, None], self.context_slots()]


def training_inputs(batch: dict[str, Tensor], config) -> TrainingInputs:
    """Split LeRobot's frame windows into contexts and ViNT-sampled goals (see ``goal_sampling``)."""
    images = batch[schema.IMAGE_KEY]
    contexts, stride = config.contexts_per_window, config.context_stride
    goals = sample_goals(
        batch[f"{schema.IMAGE_KEY}_is_pad"],
        batch.get("episode_index"),
        context_size=config.context_size,
        horizon=config.len_traj_pred,
        max_goal_distance=config.max_goal_distance,
        min_action_distance=config.min_action_distance,
        max_action_distance=config.max_action_distance,
        padded_context_is_valid=config.train_on_episode_starts,
        contexts_per_window=contexts,
        goals_per_context=config.goals_per_context,
        context_stride=stride,
        max_goal_behind=config.max_goal_behind,
        distance_without_horizon=config.distance_at_episode_ends,
    )
    frames = config.context_size + (contexts - 1) * stride + 1
    masks = batch.get(schema.MASK_KEY)
    labels = context_labels(batch, config.len_traj_pred, contexts, stride)  # (B*C, H, 4)
    return TrainingInputs(
        frames=images[:, :frames],
        window_masks=None if masks is None else masks[:, :frames],
        goal=gather_goal_frames(images, goals),
        labels=normalized_labels(
            labels[goals.window * contexts + goals.context], config.metric_waypoint_spacing
        ),
        goals=goals,
        context_size=config.context_size,
        context_stride=stride,
        contexts_per_window=contexts,
    )


def context_labels(batch: dict[str, Tensor], horizon: int, contexts: int = 1, stride: int = 1) -> Tensor:
    """(B * C, H, 4) metric waypoint labels of each window's C contexts, window-major, from the
    batch's ``action`` at :func:`action_offsets` ((B, 20) when a window needs one frame's)."""
    action = batch[schema.ACTION_KEY]
    offsets = action_offsets(horizon, contexts, stride)
    action = action.reshape(action.shape[0], len(offsets), -1)
    blocks = -(-horizon // schema.HORIZON)
    position = {offset: i for i, offset in enumerate(offsets)}
    rows = torch.tensor(
        [[position[k * stride + schema.HORIZON * j] for j in range(blocks)] for k in range(contexts)],
        device=action.device,
    )
    per_context = action[:, rows].flatten(0, 1)  # (B*C, blocks, 20)
    return action_chunk({schema.ACTION_KEY: per_context}, horizon)


logger = logging.getLogger(__name__)


def cpu_threads_for(
    requested: int | None,
    *,
    usable: int | None = None,
    load: float | None = None,
    environment: dict | None = None,
) -> int | None:
    """Torch intra-op threads for a CPU policy: ``requested`` if given; else, unless OMP_NUM_THREADS
    is set, the CPUs this process may use minus those other processes keep busy (the 1-minute load
    average, rounded), at least 1. None: leave torch's setting alone.

    Why: torch starts one thread per core, and on a small machine where another process is busy
    (a data worker, a second job) two threads on two cores run slower per step than one."""
    if requested is not None:
        return max(1, int(requested))
    if "OMP_NUM_THREADS" in (os.environ if environment is None else environment):
        return None
    usable = len(os.sched_getaffinity(0)) if usable is None else usable
    load = os.getloadavg()[0] if load is None else load
    return max(1, usable - int(round(load)))


def apply_cpu_threads(config) -> None:
    """Set torch's CPU threads for a policy on the CPU (see :func:`cpu_threads_for`)."""
    if str(config.device or "cpu") != "cpu":
        return
    threads = cpu_threads_for(config.cpu_threads)
    if threads is not None and threads != torch.get_num_threads():
        logger.info(
            "torch CPU threads: %d (load average %.1f; --policy.cpu_threads or OMP_NUM_THREADS overrides)",
            threads,
            os.getloadavg()[0],
        )
        torch.set_num_threads(threads)


@contextmanager
def batch_seeded_randomness(batch: dict[str, Tensor]):
    """Run a training forward's randomness (ViNT's goal draws, dropout, drop-connect) from a generator
    seeded by the batch's frame indices, leaving the global RNG as it was.

    Why: ``lerobot-train --resume`` restores the global RNG and the sampler's position, but the new
    DataLoader iterator then draws its base seed from that RNG, so every later random number of a
    resumed run differs from the uninterrupted run's. Seeding from the batch (whose order LeRobot
    resumes sample-exactly) makes a resumed run continue exactly. Batches without ``index`` (hand-built
    ones) use the global RNG."""
    index = batch.get("index")
    if not isinstance(index, Tensor):
        yield
        return
    seed = zlib.crc32(index.detach().cpu().to(torch.int64).numpy().tobytes())
    devices = [index.device] if index.device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices, device_type="cuda"):
        torch.manual_seed(seed)
        yield


def action_chunk(batch: dict[str, Tensor], horizon: int) -> Tensor:
    """The batch's ``action`` as (B, H, 4) metric waypoints: (B, 20) or (B, 1, 20) holds the schema's 5
    waypoints; (B, K, 20), the actions of frames t, t+5, ..., are chained to more
    (:func:`chained_waypoints`)."""
    action = batch[schema.ACTION_KEY]
    if action.dim() == 3 and action.shape[1] > 1:
        return chained_waypoints(action, horizon)
    return action.reshape(action.shape[0], horizon, schema.WAYPOINT_DIM)


def chained_waypoints(actions: Tensor, horizon: int) -> Tensor:
    """(B, K, 5*4) waypoint labels of frames t, t+5, t+10, ... (each in its own frame's robot frame)
    -> the first ``horizon`` waypoints after t in t's robot frame, (B, horizon, 4).

    Exact: the pose of t+5k in t's frame is the last waypoint chained so far, and each block is rotated
    and shifted by it (SE(2) composition), which is what ViNT's ``_compute_actions`` computes for a
    longer horizon from the poses. Frames past an episode's end hold the last pose (the schema pads so)."""
    batch, blocks = actions.shape[:2]
    steps = actions.reshape(batch, blocks, schema.HORIZON, schema.WAYPOINT_DIM)
    chained = [steps[:, 0]]
    for k in range(1, blocks):
        origin = chained[-1][:, -1]  # pose of frame t+5k in t's frame: x, y, cos, sin
        x0, y0, c0, s0 = (origin[:, i : i + 1] for i in range(4))
        block = steps[:, k]
        x, y, c, s = block[..., 0], block[..., 1], block[..., 2], block[..., 3]
        chained.append(
            torch.stack(
                [x0 + c0 * x - s0 * y, y0 + s0 * x + c0 * y, c0 * c - s0 * s, s0 * c + c0 * s], dim=-1
            )
        )
    waypoints = torch.cat(chained, dim=1)
    if waypoints.shape[1] < horizon:
        raise ValueError(f"{blocks} action blocks give {waypoints.shape[1]} waypoints, fewer than {horizon}")
    return waypoints[:, :horizon]


def masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    """Mean of ``values`` over the samples where ``mask`` is 1 (0 when there are none)."""
    return (values * mask).sum() / mask.sum().clamp(min=1.0)


def vint_masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    """ViNT's masked action loss: (loss * mask).mean() / (mask.mean() + 1e-2)."""
    return (values * mask).mean() / (mask.mean() + 1e-2)


def calls_per_context_frame(call_rate_hz: float | None, context_fps: float) -> int:
    """r = call rate / context rate: how many inference calls separate two context frames. None: one
    call per context frame. The rate must be a whole multiple (>= 1) of the context rate, or the
    context frames could not be 1/fps apart."""
    if call_rate_hz is None:
        return 1
    ratio = float(call_rate_hz) / float(context_fps)
    if ratio < 1 - 1e-6 or abs(ratio - round(ratio)) > 1e-6:
        raise ValueError(
            f"an inference rate of {call_rate_hz} Hz must be a whole multiple (>= 1) of the context rate "
            f"{context_fps} Hz"
        )
    return int(round(ratio))


class ContextHistory:
    """The last P+1 context entries, 1/fps apart and ending at the live one, whatever the call rate.

    Every call's entry is kept for P * ``every`` calls and the context picks every ``every``-th, so
    the spacing equals the training data's. The first entry fills the history, as LeRobot's
    observation queues do. An entry is whatever the caller keeps per frame: ``select_action`` a tuple
    of preprocessed tensors, the deployment ``Navigator`` an encoded frame.
    """

    def __init__(self, context_size: int, every: int = 1):
        self.every = int(every)
        self.entries: deque = deque(maxlen=int(context_size) * self.every + 1)

    def push(self, entry) -> None:
        if not self.entries:
            self.entries.extend([entry] * self.entries.maxlen)
        else:
            self.entries.append(entry)

    def __len__(self) -> int:
        return len(self.entries)

    def __iter__(self):
        return iter(self.entries)

    @property
    def latest(self):
        """The live entry (the last pushed)."""
        return self.entries[-1]

    def context(self) -> list:
        """The P+1 context entries, oldest first: the live one and those every, 2 every, ... calls before it."""
        return list(self.entries)[:: self.every]

    def stacked(self) -> tuple[Tensor, ...]:
        """For tuple entries: each stream of the context as (B, P+1, ...), oldest first."""
        return tuple(torch.stack(stream, dim=1) for stream in zip(*self.context()))


def apply_dataset_settings(dataset_meta, config) -> None:
    """Refuse a dataset that is not a SAFER-Nav dataset; take its frame rate and metres per step into
    ``config`` where the user left them out (``unset_dataset_settings``), and refuse a given value
    that differs from the dataset's, naming both and the flag."""
    source = f"dataset '{dataset_meta.repo_id}'"
    schema.validate_dataset_features(dataset_meta.features, source)
    recorded = {
        "metric_waypoint_spacing": schema.metric_waypoint_spacing_of(dataset_meta.features, source),
        "fps": float(dataset_meta.fps),
    }
    why = {"fps": " (goal offsets and context spacing are counted in frames)"}
    unset = getattr(config, "unset_dataset_settings", set())
    for name, value in recorded.items():
        if name in unset:
            setattr(config, name, value)
            unset.discard(name)  # now the dataset's: another dataset must match it
            logger.info("%s=%s from %s", name, value, source)
        elif abs(float(getattr(config, name)) - value) > 1e-6:
            raise ValueError(
                f"{source} records {name}={value} but --policy.{name}={getattr(config, name)} was given; "
                f"leave --policy.{name} out to take the dataset's{why.get(name, '')}"
            )


PAPER = (
    "G. Ko, G. Lee, C. Nam. *SAFER-Nav: Enhancing Safety for Visual Robot Navigation via "
    "Segmentation-Aware Fine-Tuning* (CoRL 2026 submission)"
)
VINT_PAPER = "D. Shah et al. *ViNT: A Foundation Model for Visual Navigation*, CoRL 2023"


def update_training_metrics(
    metrics: dict[str, float], step_info: dict[str, float], decay: float = 0.98
) -> dict[str, float]:
    """Exponential moving average of the logged loss terms, reported in the model card."""
    return {k: decay * metrics[k] + (1 - decay) * v if k in metrics else v for k, v in step_info.items()}


def model_card_section(policy, dataset_meta=None) -> str:
    """Markdown appended to LeRobot's model card: the method, the training data, the metrics."""
    cfg = policy.config
    lines = ["", "## Method", ""]
    lines.append(
        f"`{policy.name}` of lerobot-safernav ({PAPER}; ViNT: {VINT_PAPER}): {policy.method_summary}."
    )
    lines.append(f"Initialized from: {cfg.initialized_from or 'random initialization'}.")
    lines += ["", "## Training data", ""]
    if dataset_meta is not None:
        spacing = (
            dataset_meta.features.get(schema.POSE_KEY, {}).get("info", {}).get("metric_waypoint_spacing")
        )
        lines.append(
            f"`{dataset_meta.repo_id}`: {dataset_meta.total_episodes} episodes, {dataset_meta.total_frames} "
            f"frames at {dataset_meta.fps} Hz, {spacing} m per step (robot type `{dataset_meta.robot_type}`)."
        )
    lines.append(
        f"Inputs: {cfg.context_size + 1} frames of {cfg.image_width}x{cfg.image_height} (W x H), a goal image"
        + (" and traversability masks." if cfg.uses_masks else ".")
    )
    lines += ["", "## How it is driven", ""]
    lines.append(
        f"Controller waypoint {cfg.waypoint_index} (0-based), topomap localization radius {cfg.localization_radius}, "
        f"close threshold {cfg.close_threshold:g} steps; decisions at {cfg.inference_rate_hz or cfg.fps:g} Hz on a "
        f"context of frames 1/{cfg.fps:g} s apart. Saved in config.json; lerobot-eval's `safernav_corridor` env, "
        "`safernav-sim benchmark`, the Navigator, `safernav-replay` and the ROS 2 node read them (a flag given there wins)."
    )
    lines += ["", "## Metrics", ""]
    metrics = getattr(policy, "training_metrics", {})
    if metrics:
        lines.append("Training losses at the end of training (moving average over the last ~50 steps):")
        lines += ["", "| term | value |", "|---|---|"] + [
            f"| {k} | {v:.4f} |" for k, v in sorted(metrics.items())
        ]
    else:
        lines.append("No training metrics were recorded in this process.")
    lines.append("")
    lines.append(
        "Closed-loop metrics (goal %, collisions per run, path length, time) come from "
        "`safernav-sim benchmark` of the lerobot-safernav package."
    )
    return "\n".join(lines) + "\n"


class ModelCardMixin:
    """Appends the method, training data and metrics to LeRobot's model card (``push_to_hub``)."""

    def generate_model_card(self, dataset_repo_id, model_type, license, tags, cfg=None, dataset_meta=None):
        card = super().generate_model_card(
            dataset_repo_id, model_type, license, tags, cfg=cfg, dataset_meta=dataset_meta
        )
        card.text += model_card_section(self, dataset_meta)
        return card
