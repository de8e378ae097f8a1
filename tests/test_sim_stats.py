"""Interval estimates and SPL of the benchmark tables, against hand computations."""

import math

import numpy as np
import pytest

from lerobot_safernav.sim.evaluation.stats import (
    bootstrap_mean_interval,
    paired_ratio_interval,
    seed_mean_interval,
    seed_mean_ratio_interval,
    spl,
    wilson_interval,
)


def test_wilson_interval_matches_the_formula_and_stays_in_the_unit_interval():
    z = 1.959963984540054
    for k, n in ((0, 10), (5, 10), (9, 10), (10, 10), (37, 100)):
        p = k / n
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
        low, high = wilson_interval(k, n)
        assert low == pytest.approx(max(0.0, centre - half), abs=1e-12) and high == pytest.approx(
            min(1.0, centre + half), abs=1e-12
        )
        assert 0.0 <= low <= p <= high <= 1.0
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(0, 10)[1] == pytest.approx(0.2775, abs=1e-4)
    assert wilson_interval(10, 10)[1] == 1.0 and wilson_interval(10, 10)[0] == pytest.approx(0.7225, abs=1e-4)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ValueError, match="within 0..10"):
        wilson_interval(11, 10)


def test_bootstrap_interval_is_reproducible_and_brackets_the_mean():
    values = [0, 0, 1, 3, 0, 2, 0, 0, 5, 1]
    low, high = bootstrap_mean_interval(values, seed=3)
    assert (low, high) == bootstrap_mean_interval(values, seed=3)
    assert low < np.mean(values) < high
    assert low >= 0.0 and high <= 5.0
    assert bootstrap_mean_interval([2, 2, 2]) == (2.0, 2.0)  # no spread, no interval width
    assert all(math.isnan(v) for v in bootstrap_mean_interval([]))


def test_spl_by_hand():
    # success with a 10 % detour, failure, success on the shortest path
    assert spl([True, False, True], [10.0, 8.0, 5.0], [11.0, 3.0, 5.0]) == pytest.approx(
        (10 / 11 + 0 + 1) / 3
    )
    assert spl([True], [4.0], [3.5]) == pytest.approx(1.0)  # shorter than the reference: capped at 1
    with pytest.raises(ValueError, match="one entry per trial"):
        spl([True], [1.0, 2.0], [1.0])


def test_paired_ratio_interval_keeps_the_pairing():
    rng = np.random.default_rng(0)
    baseline = rng.poisson(2.0, size=80).astype(float) + 1.0  # per-trial difficulty varies widely
    # the same trials at a third of the baseline's collisions: paired, every resample's ratio is 1/3
    low, high = paired_ratio_interval(baseline / 3.0, baseline)
    assert low == pytest.approx(1 / 3) and high == pytest.approx(1 / 3)
    # shuffled, the pairing is gone and the interval opens around the same point ratio
    low, high = paired_ratio_interval(rng.permutation(baseline) / 3.0, baseline)
    assert low < 1 / 3 - 0.02 and high > 1 / 3 + 0.02
    assert paired_ratio_interval([1.0, 2.0], [2.0, 1.0], seed=4) == paired_ratio_interval(
        [1.0, 2.0], [2.0, 1.0], seed=4
    )
    with pytest.raises(ValueError, match="paired trials needed: 2 and 3"):
        paired_ratio_interval([1.0, 2.0], [1.0, 2.0, 3.0])
    assert all(math.isnan(v) for v in paired_ratio_interval([], []))


def test_seed_mean_interval_resamples_seeds_then_trials():
    # trials alike within each seed: only the seeds vary; 3 seeds all drawn as the first has p 1/27 > 2.5 %,
    # so the interval runs from the lowest seed's mean to the highest's
    assert seed_mean_interval([[1.0, 1.0], [3.0, 3.0], [5.0, 5.0]]) == (1.0, 5.0)
    # one seed: the trials' bootstrap; of 2 trials 0 and 2 a resample's mean is 0 or 2 with p 1/4 each
    assert seed_mean_interval([[0.0, 2.0]]) == (0.0, 2.0)
    assert seed_mean_interval([[4.0, 4.0, 4.0]]) == (4.0, 4.0)
    # both levels: seeds of spread trials open the interval beyond the single-level one of any seed
    low, high = seed_mean_interval([[0, 1, 0, 1], [1, 1, 1, 0], [0, 0, 0, 1]], resamples=4000)
    assert 0 <= low < 0.5 < high <= 1
    assert seed_mean_interval([[0.0, 1.0], [1.0]], seed=3) == seed_mean_interval([[0.0, 1.0], [1.0]], seed=3)
    assert all(math.isnan(v) for v in seed_mean_interval([]))
    with pytest.raises(ValueError, match=r"seeds \[1\] have no trials"):
        seed_mean_interval([[1.0], []])


def test_seed_mean_ratio_interval_pairs_each_seeds_trials_with_the_baselines():
    # a constant baseline: each drawn seed contributes its own ratio, 1/2 or 1/4; 2 seeds both drawn
    # as one of them has p 1/4, so the interval is [1/4, 1/2]
    assert seed_mean_ratio_interval([[1.0, 1.0, 1.0], [0.5, 0.5, 0.5]], [2.0, 2.0, 2.0]) == (0.25, 0.5)
    # every seed a quarter of the baseline trial by trial, the baseline's difficulty varying: paired,
    # every resample's ratio is exactly 1/4
    low, high = seed_mean_ratio_interval([[0.25, 1.0, 2.0], [0.25, 1.0, 2.0]], [1.0, 4.0, 8.0])
    assert low == pytest.approx(0.25) and high == pytest.approx(0.25)
    with pytest.raises(
        ValueError, match=r"paired trials needed: seeds \[1\] have \[2\] values, the baseline 3"
    ):
        seed_mean_ratio_interval([[1.0, 1.0, 1.0], [1.0, 1.0]], [1.0, 2.0, 3.0])
    assert all(math.isnan(v) for v in seed_mean_ratio_interval([], [1.0]))
