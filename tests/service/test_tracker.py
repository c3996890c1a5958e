"""The trackers over noisy fixes: the constant-velocity Kalman tracker (``ml-kalman``) and the
IMM-EKF tracker (``ml-imm``) pass the same contract (the ``make`` fixture builds either)."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_loc.errors import EstimationError
from gcs_loc.estimation import ConstantVelocityKalmanTracker
from gcs_loc.estimation.imm_tracker import ImmEkfTracker
from gcs_loc.prediction.imm import ImmPredictor


def _imm(accel_std_mps2: float | None = None, **kw) -> ImmEkfTracker:
    """The IMM-EKF tracker; ``accel_std_mps2`` sets its models' white-acceleration density."""
    imm = ImmPredictor() if accel_std_mps2 is None else ImmPredictor(
        q_vel_m2ps3=accel_std_mps2**2)
    return ImmEkfTracker(imm, **kw)


@pytest.fixture(params=["cv-kalman", "imm-ekf"])
def make(request):
    """A tracker factory taking the CV tracker's keyword arguments."""
    return ConstantVelocityKalmanTracker if request.param == "cv-kalman" else _imm


def _run(rng: np.random.Generator, sigma_m: float, n: int, dt: float, v: np.ndarray,
         tracker: ConstantVelocityKalmanTracker):
    p0 = np.array([1000.0, 500.0])
    errs = []
    for k in range(n):
        t = k * dt
        truth = p0 + v * t
        z = truth + rng.normal(0.0, sigma_m, 2)
        tracker.update(t, z, np.eye(2) * sigma_m**2)
        errs.append(np.linalg.norm(tracker.estimate(t).pos_m - truth))
    return np.array(errs)


def test_tracker_beats_the_raw_fixes_and_learns_the_velocity(make) -> None:
    rng = np.random.default_rng(3)
    v = np.array([1.0, -0.5])
    sigma = 40.0
    tr = make(accel_std_mps2=0.01)
    errs = _run(rng, sigma, 40, 30.0, v, tr)
    # raw fix RMS error is sigma*sqrt(2) = 57 m; the filtered track must be much better late on
    assert np.sqrt(np.mean(errs[20:] ** 2)) < 0.6 * sigma * np.sqrt(2)
    est = tr.estimate(39 * 30.0)
    np.testing.assert_allclose(est.vel_mps, v, atol=0.3)
    assert est.cov.shape == (4, 4)
    assert np.all(np.linalg.eigvalsh(est.cov) > 0)


def test_prediction_moves_with_the_velocity_and_leaves_state_alone(make) -> None:
    tr = make()
    for k in range(10):
        tr.update(10.0 * k, [10.0 * k, 0.0], np.eye(2))
    e1 = tr.estimate(100.0)
    e2 = tr.estimate(100.0)
    assert e1.pos_m[0] == pytest.approx(100.0, abs=1.0)
    np.testing.assert_array_equal(e1.pos_m, e2.pos_m)
    assert e1.pos_cov_m2[0, 0] < tr.estimate(200.0).pos_cov_m2[0, 0]


def test_degenerate_fixes_are_skipped_and_no_track_raises(make) -> None:
    tr = make()
    assert not tr.initialised
    with pytest.raises(EstimationError):
        tr.estimate(0.0)
    assert tr.update(0.0, [0.0, 0.0], np.full((2, 2), np.inf)) is False
    assert tr.update(0.0, [np.nan, 0.0], np.eye(2)) is False
    assert not tr.initialised
    assert tr.update(0.0, [1.0, 2.0], np.eye(2)) is True
    assert tr.initialised


def test_outlier_is_gated_then_a_persistent_jump_restarts_the_track(make) -> None:
    tr = make(gate_chi2=25.0, max_rejects=2)
    for k in range(5):
        assert tr.update(float(k), [0.0, 0.0], np.eye(2) * 4.0)
    assert tr.update(5.0, [500.0, 0.0], np.eye(2) * 4.0) is False  # mirror fix: gated
    assert tr.estimate(5.0).pos_m[0] == pytest.approx(0.0, abs=1.0)
    assert tr.update(6.0, [500.0, 0.0], np.eye(2) * 4.0) is False
    assert tr.update(7.0, [500.0, 0.0], np.eye(2) * 4.0) is True  # third in a row: restart
    assert tr.restarts == 1
    assert tr.estimate(7.0).pos_m[0] == pytest.approx(500.0)


def test_a_wrong_first_fix_is_abandoned_despite_vague_fixes_in_between(make) -> None:
    """A track started 3.4 km off must not be kept alive by vague far-away local modes that pass
    the gate only by their own huge covariance (found in the fig13 experiment's lost runs)."""
    from gcs_loc.estimation.base import TickBatch
    from gcs_loc.estimation.ingest import InterpolatingRssIngest
    from gcs_loc.estimation.localiser import MaximumLikelihoodLocaliser
    from gcs_loc.estimation.pipeline import EstimationPipeline
    from gcs_loc.geo import LocalFrame
    from gcs_loc.rss import LogDistanceRssModel

    model = LogDistanceRssModel(30.0, 2.5, 1.0, 0.13)
    target = np.array([1300.0, 840.0])
    tracker = make()
    tracker.update(0.0, target + [3000.0, 1500.0], np.eye(2) * 100.0**2)
    pipe = EstimationPipeline(InterpolatingRssIngest(LocalFrame(47.0, 8.0, 400.0), [1, 2, 3, 4, 5]),
                              MaximumLikelihoodLocaliser(model), tracker, model)
    rng = np.random.default_rng(1)
    ang = np.arange(5) * 2 * np.pi / 5
    base = target + 400 * np.c_[np.cos(ang), np.sin(ang)]
    uav = np.concatenate([np.c_[base, np.full(5, 100.0)]] * 30)
    errs = []
    for k in range(8):
        batch = TickBatch(30.0 * k, 30.0 * (k + 1), np.tile(np.arange(1, 6), 30),
                          30.0 * k + np.linspace(0, 29, 150), model.simulate(uav, target, rng), uav)
        errs.append(float(np.hypot(*(pipe.estimate(batch).track.pos_m - target))))
    assert errs[0] > 3000.0  # the wrong track first rejects the good fix
    assert max(errs[4:]) < 100.0, errs  # then restarts on the data and stays there


def test_vague_accepted_fixes_do_not_reset_the_rejection_count(make) -> None:
    tr = make(max_rejects=2)
    tr.update(0.0, [0.0, 0.0], np.eye(2) * 25.0)
    far = [5000.0, 0.0]
    assert not tr.update(10.0, far, np.eye(2) * 25.0)
    assert not tr.update(20.0, far, np.eye(2) * 25.0)
    assert tr.update(30.0, [80_000.0, 0.0], np.eye(2) * 1e10)  # vague: passes the gate
    assert tr.update(40.0, far, np.eye(2) * 25.0)  # third informative rejection → restart
    assert tr.restarts == 1
    np.testing.assert_allclose(tr.estimate(40.0).pos_m, far)


def _turn(rng: np.random.Generator, n: int, dt: float, sigma_m: float):
    """A 10 m/s target: straight for 10 ticks, then a coordinated turn at 3 deg/s."""
    pos, v = np.array([0.0, 0.0]), np.array([10.0, 0.0])
    w = np.deg2rad(3.0)
    out = []
    for k in range(n):
        out.append((k * dt, pos.copy(), pos + rng.normal(0.0, sigma_m, 2)))
        if k >= 10:
            c, s = np.cos(w * dt), np.sin(w * dt)
            v = np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])
        pos = pos + v * dt
    return out


def test_imm_tracker_follows_a_turn_better_than_the_cv_tracker_and_calls_it_ct() -> None:
    rng = np.random.default_rng(5)
    track = _turn(rng, 30, 5.0, 5.0)
    # turn-rate prior wide enough for 3 deg/s (the imm defaults are tuned to the paper's 0.15)
    cv, imm = ConstantVelocityKalmanTracker(), ImmEkfTracker(ImmPredictor(
        q_turn_rad2ps3=1e-6, w0_sd_radps=0.05))
    err = {"cv": [], "imm": []}
    for t, truth, z in track:
        for name, tr in (("cv", cv), ("imm", imm)):
            tr.update(t, z, np.eye(2) * 25.0)
            err[name].append(np.linalg.norm(tr.estimate(t).pos_m - truth))
    rms = {k: float(np.sqrt(np.mean(np.square(v[15:])))) for k, v in err.items()}
    assert rms["imm"] < 0.7 * rms["cv"], rms
    assert int(np.argmax(imm.mode_probabilities)) == 2  # CT
