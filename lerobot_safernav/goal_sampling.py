"""ViNT's goal sampling inside LeRobot's standard training loop.

LeRobot gives every ``observation.*`` key the same delta indices and drops batch keys that are not
``observation.*`` / ``action`` / ``*_is_pad`` / index keys, so a goal image cannot be a separate
dataset column with its own offsets. Instead each sample loads one window of frames,
``-P .. +max_goal_distance`` (26 frames by default): the first P+1 are the context, the rest are the
goal candidates. The policy's ``forward`` then draws the goal from that window exactly as
``ViNT_Dataset._sample_goal`` does:

* offset ~ uniform over {0, 1, ..., n}, n = min(20, frames left in the episode);
* offset 0 means a *negative*: the goal is a frame of another sample of the batch (a random frame of
  the dataset, from another episode whenever the batch has one), labelled with the maximum distance;
* the distance label is the offset, the action loss applies only to positive goals with
  ``min_action_distance < offset < max_action_distance`` (1..9).

ViNT only indexes frames with a full context and a full 5-step horizon; here every frame is a sample,
so the others are masked out of all losses (``valid``), which gives the same sample set.

Cost: 26 RGB frames and 26 masks are decoded per sample where ViNT decodes 7 images; only 7 RGB
frames and 6 masks are encoded by the network.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class GoalSample:
    """A goal drawn for each sample of a batch (all (B,))."""

    source_sample: Tensor  # batch index whose window holds the goal frame
    source_frame: Tensor  # index of the goal frame inside that window
    distance: Tensor  # temporal distance label (float)
    is_negative: Tensor  # bool
    valid: Tensor  # bool: full context and full action horizon
    action_mask: Tensor  # bool: the action loss applies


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
) -> GoalSample:
    """Draw ViNT goals from LeRobot windows.

    ``window_is_pad``: (B, P+1+max_goal_distance) bool, LeRobot's ``<key>_is_pad`` of the window.
    ``episode_index``: (B,) episode of each sample (None: negatives may come from any other sample).
    ``padded_context_is_valid``: also keep samples whose context reaches before the episode start
    (LeRobot repeats the first frame there); ViNT's dataset does not index them (False).
    """
    batch_size = window_is_pad.shape[0]
    device = window_is_pad.device
    current = context_size
    future_is_pad = window_is_pad[:, current + 1 :]
    frames_ahead = (~future_is_pad).long().cumprod(dim=1).sum(dim=1)  # frames left before the first pad
    context_is_pad = (
        window_is_pad[:, current : current + 1]
        if padded_context_is_valid
        else window_is_pad[:, : current + 1]
    )
    valid = ~context_is_pad.any(dim=1) & (frames_ahead >= horizon)

    uniform = torch.rand(batch_size, generator=generator, device=device)
    offset = torch.minimum((uniform * (frames_ahead + 1).float()).long(), frames_ahead)
    is_negative = offset == 0
    other = negative_partners(episode_index, batch_size, device, generator)
    if batch_size == 1:
        # A batch of one has no other sample to take a negative from: fall back to a positive.
        is_negative = torch.zeros_like(is_negative)
        offset = offset.clamp(min=1)
    source_sample = torch.where(is_negative, other, torch.arange(batch_size, device=device))
    source_frame = torch.where(is_negative, torch.full_like(offset, current), current + offset)
    distance = torch.where(is_negative, torch.full_like(offset, max_goal_distance), offset).float()
    action_mask = valid & ~is_negative & (offset > min_action_distance) & (offset < max_action_distance)
    return GoalSample(source_sample, source_frame, distance, is_negative, valid, action_mask)


def negative_partners(
    episode_index: Tensor | None, batch_size: int, device, generator: torch.Generator | None = None
) -> Tensor:
    """For each sample, a random other sample of the batch, from another episode when one exists."""
    scores = torch.rand(batch_size, batch_size, generator=generator, device=device)
    scores.fill_diagonal_(-2.0)
    if episode_index is not None:
        same_episode = episode_index.reshape(-1, 1) == episode_index.reshape(1, -1)
        scores = torch.where(same_episode, scores - 1.0, scores)  # other episodes first
    return scores.argmax(dim=1)


def gather_goal_frames(window: Tensor, goals: GoalSample) -> Tensor:
    """The goal frame of each sample from (B, T, C, H, W) windows: (B, C, H, W)."""
    return window[goals.source_sample, goals.source_frame]
