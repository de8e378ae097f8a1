"""Obstacle analysis of traversability masks and SAFER-Nav's online safe target (paper §4.4).

Small batched functions on tensors, no loops over samples and no state. Conventions:

* ``obstacle`` / ``traversable`` masks are float or bool tensors (..., H, W); obstacle = 1 - traversable.
* Row 0 is the top of the image (far field), row H-1 the bottom (near field).
* Image column 0 is the robot's left: the camera looks forward, so the image's left half shows the
  robot's left side (+y in the robot frame).
* Waypoints are (B, H, 4) of (x, y, cos, sin) in the network's normalized units (metres divided by
  the data's metric waypoint spacing), x forward, y left.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor


def floor_region(mask: Tensor, region_start: float) -> Tensor:
    """The rows of ``mask`` (..., H, W) from ``region_start`` * H to the bottom."""
    first_row = int(round(region_start * mask.shape[-2]))
    return mask[..., first_row:, :]


def perspective_row_weights(
    num_rows: int, strength: float = 3.0, *, device=None, dtype=torch.float32
) -> Tensor:
    """w(y) = exp(strength * y / R) for rows y = 0..R-1 (§4.4): the bottom row weighs ~e^strength the top."""
    rows = torch.arange(num_rows, device=device, dtype=dtype)
    return torch.exp(strength * rows / num_rows)


def central_columns(width: int, fraction: float) -> slice:
    """The centred column range covering ``fraction`` of ``width`` (at least one column)."""
    span = max(1, int(round(width * fraction)))
    start = (width - span) // 2
    return slice(start, start + span)


def perspective_weighted_mean(values: Tensor, strength: float) -> Tensor:
    """Mean of ``values`` (..., R, W) over rows and columns, rows weighted by w(y): (...)."""
    weights = perspective_row_weights(values.shape[-2], strength, device=values.device, dtype=values.dtype)
    return (values.mean(dim=-1) * weights).sum(dim=-1) / weights.sum()


def perspective_obstacle_ratio(obstacle: Tensor, strength: float = 3.0, region_start: float = 0.0) -> Tensor:
    """rho in [0, 1]: the perspective-weighted fraction of non-traversable pixels (§4.4)."""
    return perspective_weighted_mean(floor_region(obstacle.float(), region_start), strength)


def obstacle_loss_weight(rho: Tensor, scale: float = 2.0) -> Tensor:
    """Per-sample action-loss weight 1 + 2 rho, in [1, 3] for rho in [0, 1] (§4.4)."""
    return 1.0 + scale * rho


def lateral_free_space(
    traversable: Tensor, strength: float = 3.0, region_start: float = 0.0
) -> tuple[Tensor, Tensor]:
    """Perspective-weighted free-space ratio of the left and of the right half of the image (§4.4).
    With an odd width the middle column belongs to neither half."""
    region = floor_region(traversable.float(), region_start)
    half = region.shape[-1] // 2
    left = perspective_weighted_mean(region[..., :half], strength)
    right = perspective_weighted_mean(region[..., region.shape[-1] - half :], strength)
    return left, right


def free_space_difference(traversable: Tensor, strength: float = 3.0, region_start: float = 0.0) -> Tensor:
    """d_free = right - left free space: positive when the right side is freer, so that
    -sign(d_free) points (in +y = left) towards the side with more free space (§4.4, eq. 6)."""
    left, right = lateral_free_space(traversable, strength, region_start)
    return right - left


def band_obstacle_fractions(
    obstacle: Tensor, num_bands: int = 4, center_fraction: float = 0.6, region_start: float = 0.0
) -> Tensor:
    """Obstacle fraction in each of ``num_bands`` equal horizontal bands of the floor region,
    restricted to the central ``center_fraction`` of the width (§4.4): (..., num_bands), band 0 farthest."""
    region = floor_region(obstacle.float(), region_start)[
        ..., central_columns(obstacle.shape[-1], center_fraction)
    ]
    edges = torch.linspace(0, region.shape[-2], num_bands + 1).round().long().tolist()
    return torch.stack(
        [region[..., a:b, :].mean(dim=(-2, -1)) for a, b in zip(edges[:-1], edges[1:])], dim=-1
    )


def multi_band_obstacle_detected(
    band_fractions: Tensor, thresholds: Tensor, far_bands: int = 2, min_persistent_frames: int = 2
) -> Tensor:
    """Multi-band detection over a frame history (§4.4).

    ``band_fractions`` is (B, T, num_bands) for T frames, oldest first. A near band detects when the
    current (last) frame exceeds its threshold; a far band (the first ``far_bands``) only when it
    exceeds it in at least ``min_persistent_frames`` of the T frames. Returns (B,) bool.
    """
    exceeds = band_fractions > thresholds.to(band_fractions)
    near = exceeds[:, -1, far_bands:].any(dim=-1)
    far = (exceeds[:, :, :far_bands].sum(dim=1) >= min_persistent_frames).any(dim=-1)
    return near | far


def central_obstacle_fraction(
    obstacle: Tensor, center_fraction: float = 0.3, strength: float = 3.0, region_start: float = 0.0
) -> Tensor:
    """Perspective-weighted obstacle fraction of the central ``center_fraction`` of the floor region."""
    columns = central_columns(obstacle.shape[-1], center_fraction)
    return perspective_weighted_mean(floor_region(obstacle.float(), region_start)[..., columns], strength)


def ground_truth_speed(actions: Tensor, metric_waypoint_spacing: float, fps: float) -> Tensor:
    """v_GT in m/s: mean forward progress per step of the ground-truth waypoints (normalized units)."""
    return actions[:, -1, 0] / actions.shape[1] * metric_waypoint_spacing * fps


def headings_along_path(positions: Tensor) -> Tensor:
    """(cos, sin) of the direction from each waypoint's predecessor (the origin for the first) to it."""
    previous = torch.cat([torch.zeros_like(positions[:, :1]), positions[:, :-1]], dim=1)
    step = positions - previous
    angle = torch.atan2(step[..., 1], step[..., 0])
    return torch.stack([torch.cos(angle), torch.sin(angle)], dim=-1)


@dataclass(frozen=True)
class SafeTargetParams:
    """The safe target's and obstacle analysis's constants (§4.4). No defaults on purpose: the values
    live in ``SaferNavConfig`` only (``from_config``), so the two cannot drift apart."""

    beta: float
    dead_zone: float
    speed_reference: float
    speed_clamp: tuple[float, float]
    free_reference: float
    free_clamp: tuple[float, float]
    num_bands: int
    band_thresholds: tuple[float, ...]
    far_bands: int
    far_persistence: int
    band_center_fraction: float
    override_center_fraction: float
    override_threshold: float
    override_reference: float
    lateral_clamp: float
    perspective_strength: float
    region_start: float

    @classmethod
    def from_config(cls, config) -> SafeTargetParams:
        return cls(
            beta=config.safe_beta,
            dead_zone=config.safe_dead_zone,
            speed_reference=config.safe_speed_reference,
            speed_clamp=tuple(config.safe_speed_clamp),
            free_reference=config.safe_free_reference,
            free_clamp=tuple(config.safe_free_clamp),
            num_bands=config.safe_num_bands,
            band_thresholds=tuple(config.safe_band_thresholds),
            far_bands=config.safe_far_bands,
            far_persistence=config.safe_far_persistence,
            band_center_fraction=config.safe_band_center_fraction,
            override_center_fraction=config.safe_override_center_fraction,
            override_threshold=config.safe_override_threshold,
            override_reference=config.safe_override_reference,
            lateral_clamp=config.safe_lateral_clamp,
            perspective_strength=config.perspective_strength,
            region_start=config.floor_region_start,
        )


@dataclass
class ObstacleAnalysis:
    """What the masks of one sample say about obstacles (all (B,))."""

    rho: Tensor
    detected: Tensor
    free_difference: Tensor
    central_fraction: Tensor
    central_override: Tensor


def analyze_obstacles(traversable_frames: Tensor, params: SafeTargetParams) -> ObstacleAnalysis:
    """Obstacle analysis of (B, T, H, W) traversability masks, oldest frame first (§4.4, §4.6)."""
    obstacle_frames = 1.0 - traversable_frames.float()
    current_obstacle = obstacle_frames[:, -1]
    strength, start = params.perspective_strength, params.region_start
    bands = band_obstacle_fractions(obstacle_frames, params.num_bands, params.band_center_fraction, start)
    thresholds = torch.tensor(params.band_thresholds)
    central = central_obstacle_fraction(current_obstacle, params.override_center_fraction, strength, start)
    return ObstacleAnalysis(
        rho=perspective_obstacle_ratio(current_obstacle, strength, start),
        detected=multi_band_obstacle_detected(bands, thresholds, params.far_bands, params.far_persistence),
        free_difference=free_space_difference(1.0 - current_obstacle, strength, start),
        central_fraction=central,
        central_override=central > params.override_threshold,
    )


def avoidance_offset(
    analysis: ObstacleAnalysis, gt_speed: Tensor, params: SafeTargetParams
) -> tuple[Tensor, Tensor]:
    """dy_avoid = -sign(d_free) * beta * s_speed * c_free (eq. 6) and whether avoidance is required.

    Avoidance is required when a multi-band obstacle is detected and either |d_free| is outside the
    dead zone or the central override acts; the override replaces c_free by its own confidence and
    bypasses the dead zone. Returns (offset (B,), required (B,) bool).
    """
    d_free = analysis.free_difference
    s_speed = (gt_speed / params.speed_reference).clamp(*params.speed_clamp)
    c_free = (d_free.abs() / params.free_reference).clamp(*params.free_clamp)
    c_override = (analysis.central_fraction / params.override_reference).clamp(*params.free_clamp)
    magnitude = torch.where(analysis.central_override, c_override, c_free)
    # sign(0) would cancel the override for a dead-centre obstacle: ties go to the left (+y).
    direction = torch.where(d_free > 0, -1.0, 1.0).to(d_free)
    required = analysis.detected & ((d_free.abs() >= params.dead_zone) | analysis.central_override)
    offset = torch.where(required, direction * params.beta * s_speed * magnitude, torch.zeros_like(d_free))
    return offset, required


def safe_target_actions(
    gt_actions: Tensor, offset: Tensor, required: Tensor, lateral_clamp: float = 0.8
) -> Tensor:
    """a_safe (§4.4): the ground truth with dy_avoid added to every waypoint's lateral *step*,
    positions by cumulative sum, headings recomputed along the shifted path; the ground truth for
    samples that do not require avoidance.

    Why per step: the paper's waypoints are (dx, dy, sin, cos) per step with positions recovered by
    cumulative summation (§3, eq. 2), so "a_GT,y + dy_avoid, clamped to [-0.8, 0.8]" bounds the
    lateral step, in units of the data's step length. Clamping cumulative positions instead would
    flatten a turn: on a left turn (y = 0.3, 0.8, 1.5, 2.3, 3.2) with a leftward offset it puts
    waypoints 3-5 up to 2.4 units to the *right* of the ground truth. Here
    the clamp only limits how much of the offset a step receives: a step already beyond the bound
    in the avoidance direction keeps its ground-truth value, so no waypoint ever moves against the
    avoidance direction, and each waypoint moves by between 0 and h * |dy_avoid| towards it.
    """
    positions = gt_actions[..., :2]
    steps_y = lateral_steps(gt_actions)
    direction = torch.sign(offset)[:, None]
    room = (lateral_clamp - direction * steps_y).clamp(min=0.0)  # how far a step may still move that way
    shifted_steps_y = steps_y + direction * torch.minimum(offset.abs()[:, None], room)
    shifted = torch.stack([positions[..., 0], torch.cumsum(shifted_steps_y, dim=1)], dim=-1)
    target = torch.cat([shifted, headings_along_path(shifted)], dim=-1)
    return torch.where(required[:, None, None], target, gt_actions)


class SafeTarget(NamedTuple):
    """The safe target of a batch (§4.4): ``actions`` (B, H, 4), the avoidance ``offset`` dy_avoid (B,)
    and whether avoidance is ``required`` (B,) bool."""

    actions: Tensor
    offset: Tensor
    required: Tensor


def safe_target(
    gt_actions: Tensor,
    analysis: ObstacleAnalysis,
    params: SafeTargetParams,
    metric_waypoint_spacing: float,
    fps: float,
    lateral_clamp: float,
) -> SafeTarget:
    """a_safe from the ground-truth waypoints and the context's obstacle analysis: v_GT, then dy_avoid
    (eq. 6), then the shifted waypoints. The one chain that the loss and the open-loop diagnostics share."""
    speed = ground_truth_speed(gt_actions, metric_waypoint_spacing, fps)
    offset, required = avoidance_offset(analysis, speed, params)
    return SafeTarget(safe_target_actions(gt_actions, offset, required, lateral_clamp), offset, required)


def lateral_steps(actions: Tensor) -> Tensor:
    """The per-step lateral displacement dy^(h) of (B, H, 4) waypoints (differences of the cumulative y)."""
    y = actions[..., 1]
    return y - torch.cat([torch.zeros_like(y[:, :1]), y[:, :-1]], dim=1)


def directional_hinge(seg_actions: Tensor, offset: Tensor, margin: float = 0.05) -> Tensor:
    """L_dir per sample (eq. 7): mean over h of max(0, mu - sign(dy_avoid) * a_seg,y^(h)), with
    a_seg,y^(h) the predicted lateral *step*, the same per-step reading as :func:`safe_target_actions`
    (each step of the target moves towards the avoidance side, so each predicted step should too): (B,).
    Samples without avoidance (offset 0) give mu, so callers weight the term by the ``required`` mask."""
    return torch.relu(margin - torch.sign(offset)[:, None] * lateral_steps(seg_actions)).mean(dim=-1)
