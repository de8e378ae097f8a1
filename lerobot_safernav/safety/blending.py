"""Inference-time blending of the main and the segmentation-only actions (paper §4.6)."""

from __future__ import annotations

import torch
from torch import Tensor
from torch.nn import functional as F


def instantaneous_blend_weight(
    rho: Tensor, detected: Tensor, eta: float = 2.0, gamma_max: float = 0.3
) -> Tensor:
    """gamma_now = gamma_max if a multi-band obstacle is detected, else clamp(eta * rho, 0, gamma_max)."""
    return torch.where(detected, torch.full_like(rho, gamma_max), (eta * rho).clamp(0.0, gamma_max))


def hysteresis_blend_weight(gamma_now: Tensor, gamma_prev: Tensor | None, delta: float = 0.7) -> Tensor:
    """gamma = max(gamma_now, delta * gamma_prev): the weight decays by delta per step once obstacles
    leave the view instead of dropping at once. ``gamma_prev`` None (after a reset) means 0."""
    if gamma_prev is None:
        return gamma_now
    return torch.maximum(gamma_now, delta * gamma_prev)


def blend_actions(main: Tensor, seg: Tensor, gamma: Tensor) -> Tensor:
    """a_final = (1 - gamma) a + gamma a_seg for (B, H, 4) waypoints; the blended (cos, sin) is
    renormalized to a unit heading, as each branch's is."""
    weight = gamma.reshape(-1, 1, 1).to(main)
    blended = (1.0 - weight) * main + weight * seg
    return torch.cat([blended[..., :2], F.normalize(blended[..., 2:], dim=-1)], dim=-1)
