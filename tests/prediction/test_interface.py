"""The prediction seam (docs/interfaces.md "Prediction"): shapes, seeds, short windows."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_loc.mission import Predictor
from gcs_loc.prediction import MODES, build_predictor


def _track(n: int = 6, dt: float = 60.0) -> np.ndarray:
    t = np.arange(n) * dt
    return np.stack([100.0 + 1.5 * t, -40.0 + 0.5 * t], axis=1)


@pytest.fixture(scope="module", params=["cv", "imm", "nn", "last-fix"])
def predictor(request):
    return build_predictor(Predictor(method=request.param))


@pytest.fixture(scope="module", params=["cv", "imm", "nn"])
def motion_predictor(request):
    """The predictors with a motion model (``last-fix`` has none by definition)."""
    return build_predictor(Predictor(method=request.param))


@pytest.mark.parametrize("w", [1, 2, 3, 6, 9])
def test_samples_shape_any_window(predictor, w):
    fixes = _track(w)
    cov = np.broadcast_to(25.0 * np.eye(2), (w, 2, 2))
    for c in (None, cov):
        s = predictor.predict_samples(fixes, 60.0, 5, 64, np.random.default_rng(0), cov_m2=c)
        assert s.shape == (5, 64, 2)
        assert np.all(np.isfinite(s))
    assert predictor.mode_of(fixes, 60.0) in MODES


def test_samples_deterministic_under_seed(predictor):
    fixes = _track(6) + np.random.default_rng(3).normal(0, 5, (6, 2))
    a = predictor.predict_samples(fixes, 45.0, 4, 32, np.random.default_rng(11))
    b = predictor.predict_samples(fixes, 45.0, 4, 32, np.random.default_rng(11))
    c = predictor.predict_samples(fixes, 45.0, 4, 32, np.random.default_rng(12))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_samples_move_ahead_of_a_straight_track(motion_predictor):
    fixes = _track(6, 60.0)  # 1.58 m/s towards east-north-east
    s = motion_predictor.predict_samples(fixes, 60.0, 3, 256, np.random.default_rng(0))
    expect = fixes[-1] + np.array([1.5, 0.5]) * 60.0 * np.arange(1, 4)[:, None]
    err = np.linalg.norm(s.mean(axis=1) - expect, axis=1)
    assert np.all(err < 0.25 * 95.0 * np.arange(1, 4)), err


def test_last_fix_stays_at_the_last_fix_with_a_growing_spread():
    pred = build_predictor(Predictor(method="last-fix"))
    fixes = _track(6, 60.0)
    cov = np.broadcast_to(25.0 * np.eye(2), (6, 2, 2))
    s = pred.predict_samples(fixes, 60.0, 4, 4000, np.random.default_rng(0), cov_m2=cov)
    np.testing.assert_allclose(s.mean(axis=1), np.repeat(fixes[-1:], 4, 0), atol=6.0)
    sd = s.std(axis=1).mean(axis=1)
    expect = np.sqrt(25.0 + (1.0 * 60.0 * np.arange(1, 5)) ** 2)  # R + (drift h dt)^2
    np.testing.assert_allclose(sd, expect, rtol=0.05)
    assert pred.mode_of(fixes, 60.0) == "cv"


def test_single_fix_is_a_spread_around_it(predictor):
    fix = np.array([[500.0, -200.0]])
    s = predictor.predict_samples(fix, 60.0, 2, 512, np.random.default_rng(0),
                                  cov_m2=np.array([100.0 * np.eye(2)]))
    assert np.linalg.norm(s.mean(axis=1) - fix[0], axis=1).max() < 30.0
    sd = s.std(axis=1).mean(axis=1)
    assert sd[0] > 10.0 and sd[1] > sd[0]
    assert predictor.mode_of(fix, 60.0) == "cv"


@pytest.mark.parametrize(
    "bad",
    [np.zeros((0, 2)), np.zeros((6, 3)), np.full((6, 2), np.nan)],
)
def test_bad_windows_are_refused(predictor, bad):
    with pytest.raises(ValueError):
        predictor.predict_samples(bad, 60.0, 3, 8, np.random.default_rng(0))


def test_bad_arguments_are_refused(predictor):
    fixes = _track(6)
    with pytest.raises(ValueError):
        predictor.predict_samples(fixes, 0.0, 3, 8, np.random.default_rng(0))
    with pytest.raises(ValueError):
        predictor.predict_samples(fixes, 60.0, 0, 8, np.random.default_rng(0))
    with pytest.raises(ValueError):
        predictor.predict_samples(fixes, 60.0, 3, 0, np.random.default_rng(0))
    with pytest.raises(TypeError):
        predictor.predict_samples(fixes, 60.0, 3, 8, 0)
    with pytest.raises(ValueError):
        predictor.predict_samples(fixes, 60.0, 3, 8, np.random.default_rng(0),
                                  cov_m2=np.eye(2))


def test_infinite_fix_covariance_means_an_unknown_fix(predictor):
    fixes = _track(6)
    cov = np.broadcast_to(25.0 * np.eye(2), (6, 2, 2)).copy()
    cov[0] = np.inf  # CRLB of a degenerate geometry
    s = predictor.predict_samples(fixes, 60.0, 3, 64, np.random.default_rng(0), cov_m2=cov)
    assert s.shape == (3, 64, 2) and np.all(np.isfinite(s))
    one = predictor.predict_samples(fixes[:1], 60.0, 2, 64, np.random.default_rng(0),
                                    cov_m2=np.full((1, 2, 2), np.inf))
    assert np.all(np.isfinite(one)) and one.std() > 100.0
