"""The guard in front of every setpoint, and the localiser's local refinement."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gcs_loc.estimation import (
    ConstantVelocityKalmanTracker,
    EstimationPipeline,
    InterpolatingRssIngest,
    MaximumLikelihoodLocaliser,
    TickBatch,
)
from gcs_loc.geo import LocalFrame
from gcs_loc.guidance.safety import SetpointGuard, closing_pairs
from gcs_loc.mission import Constraints
from gcs_loc.planning import check_positions
from gcs_loc.rss import LogDistanceRssModel


def test_crossing_paths_are_refused_even_when_the_end_points_are_far_apart() -> None:
    guard = SetpointGuard(Constraints(min_separation_m=30.0), check_positions)
    prev = np.array([[0.0, 0.0], [100.0, 0.0]])
    nxt = np.array([[100.0, 10.0], [0.0, 10.0]])  # they swap places: they meet half way
    held, why = guard.vet(prev, nxt, np.ones(2, bool))
    assert np.allclose(held, prev) and any("paths of drones 0 and 1 pass 0.0 m" in w for w in why)
    assert not guard.vet(prev, prev + [[0.0, 50.0]], np.ones(2, bool))[1]
    # a lost drone holds: its path is a point (here 100 m from the live drone's segment) ...
    assert not guard.vet(prev, np.array([[0.0, 40.0], [-50.0, 0.0]]), np.array([True, False]))[1]
    # ... and a live drone's segment passing it is refused although both end points are clear
    _, why = guard.vet(prev, np.array([[200.0, 10.0], [100.0, 0.0]]), np.array([True, False]))
    assert any("pass 5.0 m" in w for w in why)  # (100, 5) is on the segment


def test_guard_passes_a_safe_step_and_turns_an_unsafe_one_into_a_hold() -> None:
    c = Constraints(min_separation_m=30.0, obstacles=[{"x_m": 200, "y_m": 0, "radius_m": 50}],
                    geofence=[(-1000, -1000), (1000, -1000), (1000, 1000), (-1000, 1000)])
    guard = SetpointGuard(c, check_positions)
    prev = np.array([[0.0, 0.0], [0.0, 100.0]])
    ok, why = guard.vet(prev, prev + [[10.0, 0.0]], np.ones(2, bool))
    assert not why and np.allclose(ok, prev + [[10.0, 0.0]])
    held, why = guard.vet(prev, np.array([[400.0, 0.0], [0.0, 100.0]]), np.ones(2, bool))
    assert why and np.allclose(held, prev)  # straight through the obstacle
    held, why = guard.vet(prev, np.array([[0.0, 0.0], [2000.0, 100.0]]), np.ones(2, bool))
    assert why and np.allclose(held, prev)  # out of the fence
    held, why = guard.vet(prev, np.array([[np.nan, 0.0], [0.0, 100.0]]), np.ones(2, bool))
    assert why and guard.refused == 3


def test_runtime_guard_stops_drones_about_to_meet() -> None:
    pos = np.array([[0.0, 0.0], [40.0, 0.0], [500.0, 0.0]])
    vel = np.array([[3.0, 0.0], [-3.0, 0.0], [3.0, 0.0]])
    assert closing_pairs(pos, vel, 30.0, 3.0).tolist() == [True, True, False]
    assert not closing_pairs(pos, -vel, 30.0, 3.0).any()  # moving apart


def test_runtime_guard_lets_a_pair_inside_the_limit_fly_along_or_apart() -> None:
    """Drone 0 hovers 29 m from drone 1, which stands still (it went home and landed): a
    move along the gap (closing by less than a hovering drone's position noise) or away goes
    on; one that closes by more than the 1 m slack stops."""
    pos = np.array([[0.0, 0.0], [29.0, 0.0]])
    along = np.array([[0.4, 6.0], [0.0, 0.0]])  # closing at first, by < 0.1 m at most
    s = np.linspace(0.0, 3.0, 3001)[:, None]
    closest = np.min(np.hypot(*(pos[1] - (pos[0] + s * along[0])).T))
    assert 28.9 < closest < 29.0
    assert not closing_pairs(pos, along, 35.0, 3.0).any()
    assert not closing_pairs(pos, np.array([[-6.0, 0.0], [0.0, 0.0]]), 35.0, 3.0).any()
    toward = np.array([[6.0, 0.0], [0.0, 0.0]])
    assert closing_pairs(pos, toward, 35.0, 3.0).tolist() == [True, True]


def _ring_batch(rng: np.random.Generator, model: LogDistanceRssModel, target,
                spread_m: float = 60.0) -> TickBatch:
    """Five drones ``spread_m`` apart 1.5 km from the emitter: with 60 m the likelihood is an
    arc, with a few hundred metres it has distinct modes."""
    base = np.array([[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1]], float) * spread_m
    uav = np.concatenate([np.c_[base, np.full(5, 100.0)]] * 30)
    rss = model.simulate(uav, np.asarray(target, float), rng)
    return TickBatch(0.0, 30.0, np.tile(np.arange(1, 6), 30), np.linspace(0, 29, 150), rss, uav)


def test_local_refinement_finds_the_mode_next_to_its_start() -> None:
    model = LogDistanceRssModel(30.0, 2.5, 1.0, 0.13)
    loc = MaximumLikelihoodLocaliser(model)
    target = np.array([1300.0, 840.0])
    batch = _ring_batch(np.random.default_rng(5), model, target, spread_m=300.0)
    near = loc.localise_near(batch, target + [100.0, -100.0])
    assert np.hypot(*(near.pos_m - target)) < 400.0
    glob = loc.localise(batch)
    assert np.hypot(*(near.pos_m - glob.pos_m)) < 1.0  # one mode here: both find it
    assert near.nll == glob.nll or abs(near.nll - glob.nll) < 1e-3
    assert near.cov_m2.shape == (2, 2) and np.all(np.isfinite(near.cov_m2))


def test_pipeline_keeps_the_track_on_its_mode_of_the_ring() -> None:
    model = LogDistanceRssModel(30.0, 2.5, 1.0, 0.13)
    frame = LocalFrame(47.0, 8.0, 400.0)
    target = np.array([1300.0, 840.0])
    tracker = ConstantVelocityKalmanTracker()
    tracker.update(0.0, target + [50.0, 50.0], np.eye(2) * 100.0**2)
    pipe = EstimationPipeline(InterpolatingRssIngest(frame, [1, 2, 3, 4, 5]),
                              MaximumLikelihoodLocaliser(model), tracker, model)
    rng = np.random.default_rng(9)
    errs = []
    for _ in range(6):
        est = pipe.estimate(_ring_batch(rng, model, target))
        errs.append(float(np.hypot(*(est.track.pos_m - target))))
    assert max(errs) < 500.0


@pytest.mark.slow
def test_rss_outliers_are_set_aside_by_the_robust_fit() -> None:
    """10 % of samples +20 dB: the plain Gaussian fit is pulled far off, the trimmed fit is not,
    and on clean data the two agree (it sets aside ~nothing)."""
    model = LogDistanceRssModel(30.0, 2.5, 1.0, 0.13)
    target = np.array([420.0, -260.0])
    plain = MaximumLikelihoodLocaliser(model, outlier_sigma=None)
    robust = MaximumLikelihoodLocaliser(model)
    rng = np.random.default_rng(21)
    err_plain, err_robust, rejected_clean, bounds = [], [], [], []
    for _ in range(20):
        ang = rng.uniform(0, 2 * np.pi, 6)
        r = rng.uniform(200.0, 600.0, 6)
        hover = np.c_[target + np.c_[r * np.cos(ang), r * np.sin(ang)], np.full(6, 100.0)]
        uav = np.repeat(hover, 40, axis=0)
        rss = model.simulate(uav, target, rng)
        batch = TickBatch(0.0, 40.0, np.repeat(np.arange(1, 7), 40), np.tile(np.arange(40.0), 6),
                          rss, uav)
        clean = robust.localise(batch)
        rejected_clean.append(clean.extra["rejected"])
        # clean data: a rare > 4 sigma sample may be set aside; the fix moves by far less
        # than its own uncertainty
        gap = np.hypot(*(clean.pos_m - plain.localise(batch).pos_m))
        assert gap < 0.3 * np.sqrt(np.trace(clean.cov_m2))
        hit = rng.random(rss.size) < 0.1
        bad = dataclasses.replace(batch, rss_dbm=rss + np.where(hit, 20.0, 0.0))
        err_plain.append(float(np.hypot(*(plain.localise(bad).pos_m - target))))
        fix = robust.localise(bad)
        err_robust.append(float(np.hypot(*(fix.pos_m - target))))
        assert fix.extra["rejected"] >= 0.8 * hit.sum()
        bounds.append(float(np.sqrt(np.trace(fix.cov_m2))))
    assert np.mean(rejected_clean) < 0.5
    # the hazard is real: the Gaussian fit jumps to a far, flat mode in some of these ticks
    assert sum(e > 1000.0 for e in err_plain) >= 2
    # the robust fit never does, and stays near the bound of the clean geometry
    assert max(err_robust) < 100.0
    assert np.median(err_robust) < 1.5 * np.median(bounds)
