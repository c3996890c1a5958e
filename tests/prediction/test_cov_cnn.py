"""The mode CNN that reads the fixes' covariances (``NetConfig.cnn_cov``).

Features, the predictor's choice between it and the covariance-blind CNN, the weights file, the
training run, and the shipped 12-fix member.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gcs_loc.errors import WeightsError
from gcs_loc.prediction import classify_modes, default_weights_path
from gcs_loc.prediction.data import generate_windows
from gcs_loc.prediction.networks import (
    COV_CHANNELS,
    NetConfig,
    cov_features,
    normalise_windows,
    window_features,
)
from gcs_loc.prediction.nn import NnPredictor
from gcs_loc.prediction.store import NetBundle, WindowBundles, load_weights, save_weights

from .helpers import assert_same_networks, train_tiny12_pair

TINY12 = NetConfig(window=12, cnn_channels=8, hidden=16, cnn_cov=1)


def _rot(th: float) -> np.ndarray:
    return np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])


@pytest.fixture(scope="module")
def tiny() -> NetBundle:
    with torch.random.fork_rng():
        torch.manual_seed(3)
        return NetBundle(TINY12).eval()


def test_cov_features_read_the_covariance_in_the_window_frame():
    """A window along +x (frame = local axes) with steps of 10 m: the channels are
    ln(sd_x / 10 m), ln(sd_y / 10 m), the correlation and a constant 1."""
    fixes = np.stack([np.arange(12) * 10.0, np.zeros(12)], -1)[None]
    sx, sy, rho = 3.0, 0.5, 0.4
    cov = np.array([[sx**2, rho * sx * sy], [rho * sx * sy, sy**2]])
    covs = np.broadcast_to(cov, (1, 12, 2, 2))
    _, _, rot, scale = normalise_windows(fixes)
    g = cov_features(covs, rot, scale).numpy()
    assert g.shape == (1, 12, COV_CHANNELS)
    np.testing.assert_allclose(g[0, :, 0], np.log(sx / 10.0), rtol=1e-6)
    np.testing.assert_allclose(g[0, :, 1], np.log(sy / 10.0), rtol=1e-6)
    np.testing.assert_allclose(g[0, :, 2], rho, rtol=1e-6)
    np.testing.assert_array_equal(g[0, :, 3], 1.0)
    # the same window heading +y: x and y of the covariance swap roles, the correlation flips
    fixes_y = fixes[..., ::-1].copy()
    cov_y = np.array([[sy**2, rho * sx * sy], [rho * sx * sy, sx**2]])
    _, _, rot_y, scale_y = normalise_windows(fixes_y)
    g_y = cov_features(np.broadcast_to(cov_y, (1, 12, 2, 2)), rot_y, scale_y).numpy()
    np.testing.assert_allclose(g_y[0, :, :2], g[0, :, :2], rtol=1e-6)
    np.testing.assert_allclose(g_y[0, :, 2], -rho, rtol=1e-6)


def test_cov_features_are_invariant_to_rotation_translation_and_scale():
    d = generate_windows(20, np.random.default_rng(1), window=12)
    _, _, rot, scale = normalise_windows(d.fixes_m)
    g = cov_features(d.cov_m2, rot, scale)
    r, s = _rot(0.8), 3.5
    fixes2 = s * np.einsum("ij,bwj->bwi", r, d.fixes_m) + np.array([500.0, -200.0])
    cov2 = s**2 * np.einsum("ij,bwjk,lk->bwil", r, d.cov_m2, r)
    _, _, rot2, scale2 = normalise_windows(fixes2)
    torch.testing.assert_close(cov_features(cov2, rot2, scale2), g, rtol=1e-4, atol=1e-5)


def test_the_covariance_cnn_decides_only_when_a_covariance_is_given(tiny):
    pred = NnPredictor(WindowBundles([tiny]))
    d = generate_windows(64, np.random.default_rng(2), window=12)
    u, _, rot, scale = normalise_windows(d.fixes_m)
    feats = window_features(u)
    with torch.inference_mode():
        want_cov = torch.softmax(tiny.cov_cnn(torch.cat(
            [feats, cov_features(d.cov_m2, rot, scale)], -1)), -1).double().numpy()
        want_blind = torch.softmax(tiny.cnn(feats), -1).double().numpy()
    np.testing.assert_allclose(pred.mode_probs(d.fixes_m, d.cov_m2), want_cov, rtol=1e-6)
    np.testing.assert_allclose(pred.mode_probs(d.fixes_m), want_blind, rtol=1e-6)
    assert not np.allclose(want_cov, want_blind)  # two different networks
    mix = pred.predict_batch(d.fixes_m, d.dt_s, 3, d.cov_m2)
    np.testing.assert_allclose(mix.weights, want_cov, rtol=1e-6)
    np.testing.assert_allclose(pred.predict_batch(d.fixes_m, d.dt_s, 3).weights, want_blind,
                               rtol=1e-6)
    # one window through the contract API: mode_of takes the covariance as predict_samples does
    names = np.asarray(["cv", "ca", "ct"])
    assert pred.mode_of(d.fixes_m[0], 45.0, cov_m2=d.cov_m2[0]) == names[want_cov[0].argmax()]
    assert pred.mode_of(d.fixes_m[0], 45.0) == names[want_blind[0].argmax()]
    # longer windows: the last 12 fixes and their covariances
    long = generate_windows(8, np.random.default_rng(3), window=15)
    np.testing.assert_allclose(pred.mode_probs(long.fixes_m, long.cov_m2),
                               pred.mode_probs(long.fixes_m[:, -12:], long.cov_m2[:, -12:]))


def test_a_non_finite_fix_covariance_is_replaced_not_propagated(tiny):
    pred = NnPredictor(WindowBundles([tiny]))
    d = generate_windows(4, np.random.default_rng(4), window=12)
    cov = d.cov_m2.copy()
    cov[:, 3] = np.inf
    p = pred.mode_probs(d.fixes_m, cov)
    assert np.all(np.isfinite(p)) and np.allclose(p.sum(1), 1.0)
    s = pred.predict_samples(d.fixes_m[0], 45.0, 3, 8, np.random.default_rng(0), cov_m2=cov[0])
    assert np.all(np.isfinite(s))
    with pytest.raises(ValueError, match="cov_m2"):
        pred.mode_probs(d.fixes_m, cov[:, :5])


def test_the_covariance_cnn_round_trips_and_a_missing_or_stray_one_is_refused(tiny, tmp_path):
    path = tmp_path / "cov.pt"
    save_weights(tiny, path)
    again = load_weights(path).members[0]
    assert again.cfg.cnn_cov == 1 and again.cov_cnn is not None
    for n, t in tiny.cov_cnn.state_dict().items():
        assert torch.equal(t, again.cov_cnn.state_dict()[n])
    blob = torch.load(path, weights_only=True)
    blob["members"][0]["config"]["cnn_cov"] = 0  # a stray network the config does not have
    torch.save(blob, path)
    with pytest.raises(WeightsError, match="does not have"):
        load_weights(path)
    blob["members"][0]["config"]["cnn_cov"] = 1
    del blob["members"][0]["state"]["cov_cnn"]  # the config's network is missing
    torch.save(blob, path)
    with pytest.raises(WeightsError, match="do not fit"):
        load_weights(path)
    with pytest.raises(ValueError):
        NetConfig(cnn_cov=2)


@pytest.mark.slow
def test_training_the_covariance_cnn_leaves_the_other_networks_as_without_it():
    with_cov, without = train_tiny12_pair(6, cnn_cov=0)
    assert with_cov.cfg.cnn_cov == 1
    assert without.cov_cnn is None and without.meta["val_mode_accuracy_with_cov"] is None
    assert 0.0 <= with_cov.meta["val_mode_accuracy_with_cov"] <= 1.0
    assert_same_networks([*zip(with_cov.cnns, without.cnns, strict=True),
                          (with_cov.single, without.single),
                          *zip(with_cov.rnns, without.rnns, strict=True)])
    with torch.random.fork_rng():
        torch.manual_seed(6)
        fresh = NetBundle(with_cov.cfg)  # the cov CNN moved from its initial weights
    assert any(not torch.equal(t, fresh.cov_cnn.state_dict()[n])
               for n, t in with_cov.cov_cnn.state_dict().items())


@pytest.mark.parametrize(("window", "floor"), [(6, 0.85), (12, 0.95)], ids=["6-fix", "12-fix"])
def test_the_shipped_members_read_the_covariance(window, floor):
    member = load_weights(default_weights_path()).for_fixes(window)
    assert member.cfg.window == window and member.cfg.cnn_cov == 1 and member.cov_cnn is not None
    d = generate_windows(900, np.random.default_rng(82), window=window, horizon=5)
    with_cov = classify_modes(d.fixes_m, d.dt_s, cov_m2=d.cov_m2)
    blind = classify_modes(d.fixes_m, d.dt_s)
    assert np.mean(with_cov == d.mode_names()) >= floor
    assert np.mean(blind == d.mode_names()) >= floor - 0.03
    assert np.any(with_cov != blind)  # the covariance changes decisions
