"""The trajectory generator: shapes, seeding, documented ranges, noise models."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_loc.prediction.data import MISSION_RATIO_RANGE, VMAX_MPS, generate_windows
from gcs_loc.prediction.evaluation import noise_to_step


def test_shapes_and_seed():
    a = generate_windows(500, np.random.default_rng(4), window=6, horizon=7)
    b = generate_windows(500, np.random.default_rng(4), window=6, horizon=7)
    c = generate_windows(500, np.random.default_rng(5), window=6, horizon=7)
    assert a.fixes_m.shape == (500, 6, 2) and a.truth_m.shape == (500, 6, 2)
    assert a.future_m.shape == (500, 7, 2) and a.cov_m2.shape == (500, 6, 2, 2)
    assert a.dt_s.shape == a.mode.shape == a.switched.shape == (500,)
    np.testing.assert_array_equal(a.fixes_m, b.fixes_m)
    assert not np.array_equal(a.fixes_m, c.fixes_m)


def test_documented_ranges():
    d = generate_windows(4000, np.random.default_rng(0), noise="none", switch_prob=0.3)
    pos = np.concatenate([d.truth_m, d.future_m], axis=1)
    steps = np.diff(pos, axis=1)
    speed = np.linalg.norm(steps, axis=-1) / d.dt_s[:, None]
    assert speed.max() <= VMAX_MPS + 1e-9  # slower than the drones (200 m/min)
    assert speed.min() > 0.2
    assert np.all((d.dt_s >= 30.0) & (d.dt_s <= 60.0))
    head = np.unwrap(np.arctan2(steps[..., 1], steps[..., 0]), axis=1)
    turn = np.abs(np.diff(head, axis=1))
    assert np.rad2deg(turn.max()) <= 60.0 + 1e-6  # at most a U-turn in 3 ticks
    counts = np.bincount(d.mode, minlength=3)
    assert counts.min() > 0.28 * d.mode.size
    assert 0.25 < d.switched.mean() < 0.35
    np.testing.assert_array_equal(d.fixes_m, d.truth_m)


def test_modes_have_their_signature():
    d = generate_windows(3000, np.random.default_rng(1), noise="none", switch_prob=0.0)
    pos = np.concatenate([d.truth_m, d.future_m], axis=1)
    steps = np.diff(pos, axis=1)
    speed = np.linalg.norm(steps, axis=-1) / d.dt_s[:, None]
    head = np.unwrap(np.arctan2(steps[..., 1], steps[..., 0]), axis=1)
    dturn = np.abs(np.diff(head, axis=1)).max(axis=1)
    rel_dv = np.abs(np.diff(speed, axis=1)).max(axis=1) / speed.mean(axis=1)
    cv, ca, ct = (d.mode == j for j in range(3))
    assert dturn[cv].max() < 1e-6 and rel_dv[cv].max() < 1e-6
    assert dturn[ca].max() < 1e-6
    win = np.linalg.norm(np.diff(d.truth_m, axis=1), axis=-1) / d.dt_s[:, None]
    dv = np.diff(win, axis=1)  # mean speeds of consecutive intervals differ by a * dt
    v_start = win[:, :1] - 0.5 * dv[:, :1]
    rate = np.abs(dv) / v_start  # per tick, relative to the start speed
    assert rate[ca].min() > 0.0599 and rate[ca].max() < 0.2001  # 6-20 % per tick in the window
    assert np.rad2deg(dturn[ct].min()) > 7.9 and rel_dv[ct].max() < 1e-6


@pytest.mark.parametrize("noise", ["crlb", "white", "mixed", "heavy", "default"])
def test_noise_is_as_the_covariance_says(noise):
    d = generate_windows(4000, np.random.default_rng(2), noise=noise)
    assert np.all(np.linalg.eigvalsh(d.cov_m2) > 0)
    err = d.fixes_m - d.truth_m
    maha = np.einsum("bwi,bwij,bwj->bw", err, np.linalg.inv(d.cov_m2), err)
    sd = np.sqrt(np.trace(d.cov_m2, axis1=-2, axis2=-1) / 2.0)
    if noise == "white":
        assert 0.5 <= sd.min() and sd.max() <= 5.0
        np.testing.assert_allclose(d.cov_m2[..., 0, 1], 0.0)
    else:
        assert 1.0 < np.median(sd) < 30.0  # a few metres to tens of metres, like real fixes
    if noise in ("crlb", "white"):
        assert abs(np.mean(maha) - 2.0) < 0.1  # chi-square with 2 dof
    else:  # heavier tails than Gaussian
        assert np.mean(maha > 13.8) > 0.005  # P(chi2_2 > 13.8) = 0.001


def test_mission_noise_is_scaled_to_the_step_per_tick():
    d = generate_windows(4000, np.random.default_rng(3), noise="mission")
    ratio = noise_to_step(d)
    lo, hi = MISSION_RATIO_RANGE
    assert lo * 0.8 < ratio.min() and ratio.max() < hi * 1.25  # jitter ±20 % around the draw
    # log-uniform: the median is near the geometric mean of the range
    assert abs(np.log(np.median(ratio)) - 0.5 * np.log(lo * hi)) < 0.1
    err = d.fixes_m - d.truth_m
    maha = np.einsum("bwi,bwij,bwj->bw", err, np.linalg.inv(d.cov_m2), err)
    assert abs(np.mean(maha) - 2.0) < 0.1  # Gaussian with the stated covariance
    same = generate_windows(4000, np.random.default_rng(3), noise="crlb")
    # the same trajectories as the other kinds: only the noise differs
    np.testing.assert_array_equal(d.truth_m, same.truth_m)


def test_bad_arguments():
    with pytest.raises(TypeError):
        generate_windows(10, 0)
    with pytest.raises(ValueError):
        generate_windows(10, np.random.default_rng(0), noise="pink")
    with pytest.raises(ValueError):
        generate_windows(10, np.random.default_rng(0), window=1)


@pytest.mark.parametrize("w", [6, 12])
def test_intervals_since_a_switch(w):
    d = generate_windows(3000, np.random.default_rng(7), window=w, noise="none", switch_prob=0.5)
    n_new = d.new_mode_steps
    assert n_new.shape == (3000,) and n_new.min() == 0 and n_new.max() == w - 2
    assert np.all(n_new[~d.switched] == 0)
    # a switch one tick ago: the last step is governed by the new mode, the one before is not
    one = np.flatnonzero(n_new == 1)
    assert one.size > 0.5 * 0.5 * 3000 / (w + 9) and d.switched[one].all()
    # the same draws as without the record: a switch is inside the window for about
    # (w - 2) of the (w + 8) possible intervals
    inside = np.mean(n_new[d.switched] > 0)
    assert abs(inside - (w - 2) / (w + 8)) < 0.05, inside
