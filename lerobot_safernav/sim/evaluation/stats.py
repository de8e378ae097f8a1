"""Interval estimates and SPL for the closed-loop tables (what the paper's Tables 1-2 leave out).

* :func:`wilson_interval`: 95 % interval of a rate (goal arrival, trials with a collision) from k of
  n trials; unlike the normal approximation it stays inside [0, 1] and is sensible at k = 0 or n,
  which 10-trial rows often are.
* :func:`bootstrap_mean_interval`: 95 % percentile-bootstrap interval of a mean (collisions per run),
  resampling trials with a fixed seed so the tables are reproducible.
* :func:`paired_ratio_interval`: the same for a ratio of two methods' means on the same trials (G4's
  collisions per run against the baseline's), resampling trials jointly so the pairing is kept.
* :func:`seed_mean_interval`: the same for the mean over training seeds of each seed's mean over trials
  (SAFER-Nav fine-tuned at several seeds), by a two-level bootstrap: resample seeds, then trials within
  each drawn seed, so the interval holds both the seed-to-seed and the trial-to-trial spread.
* :func:`seed_mean_ratio_interval`: the two-level interval of the seed mean of a method's per-run mean
  over a baseline's on the same trials (the baseline run once): each drawn seed's trials are drawn as
  pairs with the baseline's.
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


def _two_level_picks(
    sizes: Sequence[int], resamples: int, rng: np.random.Generator
) -> tuple[np.ndarray, list[np.ndarray]]:
    """The seeds drawn per resample, (resamples, seeds), and per seed its trial picks for every
    (resample, slot), (resamples, seeds, trials of that seed): every slot draws its trials afresh."""
    drawn = rng.integers(0, len(sizes), size=(resamples, len(sizes)))
    picks = [rng.integers(0, n, size=(resamples, len(sizes), n)) for n in sizes]
    return drawn, picks


def _percentiles(values: np.ndarray, level: float) -> tuple[float, float]:
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(values, [tail, 100 - tail])
    return float(low), float(high)


def seed_mean_interval(
    per_seed: Sequence[Sequence[float]], *, resamples: int = 5000, level: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Two-level percentile-bootstrap interval of the mean over seeds of each seed's mean over its
    trials (``per_seed[s]``: the per-trial values of training seed s): each resample draws as many
    seeds as given, with replacement, and for each drawn seed as many of its trials, with replacement.
    (nan, nan) without seeds; one seed is the trials' bootstrap alone."""
    groups = [np.asarray(values, dtype=np.float64) for values in per_seed]
    if not groups:
        return math.nan, math.nan
    empty = [s for s, values in enumerate(groups) if values.size == 0]
    if empty:
        raise ValueError(f"seeds {empty} have no trials")
    rng = np.random.default_rng(seed)
    drawn, picks = _two_level_picks([g.size for g in groups], resamples, rng)
    # means[s][r, j]: seed s's trials as drawn for slot j of resample r
    means = np.stack([g[p].mean(axis=2) for g, p in zip(groups, picks)])
    rows, slots = np.indices(drawn.shape)
    return _percentiles(means[drawn, rows, slots].mean(axis=1), level)


def seed_mean_ratio_interval(
    per_seed: Sequence[Sequence[float]],
    baseline: Sequence[float],
    *,
    resamples: int = 5000,
    level: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Two-level percentile-bootstrap interval of (mean over seeds of mean(per_seed[s])) / mean(baseline),
    where element i of every ``per_seed[s]`` and of ``baseline`` is the same trial (the baseline ran once,
    every seed on its trials): seeds are drawn with replacement, and each drawn seed's trials as pairs,
    the baseline's values of the same trials entering the denominator, so a trial's difficulty shared
    by both methods cancels as in :func:`paired_ratio_interval`."""
    groups = [np.asarray(values, dtype=np.float64) for values in per_seed]
    base = np.asarray(baseline, dtype=np.float64)
    if not groups or base.size == 0:
        return math.nan, math.nan
    unpaired = [s for s, values in enumerate(groups) if values.shape != base.shape]
    if unpaired:
        raise ValueError(
            f"paired trials needed: seeds {unpaired} have {[groups[s].size for s in unpaired]} values, "
            f"the baseline {base.size}"
        )
    rng = np.random.default_rng(seed)
    drawn, picks = _two_level_picks([base.size] * len(groups), resamples, rng)
    rows, slots = np.indices(drawn.shape)
    tops = np.stack([g[p].sum(axis=2) for g, p in zip(groups, picks)])[drawn, rows, slots]
    bottoms = np.stack([base[p].sum(axis=2) for p in picks])[drawn, rows, slots]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = tops.sum(axis=1) / bottoms.sum(axis=1)
    return _percentiles(ratios, level)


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
