"""The shipped CNN + per-mode GRUs: accuracy on held-out windows, invariances, contract API."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_loc.prediction import classify_modes, default_weights_path
from gcs_loc.prediction.data import generate_windows
from gcs_loc.prediction.evaluation import evaluate_predictor
from gcs_loc.prediction.nn import NnPredictor


@pytest.fixture(scope="module")
def nn():
    return NnPredictor.from_file(default_weights_path())


@pytest.fixture(scope="module")
def clean():
    """The paper's §6.1 test: one mode per window, white Gaussian noise of 1 m."""
    rng = np.random.default_rng(77)
    d = generate_windows(900, rng, noise="none", switch_prob=0.0, horizon=5)
    return d, d.truth_m + rng.standard_normal(d.truth_m.shape)


def test_classify_modes_meets_the_paper_pass_mark(clean):
    d, fixes = clean
    modes = classify_modes(fixes, d.dt_s)
    assert modes.shape == (900,) and modes.dtype.kind == "U"
    acc = np.mean(modes == d.mode_names())
    assert acc >= 0.95, acc


def test_realistic_noise_accuracy_beats_the_imm_threshold(nn):
    d = generate_windows(900, np.random.default_rng(78), horizon=5)
    acc = np.mean(nn.classify(d.fixes_m, d.dt_s) == d.mode_names())
    assert acc >= 0.80, acc


def test_classify_modes_uses_12_fixes_when_given_12(nn):
    from gcs_loc.prediction.store import WindowBundles

    d = generate_windows(900, np.random.default_rng(78), window=12, horizon=5)
    modes = classify_modes(d.fixes_m, d.dt_s)
    long_only = NnPredictor(WindowBundles([nn.member_for(12)]))
    np.testing.assert_array_equal(modes, long_only.classify(d.fixes_m, d.dt_s))
    assert np.mean(modes == d.mode_names()) >= 0.95
    with pytest.raises(ValueError):
        classify_modes(d.fixes_m[:, -5:], d.dt_s)


def test_nn_beats_cv_and_is_calibrated(nn):
    d = generate_windows(600, np.random.default_rng(79), horizon=5)
    from gcs_loc.prediction.cv import CvKalmanPredictor

    s_nn = evaluate_predictor("nn", nn, d, 5, 64, np.random.default_rng(0))
    s_cv = evaluate_predictor("cv", CvKalmanPredictor(), d, 5, 64, np.random.default_rng(0))
    assert np.all(s_nn.rmse_m < 0.7 * s_cv.rmse_m), (s_nn.rmse_m, s_cv.rmse_m)
    assert 0.82 <= s_nn.coverage90.mean() <= 0.96, s_nn.coverage90


@pytest.mark.parametrize("w", [6, 12])
@pytest.mark.parametrize("with_cov", [False, True], ids=["no-cov", "cov"])
def test_predictions_rotate_translate_and_scale_with_the_window(nn, w, with_cov):
    rng = np.random.default_rng(5)
    d = generate_windows(1, rng, window=w)
    fixes = d.fixes_m[0]
    th = 1.1
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    shift = np.array([300.0, -700.0])
    cov = cov_moved = None
    if with_cov:  # the covariance rotates and scales with the window (× 2² for × 2)
        cov = d.cov_m2
        cov_moved = 4.0 * np.einsum("ij,bwjk,lk->bwil", rot, cov, rot)
    base = nn.predict_batch(fixes[None], 60.0, 4, cov)
    moved = nn.predict_batch(((fixes @ rot.T) * 2.0 + shift)[None], 30.0, 4, cov_moved)
    np.testing.assert_allclose(moved.weights, base.weights, atol=1e-5)
    np.testing.assert_allclose(
        moved.point_m()[0], (base.point_m()[0] @ rot.T) * 2.0 + shift, atol=1e-2
    )


@pytest.mark.parametrize(("w", "used"), [(6, 6), (9, 6), (11, 6), (12, 12), (15, 12)])
def test_longer_windows_use_the_longest_member_on_the_last_fixes(nn, w, used):
    assert nn.windows == (6, 12) and nn.net_window == 6
    assert nn.member_for(w).cfg.window == used and nn.member_for(5) is None
    d = generate_windows(1, np.random.default_rng(6), window=w)
    fixes = d.fixes_m[0]
    a = nn.predict_batch(fixes[None], 45.0, 14)
    b = nn.predict_batch(fixes[None, -used:], 45.0, 14)
    np.testing.assert_allclose(a.mean_m, b.mean_m)
    np.testing.assert_allclose(a.weights, b.weights)
    assert a.mean_m.shape[2] == 14 and np.all(np.isfinite(a.chol_m))
    sd = np.linalg.norm(a.chol_m[0, 0], axis=(-1, -2))
    assert np.all(np.diff(sd[9:]) > 0)


def test_the_members_differ(nn):
    d = generate_windows(1, np.random.default_rng(6), window=12)
    a = nn.predict_batch(d.fixes_m, 45.0, 5)
    b = nn.predict_batch(d.fixes_m[:, -11:], 45.0, 5)  # 6-fix member on the last 6
    assert not np.allclose(a.mean_m, b.mean_m)


@pytest.mark.parametrize("w", [6, 12])
def test_single_rnn_has_one_component(nn, w):
    single = NnPredictor(nn.bundle, single=True)
    d = generate_windows(4, np.random.default_rng(8), window=w)
    mix = single.predict_batch(d.fixes_m, d.dt_s, 5)
    assert mix.weights.shape == (4, 1) and mix.mean_m.shape == (4, 1, 5, 2)


def test_inference_leaves_the_callers_thread_setting(nn):
    import torch

    before = torch.get_num_threads()
    nn.predict_samples(np.cumsum(np.ones((6, 2)), 0) * 30, 60.0, 3, 8, np.random.default_rng(0))
    assert torch.get_num_threads() == before


@pytest.mark.parametrize("w", [6, 12])
def test_stacked_grus_equal_separate_calls(nn, w):
    import torch

    from gcs_loc.prediction.networks import StackedHorizonRnn, normalise_windows, window_features

    d = generate_windows(64, np.random.default_rng(9), window=w)
    feats = window_features(normalise_windows(d.fixes_m)[0])
    member = nn.member_for(w)
    with torch.inference_mode():
        mean, chol = StackedHorizonRnn(member.rnns)(feats)
        for j, rnn in enumerate(member.rnns):
            m, c = rnn(feats)
            torch.testing.assert_close(mean[:, j], m, rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(chol[:, j], c, rtol=1e-5, atol=1e-5)


def test_loading_a_predictor_leaves_the_global_torch_rng(nn):
    import torch

    torch.manual_seed(5)
    expect = torch.rand(2)
    torch.manual_seed(5)
    NnPredictor(nn.bundle)
    NnPredictor.from_file(default_weights_path())
    assert torch.equal(torch.rand(2), expect)


def test_cnn_ensemble_averages_its_members_probabilities():
    import torch

    from gcs_loc.prediction.networks import (
        ModeCnn,
        ModeCnnEnsemble,
        NetConfig,
        normalise_windows,
        window_features,
    )

    cfg = NetConfig(window=12, cnn_members=3)
    with torch.random.fork_rng():
        torch.manual_seed(0)
        nets = [ModeCnn(cfg) for _ in range(3)]
    ens = ModeCnnEnsemble(nets).eval()
    d = generate_windows(50, np.random.default_rng(10), window=12)
    feats = window_features(normalise_windows(d.fixes_m)[0])
    with torch.inference_mode():
        got = torch.softmax(ens(feats), -1)
        want = torch.stack([torch.softmax(n(feats), -1) for n in nets]).mean(0)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError):
        ModeCnnEnsemble(nets[:1])
    with pytest.raises(ValueError):
        NetConfig(cnn_members=0)
