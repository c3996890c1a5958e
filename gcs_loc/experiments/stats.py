"""Paired, distribution-free statistics for Monte Carlo comparisons.

Errors of localisation runs are heavy-tailed (one lost run is kilometres off), so the figures
are medians with percentile-bootstrap intervals, paired differences and ratios over runs that
share their random numbers (run i of every method sees the same emitter path, noise and start),
Wilcoxon signed-rank tests, and Wilson intervals for rates. Intervals need at least
:data:`MIN_RUNS_FOR_CI` runs; with fewer they are NaN.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

__all__ = ["MIN_RUNS_FOR_CI", "median_ci", "paired_median_ratio_ci", "paired_median_diff_ci",
           "wilcoxon_p", "wilson_ci"]

#: fewer runs than this get no interval
MIN_RUNS_FOR_CI = 5
_NAN3 = (math.nan, math.nan, math.nan)


def _finite(x: ArrayLike) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64).ravel()
    return a[np.isfinite(a)]


def median_ci(x: ArrayLike, rng: np.random.Generator, n_boot: int = 4000,
              level: float = 0.95) -> tuple[float, float, float]:
    """Median of the finite values and its percentile-bootstrap interval."""
    a = _finite(x)
    if a.size == 0:
        return _NAN3
    med = float(np.median(a))
    if a.size < MIN_RUNS_FOR_CI:
        return med, math.nan, math.nan
    boot = np.median(a[rng.integers(0, a.size, (n_boot, a.size))], axis=1)
    q = (1.0 - level) / 2.0
    return med, float(np.quantile(boot, q)), float(np.quantile(boot, 1.0 - q))


def _pairs(a: ArrayLike, b: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(a, dtype=np.float64).ravel()
    y = np.asarray(b, dtype=np.float64).ravel()
    if x.shape != y.shape:
        raise ValueError(f"paired samples differ in length: {x.size} and {y.size}")
    ok = np.isfinite(x) & np.isfinite(y)
    return x[ok], y[ok]


def paired_median_ratio_ci(a: ArrayLike, b: ArrayLike, rng: np.random.Generator,
                           n_boot: int = 4000, level: float = 0.95
                           ) -> tuple[float, float, float]:
    """median(a) / median(b) over paired runs, with a bootstrap interval resampling run
    indices (each resample keeps the pairs together)."""
    x, y = _pairs(a, b)
    if x.size == 0:
        return _NAN3
    ratio = float(np.median(x) / np.median(y))
    if x.size < MIN_RUNS_FOR_CI:
        return ratio, math.nan, math.nan
    idx = rng.integers(0, x.size, (n_boot, x.size))
    boot = np.median(x[idx], axis=1) / np.median(y[idx], axis=1)
    q = (1.0 - level) / 2.0
    return ratio, float(np.quantile(boot, q)), float(np.quantile(boot, 1.0 - q))


def paired_median_diff_ci(a: ArrayLike, b: ArrayLike, rng: np.random.Generator,
                          n_boot: int = 4000, level: float = 0.95
                          ) -> tuple[float, float, float]:
    """Median of the per-run differences a − b and its bootstrap interval."""
    x, y = _pairs(a, b)
    return median_ci(x - y, rng, n_boot, level)


def wilcoxon_p(a: ArrayLike, b: ArrayLike) -> float:
    """Two-sided Wilcoxon signed-rank p of the paired differences (NaN with fewer than
    :data:`MIN_RUNS_FOR_CI` pairs or when all differences are zero)."""
    x, y = _pairs(a, b)
    d = x - y
    if d.size < MIN_RUNS_FOR_CI or not np.any(d != 0):
        return math.nan
    return float(stats.wilcoxon(x, y).pvalue)


def wilson_ci(k: int, n: int, level: float = 0.95) -> tuple[float, float, float]:
    """Rate k/n and its Wilson score interval."""
    if n <= 0:
        return _NAN3
    p = k / n
    if n < MIN_RUNS_FOR_CI:
        return p, math.nan, math.nan
    z = float(stats.norm.ppf(0.5 + level / 2.0))
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return p, max(0.0, centre - half), min(1.0, centre + half)
