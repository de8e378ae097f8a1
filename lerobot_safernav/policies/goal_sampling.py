"""ViNT's goal sampling inside LeRobot's standard training loop, with several (context, goal) pairs
per loaded window.

LeRobot gives every ``observation.*`` key the same delta indices and drops batch keys that are not
``observation.*`` / ``action`` / ``*_is_pad`` / index keys, so a goal image cannot be a separate
dataset column with its own offsets. Instead each sample loads one window of frames,
``-P .. (C - 1) * s + max_goal_distance``: C contexts whose current frames sit ``s`` frames apart
(``contexts_per_window``, ``context_stride``), each followed by its full goal range. Each context
draws ``goals_per_context`` goals exactly as ``ViNT_Dataset._sample_goal`` does:

* offset ~ uniform over {0, 1, ..., n}, n = min(20, frames left in the episode after that context);
* offset 0 means a *negative*: the goal is a frame of another window of the batch (from another
  episode whenever the batch has one), labelled with the maximum distance;
* the distance label is the offset, the action loss applies only to positive goals with
  ``min_action_distance < offset < max_action_distance`` (1..9).

One addition, off by default (``max_goal_behind`` = 0 is ViNT's rule): with ``max_goal_behind`` = b
the offset is uniform over {-b, ..., n}, and a goal b' frames *behind* the current one (a frame of
the context itself, so no extra frame is loaded) is labelled b' with no action loss. ViNT's
localization takes the argmin of the predicted distances over nodes on both sides of the robot
(``radius``), but its data only ever labels goals ahead, so the nodes just behind the robot are read
by extrapolation. Labelled by how far behind they are, the distances become what the privileged
rule uses, ``|arc(node) - arc(robot)|``. The default stays ViNT's because in the simulator's G2
(``results/sim_study/gates/retrains``) the study's backbone reads the nodes behind far, a forward bias
ViNT's localization relies on, and trained with goals behind its argmin falls behind the robot more
often, so G2 does not improve.

Why several pairs per window: the network's cost is its EfficientNet passes. One pair alone costs
P + 2 of them (P + 1 observation frames, one goal fusion); C contexts of one window share their
observation frames (P + (C - 1) * s + 1 passes for all of them), so a pair costs
1 + (P + (C - 1) * s + 1) / (C * G) passes. With C = G = 1 this is ViNT's single pair per window.

ViNT only indexes frames with a full context and a full 5-step horizon; here every context of every
window is drawn, so the others are masked out of all losses (``valid``), which gives ViNT's set.

So in ViNT's set an episode's last frames are goals only from afar: the last frame is never labelled
closer than the horizon (5 steps), the one before it 4, and so on, which is where a route's goal image
is taken. ``distance_without_horizon`` keeps those contexts for the distance loss alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from lerobot_safernav import schema


@dataclass
class GoalSample:
    """The (context, goal) pairs drawn from a batch of windows, all (N,) with N = B * C * G, ordered
    window-major, then context, then goal (with C = G = 1, pair i is window i)."""

    source_sample: Tensor  # batch index whose window holds the goal frame
    source_frame: Tensor  # index of the goal frame inside that window
    distance: Tensor  # temporal distance label (float)
    is_negative: Tensor  # bool
    valid: Tensor  # bool: full context and full action horizon
    action_mask: Tensor  # bool: the action loss applies
    window: Tensor | None = None  # the window (batch row) the pair's context comes from
    context: Tensor | None = None  # which of the window's C contexts (0 = the oldest)
    current_frame: Tensor | None = None  # window index of the context's current frame

    def __post_init__(self) -> None:
        pairs = self.source_sample.shape[0]
        if self.window is None:  # one pair per window
            self.window = torch.arange(pairs, device=self.source_sample.device)
        if self.context is None:
            self.context = torch.zeros_like(self.window)


def action_offsets(horizon: int, contexts: int = 1, stride: int = 1) -> list[int]:
    """The ``action`` frames a training window needs: for each context's current frame k * stride, the
    frames k * stride + 5 j whose 5-waypoint actions chain to ``horizon`` waypoints."""
    blocks = -(-horizon // schema.HORIZON)
    return sorted({k * stride + schema.HORIZON * j for k in range(contexts) for j in range(blocks)})


def window_length(context_size: int, max_goal_distance: int, contexts: int = 1, stride: int = 1) -> int:
    """Frames of a window holding ``contexts`` contexts ``stride`` apart and each one's goal range."""
    return context_size + (contexts - 1) * stride + max_goal_distance + 1


def sample_goals(
    window_is_pad: Tensor,
    episode_index: Tensor | None,
    *,
    context_size: int,
    horizon: int,
    max_goal_distance: int,
    min_action_distance: int,
    max_action_distance: int,
    generator: torch.Generator | None = None,
    padded_context_is_valid: bool = False,
    contexts_per_window: int = 1,
    goals_per_context: int = 1,
    context_stride: int = 1,
    max_goal_behind: int = 0,
    distance_without_horizon: bool = False,
) -> GoalSample:
    """Draw ViNT goals from LeRobot windows: ``goals_per_context`` for each of ``contexts_per_window``
    contexts per window.

    ``window_is_pad``: (B, window_length(...)) bool, LeRobot's ``<key>_is_pad`` of the window.
    ``episode_index``: (B,) episode of each window (None: negatives may come from any other window).
    ``padded_context_is_valid``: also keep contexts that reach before the episode start (LeRobot
    repeats the first frame there); ViNT's dataset does not index them (False).
    ``max_goal_behind``: also draw goals up to this many frames behind the current one (at most
    ``context_size``; 0, ViNT's rule, draws none).
    ``distance_without_horizon``: contexts with fewer than ``horizon`` frames left in the episode stay
    valid for the distance loss (their action loss stays off); ViNT's dataset drops them (False).
    """
    batch_size = window_is_pad.shape[0]
    contexts, goals_each = contexts_per_window, goals_per_context
    expected = window_length(context_size, max_goal_distance, contexts, context_stride)
    if window_is_pad.shape[1] != expected:
        raise ValueError(
            f"windows of {window_is_pad.shape[1]} frames, but {contexts} contexts {context_stride} apart with "
            f"context_size={context_size} and max_goal_distance={max_goal_distance} need {expected}"
        )
    if not 0 <= max_goal_behind <= context_size:
        raise ValueError(
            f"max_goal_behind must be within 0..context_size ({context_size}): the goals behind are context "
            f"frames; got {max_goal_behind}"
        )
    device = window_is_pad.device
    currents = context_size + context_stride * torch.arange(contexts, device=device)  # (C,)
    ahead = currents[:, None] + 1 + torch.arange(max_goal_distance, device=device)  # (C, max_goal)
    future_is_pad = window_is_pad[:, ahead]  # (B, C, max_goal)
    frames_ahead = (~future_is_pad).long().cumprod(dim=2).sum(dim=2)  # frames left before the first pad
    first = 0 if padded_context_is_valid else context_size
    behind = currents[:, None] - first + torch.arange(first + 1, device=device)  # (C, P+1) or (C, 1)
    context_is_pad = window_is_pad[:, behind].any(dim=2)
    has_horizon = ~context_is_pad & (frames_ahead >= horizon)  # (B, C)
    valid = ~context_is_pad if distance_without_horizon else has_horizon

    pairs = batch_size * contexts * goals_each
    uniform = torch.rand(batch_size, contexts, goals_each, generator=generator, device=device)
    per_pair = (batch_size, contexts, goals_each)
    frames_ahead = frames_ahead[..., None].expand(per_pair)
    # goals behind: real frames only (not LeRobot's repeats of an episode's first frame); none when b = 0
    back = currents[:, None] - 1 - torch.arange(max_goal_behind, device=device)  # (C, b)
    frames_behind = (~window_is_pad[:, back]).long().cumprod(dim=2).sum(dim=2)[..., None].expand(per_pair)
    span = (frames_ahead + frames_behind + 1).float()
    offset = torch.minimum((uniform * span).long(), frames_ahead + frames_behind) - frames_behind
    offset = offset.reshape(pairs)
    window = torch.arange(batch_size, device=device)[:, None, None].expand(per_pair).reshape(pairs)
    context = torch.arange(contexts, device=device)[None, :, None].expand(per_pair).reshape(pairs)
    current = currents[context]
    valid = valid[..., None].expand(per_pair).reshape(pairs)
    has_horizon = has_horizon[..., None].expand(per_pair).reshape(pairs)
    is_negative = offset == 0
    other = negative_partners(episode_index, batch_size, device, generator, rows=window)
    if batch_size == 1:
        # A batch of one has no other window to take a negative from: fall back to a positive.
        is_negative = torch.zeros_like(is_negative)
        offset = torch.where(offset == 0, torch.ones_like(offset), offset)
    source_sample = torch.where(is_negative, other, window)
    source_frame = torch.where(is_negative, current, current + offset)
    distance = torch.where(is_negative, torch.full_like(offset, max_goal_distance), offset.abs()).float()
    nearest_action = max(min_action_distance, 0)  # goals behind never get the action loss
    action_mask = has_horizon & ~is_negative & (offset > nearest_action) & (offset < max_action_distance)
    return GoalSample(
        source_sample, source_frame, distance, is_negative, valid, action_mask, window, context, current
    )


def negative_partners(
    episode_index: Tensor | None,
    batch_size: int,
    device,
    generator: torch.Generator | None = None,
    rows: Tensor | None = None,
) -> Tensor:
    """For each row, a random window of the batch other than the row's own (``rows``: the window of
    each row; default one row per window), from another episode when one exists."""
    rows = torch.arange(batch_size, device=device) if rows is None else rows
    scores = torch.rand(rows.shape[0], batch_size, generator=generator, device=device)
    scores[torch.arange(rows.shape[0], device=device), rows] = -2.0
    if episode_index is not None:
        same_episode = episode_index.reshape(-1)[rows].reshape(-1, 1) == episode_index.reshape(1, -1)
        scores = torch.where(same_episode, scores - 1.0, scores)  # other episodes first
    return scores.argmax(dim=1)


def gather_goal_frames(window: Tensor, goals: GoalSample) -> Tensor:
    """The goal frame of each pair from (B, T, C, H, W) windows: (N, C, H, W)."""
    return window[goals.source_sample, goals.source_frame]
