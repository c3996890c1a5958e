"""One contract suite for all four optimisers (pyswarms' ABCTestOptimizer idea)."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_loc.errors import PlanningError
from gcs_loc.planning.optimizers import OPTIMIZERS, build_optimizer
from gcs_loc.planning.optimizers.hpso import cluster_groups, group_best


def sphere(x):
    z = x.reshape(x.shape[0], -1) - 0.3
    return np.sum(z * z, axis=1)


def rastrigin(x):
    z = 5.12 * x.reshape(x.shape[0], -1)
    return 10 * z.shape[1] + np.sum(z * z - 10 * np.cos(2 * np.pi * z), axis=1)


@pytest.fixture(params=OPTIMIZERS, ids=[f"opt={n}" for n in OPTIMIZERS])
def make(request):
    def _make(particles=20, iterations=30):
        return build_optimizer(request.param, particles, iterations, groups=4, t_m=2, t_h=4, t_g=10)
    return _make


class TestOptimizerContract:
    def test_budget_and_shapes(self, make):
        opt = make(15, 12)
        calls = []

        def fun(x):
            calls.append(x.shape)
            return sphere(x)

        res = opt.minimize(fun, (3, 2, 2), np.random.default_rng(0))
        assert res.x.shape == (3, 2, 2)
        assert res.evaluations == 15 * 13 == sum(s[0] for s in calls)
        assert all(s == (15, 3, 2, 2) for s in calls)
        assert res.history.shape == (13,)
        assert res.archive_x.shape == (15, 3, 2, 2) and np.all(np.diff(res.archive_f) >= 0)

    def test_stays_in_box(self, make):
        seen = []

        def fun(x):
            seen.append(x.copy())
            return -np.sum(x.reshape(x.shape[0], -1), axis=1)  # optimum at the corner +1

        res = make().minimize(fun, (4,), np.random.default_rng(1))
        allx = np.concatenate(seen)
        assert allx.min() >= -1.0 and allx.max() <= 1.0
        assert np.all(res.x > 0.9)

    def test_seeded_reproducible(self, make):
        a = make().minimize(rastrigin, (5,), np.random.default_rng(7))
        b = make().minimize(rastrigin, (5,), np.random.default_rng(7))
        c = make().minimize(rastrigin, (5,), np.random.default_rng(8))
        np.testing.assert_array_equal(a.x, b.x)
        assert a.f == b.f
        assert not np.array_equal(a.x, c.x)

    def test_history_monotone_and_converges_on_sphere(self, make):
        res = make(20, 60).minimize(sphere, (6,), np.random.default_rng(3))
        assert np.all(np.diff(res.history) <= 0)
        assert res.f == res.history[-1] == pytest.approx(sphere(res.x[None])[0])
        assert res.f < 1e-3 * res.history[0]

    def test_warm_start_is_kept(self, make):
        x0 = np.full(6, 0.3)  # the optimum
        res = make(10, 3).minimize(sphere, (6,), np.random.default_rng(4), x0=x0)
        assert res.f == 0.0
        with pytest.raises(PlanningError):
            make().minimize(sphere, (6,), np.random.default_rng(4), x0=np.zeros(5))

    def test_nan_objective_is_worst(self, make):
        def fun(x):
            f = sphere(x)
            f[::2] = np.nan
            return f

        res = make().minimize(fun, (3,), np.random.default_rng(5))
        assert np.isfinite(res.f)

    def test_rejects_global_rng(self, make):
        with pytest.raises(PlanningError):
            make().minimize(sphere, (3,), np.random)


def test_unknown_optimizer_and_bad_settings():
    with pytest.raises(PlanningError, match="unknown optimizer"):
        build_optimizer("ga")
    with pytest.raises(PlanningError):
        build_optimizer("pso", particles=1)
    with pytest.raises(PlanningError):
        build_optimizer("hpso", particles=4, groups=5)


def test_cluster_groups_separates_blobs():
    rng = np.random.default_rng(0)
    x = np.vstack([rng.normal(c, 0.01, (10, 3)) for c in (-0.8, 0.0, 0.8)])
    labels = cluster_groups(x, 3)
    assert len(set(labels)) == 3
    assert all(len(set(labels[i * 10:(i + 1) * 10])) == 1 for i in range(3))
    f = rng.random(30)
    best = group_best(f, labels, 3)
    for g in range(3):
        assert f[best[g]] == f[labels == g].min()


@pytest.mark.parametrize("ties", [False, True], ids=["distinct", "ties"])
def test_cluster_cut_matches_scipy_fcluster(ties):
    """The union-find cut gives fcluster(maxclust)'s partition (ties in merge heights included)."""
    from scipy.cluster.hierarchy import fcluster, linkage

    rng = np.random.default_rng(5 + ties)
    for _ in range(60):
        n, g = int(rng.integers(2, 70)), int(rng.integers(1, 10))
        x = rng.normal(size=(n, int(rng.integers(1, 12))))
        if ties:
            x = np.round(x)
        want = fcluster(linkage(x, method="ward"), t=min(g, n), criterion="maxclust")
        got = cluster_groups(x, g)
        pairs = set(zip(want.tolist(), got.tolist(), strict=True))
        assert len(pairs) == len(set(want.tolist())) == len(set(got.tolist()))
        assert got.min() == 0 and got.max() == len(set(got.tolist())) - 1


@pytest.mark.parametrize("mode", ["candidate", "seed"])
def test_warm_start_modes(mode):
    """candidate: never worse than x0 and costs one evaluation; seed: x0 is evaluated first."""
    x0 = np.full(8, 0.25)
    seen = []

    def fun(x):
        seen.append(x.copy())
        return rastrigin(x)

    opt = build_optimizer("pso", 10, 3)
    opt.warm_mode = mode
    res = opt.minimize(fun, (8,), np.random.default_rng(0), x0=x0)
    f0 = rastrigin(x0[None])[0]
    assert res.f <= f0
    if mode == "candidate":
        assert res.evaluations == 10 * 4 + 1
        assert not np.any(np.all(seen[0] == x0, axis=1))  # the swarm starts without x0
    else:
        assert res.evaluations == 10 * 4
        np.testing.assert_array_equal(seen[0][0], x0)
    with pytest.raises(PlanningError):
        build_optimizer("pso").__class__(warm_mode="other")


def test_hpso_layers_pull_only_with_nonzero_period_weights():
    """Eq. (27): with t_m = t_h = 1 both mod weights are 0, so a particle follows only its own
    personal best and its path cannot depend on another particle's objective; with t_m = t_h = 3
    the middle/high layers pull it towards the other particles' bests."""
    from gcs_loc.planning.optimizers import TimePeriodHpsoOptimizer

    def path_of_particle0(t_period, peer_value):
        opt = TimePeriodHpsoOptimizer(6, 30, groups=2, t_m=t_period, t_h=t_period, t_g=10)
        seen = []

        def fun(x):
            seen.append(x[0].copy())
            z = x.reshape(x.shape[0], -1)
            f = np.sum((z - 0.5) ** 2, axis=1)
            f[1] = np.sum((z[1] - peer_value) ** 2) - 100.0  # particle 1 always leads
            return f

        opt.minimize(fun, (3,), np.random.default_rng(0))
        return np.array(seen)

    np.testing.assert_array_equal(path_of_particle0(1, 0.9), path_of_particle0(1, -0.9))
    assert not np.array_equal(path_of_particle0(3, 0.9), path_of_particle0(3, -0.9))
