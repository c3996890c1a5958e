"""The paired benchmarks' statistics (benchmarks/common.py ``pair_statistics``), on runs whose
ratios are known."""

from __future__ import annotations

import numpy as np

from benchmarks.common import pair_statistics


def _runs(ms) -> list[dict[str, float]]:
    return [{"plan_ms_median": float(v)} for v in ms]


def test_a_uniform_ten_percent_slow_down_is_seen_and_significant():
    without = np.linspace(18.0, 30.0, 12)
    med, lo, hi, p = pair_statistics(_runs(1.1 * without), _runs(without))
    assert np.isclose(med, 1.1) and np.isclose(lo, 1.1) and np.isclose(hi, 1.1)
    assert p < 0.01


def test_noise_without_an_effect_gives_an_interval_around_one():
    rng = np.random.default_rng(3)
    without = rng.uniform(15.0, 30.0, 15)
    with_ = without * rng.lognormal(0.0, 0.15, 15)
    med, lo, hi, p = pair_statistics(_runs(with_), _runs(without))
    ratios = with_ / without
    assert np.isclose(med, np.median(ratios))
    assert lo <= med <= hi and lo < 1.0 < hi
    assert p > 0.05
