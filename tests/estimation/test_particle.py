"""Independent numeric checks of the Rao-Blackwellised particle filter (issue 14).

Every reference here is computed from the model itself (docs/contracts.md §7.1, the module
docstring of ``gcs_loc.estimation.particle``)::

    r = p0 + b_j − 10 γ log10 d + e,   e ~ N(0, s² σ0² d^α)

with this file's own code: an exact posterior on a grid (p0 and offsets integrated by
quadrature), the marginal likelihood as a multivariate normal / Student-t with the marginal
covariance ``σ²I + s0² 11ᵀ + sb² (same drone)``, and hand-computed ellipses and CEP50s. None of
the filter's own numerics is reused for a reference.

Each drone sits still during a tick (and may move between ticks), so the filter's grouping of
consecutive samples (``chunk_samples``) is exact.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from scipy.special import logsumexp

from gcs_loc.estimation.base import TickBatch
from gcs_loc.estimation.particle import (
    ChannelPrior,
    ParticleSettings,
    RaoBlackwellParticleEstimator,
    Region,
    group_batch,
)
from gcs_loc.estimation.posterior import cep50_m, ellipse_of, find_modes, weighted_moments

P0_DBM, GAMMA, ALPHA, SIGMA0_DB = 30.0, 2.5, 1.0, 0.13
TICK_S = 60.0


# ---------------------------------------------------------------------------------- helpers
def _tick(t0_s: float, uav_m: np.ndarray, truth_m: np.ndarray, rng: np.random.Generator, *,
          k: int = 10, p0_dbm: float = P0_DBM, gamma: float = GAMMA, alpha: float = ALPHA,
          sigma0_db: float = SIGMA0_DB, offsets_db: np.ndarray | None = None) -> TickBatch:
    """One tick: drone j (sysid j + 1) at ``uav_m[j]`` (M, 3) hears ``k`` samples, 1 s apart."""
    m = uav_m.shape[0]
    sysid = np.repeat(np.arange(1, m + 1), k)
    u = np.repeat(uav_m, k, axis=0)
    t_s = t0_s + np.tile(np.arange(k, dtype=float), m) + 0.01 * (sysid - 1)
    d_m = np.sqrt(np.sum((u[:, :2] - truth_m) ** 2, axis=1) + u[:, 2] ** 2)
    b = np.zeros(m) if offsets_db is None else np.asarray(offsets_db, float)
    rss = (p0_dbm + b[sysid - 1] - 10.0 * gamma * np.log10(d_m)
           + rng.normal(0.0, 1.0, d_m.size) * sigma0_db * np.sqrt(d_m ** alpha))
    return TickBatch(t0_s, t0_s + TICK_S, sysid.astype(np.int64), t_s, rss, u)


def _ring(centre_m, radii_m, phase_rad: float, alt_m: float = 100.0) -> np.ndarray:
    """Drones (M, 3) on circles of ``radii_m`` about ``centre_m``, evenly spread in angle."""
    radii = np.asarray(radii_m, float)
    ang = phase_rad + 2.0 * np.pi * np.arange(radii.size) / radii.size
    return np.column_stack([centre_m[0] + radii * np.cos(ang), centre_m[1] + radii * np.sin(ang),
                            np.full(radii.size, alt_m)])


def _static_settings(n: int, **kw) -> ParticleSettings:
    """A static emitter, no injection, every sample kept: the filter's target is the exact
    posterior of the uniform prior times the samples' likelihood."""
    base = dict(n_particles=n, accel_sd_mps2=0.0, speed_prior_sd_mps=1e-9, inject_fraction=0.0,
                outlier_mad=0.0)
    base.update(kw)
    return ParticleSettings(**base)


def _drone_sums(batches, x, y):
    """Per drone: (A, B, C) = Σ w, Σ w y, Σ w y² of the residuals y = r + 10γ log10 d over the
    grid points (x, y), w = 1/(σ0² d^α), and Σ −½ ln(2π σ²)."""
    sums: dict[int, list[np.ndarray]] = {}
    const = np.zeros_like(x)
    for b in batches:
        for k in range(b.n):
            d = np.sqrt((x - b.uav_m[k, 0]) ** 2 + (y - b.uav_m[k, 1]) ** 2 + b.uav_m[k, 2] ** 2)
            var = SIGMA0_DB ** 2 * d ** ALPHA
            res = b.rss_dbm[k] + 10.0 * GAMMA * np.log10(d)
            acc = sums.setdefault(int(b.sysid[k]), [np.zeros_like(x) for _ in range(3)])
            acc[0] += 1.0 / var
            acc[1] += res / var
            acc[2] += res * res / var
            const += -0.5 * np.log(2.0 * np.pi * var)
    return sums, const


def _log_quad(a, b, c, prior_mean, prior_sd, shift=0.0, nodes=41):
    """log ∫ exp(−½ (c − 2 (shift + v) b + (shift + v)² a)) N(v; prior_mean, prior_sd²) dv by
    a rectangle rule on ``nodes`` points spanning ±8 sd of the integrand about its peak."""
    prec = a + 1.0 / prior_sd ** 2
    peak = (b - shift * a + prior_mean / prior_sd ** 2) / prec
    half = 8.0 / np.sqrt(prec)
    z = np.linspace(-1.0, 1.0, nodes)
    v = peak[..., None] + half[..., None] * z
    p = shift + v
    logf = (-0.5 * (c[..., None] - 2.0 * p * b[..., None] + p * p * a[..., None])
            - 0.5 * ((v - prior_mean) / prior_sd) ** 2 - np.log(prior_sd * np.sqrt(2.0 * np.pi)))
    return logsumexp(logf, axis=-1) + np.log(2.0 * half / (nodes - 1))


def _grid_loglik(batches, x, y, *, p0_sd_db=0.0, p0_mean_dbm=P0_DBM, offset_sd_db=0.0):
    sums, const = _drone_sums(batches, x, y)
    if offset_sd_db > 0:  # p0 known, each drone's offset integrated on its own
        return const + sum(_log_quad(a, b, c, 0.0, offset_sd_db, shift=p0_mean_dbm)
                           for a, b, c in sums.values())
    a, b, c = (sum(s[i] for s in sums.values()) for i in range(3))
    if p0_sd_db > 0:
        return const + _log_quad(a, b, c, p0_mean_dbm, p0_sd_db)
    return const - 0.5 * (c - 2.0 * p0_mean_dbm * b + p0_mean_dbm ** 2 * a)


def _grid_posterior(loglik, lo_m, hi_m):
    """Mean (2,) and covariance (2, 2) of the posterior ∝ exp(loglik) over the box: a 20 m
    grid finds the support, a 240 × 240 grid over it gives the moments."""
    xs, ys = (np.arange(lo + 10.0, hi, 20.0) for lo, hi in zip(lo_m, hi_m, strict=True))
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    ll = loglik(X, Y)
    sel = ll >= ll.max() - 30.0
    box_lo = np.array([X[sel].min(), Y[sel].min()]) - 40.0
    box_hi = np.array([X[sel].max(), Y[sel].max()]) + 40.0
    xs, ys = (np.linspace(a, b, 240) for a, b in zip(box_lo, box_hi, strict=True))
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    ll = loglik(X, Y)
    w = np.exp(ll - ll.max()).ravel()
    w /= w.sum()
    pts = np.column_stack([X.ravel(), Y.ravel()])
    mean = w @ pts
    dev = pts - mean
    return mean, (dev * w[:, None]).T @ dev


# ------------------------------------------------------------ 1. posterior vs exact grid
TRUTH_1 = np.array([150.0, -80.0])
REGION_1 = Region.box([-1000.0, -1000.0], [1000.0, 1000.0])


@pytest.mark.slow
@pytest.mark.parametrize("case", [
    "known", "p0-unknown",
    pytest.param("offsets", marks=pytest.mark.xfail(strict=True, reason=(
        "known approximation: a regularisation move keeps its parent's channel statistics "
        "(computed along the parent's path), which biases the per-drone-offset posterior by "
        "~0.2 sd and inflates its variance ~12 %; rejuvenation (mcmc_steps) re-evaluates the "
        "moved particle's history and mends it (the test below; docs/estimation.md)"))),
])
def test_posterior_matches_the_exact_grid_posterior(case):
    """Static emitter, 4 drones (moved between ticks), 4 ticks: the particle posterior's mean
    and covariance against the exact posterior on a grid, averaged over 5 filter seeds (the
    average's Monte Carlo sd is about 0.02 posterior sd): mean within 0.08 sd, variances
    within 20 %."""
    _check_against_grid(case, _static_settings(20000))


@pytest.mark.slow
@pytest.mark.parametrize("case", ["known", "p0-unknown", "offsets"])
def test_rejuvenated_posterior_matches_the_exact_grid_posterior(case):
    """The same with every particle static and 2 Metropolis-Hastings moves a tick judged by
    the whole history (``mcmc_steps``), every particle moved (``mcmc_max_particles`` = N): the
    moves keep the exact posterior, and re-scoring each particle on its own history mends the
    offsets case that plain regularisation biases. (With the default cap of 4000 of the 20,000
    particles a tick, the offsets case keeps part of the bias.)"""
    _check_against_grid(case, _static_settings(20000, static_fraction=1.0, mcmc_steps=2,
                                               mcmc_max_particles=20000))


def _check_against_grid(case: str, settings: ParticleSettings) -> None:
    rng = np.random.default_rng(101)
    offsets = np.array([1.5, -2.0, 0.5, 2.5]) if case == "offsets" else None
    batches = [_tick(t * TICK_S, _ring(TRUTH_1, [420.0, 560.0, 700.0, 480.0], 0.4 + 0.7 * t),
                     TRUTH_1, rng, offsets_db=offsets) for t in range(4)]
    kw = {"known": {}, "p0-unknown": {"p0_sd_db": 4.0, "p0_mean_dbm": 28.0},
          "offsets": {"offset_sd_db": 2.0}}[case]
    mean_ref, cov_ref = _grid_posterior(lambda X, Y: _grid_loglik(batches, X, Y, **kw),
                                        REGION_1.lo_m, REGION_1.hi_m)
    channel = ChannelPrior(p0_dbm=kw.get("p0_mean_dbm", P0_DBM), p0_sd_db=kw.get("p0_sd_db", 0.0),
                           gamma=GAMMA, alpha=ALPHA, sigma0_db=SIGMA0_DB,
                           offset_sd_db=kw.get("offset_sd_db", 0.0))
    means, covs = [], []
    for seed in range(5):
        est = RaoBlackwellParticleEstimator(REGION_1, channel, settings,
                                            np.random.default_rng(seed))
        for b in batches:
            est.estimate(b)
        assert settings.mcmc_steps == 0 or est.mcmc_accepted > 0
        means.append(est.last.mean_m)
        covs.append(est.last.cov_m2)
    mean_pf, cov_pf = np.mean(means, axis=0), np.mean(covs, axis=0)
    sd_ref = np.sqrt(np.diag(cov_ref))
    z = (mean_pf - mean_ref) / sd_ref
    ratio = np.diag(cov_pf) / np.diag(cov_ref)
    rho_pf = cov_pf[0, 1] / np.sqrt(cov_pf[0, 0] * cov_pf[1, 1])
    rho_ref = cov_ref[0, 1] / (sd_ref[0] * sd_ref[1])
    report = (f"{case}: grid mean {mean_ref.round(2)} sd {sd_ref.round(2)}; filter mean "
              f"{mean_pf.round(2)} (offset {z.round(3)} sd), var ratio {ratio.round(3)}, "
              f"corr {rho_pf:.3f} vs {rho_ref:.3f}")
    assert 5.0 < sd_ref.min() and sd_ref.max() < 200.0, report  # a case worth comparing
    assert np.all(np.abs(z) <= 0.08), report
    assert np.all((0.8 <= ratio) & (ratio <= 1.2)), report
    assert abs(rho_pf - rho_ref) <= 0.1, report


# ------------------------------------------------------------ 2. log-evidence
def _fixed_cloud(channel: ChannelPrior, batches, rng, n: int = 40):
    """An estimator whose n particles sit at chosen positions (velocity 0, γ per particle) and
    whose statistics hold ``batches``; returns it, the positions, γ and the samples used."""
    est = RaoBlackwellParticleEstimator(REGION_1, channel, _static_settings(n), rng)
    est._init_cloud(batches[0].t_start_s)
    pos = TRUTH_1 + rng.uniform(-400.0, 400.0, (n, 2))
    est.state[:, :2] = pos
    est.state[:, 2:] = 0.0
    est.gamma = rng.uniform(2.1, 2.9, n)
    n_total = 0.0
    for b in batches:
        g = group_batch(b, 10, 0.0)
        est._ensure_columns(g.sysid)
        est.S, est.T, est.Q, est.L = est._stats_after(g, np.ones(g.size))
        n_total += float(g.n.sum())
    return est, pos, est.gamma.copy(), n_total


@pytest.mark.parametrize("sigma_unknown", [False, True], ids=["sigma-known", "sigma-unknown"])
@pytest.mark.parametrize("offset_sd_db", [0.0, 2.0], ids=["no-offsets", "offsets"])
@pytest.mark.parametrize("p0_sd_db", [0.0, 5.0], ids=["p0-known", "p0-unknown"])
def test_log_evidence_is_the_marginal_likelihood(p0_sd_db, offset_sd_db, sigma_unknown):
    """_log_evidence − (multivariate normal / Student-t marginal) is one constant for all
    particles. With the noise scale unknown, p0 and the offsets scale with s (normal-inverse-
    gamma prior, s² ~ IG(ν/2, ν/2)): y ~ t_ν(μ, Σ) with the same Σ."""
    rng = np.random.default_rng(7)
    offsets = np.array([1.0, -1.5, 0.7])
    batches = [_tick(t * TICK_S, _ring(TRUTH_1, [400.0, 600.0, 800.0], 0.2 + t), TRUTH_1, rng,
                     k=6, offsets_db=offsets, p0_dbm=31.0) for t in range(2)]
    channel = ChannelPrior(p0_dbm=29.0, p0_sd_db=p0_sd_db, gamma=GAMMA, gamma_sd=0.3,
                           alpha=ALPHA, sigma0_db=SIGMA0_DB, sigma_unknown=sigma_unknown,
                           sigma_prior_dof=5.0, offset_sd_db=offset_sd_db)
    est, pos, gam, n_total = _fixed_cloud(channel, batches, rng)
    le, _ = est._log_evidence(est.S, est.T, est.Q, est.L, n_total)

    r = np.concatenate([b.rss_dbm for b in batches])
    u = np.concatenate([b.uav_m for b in batches])
    sid = np.concatenate([b.sysid for b in batches])
    same = (sid[:, None] == sid[None, :]).astype(float)
    ref = np.empty(pos.shape[0])
    for i in range(pos.shape[0]):
        d = np.sqrt(np.sum((u[:, :2] - pos[i]) ** 2, axis=1) + u[:, 2] ** 2)
        mu = 29.0 - 10.0 * gam[i] * np.log10(d)
        cov = np.diag(SIGMA0_DB ** 2 * d ** ALPHA) + p0_sd_db ** 2 + offset_sd_db ** 2 * same
        if sigma_unknown:
            ref[i] = stats.multivariate_t(loc=mu, shape=cov, df=5.0).logpdf(r)
        else:
            ref[i] = stats.multivariate_normal(mean=mu, cov=cov).logpdf(r)
    diff = le - ref
    assert np.ptp(ref) > 20.0  # the particles are told apart by the data
    assert np.ptp(diff) < 1e-6 * np.ptp(ref), f"spread of the difference {np.ptp(diff):.3g}"


# ------------------------------------------------------------ 3. channel recovery
@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_channel_estimates_recover_the_simulated_channel(seed):
    """p0, γ, offsets and σ0 unknown; 4 drones circling the emitter, each sweeping its range
    over 250–1000 m (so that γ shows within each drone's samples, whatever its offset)."""
    rng = np.random.default_rng(1000 + seed)
    truth = np.array([-120.0, 240.0])
    p0_true, gamma_true, sigma0_true = 27.0, 2.8, 0.10
    offsets_true = rng.normal(0.0, 2.0, 4)
    channel = ChannelPrior(p0_dbm=30.0, p0_sd_db=10.0, gamma=2.5, gamma_sd=0.4, alpha=ALPHA,
                           sigma0_db=0.13, sigma_unknown=True, offset_sd_db=3.0)
    est = RaoBlackwellParticleEstimator(REGION_1, channel, ParticleSettings(n_particles=20000),
                                        np.random.default_rng(seed))
    for t in range(10):
        uav = _ring(truth, 250.0 + 750.0 * ((np.arange(4) / 4 + t / 10) % 1.0), 0.5 * t)
        est.estimate(_tick(t * TICK_S, uav, truth, rng, k=20, p0_dbm=p0_true, gamma=gamma_true,
                           sigma0_db=sigma0_true, offsets_db=offsets_true))
    ch = est.last.channel
    report = (f"p0 {ch.p0_dbm:.2f}±{ch.p0_sd_db:.2f} (true {p0_true}), γ {ch.gamma:.3f}"
              f"±{ch.gamma_sd:.3f} (true {gamma_true}), σ0 {ch.sigma0_db:.4f} (true "
              f"{sigma0_true}), offsets {ch.offsets_db} ± {ch.offsets_sd_db} (true "
              f"{offsets_true.round(2)}), error {np.linalg.norm(est.last.mean_m - truth):.1f} m, "
              f"posterior sd {np.sqrt(np.diag(est.last.cov_m2)).round(1)} m")
    assert abs(ch.p0_dbm - p0_true) <= 3.0 * ch.p0_sd_db, report
    assert abs(ch.gamma - gamma_true) <= 3.0 * ch.gamma_sd, report
    # the data, not the prior (sd 0.4 and 10 dB, offsets 3 dB), decided
    assert ch.gamma_sd < 0.6 * 0.4 and ch.p0_sd_db < 0.6 * 10.0, report
    for j, b_true in enumerate(offsets_true):
        assert abs(ch.offsets_db[j + 1] - b_true) <= 3.0 * ch.offsets_sd_db[j + 1], report
    assert abs(ch.sigma0_db / sigma0_true - 1.0) <= 0.25, report
    err = est.last.mean_m - truth  # inside the posterior's 99.9 % ellipse
    assert err @ np.linalg.solve(est.last.cov_m2, err) < -2.0 * np.log(1e-3), report


# ------------------------------------------------------------ 4. multimodal posterior
def test_mirror_ambiguity_keeps_both_modes():
    """Drones on the x-axis cannot tell y from −y: the exact posterior has two mirror modes of
    weight ½ each (the geometry and the region are symmetric). The filter's two modes (static
    emitter model) against the exact posterior of each half-plane (grid): weight, mean, spread."""
    rng = np.random.default_rng(44)
    truth = np.array([100.0, 350.0])
    uav = np.column_stack([[-600.0, -200.0, 200.0, 600.0], np.zeros(4), np.full(4, 100.0)])
    batches = [_tick(t * TICK_S, uav, truth, rng) for t in range(4)]
    region = Region.box([-1200.0, -1200.0], [1200.0, 1200.0])
    channel = ChannelPrior(p0_dbm=P0_DBM, gamma=GAMMA, alpha=ALPHA, sigma0_db=SIGMA0_DB)
    est = RaoBlackwellParticleEstimator(region, channel, _static_settings(20000),
                                        np.random.default_rng(3))
    for b in batches:
        est.estimate(b)
    modes = est.last.modes
    assert len(modes) >= 2
    assert len(find_modes(est.particles_at(est.last.t_s), est.weights(), 50.0)) == len(modes)
    upper, lower = sorted(modes[:2], key=lambda m: -m.mean_m[1])
    report = [(round(m.weight, 3), m.mean_m.round(1), np.sqrt(np.diag(m.cov_m2)).round(1))
              for m in modes]
    assert upper.mean_m[1] > 0.0 > lower.mean_m[1], report
    assert abs(upper.weight - 0.5) <= 0.15 and abs(lower.weight - 0.5) <= 0.15, report

    def half(sign):
        return lambda X, Y: np.where(sign * Y > 0, _grid_loglik(batches, X, Y), -np.inf)

    ref_up = _grid_posterior(half(1.0), [-1200.0, 0.0], [1200.0, 1200.0])
    ref_lo = _grid_posterior(half(-1.0), [-1200.0, -1200.0], [1200.0, 0.0])
    report.append(("exact", ref_up[0].round(1), np.sqrt(np.diag(ref_up[1])).round(1)))
    dev = truth - ref_up[0]  # the truth is near the upper mode
    assert dev @ np.linalg.solve(ref_up[1], dev) < 16.0, report
    for mode, (mean, cov) in ((upper, ref_up), (lower, ref_lo)):
        dev = mode.mean_m - mean
        assert dev @ np.linalg.solve(cov, dev) <= 0.5 ** 2, report
        ratio = np.trace(mode.cov_m2) / np.trace(cov)
        assert 0.7 <= ratio <= 1.4, report


# ------------------------------------------------------------ 5. recovery
def _jump_run(n_ticks: int = 10):
    """6 drones on a ring of 800 m; the emitter sits at A for 5 ticks, then at B, 1.2 km
    away. No injection: only the filter's recovery can bring particles to B."""
    rng = np.random.default_rng(5)
    sigma0 = 0.05
    region = Region.box([-1500.0, -1500.0], [1500.0, 1500.0])
    channel = ChannelPrior(p0_dbm=P0_DBM, gamma=GAMMA, alpha=ALPHA, sigma0_db=sigma0)
    est = RaoBlackwellParticleEstimator(
        region, channel, ParticleSettings(n_particles=10000, inject_fraction=0.0),
        np.random.default_rng(0))
    uav = _ring(np.zeros(2), np.full(6, 800.0), 0.0)
    a_m, b_m = np.array([-400.0, -300.0]), np.array([500.0, 450.0])
    errors, kept = [], 0
    for t in range(n_ticks):
        truth = a_m if t < 5 else b_m
        batch = _tick(t * TICK_S, uav, truth, rng, k=20, sigma0_db=sigma0)
        kept += batch.n
        est.estimate(batch)
        errors.append(float(np.linalg.norm(est.last.mean_m - truth)))
    return est, np.array(errors), kept


def test_lost_emitter_is_found_again():
    """The emitter jumps 1.2 km at tick 5: the filter says it lost it, re-seeds, and is back
    within 60 m of the simulated truth from the third tick after the jump on."""
    est, errors, _ = _jump_run()
    assert errors[4] < 60.0, errors.round(1)
    assert est.recoveries >= 1
    assert np.all(errors[7:] < 60.0), errors.round(1)


def test_recovery_counts_each_sample_once():
    """After a recovery the channel statistics hold every sample once: n_eff_total (the
    samples the statistics hold, every sample counting 1 here) is the number kept."""
    est, _, n_samples = _jump_run(7)
    assert est.recoveries >= 1
    kept = n_samples - est.dropped
    assert est.n_eff_total == pytest.approx(kept), (est.n_eff_total, kept)


def test_rejuvenation_takes_a_cloud_out_of_a_wrong_mode():
    """A static cloud put wholly 1 km from the emitter (as if an early tick had misled it):
    no update can bring it back (the samples only reweight where particles are), but moves
    proposed from the prior and judged by the whole history find the emitter, resampling
    multiplies the finds, and the local moves gather the cloud there."""
    rng = np.random.default_rng(7)
    truth = np.array([300.0, -200.0])
    region = Region.box([-1500.0, -1500.0], [1500.0, 1500.0])
    channel = ChannelPrior(p0_dbm=P0_DBM, p0_sd_db=10.0, gamma=GAMMA, alpha=ALPHA,
                           sigma0_db=SIGMA0_DB)

    def run(mcmc_steps: int) -> tuple[RaoBlackwellParticleEstimator, np.ndarray]:
        data = np.random.default_rng(7)
        est = RaoBlackwellParticleEstimator(
            region, channel, _static_settings(4000, static_fraction=1.0, mcmc_steps=mcmc_steps),
            np.random.default_rng(1))
        for t in range(3):
            est.estimate(_tick(t * TICK_S, _ring(truth, [500.0, 650.0, 800.0], 0.5 * t), truth,
                               data))
        assert np.linalg.norm(est.last.mean_m - truth) < 30.0
        wrong = truth + np.array([-900.0, 600.0])
        est.state[:, :2] = wrong + rng.normal(0.0, 30.0, (4000, 2))
        est.logw[:] = 0.0
        err = []
        for t in range(3, 6):
            est.estimate(_tick(t * TICK_S, _ring(truth, [500.0, 650.0, 800.0], 0.5 * t), truth,
                               data))
            err.append(float(np.linalg.norm(est.last.mean_m - truth)))
        return est, np.array(err)

    stuck, err_stuck = run(0)
    assert np.all(err_stuck > 500.0), err_stuck  # without the moves it stays where it was put
    est, err = run(3)
    assert est.mcmc_accepted > 0 and est.mcmc_proposed == 3 * 3 * 4000 + 3 * 3 * 4000
    assert err[-1] < 30.0, err.round(1)
    near = np.linalg.norm(est.state[:, :2] - truth, axis=1) < 100.0
    assert est.weights() @ near > 0.8  # most of the mass (the rest still on its way)


# ------------------------------------------------------------ 6. determinism and helpers
def _small_run(seed: int) -> RaoBlackwellParticleEstimator:
    rng = np.random.default_rng(9)
    est = RaoBlackwellParticleEstimator(REGION_1, ChannelPrior(), ParticleSettings(n_particles=4000),
                                        np.random.default_rng(seed))
    for t in range(3):
        est.estimate(_tick(t * TICK_S, _ring(TRUTH_1, [400.0, 600.0, 500.0], t), TRUTH_1, rng))
    return est


def test_same_seed_same_posterior_other_seed_other_cloud():
    a, b, c = _small_run(11), _small_run(11), _small_run(12)
    assert np.array_equal(a.state, b.state) and np.array_equal(a.logw, b.logw)
    assert np.array_equal(a.last.mean_m, b.last.mean_m)
    assert np.array_equal(a.last.cov_m2, b.last.cov_m2)
    assert not np.array_equal(a.state, c.state)
    assert not np.array_equal(a.last.mean_m, c.last.mean_m)


def test_ellipse_of_a_rotated_covariance():
    th = np.radians(30.0)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    cov = rot @ np.diag([9.0, 4.0]) @ rot.T
    k95 = -2.0 * np.log(0.05)  # P(χ²₂ ≤ k) = 1 − e^(−k/2) = 0.95
    e = ellipse_of(cov)
    assert e.semi_major_m == pytest.approx(3.0 * np.sqrt(k95))
    assert e.semi_minor_m == pytest.approx(2.0 * np.sqrt(k95))
    assert e.orientation_deg == pytest.approx(30.0)
    north = ellipse_of(np.diag([1.0, 16.0]))
    assert north.orientation_deg == pytest.approx(90.0)
    assert north.semi_major_m == pytest.approx(4.0 * np.sqrt(k95))
    assert ellipse_of(np.array([[2.0, -1.9], [-1.9, 2.0]])).orientation_deg == pytest.approx(-45.0)


def test_cep50_of_known_distributions():
    rng = np.random.default_rng(0)
    sd = 7.0
    xy = rng.normal(0.0, sd, (200000, 2)) + [10.0, -5.0]
    # Rayleigh median: sd sqrt(2 ln 2)
    assert cep50_m(xy, np.ones(len(xy)), [10.0, -5.0]) == pytest.approx(
        sd * np.sqrt(2.0 * np.log(2.0)), rel=0.01)
    # uniform over a disc of radius R given by weights on a grid: R / sqrt(2)
    g = np.linspace(-1.0, 1.0, 801)
    X, Y = np.meshgrid(g, g)
    pts = 50.0 * np.column_stack([X.ravel(), Y.ravel()])
    w = (np.hypot(pts[:, 0], pts[:, 1]) <= 50.0).astype(float)
    assert cep50_m(pts, w, [0.0, 0.0]) == pytest.approx(50.0 / np.sqrt(2.0), rel=0.005)


def test_weighted_moments_against_numpy():
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(500, 3)) @ np.array([[2.0, 0.3, 0.0], [0.0, 1.0, 0.5], [0, 0, 0.2]])
    w = rng.uniform(0.0, 5.0, 500)
    mean, cov = weighted_moments(pts, w)
    np.testing.assert_allclose(mean, np.average(pts, axis=0, weights=w))
    np.testing.assert_allclose(cov, np.cov(pts.T, aweights=w, bias=True))
    mean2, cov2 = weighted_moments(pts, 7.0 * w)  # any scale of the weights
    np.testing.assert_allclose(mean2, mean)
    np.testing.assert_allclose(cov2, cov)


# ------------------------------------------------------------ 7. grouping
def _batch_of(rss, sysid, uav):
    rss = np.asarray(rss, float)
    return TickBatch(0.0, 60.0, np.asarray(sysid, np.int64), np.arange(rss.size, dtype=float),
                     rss, np.asarray(uav, float))


def test_group_batch_drops_a_planted_outlier_and_keeps_the_rest():
    rng = np.random.default_rng(2)
    r = -60.0 + rng.normal(0.0, 2.0, 10)
    r[4] += 40.0
    uav = np.column_stack([np.arange(10.0), np.zeros(10), np.full(10, 100.0)])
    g = group_batch(_batch_of(r, np.ones(10), uav), 10, 5.0)
    kept = np.delete(r, 4)
    assert g.dropped == 1 and g.size == 1
    assert g.n[0] == 9
    assert g.s1_dbm[0] == pytest.approx(kept.sum())
    assert g.s2_dbm2[0] == pytest.approx(np.sum(kept ** 2))
    assert g.ux_m[0] == pytest.approx(np.delete(np.arange(10.0), 4).mean())
    assert g.h2_m2[0] == pytest.approx(1e4)


def test_group_batch_drops_non_finite_samples():
    r = np.array([-60.0, np.nan, -61.0, np.inf, -59.5, -60.5])
    uav = np.tile([100.0, 0.0, 50.0], (6, 1))
    uav[5, 0] = np.nan
    g = group_batch(_batch_of(r, [1, 1, 1, 1, 2, 2], uav), 10, 0.0)
    assert g.dropped == 3
    assert list(g.sysid) == [1, 2] and list(g.n) == [2.0, 1.0]
    assert g.s1_dbm == pytest.approx([-121.0, -59.5])


def test_group_batch_keeps_clean_gaussian_samples():
    """A 5-sd rule should almost never drop a Gaussian sample (P(|z| > 5) ≈ 6e-7): groups of
    10 clean samples with σ = 3 dB (σ0 0.13 dB at ~530 m) lose at most 1 in 10,000."""
    rng = np.random.default_rng(8)
    n_groups, k = 3000, 10
    r = -60.0 + rng.normal(0.0, 3.0, n_groups * k)
    sysid = np.repeat(np.arange(n_groups), k)
    uav = np.tile([0.0, 0.0, 100.0], (r.size, 1))
    g = group_batch(_batch_of(r, sysid, uav), k, 5.0)
    assert g.dropped / r.size <= 1e-4, f"{g.dropped} of {r.size} clean samples dropped"
