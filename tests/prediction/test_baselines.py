"""CV Kalman and IMM baselines on clean tracks."""

from __future__ import annotations

import numpy as np

from gcs_loc.prediction.cv import CvKalmanPredictor
from gcs_loc.prediction.imm import ImmPredictor, f_ca, f_ct, f_cv


def _turn(n: int, dt: float, speed: float, turn_deg_per_tick: float) -> np.ndarray:
    head = np.deg2rad(20.0) + np.deg2rad(turn_deg_per_tick) * np.arange(n)
    steps = speed * dt * np.stack([np.cos(head), np.sin(head)], 1)
    return np.cumsum(np.concatenate([np.zeros((1, 2)), steps[:-1]]), axis=0)


def _accel(n: int, dt: float, v0: float, a: float) -> np.ndarray:
    t = np.arange(n) * dt
    s = v0 * t + 0.5 * a * t**2
    return np.stack([s * np.cos(0.7), s * np.sin(0.7)], 1)


def test_cv_is_exact_on_a_noiseless_cv_track():
    dt = 45.0
    track = _accel(9, dt, 2.0, 0.0)
    cov = np.broadcast_to(1e-6 * np.eye(2), (6, 2, 2))
    mix = CvKalmanPredictor().predict_batch(track[None, :6], dt, 3, cov[None])
    np.testing.assert_allclose(mix.point_m()[0], track[6:], atol=0.1)  # 0.1 m in 550 m
    quiet = CvKalmanPredictor(q_m2ps3=1e-9)  # no manoeuvre allowance: samples collapse on it
    s = quiet.predict_samples(track[:6], dt, 3, 16, np.random.default_rng(0), cov)
    np.testing.assert_allclose(s, np.broadcast_to(track[6:, None], s.shape), atol=0.5)


def test_cv_spread_grows_with_horizon_and_covers_the_fix_noise():
    track = _accel(6, 60.0, 1.0, 0.0)
    cov = np.broadcast_to(400.0 * np.eye(2), (6, 2, 2))
    s = CvKalmanPredictor().predict_samples(track, 60.0, 4, 2000, np.random.default_rng(1), cov)
    sd = s.std(axis=1).mean(axis=1)
    assert np.all(np.diff(sd) > 0) and sd[0] > 10.0


def test_transitions_agree_where_the_models_coincide():
    z = np.array([[10.0, 20.0, 1.5, -0.5, 0.0, 0.0]])
    t = np.array([60.0])
    np.testing.assert_allclose(f_ca(z, t), f_cv(z, t), atol=1e-9)
    np.testing.assert_allclose(f_ct(z, t), f_cv(z, t), atol=1e-6)
    zt = z.copy()
    zt[0, 5] = np.pi / (4 * 60.0)  # 45 degrees per tick
    out = f_ct(zt, t)
    assert abs(np.hypot(out[0, 2], out[0, 3]) - np.hypot(1.5, 0.5)) < 1e-12
    heading = np.arctan2(out[0, 3], out[0, 2]) - np.arctan2(-0.5, 1.5)
    assert abs(heading - np.pi / 4) < 1e-12


def test_imm_picks_ct_on_a_clean_turn():
    imm = ImmPredictor()
    for turn, speed in ((20.0, 1.5), (-35.0, 2.5), (12.0, 2.0)):
        track = _turn(6, 60.0, speed, turn)
        assert imm.mode_of(track, 60.0) == "ct", (turn, speed)


def test_imm_picks_ca_and_cv_on_clean_tracks():
    imm = ImmPredictor()
    assert imm.mode_of(_accel(6, 60.0, 0.8, 0.004), 60.0) == "ca"
    assert imm.mode_of(_accel(6, 60.0, 2.5, -0.005), 60.0) == "ca"
    assert imm.mode_of(_accel(6, 60.0, 1.5, 0.0), 60.0) == "cv"


def test_imm_follows_the_turn_better_than_cv():
    dt = 60.0
    track = _turn(9, dt, 2.0, 25.0)
    cov = np.broadcast_to(4.0 * np.eye(2), (6, 2, 2))
    rng = np.random.default_rng(0)
    imm = ImmPredictor().predict_samples(track[:6], dt, 3, 512, rng, cov).mean(axis=1)
    cv = CvKalmanPredictor().predict_samples(track[:6], dt, 3, 512, rng, cov).mean(axis=1)
    e_imm = np.linalg.norm(imm - track[6:], axis=1)
    e_cv = np.linalg.norm(cv - track[6:], axis=1)
    assert np.all(e_imm < 0.3 * e_cv), (e_imm, e_cv)
    probs = ImmPredictor().mode_probs(track[None, :6], dt, cov[None])
    assert probs.shape == (1, 3) and abs(probs.sum() - 1.0) < 1e-12
