"""The FIM/CRLB of the RSS model against independent numeric checks (issue 2, item 4)."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_loc.rss import LogDistanceRssModel, slant_geometry

MODELS = {
    "alpha1": LogDistanceRssModel(p0_dbm=30.0, gamma=2.5, alpha=1.0, sigma0_db=0.13),
    "alpha2-gamma3": LogDistanceRssModel(p0_dbm=10.0, gamma=3.2, alpha=2.0, sigma0_db=0.01),
    "alpha0": LogDistanceRssModel(p0_dbm=-5.0, gamma=2.0, alpha=0.0, sigma0_db=3.0),
}


def _random_geometry(rng: np.random.Generator, m: int, altitude: bool):
    target = rng.uniform(-500, 500, 2)
    uav_xy = target + rng.uniform(-1500, 1500, (m, 2))
    if altitude:
        return np.column_stack([uav_xy, rng.uniform(50, 200, m)]), target
    return uav_xy, target


def _mc_score_fim(model, uav, target, unknown_p0, rng, n=100_000, h=1e-3):
    """E[score scoreᵀ] with the score taken by central differences of the log-likelihood."""
    rss = model.simulate(np.broadcast_to(uav, (n,) + uav.shape), np.broadcast_to(target, (n, 2)), rng)
    theta0 = np.append(target, model.p0_dbm) if unknown_p0 else target.copy()
    scores = np.empty((n, theta0.size))
    for j in range(theta0.size):
        step = np.zeros_like(theta0)
        step[j] = h
        lls = []
        for sgn in (+1, -1):
            th = theta0 + sgn * step
            p0 = th[2] if unknown_p0 else None
            lls.append(model.log_likelihood(rss, uav, th[:2], p0_dbm=p0))
        scores[:, j] = (lls[0] - lls[1]) / (2 * h)
    return scores.T @ scores / n


@pytest.mark.parametrize("unknown_p0", [False, True], ids=["known-p0", "unknown-p0"])
@pytest.mark.parametrize("altitude", [False, True], ids=["2d", "slant"])
@pytest.mark.parametrize("mname", list(MODELS))
def test_fim_matches_monte_carlo_score_outer_product(mname, altitude, unknown_p0):
    model = MODELS[mname]
    rng = np.random.default_rng(hash((mname, altitude, unknown_p0)) % 2**32)
    uav, target = _random_geometry(rng, 5, altitude)
    j_mc = _mc_score_fim(model, uav, target, unknown_p0, rng)
    j = model.fim(uav, target, unknown_p0=unknown_p0)
    rel = np.linalg.norm(j_mc - j) / np.linalg.norm(j)
    assert rel < 0.02, f"FIM vs Monte Carlo: relative Frobenius error {rel:.4f}"
    # and the bound itself (trace of the position block of the inverse)
    tr_mc = np.trace(np.linalg.inv(j_mc)[:2, :2])
    tr = model.a_criterion(uav, target, unknown_p0=unknown_p0)
    assert abs(tr_mc - tr) / tr < 0.02


def _expected_loglik(model, uav, theta, theta0, unknown_p0):
    """E_{r ~ p(.;θ0)} log p(r; θ), in closed form, from mean_dbm/var_db2 only."""
    d0, _ = slant_geometry(uav, theta0[:2])
    d, _ = slant_geometry(uav, theta[:2])
    p00 = theta0[2] if unknown_p0 else model.p0_dbm
    p0 = theta[2] if unknown_p0 else model.p0_dbm
    mu0, var0 = model.mean_dbm(d0, p00), model.var_db2(d0)
    mu, var = model.mean_dbm(d, p0), model.var_db2(d)
    return -0.5 * np.sum((var0 + (mu0 - mu) ** 2) / var + np.log(2 * np.pi * var))


@pytest.mark.parametrize("unknown_p0", [False, True], ids=["known-p0", "unknown-p0"])
@pytest.mark.parametrize("mname", list(MODELS))
def test_fim_is_minus_expected_hessian_by_finite_differences(mname, unknown_p0):
    model = MODELS[mname]
    rng = np.random.default_rng(11)
    for _ in range(5):
        uav, target = _random_geometry(rng, int(rng.integers(3, 8)), bool(rng.integers(0, 2)))
        theta0 = np.append(target, model.p0_dbm) if unknown_p0 else target
        n = theta0.size
        h = np.array([0.5, 0.5, 0.01])[:n]
        hess = np.empty((n, n))

        def f(t, uav=uav, theta0=theta0):
            return _expected_loglik(model, uav, t, theta0, unknown_p0)

        for a in range(n):
            for b in range(n):
                ea, eb = np.eye(n)[a] * h[a], np.eye(n)[b] * h[b]
                hess[a, b] = (
                    f(theta0 + ea + eb) - f(theta0 + ea - eb) - f(theta0 - ea + eb) + f(theta0 - ea - eb)
                ) / (4 * h[a] * h[b])
        j = model.fim(uav, target, unknown_p0=unknown_p0)
        np.testing.assert_allclose(j, -hess, rtol=1e-4, atol=1e-6 * np.abs(j).max())


@pytest.mark.parametrize("m", [3, 4, 5, 8])
def test_equal_range_optimum_has_closed_form(m):
    """At equal range d, trace J⁻¹ ≥ 4/(M c(d)), with equality for evenly spread doubled bearings."""
    model = MODELS["alpha1"]
    d = 800.0
    kappa = 10 * model.gamma / np.log(10)
    c = (kappa**2 / (model.sigma0_db**2 * d**model.alpha) + model.alpha**2 / 2) / d**2
    target = np.array([120.0, -40.0])
    phi = 0.3 + np.arange(m) * np.pi / m  # doubled bearings 2φ evenly over 2π
    uav = target - d * np.column_stack([np.cos(phi), np.sin(phi)])
    best = model.a_criterion(uav, target)
    assert best == pytest.approx(4 / (m * c), rel=1e-9)
    rng = np.random.default_rng(m)
    phis = rng.uniform(0, 2 * np.pi, (2000, m))
    uavs = target - d * np.stack([np.cos(phis), np.sin(phis)], axis=-1)
    others = model.a_criterion(uavs, target)
    assert np.all(others >= best * (1 - 1e-9))
    assert np.min(others) < best * 1.05  # the bound is approached, so it is the optimum


def test_batched_matches_loop():
    model = MODELS["alpha1"]
    rng = np.random.default_rng(3)
    uav = rng.uniform(-1000, 1000, (4, 6, 5, 3))
    target = rng.uniform(-300, 300, (4, 6, 2))
    batched = model.a_criterion(uav, target, unknown_p0=True)
    for i in range(4):
        for j in range(6):
            full = np.linalg.inv(model.fim(uav[i, j], target[i, j], unknown_p0=True))
            assert batched[i, j] == pytest.approx(np.trace(full[:2, :2]), rel=1e-8)
    crlb = model.crlb(uav, target)
    assert crlb.shape == (4, 6, 2, 2)
    np.testing.assert_allclose(crlb[1, 2], np.linalg.inv(model.fim(uav[1, 2], target[1, 2])), rtol=1e-9)


@pytest.mark.parametrize(
    "case",
    ["collinear", "single-drone", "two-drones-unknown-p0", "drone-above-target-alone",
     "drone-on-target-2d", "all-at-one-point"],
)
@pytest.mark.parametrize("unknown_p0", [False, True], ids=["known-p0", "unknown-p0"])
def test_degenerate_geometry_is_inf_never_nan(case, unknown_p0):
    model = MODELS["alpha1"]
    target = np.array([10.0, 20.0])
    uav = {
        "collinear": np.array([[10.0 + k * 100, 20.0 + k * 50] for k in (-2, -1, 1, 3)]),
        "single-drone": np.array([[500.0, 0.0, 100.0]]),
        "two-drones-unknown-p0": np.array([[500.0, 0.0], [0.0, 600.0]]),
        "drone-above-target-alone": np.array([[10.0, 20.0, 120.0]]),
        "drone-on-target-2d": np.array([[10.0, 20.0], [300.0, 20.0], [10.0, 400.0]]),
        "all-at-one-point": np.array([[300.0, 300.0]] * 4),
    }[case]
    with np.errstate(all="raise"):
        crlb = model.crlb(uav, target, unknown_p0=unknown_p0)
        tr = model.a_criterion(uav, target, unknown_p0=unknown_p0)
        j = model.fim(uav, target, unknown_p0=unknown_p0)
    assert not np.any(np.isnan(crlb)) and not np.isnan(tr) and np.all(np.isfinite(j))
    expect_inf = case in ("collinear", "single-drone", "drone-above-target-alone", "all-at-one-point")
    if case == "two-drones-unknown-p0":
        # Not singular: the variance σ0²d^α also carries range information, so two drones give
        # rank 4 ≥ 3. The nuisance p0 can only raise the bound above the known-p0 one.
        assert tr >= model.a_criterion(uav, target) * (1 - 1e-12)
    if expect_inf:
        assert tr == np.inf
    else:
        assert np.isfinite(tr) and tr > 0


def test_drone_above_target_with_others_is_finite():
    model = MODELS["alpha1"]
    target = np.array([0.0, 0.0])
    uav = np.array([[0.0, 0.0, 100.0], [400.0, 0.0, 100.0], [0.0, 500.0, 100.0], [-300, -300, 100.0]])
    for unknown in (False, True):
        tr = model.a_criterion(uav, target, unknown_p0=unknown)
        assert np.isfinite(tr) and tr > 0
    # the drone overhead adds no position information in the known-p0 case
    assert model.a_criterion(uav, target) == pytest.approx(model.a_criterion(uav[1:], target))


def test_simulate_moments_and_shapes():
    model = MODELS["alpha1"]
    rng = np.random.default_rng(5)
    uav = np.array([[0.0, 0.0, 100.0], [900.0, 0.0, 100.0]])
    target = np.array([300.0, 400.0])
    r = model.simulate(np.broadcast_to(uav, (200_000, 2, 3)), target, rng)
    assert r.shape == (200_000, 2)
    d = np.sqrt(np.sum((uav[:, :2] - target) ** 2, axis=1) + 100.0**2)
    np.testing.assert_allclose(r.mean(axis=0), 30 - 25 * np.log10(d), atol=0.05)
    np.testing.assert_allclose(r.std(axis=0), 0.13 * np.sqrt(d), rtol=0.01)
    with pytest.raises(TypeError):
        model.simulate(uav, target, rng=np.random.RandomState(0))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "kwargs", [{"gamma": 0.0}, {"sigma0_db": -1.0}, {"alpha": -0.5}, {"p0_dbm": float("nan")}]
)
def test_model_rejects_bad_parameters(kwargs):
    with pytest.raises(ValueError):
        LogDistanceRssModel(**kwargs)
