"""The particle filter's numba kernels against the plain numpy expressions they replace.

Each kernel of :mod:`gcs_loc.estimation.particle_kernels` that took over a numpy formulation
(the likelihood accumulation, the tempering ESS, the weights' normalisation, the motion model
with its speed cap and region test, the column gather, the per-label moments)
must give what the numpy code gives, to rounding: the fused sums and the polynomial ``ln`` and
``exp`` round differently, nothing else may differ.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_loc.estimation.particle import Region, _median
from gcs_loc.estimation.particle_kernels import (
    accumulate_groups,
    label_moments,
    label_points,
    log_evidence,
    normalise_weights,
    propagate_cv,
    sq_dist_rows,
    take_columns,
    tempered_ess,
)

LN2PI = math.log(2.0 * math.pi)


def _accumulate_reference(state, gamma, t_ref, g, sigma0_sq, alpha, c):
    """The module docstring's formulas, numpy over particles × groups."""
    ux, uy, h2, tg, n, s1, s2, tau, col = g
    dt = tg[None, :] - t_ref
    dx = state[0][:, None] + state[2][:, None] * dt - ux
    dy = state[1][:, None] + state[3][:, None] * dt - uy
    d = np.sqrt(np.maximum(dx * dx + dy * dy + h2, 1.0))
    pl = 10.0 * gamma[:, None] * np.log10(d)
    var = sigma0_sq * d ** alpha
    w = tau / var
    S, T, Q = (np.zeros((c, state.shape[1])) for _ in range(3))
    for j in range(c):
        sel = col == j
        S[j] = np.sum(n[sel] * w[:, sel], axis=1)
        T[j] = np.sum(w[:, sel] * (s1[sel] + n[sel] * pl[:, sel]), axis=1)
        Q[j] = np.sum(w[:, sel] * (s2[sel] + 2.0 * pl[:, sel] * s1[sel]
                                   + n[sel] * pl[:, sel] ** 2), axis=1)
    L = np.sum(-0.5 * tau * n * np.log(2.0 * np.pi * var), axis=1)
    return S, T, Q, L


@pytest.mark.parametrize("alpha", [1.0, 0.0, 1.7])
def test_accumulate_groups_is_the_docstrings_sum(alpha) -> None:
    rng = np.random.default_rng(3)
    n_p, n_g, c = 1237, 9, 3  # N not a multiple of the kernel's block
    state = np.ascontiguousarray(np.stack([rng.uniform(-3000, 3000, n_p),
                                           rng.uniform(-3000, 3000, n_p),
                                           rng.normal(0, 2, n_p), rng.normal(0, 2, n_p)]))
    state[:2, :5] = 0.0  # under a group at zero altitude: the range's 1 m floor
    gamma = rng.uniform(2.0, 4.0, n_p)
    g = (rng.uniform(-500, 500, n_g), rng.uniform(-500, 500, n_g),
         np.where(np.arange(n_g) == 0, 0.0, rng.uniform(0, 1e4, n_g)), rng.uniform(0, 60, n_g),
         rng.integers(1, 60, n_g).astype(float), rng.normal(-60, 5, n_g) * 20,
         rng.uniform(7e4, 8e4, n_g) * 20, rng.uniform(0.2, 1.0, n_g),
         (np.arange(n_g) % c).astype(np.int64))
    g[0][0], g[1][0] = 0.0, 0.0
    ref = _accumulate_reference(state, gamma, 5.0, g, 0.0169, alpha, c)
    base = [rng.normal(size=(c, n_p)) for _ in range(3)] + [rng.normal(size=n_p)]
    got = [np.full_like(b, np.nan) for b in base]
    accumulate_groups(state, gamma, 5.0, *g, 0.0169, alpha, *base, *got)
    for r, a, b in zip(ref, got, base, strict=True):  # the kernel adds to what was there
        np.testing.assert_allclose(a - b, r, rtol=1e-10, atol=1e-9 * np.abs(r).max())
    same = [b.copy() for b in base]  # inputs as outputs: added in place
    accumulate_groups(state, gamma, 5.0, *g, 0.0169, alpha, *same, *same)
    for a, b in zip(same, got, strict=True):
        np.testing.assert_array_equal(a, b)


def _ess_reference(logw):
    w = np.exp(logw - logw.max())
    return float(w.sum() ** 2 / np.sum(w * w))


@pytest.mark.parametrize("beta", [0.0, 0.01, 0.3, 1.0])
def test_tempered_ess_is_numpys(beta) -> None:
    rng = np.random.default_rng(4)
    logw = rng.normal(0.0, 2.0, 5000)
    logw[:7] = -np.inf  # particles outside the region
    inc = rng.normal(-300.0, 40.0, 5000)
    assert tempered_ess(logw, inc, beta) == pytest.approx(_ess_reference(logw + beta * inc),
                                                          rel=1e-12)


def test_normalise_weights_gives_numpys_weights_and_ess() -> None:
    rng = np.random.default_rng(5)
    logw = rng.normal(-1e4, 5.0, 5000)
    logw[10:20] = -np.inf
    out = np.empty(5000)
    ess = normalise_weights(logw, out)
    ref = np.exp(logw - logw.max())
    ref /= ref.sum()
    np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-300)
    assert np.all(out[10:20] == 0.0)
    assert ess == pytest.approx(1.0 / np.sum(ref * ref), rel=1e-12)


def test_propagate_cv_is_the_numpy_motion_cap_and_region_test() -> None:
    rng = np.random.default_rng(7)
    n = 4000
    region = Region([[0.0, 0.0], [1000.0, 0.0], [1000.0, 800.0], [400.0, 400.0], [0.0, 800.0]])
    state = np.column_stack([rng.uniform(-50, 1050, n), rng.uniform(-50, 850, n),
                             rng.normal(0, 8, n), rng.normal(0, 8, n)])
    static = rng.random(n) < 0.3
    state[static, 2:] = 0.0
    eps = rng.standard_normal((n, 2))
    dt, sd, vmax = 30.0, 0.05, 15.0
    a = sd * eps
    a[static] = 0.0
    ref = state.copy()
    ref[:, :2] += ref[:, 2:] * dt + 0.5 * a * dt * dt
    v = ref[:, 2:] + a * dt
    speed = np.hypot(v[:, 0], v[:, 1])
    ref[:, 2:] = v * np.minimum(1.0, vmax / np.maximum(speed, 1e-12))[:, None]
    out = np.empty(n, dtype=bool)
    k = propagate_cv(state, static, eps, dt, sd, vmax, region.polygon_m, out)
    np.testing.assert_allclose(state, ref, rtol=1e-13, atol=1e-9)
    np.testing.assert_array_equal(out, ~region.contains(ref[:, :2]))
    assert k == int(out.sum()) and 0 < k < n
    assert np.all(state[static, 2:] == 0.0)


def test_take_columns_is_np_take() -> None:
    rng = np.random.default_rng(8)
    a = rng.normal(size=(5, 3000))
    idx = np.sort(rng.integers(0, 3000, 3000))
    out = np.empty_like(a)
    take_columns(a, idx, out)
    np.testing.assert_array_equal(out, np.take(a, idx, axis=1))


def test_label_moments_are_each_labels_weighted_mean_and_covariance() -> None:
    rng = np.random.default_rng(9)
    n, d, n_lab = 6000, 4, 4
    x = rng.normal(size=(n, d)) * [3.0, 1.0, 0.2, 0.1] + [2000.0, -1500.0, 1.0, 0.0]
    w = rng.uniform(0.0, 1.0, n)
    labels = rng.integers(0, n_lab - 1, n).astype(np.int64)  # the last label has no point
    wsum, mean, cov = np.empty(n_lab), np.empty((n_lab, d)), np.empty((n_lab, d, d))
    label_moments(x, w, labels, n_lab, wsum, mean, cov)
    for k in range(n_lab - 1):
        sel = labels == k
        assert wsum[k] == pytest.approx(w[sel].sum(), rel=1e-12)
        np.testing.assert_allclose(mean[k], np.average(x[sel], axis=0, weights=w[sel]),
                                   rtol=1e-12)
        np.testing.assert_allclose(cov[k], np.cov(x[sel].T, aweights=w[sel], bias=True),
                                   rtol=1e-9, atol=1e-12)
    assert wsum[-1] == 0.0 and np.all(np.isnan(mean[-1])) and np.all(np.isnan(cov[-1]))


def _log_evidence_reference(S, T, Q, L, n_eff, offset_sd, p0_sd, mu0, sigma_unknown, dof):
    """The estimator's former numpy ``_log_evidence``."""
    if offset_sd > 0:
        lam = 1.0 / offset_sd ** 2
        f = lam / (S + lam)
        A, B = np.sum(S * f, axis=0), np.sum(T * f, axis=0)
        C = np.sum(Q - T * T / (S + lam), axis=0)
        logdet = np.sum(np.log1p(S / lam), axis=0)
    else:
        A, B, C = S.sum(axis=0), T.sum(axis=0), Q.sum(axis=0)
        logdet = np.zeros(S.shape[1])
    if p0_sd > 0:
        lam0 = 1.0 / p0_sd ** 2
        R = C + lam0 * mu0 * mu0 - (B + lam0 * mu0) ** 2 / (A + lam0)
        logdet = logdet + np.log1p(A / lam0)
    else:
        R = C - 2.0 * mu0 * B + mu0 * mu0 * A
    R = np.maximum(R, 0.0)
    if sigma_unknown:
        a0 = b0 = 0.5 * dof
        return -0.5 * logdet - (a0 + 0.5 * n_eff) * np.log(b0 + 0.5 * R) + L, R
    return -0.5 * R - 0.5 * logdet + L, R


@pytest.mark.parametrize("offset_sd", [0.0, 3.0])
@pytest.mark.parametrize("p0_sd", [0.0, 10.0])
@pytest.mark.parametrize("sigma_unknown", [False, True])
def test_log_evidence_is_the_numpy_formula(offset_sd, p0_sd, sigma_unknown) -> None:
    rng = np.random.default_rng(10)
    c, n, mu0, n_eff, dof = 4, 3000, 30.0, 240.0, 4.0
    # statistics of real residuals: S = Σ w, T = Σ w x, Q = Σ w x² with x ≈ p0 + offset
    S = rng.uniform(0.0, 20.0, (c, n))
    S[:, :3] = 0.0  # a drone not heard yet
    x = rng.normal(28.0, 2.0, (c, n))
    T = S * x
    Q = S * x * x + rng.uniform(0.0, 50.0, (c, n))
    L = rng.normal(-500.0, 10.0, n)
    lam = 1.0 / offset_sd ** 2 if offset_sd > 0 else np.inf
    lam0 = 1.0 / p0_sd ** 2 if p0_sd > 0 else 0.0
    shape, b0 = (0.5 * dof + 0.5 * n_eff, 0.5 * dof) if sigma_unknown else (0.0, 0.0)
    ev, R = np.empty(n), np.empty(n)
    log_evidence(S, T, Q, L, lam, mu0, lam0, shape, b0, ev, R)
    ev_ref, r_ref = _log_evidence_reference(S, T, Q, L, n_eff, offset_sd, p0_sd, mu0,
                                            sigma_unknown, dof)
    scale = np.abs(Q).sum(axis=0)  # R is a difference of terms this large
    assert np.all(np.abs(R - r_ref) <= 1e-12 * scale)
    assert np.all(np.abs(ev - ev_ref) <= 1e-12 * (scale + np.abs(ev_ref)))


def test_median_is_numpys() -> None:
    rng = np.random.default_rng(11)
    for k in (1, 2, 3, 10, 59, 60):
        x = rng.normal(-60.0, 5.0, k)
        x[: k // 3] = np.round(x[: k // 3])  # ties
        assert _median(x) == float(np.median(x))


def test_sq_dist_rows_is_numpys_bit_for_bit() -> None:
    rng = np.random.default_rng(12)
    state = rng.uniform(-4000.0, 6000.0, (3000, 4))
    c = rng.uniform(0.0, 3000.0, (5, 2))
    out = np.empty((5, 3000))
    sq_dist_rows(state, c, out)
    ref = (state[None, :, 0] - c[:, None, 0]) ** 2 + (state[None, :, 1] - c[:, None, 1]) ** 2
    np.testing.assert_array_equal(out, ref)


def test_label_points_is_a_lookup_and_a_bincount() -> None:
    rng = np.random.default_rng(13)
    cell_label = rng.integers(0, 4, 50).astype(np.int32)  # ndimage.label's dtype
    flat = rng.integers(0, 50, 3000).astype(np.int64)
    w = rng.uniform(0.0, 1.0, 3000)
    lab_of, lab_w = np.empty(3000, dtype=np.int64), np.empty(5)
    label_points(flat, cell_label, w, lab_of, lab_w)
    np.testing.assert_array_equal(lab_of, cell_label[flat])
    np.testing.assert_allclose(lab_w, np.bincount(cell_label[flat], weights=w, minlength=5),
                               rtol=1e-13)
