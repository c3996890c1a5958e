"""Correlated shadowing in the particle filter: the weight each group of samples gets
(:meth:`RaoBlackwellParticleEstimator.shadowing_tau`).

The reference is the exact information about a common mean of samples whose noise is
σ² δ_ij + σ_sh² ρ(Δ_ij) (ρ = exp(−Δ/d_c)): 1ᵀ Σ⁻¹ 1, computed with a dense inverse.
"""

from __future__ import annotations

import numpy as np
import pytest

from gcs_loc.estimation.particle import (
    ChannelPrior,
    ParticleSettings,
    RaoBlackwellParticleEstimator,
    Region,
    TickGroups,
)

SIGMA0_DB, SH_DB, DC_M = 0.13, 6.0, 100.0


def _filter() -> RaoBlackwellParticleEstimator:
    ch = ChannelPrior(sigma0_db=SIGMA0_DB, shadowing_sd_db=SH_DB, shadowing_decorrelation_m=DC_M)
    region = Region.box(np.array([-3000.0, -3000.0]), np.array([3000.0, 3000.0]))
    return RaoBlackwellParticleEstimator(region, ch, ParticleSettings(n_particles=500),
                                         np.random.default_rng(0))


def _groups(xy_m: np.ndarray, n: np.ndarray, sysid: int = 1) -> TickGroups:
    g = len(n)
    z = np.zeros(g)
    return TickGroups(np.full(g, sysid, dtype=np.int64), np.asarray(xy_m[:, 0], float),
                      np.asarray(xy_m[:, 1], float), z, z, np.asarray(n, float), z, z, 0)


def _exact_info(xy_m: np.ndarray, n: np.ndarray, var: float) -> float:
    """1ᵀ Σ⁻¹ 1 over every sample (each group's n samples at its position)."""
    pts = np.repeat(xy_m, n.astype(int), axis=0)
    dist = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    cov = var * np.eye(len(pts)) + SH_DB ** 2 * np.exp(-dist / DC_M)
    return float(np.ones(len(pts)) @ np.linalg.solve(cov, np.ones(len(pts))))


def test_samples_of_one_place_tell_only_what_their_mean_tells() -> None:
    """Groups at one place, over several ticks: the weights add up to exactly the information
    of all samples with one shared shadowing value, never more than 1/σ_sh²."""
    f = _filter()
    d_m = 1000.0
    f._range_m = {1: d_m}
    var = SIGMA0_DB ** 2 * d_m
    total = 0.0
    xy, n = np.zeros((0, 2)), np.zeros(0)
    for _tick in range(4):
        gx = np.array([[10.0, 20.0], [10.0, 20.0]])
        gn = np.array([12.0, 8.0])
        tau = f.shadowing_tau(_groups(gx, gn))
        assert np.all((tau > 0) & (tau <= 1))
        total += float(np.sum(tau * gn)) / var
        xy, n = np.concatenate([xy, gx]), np.concatenate([n, gn])
        assert total == pytest.approx(_exact_info(xy, n, var), rel=1e-9)
    assert total < 1.0 / SH_DB ** 2
    # a first visit: 1 / (1 + n σ_sh²/σ²)
    g = _filter()
    g._range_m = {1: d_m}
    tau = g.shadowing_tau(_groups(np.array([[0.0, 0.0]]), np.array([20.0])))
    assert tau[0] == pytest.approx(1.0 / (1.0 + 20.0 * SH_DB ** 2 / var))


def test_places_far_apart_are_independent_and_nearby_ones_nearly_shared() -> None:
    f = _filter()
    f._range_m = {1: 1000.0, 2: 1000.0}
    var = SIGMA0_DB ** 2 * 1000.0
    first = 1.0 / (1.0 + 10.0 * SH_DB ** 2 / var)
    tau = f.shadowing_tau(_groups(np.array([[0.0, 0.0]]), np.array([10.0])))
    far = f.shadowing_tau(_groups(np.array([[5000.0, 0.0]]), np.array([10.0]), sysid=2))
    assert tau[0] == pytest.approx(first) and far[0] == pytest.approx(first, rel=1e-9)
    # another drone nearby: between the two extremes, and conservative — never more than the
    # exact information, at least 0.65 of it (0.69 at worst, at about 2 d_c)
    for gap in (10.0, 30.0, 100.0, 200.0, 300.0, 600.0):
        h = _filter()
        h._range_m = {1: 1000.0, 2: 1000.0}
        xy = np.array([[0.0, 0.0], [gap, 0.0]])
        t = np.concatenate([h.shadowing_tau(_groups(xy[:1], np.array([10.0]))),
                            h.shadowing_tau(_groups(xy[1:], np.array([10.0]), sysid=2))])
        assert first * 0.999 > t[1] > _filter_same_place_tau(var)
        approx = float(np.sum(t * 10.0)) / var
        exact = _exact_info(xy, np.array([10.0, 10.0]), var)
        assert 0.65 * exact <= approx <= exact * (1 + 1e-9), (gap, approx / exact)


def _filter_same_place_tau(var: float) -> float:
    f = _filter()
    f._range_m = {1: 1000.0}
    f.shadowing_tau(_groups(np.array([[0.0, 0.0]]), np.array([10.0])))
    return float(f.shadowing_tau(_groups(np.array([[0.0, 0.0]]), np.array([10.0])))[0])


def test_without_shadowing_every_group_counts_fully() -> None:
    f = RaoBlackwellParticleEstimator(
        Region.box(np.array([-10.0, -10.0]), np.array([10.0, 10.0])), ChannelPrior(),
        ParticleSettings(n_particles=200), np.random.default_rng(1))
    assert np.all(f.shadowing_tau(_groups(np.zeros((3, 2)), np.array([5.0, 6.0, 7.0]))) == 1.0)


def test_particles_that_leave_the_region_lose_their_weight() -> None:
    """The region is the prior of where the emitter may be: after a propagation no weight is
    left outside it (the realistic channel's estimates ran 3 km past the geofence before)."""
    region = Region.box(np.array([0.0, 0.0]), np.array([1000.0, 1000.0]))
    f = RaoBlackwellParticleEstimator(region, ChannelPrior(), ParticleSettings(n_particles=400),
                                      np.random.default_rng(3))
    f._init_cloud(0.0)
    f.state[:, 2] = 5.0  # everyone heads east at 5 m/s
    f._propagate(60.0)   # 300 m: the eastern 30 % leave the box
    w = f.weights()
    out = f.state[:, 0] > 1000.0
    assert 0.2 < out.mean() < 0.4
    assert np.all(w[out] == 0.0) and w[~out].sum() == pytest.approx(1.0)
    # all of the cloud outside: the weights stay as they were (the samples must decide)
    f.state[:, 0] = 5000.0
    f.logw[:] = 0.0
    f._propagate(61.0)
    assert np.all(np.isfinite(f.logw))
