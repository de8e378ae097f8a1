"""Interval estimates and SPL for the closed-loop tables (what the paper's Tables 1-2 leave out).

* :func:`wilson_interval`: 95 % interval of a rate (goal arrival, trials with a collision) from k of
  n trials; unlike the normal approximation it stays inside [0, 1] and is sensible at k = 0 or n,
  which 10-trial rows often are.
* :func:`bootstrap_mean_interval`: 95 % percentile-bootstrap interval of a mean (collisions per run),
  resampling trials with a fixed seed so the tables are reproducible.
* :func:`paired_ratio_interval`: the same for a ratio of two methods' means on the same trials (G4's
  collisions per run against the baseline's), resampling trials jointly so the pairing is kept.
* :func:`spl`: Success weighted by Path Length (Anderson et al. 2018, "On Evaluation of Embodied
  Navigation Agents"): mean over trials of S_i * L_i / max(L_i, P_i), L_i the shortest path, P_i
  the path driven.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Z_95 = 1.959963984540054  # two-sided 95 % normal quantile


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of ``successes`` / ``trials`` ((nan, nan) for no trials)."""
    if trials <= 0:
        return math.nan, math.nan
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must be within 0..{trials}, got {successes}")
    p = successes / trials
    denominator = 1 + z**2 / trials
    centre = (p + z**2 / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z**2 / (4 * trials**2)) / denominator
    # the interval always holds p; at k = 0 or n rounding would put p a hair outside it
    return max(0.0, min(centre - half, p)), min(1.0, max(centre + half, p))


def bootstrap_mean_interval(
    values: Sequence[float], *, resamples: int = 5000, level: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Percentile-bootstrap interval of the mean of ``values`` ((nan, nan) when empty)."""
    data = np.asarray(values, dtype=np.float64)
    if data.size == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    means = data[rng.integers(0, data.size, size=(resamples, data.size))].mean(axis=1)
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(means, [tail, 100 - tail])
    return float(low), float(high)


def paired_ratio_interval(
    numerator: Sequence[float],
    denominator: Sequence[float],
    *,
    resamples: int = 5000,
    level: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile-bootstrap interval of mean(numerator) / mean(denominator), where element i of both is
    the same trial (the same corridor and boxes for both methods): each resample draws trials, not
    values, so a trial's layout difficulty, shared by both methods, cancels in the ratio."""
    top = np.asarray(numerator, dtype=np.float64)
    bottom = np.asarray(denominator, dtype=np.float64)
    if top.shape != bottom.shape:
        raise ValueError(f"paired trials needed: {top.shape[0]} and {bottom.shape[0]} values")
    if top.size == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, top.size, size=(resamples, top.size))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = top[picks].sum(axis=1) / bottom[picks].sum(axis=1)
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(ratios, [tail, 100 - tail])
    return float(low), float(high)


def spl(successes: Sequence[bool], shortest: Sequence[float], driven: Sequence[float]) -> float:
    """SPL = mean of S_i * L_i / max(L_i, P_i) (nan for no trials)."""
    s = np.asarray(successes, dtype=np.float64)
    length = np.asarray(shortest, dtype=np.float64)
    path = np.asarray(driven, dtype=np.float64)
    if not (s.shape == length.shape == path.shape):
        raise ValueError(
            f"successes, shortest and driven must have one entry per trial: {s.shape}, {length.shape}, {path.shape}"
        )
    if s.size == 0:
        return math.nan
    if np.any(length <= 0):
        raise ValueError("shortest path lengths must be positive")
    return float(np.mean(s * length / np.maximum(length, path)))
