"""The fast cost kernel against the float64 reference, and the reference against the RSS core."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_loc.errors import PlanningError
from gcs_loc.mission.models import Constraints, Obstacle
from gcs_loc.planning.constraints import ConstraintArrays, rollout
from gcs_loc.planning.cost import CAP_M2, CostSpec, CrlbNumbaCost, CrlbReferenceCost
from gcs_loc.rss import LogDistanceRssModel

MODELS = {
    "alpha1": LogDistanceRssModel(p0_dbm=30.0, gamma=2.5, alpha=1.0, sigma0_db=0.13),
    "alpha2": LogDistanceRssModel(p0_dbm=10.0, gamma=3.2, alpha=2.0, sigma0_db=0.01),
    "alpha0": LogDistanceRssModel(p0_dbm=-5.0, gamma=2.0, alpha=0.0, sigma0_db=3.0),
    "alpha1.5": LogDistanceRssModel(p0_dbm=20.0, gamma=2.7, alpha=1.5, sigma0_db=0.05),
}


def _spec(model, unknown, c, w=1e8):
    return CostSpec(model=model, unknown_p0=unknown, n_per_tick=30.0, decay=0.8, dt_s=30.0,
                    constraints=c, penalty_weight=w)


def _case(rng, m, h, k, p, spread=300.0):
    pos0 = rng.uniform(-spread, spread, (m, 2))
    vel0 = rng.uniform(-3, 3, (m, 2))
    alt = rng.uniform(50, 150, m)
    samples = rng.normal([1500.0, 800.0], 200.0, (h, k, 2))
    u = rng.uniform(-1, 1, (p, m, h, 2))
    return pos0, vel0, alt, samples, u


@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=["f32", "f64"])
@pytest.mark.parametrize("unknown", [False, True], ids=["known-p0", "unknown-p0"])
@pytest.mark.parametrize("model", MODELS.values(), ids=MODELS.keys())
def test_fast_matches_reference_objective(model, unknown, dtype, constraint_arrays):
    rng = np.random.default_rng(3)
    for m, h, k in ((2, 1, 1), (5, 3, 16), (9, 2, 7)):
        pos0, vel0, alt, samples, u = _case(rng, m, h, k, 12)
        spec = _spec(model, unknown, constraint_arrays, w=0.0)  # objective only
        ref = CrlbReferenceCost(spec, pos0, vel0, alt)(u, samples)
        fast = CrlbNumbaCost(spec, pos0, vel0, alt, dtype=dtype)(u, samples)
        assert np.all(np.isfinite(ref)) and np.all(ref > 0)
        # float32 with unknown p0: the Schur complement cancels (documented; the planner uses
        # float64 for unknown p0), so it is held to 1e-4 only
        rtol = 1e-4 if (unknown and dtype == np.float32) else 1e-5
        np.testing.assert_allclose(fast, ref, rtol=rtol)


@pytest.mark.parametrize("connected", [False, True], ids=["comm-any", "comm-connected"])
def test_fast_matches_reference_with_penalties(connected):
    c = ConstraintArrays.from_mission(Constraints(
        vmax_mps=8.0, dvmax_mps=3.0, dheading_max_deg=45.0, vmin_mps=1.0, min_separation_m=150.0,
        comm_range_m=400.0, comm_mode="connected" if connected else "any", standoff_m=1400.0,
        obstacles=[Obstacle(x_m=100, y_m=50, radius_m=60), Obstacle(x_m=-200, y_m=0, radius_m=30)],
        geofence=[(-250, -250), (250, -250), (300, 0), (250, 250), (-250, 250)],
    ))
    rng = np.random.default_rng(5)
    pos0, vel0, alt, samples, u = _case(rng, 6, 4, 8, 16, spread=200.0)
    fixed = rng.uniform(-200, 200, (2, 2))
    spec = _spec(MODELS["alpha1"], False, c, w=1e4)
    ref_cost = CrlbReferenceCost(spec, pos0, vel0, alt, fixed)
    ref = ref_cost(u, samples)
    obj_only = CrlbReferenceCost(_spec(MODELS["alpha1"], False, c, w=0.0), pos0, vel0, alt, fixed)
    assert np.all(ref > obj_only(u, samples) + 1.0), "the penalties must be active in this case"
    fast = CrlbNumbaCost(spec, pos0, vel0, alt, fixed)(u, samples)
    np.testing.assert_allclose(fast, ref, rtol=1e-5)
    assert ref_cost.evaluations == 16


@pytest.mark.parametrize("connected", [False, True], ids=["comm-any", "comm-connected"])
@pytest.mark.parametrize("m", [7, 40])
def test_fast_matches_reference_on_the_early_out_paths(connected, m):
    """Rectangle fence (inner-box shortcut), obstacles near and far (bounding-box skip), a comm
    range the swarm sometimes exceeds (bounding-box skip or full check), many close pairs."""
    c = ConstraintArrays.from_mission(Constraints(
        vmax_mps=8.0, dvmax_mps=4.0, dheading_max_deg=60.0, vmin_mps=0.0, min_separation_m=60.0,
        comm_range_m=520.0, comm_mode="connected" if connected else "any",
        obstacles=[Obstacle(x_m=30, y_m=-20, radius_m=40), Obstacle(x_m=5000, y_m=0, radius_m=50)],
        geofence=[(-260, -260), (260, -260), (260, 260), (-260, 260)],
    ))
    rng = np.random.default_rng(11 + m)
    pos0, vel0, alt, samples, u = _case(rng, m, 3, 8, 24, spread=190.0)
    spec = _spec(MODELS["alpha1"], False, c, w=1e4)
    ref = CrlbReferenceCost(spec, pos0, vel0, alt)(u, samples)
    obj_only = CrlbReferenceCost(_spec(MODELS["alpha1"], False, c, w=0.0), pos0, vel0, alt)
    assert np.all(ref > obj_only(u, samples) + 1.0), "the penalties must be active in this case"
    fast = CrlbNumbaCost(spec, pos0, vel0, alt, dtype=np.float32)(u, samples)
    np.testing.assert_allclose(fast, ref, rtol=1e-5)


def test_fast_matches_reference_from_rest_with_signed_zero_velocity(constraint_arrays):
    """A drone at rest with velocity (-0, -0) (what braking to a stop produces) has heading 0 in
    both paths: atan2(-0, -0) = -π once turned the reference's first move the other way."""
    rng = np.random.default_rng(4)
    pos0, _, alt, samples, u = _case(rng, 5, 3, 8, 20)
    vel0 = np.full((5, 2), -0.0)
    u[:, :, 0, 1] = -1.0  # stay at rest on the first step (velocity comes out as signed zeros)
    spec = _spec(MODELS["alpha1"], False, constraint_arrays, w=0.0)
    ref = CrlbReferenceCost(spec, pos0, vel0, alt)(u, samples)
    fast = CrlbNumbaCost(spec, pos0, vel0, alt, dtype=np.float64)(u, samples)
    np.testing.assert_allclose(fast, ref, rtol=1e-9)


@pytest.mark.parametrize("cls", [CrlbNumbaCost, CrlbReferenceCost], ids=["numba", "reference"])
def test_bound_cost_equals_call_and_copies_samples(cls, constraint_arrays):
    rng = np.random.default_rng(8)
    pos0, vel0, alt, samples, u = _case(rng, 4, 3, 8, 10)
    cost = cls(_spec(MODELS["alpha1"], False, constraint_arrays), pos0, vel0, alt)
    want = cost(u, samples)
    bound = cost.bind(samples)
    samples += 500.0  # changing the caller's array after binding must not leak in
    np.testing.assert_array_equal(bound(u), want)
    assert cost.evaluations == 20
    with pytest.raises(PlanningError):
        bound(u[:, :3])
    with pytest.raises(PlanningError):
        cost.bind(np.full((3, 8, 2), np.nan))


def test_reference_equals_rss_core_a_criterion(constraint_arrays):
    """H=1, K=1, far from every constraint: the cost is a_criterion at the rolled-out point / n."""
    model = MODELS["alpha1"]
    pos0 = np.array([[0.0, 0.0], [400.0, 0.0], [0.0, 400.0]])
    vel0 = np.zeros((3, 2))
    alt = np.array([100.0, 120.0, 80.0])
    u = np.array([[[[0.3, 0.5]], [[-0.2, -1.0]], [[0.9, 0.1]]]])  # (1, 3, 1, 2)
    samples = np.array([[[1500.0, 900.0]]])
    spec = _spec(model, True, constraint_arrays)
    pos, _ = rollout(u, pos0, vel0, 30.0, constraint_arrays)
    uav = np.column_stack([pos[0, :, 0], alt])
    want = model.a_criterion(uav, samples[0, 0], unknown_p0=True) / 30.0
    got = CrlbReferenceCost(spec, pos0, vel0, alt)(u, samples)
    np.testing.assert_allclose(got, [want], rtol=1e-12)
    np.testing.assert_allclose(CrlbNumbaCost(spec, pos0, vel0, alt)(u, samples), [want], rtol=1e-9)


def test_single_drone_uses_inverse_information(constraint_arrays):
    model = MODELS["alpha1"]
    rng = np.random.default_rng(1)
    pos0, vel0, alt, samples, u = _case(rng, 1, 2, 5, 8)
    spec = _spec(model, False, constraint_arrays, w=0.0)
    ref = CrlbReferenceCost(spec, pos0, vel0, alt)(u, samples)
    assert np.all(ref < CAP_M2) and np.ptp(ref) > 0, "one drone still gets an informative cost"
    np.testing.assert_allclose(CrlbNumbaCost(spec, pos0, vel0, alt)(u, samples), ref, rtol=1e-5)


def test_degenerate_geometry_is_capped_not_nan(constraint_arrays):
    """Two drones collinear with the emitter at zero altitude: singular FIM -> CAP, never NaN."""
    model = MODELS["alpha1"]
    pos0 = np.array([[0.0, 0.0], [100.0, 0.0]])
    u = np.zeros((1, 2, 1, 2))  # keep still (zero velocity)
    samples = np.array([[[1000.0, 0.0]]])
    spec = _spec(model, False, constraint_arrays, w=0.0)
    for cost in (CrlbReferenceCost(spec, pos0, np.zeros((2, 2)), np.zeros(2)),
                 CrlbNumbaCost(spec, pos0, np.zeros((2, 2)), np.zeros(2))):
        np.testing.assert_allclose(cost(u, samples), [CAP_M2])


@pytest.mark.parametrize("bad", [
    np.full((3, 4, 2), np.nan), np.full((3, 4, 2), np.inf), np.zeros((3, 0, 2)), np.zeros((3, 4)),
], ids=["nan", "inf", "k0", "shape"])
def test_bad_samples_raise(bad, constraint_arrays):
    spec = _spec(MODELS["alpha1"], False, constraint_arrays)
    cost = CrlbNumbaCost(spec, np.zeros((2, 2)) + [[0, 0], [50, 0]], np.zeros((2, 2)), np.ones(2))
    with pytest.raises(PlanningError):
        cost(np.zeros((4, 2, 3, 2)), bad)


def test_candidate_shape_mismatch_raises(constraint_arrays):
    spec = _spec(MODELS["alpha1"], False, constraint_arrays)
    cost = CrlbReferenceCost(spec, [[0, 0], [50, 0]], np.zeros((2, 2)), np.ones(2))
    with pytest.raises(PlanningError, match="candidates"):
        cost(np.zeros((4, 3, 3, 2)), np.zeros((3, 4, 2)) + 500.0)


def test_parallel_and_serial_kernels_agree_exactly(constraint_arrays):
    rng = np.random.default_rng(8)
    pos0, vel0, alt, samples, u = _case(rng, 4, 3, 33, 25)
    spec = _spec(MODELS["alpha1"], False, constraint_arrays)
    par = CrlbNumbaCost(spec, pos0, vel0, alt, parallel=True)(u, samples)
    ser = CrlbNumbaCost(spec, pos0, vel0, alt, parallel=False)(u, samples)
    np.testing.assert_array_equal(par, ser)


def test_numba_rollout_matches_numpy_motion_map(constraint_arrays):
    """Objective-free: a penalty that depends only on the rollout (geofence) agrees to 1e-9 m."""
    c = ConstraintArrays.from_mission(Constraints(
        vmax_mps=8.0, vmin_mps=2.0, dvmax_mps=3.0, dheading_max_deg=35.0,
        geofence=[(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]))
    rng = np.random.default_rng(9)
    pos0, vel0, alt, samples, u = _case(rng, 3, 4, 2, 10)
    spec = _spec(MODELS["alpha1"], False, c, w=1.0)
    obj = CrlbReferenceCost(_spec(MODELS["alpha1"], False, c, w=0.0), pos0, vel0, alt)(u, samples)
    ref = CrlbReferenceCost(spec, pos0, vel0, alt)(u, samples) - obj
    fast = CrlbNumbaCost(spec, pos0, vel0, alt, dtype=np.float64)(u, samples) - obj
    assert np.all(ref > 100.0)  # every drone is far outside the tiny fence
    # differences of two costs: rounding of the (much larger) objective sets the tolerance
    np.testing.assert_allclose(fast, ref, rtol=1e-9, atol=1e-12 * float(np.max(obj)))


def test_polynomial_sincos_matches_libm():
    from gcs_loc.planning.cost import _sincos

    x = np.linspace(-np.pi, np.pi, 20001)
    got = np.array([_sincos(v) for v in x])
    np.testing.assert_allclose(got[:, 0], np.cos(x), rtol=0, atol=3e-11)
    np.testing.assert_allclose(got[:, 1], np.sin(x), rtol=0, atol=3e-11)
