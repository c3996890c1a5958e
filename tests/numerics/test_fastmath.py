"""The shared branch-free ``ln`` and ``exp`` (:mod:`gcs_loc.numerics.fastmath`) against numpy."""

from __future__ import annotations

import math

import numpy as np

from gcs_loc.numerics.fastmath import fast_exp, fast_ln


def test_fast_ln_is_within_two_ulp_of_numpys() -> None:
    rng = np.random.default_rng(1)
    x = np.concatenate([np.exp(rng.uniform(-700.0, 700.0, 2000)),
                        [1.0, 2.0, 0.5, math.sqrt(0.5), math.sqrt(2.0), 1e8, 2.2250738585072014e-308]])
    got = np.array([fast_ln(float(v)) for v in x])
    ref = np.log(x)
    assert np.all(np.abs(got - ref) <= 2.0 * np.spacing(np.abs(ref)) + 1e-300)


def test_fast_exp_matches_numpys_and_underflows_to_zero() -> None:
    rng = np.random.default_rng(2)
    x = np.concatenate([rng.uniform(-708.0, 709.0, 2000), rng.uniform(-40.0, 0.0, 2000),
                        [0.0, -1e-300, 1e-12, 709.0]])
    got = np.array([fast_exp(float(v)) for v in x])
    np.testing.assert_allclose(got, np.exp(x), rtol=5e-14)
    assert fast_exp(-708.5) == 0.0 and fast_exp(-np.inf) == 0.0 and fast_exp(0.0) == 1.0


def test_fast_exp_is_accurate_over_the_planners_pair_correlations() -> None:
    # the new-places kernel takes e^(−r) of scaled distances r in [0, cutoff = 6.4]
    r = np.linspace(0.0, 6.4, 4001)
    got = np.array([fast_exp(float(-x)) for x in r])
    np.testing.assert_allclose(got, np.exp(-r), rtol=5e-14, atol=0.0)
