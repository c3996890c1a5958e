"""The one robust ML refit (issue 13): :func:`gcs_loc.rss.locate.refine`, which both
:func:`locate` and ``MaximumLikelihoodLocaliser.localise_near`` use, against an independent
numeric solution of the exact negative log-likelihood, and its outlier trimming."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from gcs_loc.estimation.base import TickBatch
from gcs_loc.estimation.localiser import MaximumLikelihoodLocaliser
from gcs_loc.rss import LogDistanceRssModel
from gcs_loc.rss.locate import (
    MAX_REJECT_FRACTION,
    capped_nll,
    locate,
    locate_near,
    refine,
)

# six hovering drones 350-650 m around the emitter, 20 samples each; σ ≈ 0.6 dB at 500 m
MODEL = LogDistanceRssModel(p0_dbm=30.0, gamma=2.5, alpha=1.0, sigma0_db=0.025)
TARGET = np.array([150.0, -80.0])
_ANG = 0.3 + np.arange(6) * np.pi / 3
_HOVER = np.column_stack(
    [TARGET[0] + np.linspace(350, 650, 6) * np.cos(_ANG),
     TARGET[1] + np.linspace(650, 350, 6) * np.sin(_ANG), np.full(6, 100.0)]
)
UAV = np.repeat(_HOVER, 20, axis=0)  # (120, 3)


def exact_nll(theta: np.ndarray, rss: np.ndarray, uav: np.ndarray, unknown_p0: bool) -> float:
    """½ Σ (r − μ)² / v + ln v of one parameter set, written out from the model's formulas."""
    d = np.maximum(np.sqrt(np.sum((uav[:, :2] - theta[:2]) ** 2, axis=1) + uav[:, 2] ** 2), 1.0)
    p0 = theta[2] if unknown_p0 else MODEL.p0_dbm
    mu = p0 - 10.0 * MODEL.gamma * np.log10(d)
    v = MODEL.sigma0_db**2 * d**MODEL.alpha
    return float(0.5 * np.sum((rss - mu) ** 2 / v + np.log(v)))


def scipy_fit(rss: np.ndarray, uav: np.ndarray, x0: np.ndarray, unknown_p0: bool) -> np.ndarray:
    """The exact NLL's minimum by scipy (MINPACK LM, numeric Jacobian): since d ≥ 1,
    2·NLL − const = Σ e² + (√(ln v − ln σ0²))², a sum of squares."""

    def residuals(theta: np.ndarray) -> np.ndarray:
        d = np.maximum(np.sqrt(np.sum((uav[:, :2] - theta[:2]) ** 2, axis=1) + uav[:, 2] ** 2),
                       1.0)
        p0 = theta[2] if unknown_p0 else MODEL.p0_dbm
        v = MODEL.sigma0_db**2 * d**MODEL.alpha
        e = (rss - (p0 - 10.0 * MODEL.gamma * np.log10(d))) / np.sqrt(v)
        return np.concatenate([e, np.sqrt(np.log(v / MODEL.sigma0_db**2))])

    return least_squares(residuals, x0, method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14).x


def _start(rng: np.random.Generator, unknown_p0: bool) -> np.ndarray:
    start = TARGET + rng.normal(0.0, 60.0, 2)
    return np.append(start, MODEL.p0_dbm + 2.0) if unknown_p0 else start


@pytest.mark.parametrize("unknown_p0", [False, True], ids=["known-p0", "unknown-p0"])
def test_refine_reaches_the_exact_ml_fit(unknown_p0: bool) -> None:
    rng = np.random.default_rng(131)
    for _ in range(5):
        rss = MODEL.simulate(UAV, TARGET, rng)
        x0 = _start(rng, unknown_p0)
        fits = refine(rss, UAV, MODEL, x0[None], unknown_p0=unknown_p0)
        want = scipy_fit(rss, UAV, x0, unknown_p0)
        assert fits.theta.shape == (1, 3 if unknown_p0 else 2) and fits.keep.all()
        np.testing.assert_allclose(fits.theta[0], want, atol=1e-3)  # metres (and dB)
        nll = exact_nll(fits.theta[0], rss, UAV, unknown_p0)
        assert fits.objective[0] == pytest.approx(nll, rel=1e-12)
        assert nll <= exact_nll(want, rss, UAV, unknown_p0) + 1e-8


def test_starts_are_refined_independently() -> None:
    """A batch of starts gives each start's own fit (the trimming included)."""
    rng = np.random.default_rng(132)
    rss = MODEL.simulate(UAV, TARGET, rng) + np.where(rng.random(UAV.shape[0]) < 0.1, 20.0, 0.0)
    starts = np.stack([_start(rng, True) for _ in range(4)])
    both = refine(rss, UAV, MODEL, starts, unknown_p0=True, outlier_sigma=4.0)
    for s in range(len(starts)):
        one = refine(rss, UAV, MODEL, starts[s : s + 1], unknown_p0=True, outlier_sigma=4.0)
        np.testing.assert_allclose(both.theta[s], one.theta[0], atol=1e-9)
        np.testing.assert_array_equal(both.keep[s], one.keep[0])


@pytest.mark.parametrize(("unknown_p0", "n_bad"), [(False, 12), (True, 4)],
                         ids=["known-p0", "unknown-p0"])
def test_planted_outliers_are_set_aside(unknown_p0: bool, n_bad: int) -> None:
    """``n_bad`` of 120 samples +20 dB (≈ 35 σ): the trimmed fit sets aside exactly those and is
    the exact ML fit of the clean rest; the plain Gaussian fit is pulled away.

    (Unknown p0 with 12: the first, Gaussian fit takes the outliers' mean into p0 and so shifts
    every clean residual by ≈ −3.5 σ; over a quarter of the samples then stand out and the
    trimming, capped at MAX_REJECT_FRACTION, keeps them all.)"""
    rng = np.random.default_rng(133)
    for _ in range(3):
        rss = MODEL.simulate(UAV, TARGET, rng)
        planted = np.zeros(UAV.shape[0], bool)
        planted[rng.choice(UAV.shape[0], n_bad, replace=False)] = True
        bad = rss + np.where(planted, 20.0, 0.0)
        x0 = _start(rng, unknown_p0)
        fits = refine(bad, UAV, MODEL, x0[None], unknown_p0=unknown_p0, outlier_sigma=4.0)
        np.testing.assert_array_equal(fits.keep[0], ~planted)
        want = scipy_fit(bad[~planted], UAV[~planted], x0, unknown_p0)
        np.testing.assert_allclose(fits.theta[0], want, atol=1e-3)
        fix = locate_near(bad, UAV, MODEL, x0[None], unknown_p0=unknown_p0, outlier_sigma=4.0)
        assert fix.extra["rejected"] == n_bad and fix.n_samples == UAV.shape[0]
        # the covariance is the bound of the samples the fit used
        np.testing.assert_allclose(fix.cov_m2, LogDistanceRssModel(
            fix.p0_dbm, MODEL.gamma, MODEL.alpha, MODEL.sigma0_db).crlb(
            UAV[~planted], fix.pos_m, unknown_p0=unknown_p0))
        assert np.hypot(*(fix.pos_m - TARGET)) < 4.0 * fix.crlb_rmse_m
        # the plain Gaussian fit is worse on the capped objective (and, with p0 known, is
        # pulled away: with p0 unknown the outliers' mean goes mostly into p0)
        plain = refine(bad, UAV, MODEL, x0[None], unknown_p0=unknown_p0)
        capped_plain, _ = capped_nll(MODEL, bad, UAV, plain.theta, unknown_p0, 4.0)
        assert fits.objective[0] < capped_plain[0]
        if not unknown_p0:
            assert np.hypot(*(plain.theta[0, :2] - TARGET)) > np.hypot(*(fix.pos_m - TARGET))


def test_at_most_a_quarter_is_set_aside() -> None:
    """40 % of the samples +20 dB: the data, not a few samples, disagree with the model, and
    the fit never sets aside more than MAX_REJECT_FRACTION."""
    rng = np.random.default_rng(134)
    rss = MODEL.simulate(UAV, TARGET, rng)
    hit = rng.random(UAV.shape[0]) < 0.4
    fits = refine(rss + np.where(hit, 20.0, 0.0), UAV, MODEL, _start(rng, False)[None],
                  outlier_sigma=4.0)
    assert (~fits.keep).sum() <= MAX_REJECT_FRACTION * UAV.shape[0]


def test_global_and_near_fixes_are_the_same_refit() -> None:
    """``localise_near`` from the global robust fix returns it (one refit for both)."""
    rng = np.random.default_rng(135)
    rss = MODEL.simulate(UAV, TARGET, rng)
    rss[rng.choice(UAV.shape[0], 4, replace=False)] += 20.0
    for unknown in (False, True):
        glob = locate(rss, UAV, MODEL, unknown_p0=unknown, outlier_sigma=4.0)
        batch = TickBatch(0.0, 20.0, np.repeat(np.arange(1, 7), 20), np.tile(np.arange(20.0), 6),
                          rss, UAV)
        near = MaximumLikelihoodLocaliser(MODEL, unknown_p0=unknown).localise_near(
            batch, glob.pos_m, glob.p0_dbm)
        np.testing.assert_allclose(near.pos_m, glob.pos_m, atol=1e-3)
        assert near.nll == pytest.approx(glob.nll, abs=1e-6)
        assert near.extra["rejected"] == glob.extra["rejected"] > 0
        np.testing.assert_allclose(near.cov_m2, glob.cov_m2, rtol=1e-4)
