"""Maximum-likelihood localisation against the CRLB (issue 2, item 5)."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_loc.errors import EstimationError
from gcs_loc.rss import LogDistanceRssModel, locate

# A well-conditioned geometry: six drones around the emitter at 350-650 m, 100 m up, and a
# moderate noise (σ ≈ 0.6 dB at 500 m) where the ML estimator is in its asymptotic regime.
MODEL = LogDistanceRssModel(p0_dbm=30.0, gamma=2.5, alpha=1.0, sigma0_db=0.025)
TARGET = np.array([150.0, -80.0])
_ANG = 0.3 + np.arange(6) * np.pi / 3
UAV = np.column_stack(
    [TARGET[0] + np.linspace(350, 650, 6) * np.cos(_ANG),
     TARGET[1] + np.linspace(650, 350, 6) * np.sin(_ANG), np.full(6, 100.0)]
)


@pytest.mark.slow
@pytest.mark.parametrize("unknown_p0", [False, True], ids=["known-p0", "unknown-p0"])
def test_rmse_reaches_the_crlb(unknown_p0):
    rng = np.random.default_rng(2024)
    n = 2000
    rss = MODEL.simulate(np.broadcast_to(UAV, (n,) + UAV.shape), TARGET, rng)
    err = np.empty((n, 2))
    p0 = np.empty(n)
    for i in range(n):
        fix = locate(rss[i], UAV, MODEL, unknown_p0=unknown_p0)
        err[i] = fix.pos_m - TARGET
        p0[i] = fix.p0_dbm
    rmse = np.sqrt(np.mean(np.sum(err**2, axis=1)))
    bound = np.sqrt(MODEL.a_criterion(UAV, TARGET, unknown_p0=unknown_p0))
    assert not np.any(np.isnan(err))
    assert abs(rmse - bound) / bound < 0.15, f"rmse {rmse:.2f} m vs sqrt(CRLB) {bound:.2f} m"
    if unknown_p0:
        assert abs(np.mean(p0) - MODEL.p0_dbm) < 0.5
    else:
        assert np.all(p0 == MODEL.p0_dbm)


def test_window_of_one_moving_drone_is_the_same_problem():
    """Synthetic aperture: one drone flying a circle, 40 samples, locates the emitter."""
    rng = np.random.default_rng(7)
    ang = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    path = np.column_stack([600 * np.cos(ang), 600 * np.sin(ang), np.full(40, 100.0)])
    target = np.array([200.0, 100.0])
    rss = MODEL.simulate(path, target, rng)
    fix = locate(rss, path, MODEL)
    assert np.linalg.norm(fix.pos_m - target) < 5 * fix.crlb_rmse_m
    assert fix.n_samples == 40 and fix.cov_m2.shape == (2, 2)


def test_covariance_is_the_crlb_at_the_fix():
    rng = np.random.default_rng(1)
    rss = MODEL.simulate(UAV, TARGET, rng)
    fix = locate(rss, UAV, MODEL)
    np.testing.assert_allclose(fix.cov_m2, MODEL.crlb(UAV, fix.pos_m))


def test_far_away_emitter_gives_a_finite_fix():
    model = LogDistanceRssModel()
    rng = np.random.default_rng(3)
    uav = np.array([[0.0, 0.0, 100.0], [60.0, 0.0, 100.0], [0.0, 60.0, 100.0], [-60.0, 0.0, 100.0]])
    target = np.array([15000.0, -9000.0])
    for unknown in (False, True):
        fix = locate(model.simulate(uav, target, rng), uav, model, unknown_p0=unknown)
        assert np.all(np.isfinite(fix.pos_m))
        assert not np.any(np.isnan(fix.cov_m2))
        assert fix.crlb_rmse_m > 1000.0  # a cluster 60 m wide cannot fix an emitter 17 km away


def test_outlier_does_not_break_the_fix():
    rng = np.random.default_rng(4)
    rss = MODEL.simulate(UAV, TARGET, rng)
    rss[2] += 20.0
    fix = locate(rss, UAV, MODEL)
    assert np.all(np.isfinite(fix.pos_m)) and np.isfinite(fix.nll)


def test_nan_samples_are_dropped_and_too_few_raise():
    rng = np.random.default_rng(5)
    rss = MODEL.simulate(UAV, TARGET, rng)
    rss[[0, 3]] = np.nan
    fix = locate(rss, UAV, MODEL)
    assert fix.n_samples == 4
    with pytest.raises(EstimationError, match="at least 3"):
        locate(rss[:3], UAV[:3], MODEL)
    with pytest.raises(EstimationError, match="at least 4"):
        locate(MODEL.simulate(UAV[:3], TARGET, rng), UAV[:3], MODEL, unknown_p0=True)
    with pytest.raises(EstimationError):
        locate(rss, UAV[:2], MODEL)


def test_randomised_start_is_reproducible():
    rss = MODEL.simulate(UAV, TARGET, np.random.default_rng(6))
    a = locate(rss, UAV, MODEL, rng=np.random.default_rng(9))
    b = locate(rss, UAV, MODEL, rng=np.random.default_rng(9))
    np.testing.assert_array_equal(a.pos_m, b.pos_m)


@pytest.mark.parametrize("unknown_p0", [False, True], ids=["known-p0", "unknown-p0"])
def test_grouped_start_grid_is_the_per_sample_likelihood(unknown_p0):
    """The start grid groups samples by position; with co-located samples that is exact."""
    from gcs_loc.rss.locate import _grid_nll, _nll
    from gcs_loc.rss.model import slant_geometry

    rng = np.random.default_rng(11)
    model = LogDistanceRssModel()
    hover = np.column_stack([rng.uniform(-500, 500, (6, 2)), np.full(6, 100.0)])
    uav = np.repeat(hover, 40, axis=0)  # six hovering drones, 40 samples each
    rss = rng.normal(-60.0, 3.0, len(uav))
    grid = rng.uniform(-2000.0, 2000.0, (64, 2))
    nll, p0 = _grid_nll(model, rss, uav, grid, unknown_p0, cell_m=1.0)
    d, _ = slant_geometry(uav[None], grid)
    if unknown_p0:  # closed-form profile over every sample: Σ w (r + 10γ log10 d) / Σ w
        w = 1.0 / model.var_db2(d)
        want_p0 = np.sum(w * (rss + 10.0 * model.gamma * np.log10(d)), -1) / np.sum(w, -1)
    else:
        want_p0 = np.full(len(grid), model.p0_dbm)
    np.testing.assert_allclose(p0, want_p0, rtol=1e-12)
    np.testing.assert_allclose(nll, _nll(model, rss, d, want_p0), rtol=1e-12)
    # moving drones (cells of 1 m: nothing merges) give the same numbers too
    moving = uav + rng.uniform(-50.0, 50.0, uav.shape) * [1, 1, 0]
    nll2, _ = _grid_nll(model, rss, moving, grid, False, cell_m=1e-3)
    d2, _ = slant_geometry(moving[None], grid)
    np.testing.assert_allclose(nll2, _nll(model, rss, d2, model.p0_dbm), rtol=1e-12)
