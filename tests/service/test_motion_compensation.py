"""Motion compensation of the estimation pipeline: the drones' positions are moved into the frame
of a moving emitter (by the track's velocity) before the tick's fit."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_loc.estimation import ConstantVelocityKalmanTracker
from gcs_loc.estimation.base import TickBatch
from gcs_loc.estimation.ingest import InterpolatingRssIngest
from gcs_loc.estimation.localiser import MaximumLikelihoodLocaliser
from gcs_loc.estimation.pipeline import EstimationPipeline
from gcs_loc.geo import LocalFrame
from gcs_loc.rss import LogDistanceRssModel

MODEL = LogDistanceRssModel(30.0, 2.5, 1.0, 0.13)
VEL = np.array([-1.5, 0.0])  # the emitter, m/s; the drones chase it at 3 m/s from +x


def _chase_batch(rng: np.random.Generator, t0_s: float, centre_m: np.ndarray) -> TickBatch:
    """60 s of 1 Hz RSS from 5 drones on a 60° arc 300 m east of an emitter moving west at
    1.5 m/s (at ``centre_m`` at the tick's mean epoch), the drones following at 3 m/s."""
    t = np.arange(60.0)
    tm = t.mean()
    th = np.deg2rad(np.linspace(-30.0, 30.0, 5))
    start = centre_m + 300.0 * np.c_[np.cos(th), np.sin(th)]
    emitter = centre_m + (t - tm)[:, None] * VEL  # (60, 2)
    xy = start[None] + (t - tm)[:, None, None] * (2.0 * VEL)  # (60, 5, 2)
    uav = np.concatenate([xy, np.full((60, 5, 1), 100.0)], -1)
    rss = MODEL.simulate(uav, emitter, rng)  # (60, 5)
    return TickBatch(t0_s, t0_s + 60.0, np.tile(np.arange(1, 6), 60), t0_s + np.repeat(t, 5),
                     rss.reshape(-1), uav.reshape(-1, 3))


def _pipeline(compensate_max_mps: float | None, vel_mps: np.ndarray) -> EstimationPipeline:
    """A pipeline whose track already knows the emitter's velocity (long, precise history)."""
    tracker = ConstantVelocityKalmanTracker(accel_std_mps2=1e-4, gate_chi2=None)
    for k in range(20):  # 20 exact fixes 60 s apart on the true track
        t = -60.0 * (20 - k) + 29.5
        tracker.update(t, t * vel_mps, np.eye(2))
    return EstimationPipeline(InterpolatingRssIngest(LocalFrame(47.0, 8.0, 400.0),
                                                     [1, 2, 3, 4, 5]),
                              MaximumLikelihoodLocaliser(MODEL), tracker, MODEL,
                              compensate_max_mps=compensate_max_mps)


def _fix_nees(compensate_max_mps: float | None, vel_mps: np.ndarray = VEL,
              trials: int = 120) -> tuple[np.ndarray, int]:
    rng = np.random.default_rng(7)
    nees, compensated = [], 0
    for _ in range(trials):
        pipe = _pipeline(compensate_max_mps, vel_mps)
        est = pipe.estimate(_chase_batch(rng, 0.0, np.zeros(2)))
        e = est.fix.pos_m  # the emitter is at the origin at the batch's mean epoch (29.5 s)
        nees.append(float(e @ np.linalg.solve(est.fix.cov_m2, e)))
        compensated += pipe.compensated
    return np.array(nees), compensated


@pytest.mark.slow
def test_compensated_fixes_of_a_chased_emitter_are_calibrated():
    """Chasing a moving emitter, the static-emitter fit is over-confident (its CRLB understates
    its error); moved into the emitter's frame the fixes match their CRLB (a calibrated 2-D
    NEES has median 1.39 and 10 % above 4.61)."""
    static, n_static = _fix_nees(None)
    moved, n_moved = _fix_nees(5.0)
    assert n_static == 0 and n_moved == len(moved)
    assert np.median(static) > 3.0 and np.mean(static > 4.61) > 0.35, np.median(static)
    assert np.median(moved) < 2.2 and np.mean(moved > 4.61) < 0.2, np.median(moved)


def test_a_track_faster_than_the_limit_is_not_used_for_compensation():
    _, n = _fix_nees(5.0, vel_mps=np.array([-6.0, 0.0]), trials=2)
    assert n == 0


def test_the_tick_estimate_keeps_the_flown_batch():
    """Compensation changes what is fitted, not the batch the estimate reports (outputs and
    the CRLB of the flown geometry use the drones' real positions)."""
    rng = np.random.default_rng(8)
    batch = _chase_batch(rng, 0.0, np.zeros(2))
    pipe = _pipeline(5.0, VEL)
    est = pipe.estimate(batch)
    assert pipe.compensated == 1 and est.batch is batch
