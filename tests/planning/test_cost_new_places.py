"""The new-places objective (posterior objective under correlated shadowing, issue 15 item 3):
the shadowing weights of places and steps, the kernel against the float64 reference, and what
the weights do to the objective."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from planning_helpers import posterior_case

from gcs_loc.assembly import cost_spec_of
from gcs_loc.errors import MissionError, PlanningError
from gcs_loc.mission import load_mission
from gcs_loc.planning.cost import CostSpec, CrlbNumbaCost, CrlbReferenceCost
from gcs_loc.planning.shadowing import CountField, correlation, place_weights, step_weights
from gcs_loc.rss import LogDistanceRssModel
from gcs_loc.rss.shadowing import group_weight

MODEL = LogDistanceRssModel(p0_dbm=30.0, gamma=2.5, alpha=1.0, sigma0_db=0.13)
SH_DB, DC_M, N = 6.0, 100.0, 30.0


def _spec(c, unknown=False, sh=SH_DB, model=MODEL):
    return CostSpec(model=model, unknown_p0=unknown, n_per_tick=N, decay=0.8, dt_s=30.0,
                    constraints=c, penalty_weight=0.0, accumulate=True, shadowing_sd_db=sh,
                    shadowing_decorrelation_m=DC_M)


def _exact_info(xy_m: np.ndarray, n: np.ndarray, var: float) -> float:
    """1ᵀ Σ⁻¹ 1 over every sample (each place's n samples at its position): the information
    about a common level of samples with noise var δ_ij + σ_sh² exp(−Δ_ij/d_c)."""
    pts = np.repeat(xy_m, n.astype(int), axis=0)
    dist = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    cov = var * np.eye(len(pts)) + SH_DB ** 2 * np.exp(-dist / DC_M)
    return float(np.ones(len(pts)) @ np.linalg.solve(cov, np.ones(len(pts))))


def test_places_at_one_spot_add_up_to_the_information_of_all_their_samples(
        constraint_arrays) -> None:
    """Four gathered places at one spot: their weights times their samples are exactly what
    all the samples tell with one shared shadowing value (1ᵀΣ⁻¹1), and the first keeps the
    first-visit weight 1 / (1 + n σ_sh² / σ²)."""
    spec = _spec(constraint_arrays)
    target = np.array([1000.0, 0.0])
    uav = np.tile([0.0, 0.0, 0.0], (4, 1))
    ticks = np.array([1.0, 0.5, 1.0, 1.0])
    tau = place_weights(spec, uav, ticks, target)
    var = MODEL.sigma0_db ** 2 * 1000.0
    assert tau[0] == pytest.approx(1.0 / (1.0 + N * SH_DB ** 2 / var))
    assert np.all(np.diff(tau) < 0)  # every revisit is worth less than the one before
    got = float(np.sum(tau * ticks * N)) / var
    assert got == pytest.approx(_exact_info(uav[:, :2], ticks * N, var), rel=1e-9)
    # places 6 d_c apart or more do not see each other
    far = np.array([[0.0, 0.0, 0.0], [6.5 * DC_M, 0.0, 0.0]])
    tau_far = place_weights(spec, far, np.ones(2), np.array([3.25 * DC_M, 1000.0]))
    assert tau_far[0] == pytest.approx(tau_far[1])
    # no shadowing: every place counts fully
    assert np.all(place_weights(_spec(constraint_arrays, sh=0.0), uav, ticks, target) == 1.0)


def test_a_step_on_a_gathered_place_is_worth_less_than_a_step_at_a_new_one(
        constraint_arrays) -> None:
    spec = _spec(constraint_arrays)
    tmean = np.array([[1000.0, 0.0], [1000.0, 0.0]])
    field = CountField.build(np.array([[0.0, 0.0]]), np.array([N]), np.array([-50.0, -50.0]),
                             np.array([50.0, 1050.0]), DC_M)
    assert field(np.array([0.0, 0.0])) == pytest.approx(N)  # on a node: the exact sum
    # drone 0 stays on the gathered place, drone 1 is 10 d_c away; step 2 drone 1 comes back
    # to where drone 0 measured at step 1
    pos = np.array([[[0.0, 0.0], [0.0, 0.0]],
                    [[0.0, 1000.0], [0.0, 5.0]]])
    alt = np.array([100.0, 100.0])
    tau = step_weights(spec, pos, alt, tmean, field)
    var0 = MODEL.var_db2(np.sqrt(1000.0 ** 2 + 100.0 ** 2))
    var1 = MODEL.var_db2(np.sqrt(1000.0 ** 2 + 1000.0 ** 2 + 100.0 ** 2))
    vs = SH_DB ** 2
    assert tau[0, 0] == pytest.approx(float(group_weight(N, N, var0, vs)))
    assert tau[1, 0] == pytest.approx(float(group_weight(0.0, N, var1, vs)))  # a first visit
    # step 2 of drone 0: the place (N) and its own step 1 (N) were there before
    assert tau[0, 1] == pytest.approx(float(group_weight(2 * N, N, var0, vs)))
    # step 2 of drone 1, 5 m from the place: the place, drone 0's two steps (one this step:
    # drones before it count) and nothing of its own far step
    # its own step 1 is 995 m off: past the cutoff; the place's part is read off the grid
    n_prev = float(field(np.array([0.0, 5.0]))) + 2 * N * np.exp(-5.0 / DC_M)
    assert float(field(np.array([0.0, 5.0]))) == pytest.approx(N * np.exp(-5.0 / DC_M),
                                                               rel=0.02)
    var = MODEL.var_db2(np.sqrt(1000.0 ** 2 + 5.0 ** 2 + 100.0 ** 2))
    assert tau[1, 1] == pytest.approx(float(group_weight(n_prev, N, var, vs)), rel=1e-9)
    assert tau[0, 0] < tau[1, 0] and tau[1, 1] < tau[1, 0]
    assert np.all((tau > 0) & (tau <= 1))


def test_the_count_field_is_the_exact_sum_on_its_nodes_and_close_between_them() -> None:
    rng = np.random.default_rng(2)
    places = rng.uniform(-400, 400, (30, 2))
    counts = rng.uniform(5, 60, 30)
    field = CountField.build(places, counts, np.array([-900.0, -700.0]),
                             np.array([900.0, 800.0]), DC_M)
    assert field.cell_m == DC_M / 8
    ny, nx = field.grid.shape
    assert field.x0_m + (nx - 1) * field.cell_m >= 900.0
    assert field.y0_m + (ny - 1) * field.cell_m >= 800.0

    def exact(xy):
        d = np.linalg.norm(xy[..., None, :] - places, axis=-1)
        return np.sum(counts * correlation(d, DC_M), axis=-1)

    nodes = np.stack([field.x0_m + field.cell_m * rng.integers(0, nx, 200),
                      field.y0_m + field.cell_m * rng.integers(0, ny, 200)], axis=-1)
    np.testing.assert_allclose(field(nodes), exact(nodes), rtol=1e-12, atol=1e-12)
    pts = rng.uniform([-900, -700], [900, 800], (2000, 2))
    got, want = field(pts), exact(pts)
    assert np.max(np.abs(got - want)) <= 0.02 * np.max(want)
    # next to a place the grid cuts the cusp of exp(−Δ/d_c): by less than a tenth of the
    # place's own count (half a cell's diagonal over d_c: 0.088)
    near = places + rng.uniform(-3, 3, (30, 2))
    assert np.all(np.abs(field(near) - exact(near)) <= 0.1 * counts)
    # no places: zero everywhere
    empty = CountField.build(np.zeros((0, 2)), np.zeros(0), np.zeros(2), np.ones(2) * 10, DC_M)
    assert np.all(empty(pts) == 0.0)
    # a box too large for the grid at d_c / 8 gets a coarser one, at most 512 nodes a side
    big = CountField.build(places, counts, np.array([-1e5, -10.0]), np.array([1e5, 10.0]), DC_M)
    assert max(big.grid.shape) <= 512 + 1 and big.cell_m > DC_M / 8


@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=["f32", "f64"])
@pytest.mark.parametrize("unknown", [False, True], ids=["known-p0", "unknown-p0"])
@pytest.mark.parametrize("alpha", [1.0, 1.5], ids=["alpha1", "alpha1.5"])
def test_fast_matches_reference_new_places_objective(alpha, unknown, dtype,
                                                    constraint_arrays) -> None:
    model = dataclasses.replace(MODEL, alpha=alpha, sigma0_db=0.13 if alpha == 1.0 else 0.05)
    spec = _spec(constraint_arrays, unknown=unknown, model=model)
    rng = np.random.default_rng(5)
    for m, h, k, g in ((1, 3, 8, 4), (4, 3, 16, 12), (5, 5, 8, 0), (2, 1, 1, 3)):
        # gathered places among the drones (within a few d_c), so the weights matter
        pos0, vel0, alt, samples, u, places, w = posterior_case(rng, m, h, k, 12, g, 300.0)
        ref = CrlbReferenceCost(spec, pos0, vel0, alt, None, places, w)(u, samples)
        fast = CrlbNumbaCost(spec, pos0, vel0, alt, dtype=dtype, prior_uav_m=places,
                             prior_ticks=w)(u, samples)
        assert np.all(np.isfinite(ref)) and np.all(ref > 0)
        np.testing.assert_allclose(fast, ref, rtol=1e-5 if dtype == np.float32 else 1e-9)
        # the same plans without shadowing: another objective (the weights are not all 1)
        plain = CrlbReferenceCost(_spec(constraint_arrays, unknown, 0.0, model), pos0, vel0,
                                  alt, None, places, w)(u, samples)
        assert not np.allclose(plain, ref, rtol=1e-3)


def test_the_objective_prefers_the_plan_that_leaves_the_measured_places(
        constraint_arrays) -> None:
    """Two drones, the emitter 1.5 km north: staying where five ticks were gathered costs more
    than flying east, and the new-places objective prefers flying off much more strongly than
    the posterior objective counting every sample as independent (hold / fly 1.37 against
    1.12 here): the margin is the shadowing weights', not the geometry's."""
    pos0 = np.array([[0.0, 0.0], [400.0, 0.0]])
    vel0 = np.zeros((2, 2))
    alt = np.array([100.0, 100.0])
    samples = np.tile([[[0.0, 1500.0]]], (3, 4, 1))
    places = np.column_stack([np.repeat(pos0, 5, axis=0), np.full(10, 100.0)])
    ticks = np.ones(10)
    # candidate 0: hold (minimum speed, no turn); candidate 1: full speed, no turn, drones
    # flying apart (vel0 = 0: the heading is east for both)
    u = np.zeros((2, 2, 3, 2))
    u[0, :, :, 1] = -1.0
    u[1, :, :, 1] = 1.0
    on = CrlbReferenceCost(_spec(constraint_arrays), pos0, vel0, alt, None, places, ticks)
    hold, fly = on(u, samples)
    assert fly < hold
    plain = CrlbReferenceCost(_spec(constraint_arrays, sh=0.0), pos0, vel0, alt, None, places,
                              ticks)
    hold0, fly0 = plain(u, samples)
    assert hold / fly > 1.15 * (hold0 / fly0)
    fast = CrlbNumbaCost(_spec(constraint_arrays), pos0, vel0, alt, dtype=np.float32,
                         prior_uav_m=places, prior_ticks=ticks)(u, samples)
    np.testing.assert_allclose(fast, [hold, fly], rtol=1e-5)


def test_the_spec_checks_its_shadowing_and_the_mission_needs_it(constraint_arrays,
                                                               tmp_path) -> None:
    with pytest.raises(PlanningError, match="shadowing_sd_db"):
        _spec(constraint_arrays, sh=-1.0)
    with pytest.raises(PlanningError, match="shadowing_decorrelation_m"):
        dataclasses.replace(_spec(constraint_arrays), shadowing_decorrelation_m=0.0)
    assert not _spec(constraint_arrays, sh=0.0).new_places
    assert not dataclasses.replace(_spec(constraint_arrays), accumulate=False).new_places
    mission = load_mission("missions/paper-realistic.yaml")
    planner = mission.planner.model_copy(update={"objective": "new-places"})
    spec = cost_spec_of(mission.model_copy(update={"planner": planner}))
    assert spec.new_places and spec.accumulate
    assert (spec.shadowing_sd_db, spec.shadowing_decorrelation_m) == (6.0, 100.0)
    # the posterior objective keeps every sample independent
    post = cost_spec_of(mission.model_copy(update={
        "planner": mission.planner.model_copy(update={"objective": "posterior"})}))
    assert post.accumulate and not post.new_places
    # without shadowing in the estimator, new-places is refused in one sentence
    quick = Path("missions/quick.yaml").read_text()
    assert "\nplanner:\n" in quick and "shadowing_sd_db" not in quick
    f = tmp_path / "m.yaml"
    f.write_text(quick.replace("\nplanner:\n", "\nplanner:\n  objective: new-places\n", 1))
    with pytest.raises(MissionError, match="new-places needs .*estimator.shadowing_sd_db"):
        load_mission(f)

