"""The posterior objective (``CostSpec.accumulate``): the information already gathered plus the
plan's, against the float64 reference and against the RSS core's CRLB of every place at once."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from planning_helpers import posterior_case

from gcs_loc.assembly import cost_spec_of
from gcs_loc.errors import PlanningError
from gcs_loc.mission import load_mission
from gcs_loc.planning import MpcSwarmPlanner, SwarmState
from gcs_loc.planning.constraints import rollout
from gcs_loc.planning.cost import CostSpec, CrlbNumbaCost, CrlbReferenceCost, gathered_information
from gcs_loc.planning.optimizers import build_optimizer
from gcs_loc.rss import LogDistanceRssModel

MODELS = {
    "alpha1": LogDistanceRssModel(p0_dbm=30.0, gamma=2.5, alpha=1.0, sigma0_db=0.13),
    "alpha1.5": LogDistanceRssModel(p0_dbm=20.0, gamma=2.7, alpha=1.5, sigma0_db=0.05),
}


def _spec(model, unknown, c, accumulate=True):
    return CostSpec(model=model, unknown_p0=unknown, n_per_tick=30.0, decay=0.8, dt_s=30.0,
                    constraints=c, penalty_weight=0.0, accumulate=accumulate)


@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=["f32", "f64"])
@pytest.mark.parametrize("unknown", [False, True], ids=["known-p0", "unknown-p0"])
@pytest.mark.parametrize("model", MODELS.values(), ids=MODELS.keys())
def test_fast_matches_reference_posterior_objective(model, unknown, dtype, constraint_arrays):
    rng = np.random.default_rng(11)
    cases = [(1, 3, 8, 2), (1, 3, 8, 5), (4, 2, 16, 12), (2, 1, 1, 3)]
    if dtype == np.float64:
        # one drone with nothing gathered: a singular first step, the cap in both (float32
        # calls near-singular later steps singular below 1e-5, documented, the reference 1e-12)
        cases.append((1, 3, 8, 0))
    for m, h, k, g in cases:
        pos0, vel0, alt, samples, u, places, w = posterior_case(rng, m, h, k, 10, g)
        spec = _spec(model, unknown, constraint_arrays)
        ref = CrlbReferenceCost(spec, pos0, vel0, alt, None, places, w)(u, samples)
        fast = CrlbNumbaCost(spec, pos0, vel0, alt, dtype=dtype, prior_uav_m=places,
                             prior_ticks=w)(u, samples)
        assert np.all(np.isfinite(ref)) and np.all(ref > 0)
        rtol = 1e-4 if (unknown and dtype == np.float32) else 1e-5
        np.testing.assert_allclose(fast, ref, rtol=rtol)


@pytest.mark.parametrize("unknown", [False, True], ids=["known-p0", "unknown-p0"])
def test_posterior_objective_is_the_crlb_of_every_place_at_once(unknown, constraint_arrays):
    """Independent of the FIM sums: with unit weights and a static emitter, step h's bound is
    the RSS core's A-criterion of the gathered places and the plan's first h+1 positions taken
    as one swarm (each a tick of samples)."""
    model = MODELS["alpha1"]
    rng = np.random.default_rng(5)
    m, h, k, p, g = 2, 3, 6, 4, 7
    pos0, vel0, alt, _, u, places, _ = posterior_case(rng, m, h, k, p, g)
    places[:, 2] = alt[0]
    alt[:] = alt[0]
    target = rng.normal([900.0, -400.0], 300.0, (k, 2))
    samples = np.broadcast_to(target, (h, k, 2)).copy()
    spec = _spec(model, unknown, constraint_arrays)
    got = CrlbNumbaCost(spec, pos0, vel0, alt, dtype=np.float64, prior_uav_m=places,
                        prior_ticks=np.ones(g))(u, samples)
    pos, _ = rollout(u, pos0, vel0, spec.dt_s, spec.constraints)  # (P, M, H, 2)
    want = np.zeros(p)
    for i in range(p):
        for step in range(h):
            flown = pos[i, :, : step + 1].reshape(-1, 2)
            swarm = np.column_stack([np.concatenate([places[:, :2], flown]),
                                     np.full(g + flown.shape[0], alt[0])])
            tr = model.a_criterion(swarm[None], target, unknown_p0=unknown) / spec.n_per_tick
            want[i] += spec.decay ** step * float(np.mean(tr))
    np.testing.assert_allclose(got, want, rtol=1e-9)


def test_one_drone_has_a_finite_posterior_bound(constraint_arrays):
    """The A-criterion of one drone is degenerate (its documented 1/tr J mode); the posterior
    objective over a horizon of places is a true bound."""
    model = MODELS["alpha1"]
    rng = np.random.default_rng(2)
    pos0, vel0, alt, samples, u, places, w = posterior_case(rng, 1, 3, 8, 6, 4)
    spec = _spec(model, True, constraint_arrays)
    a = CrlbNumbaCost(_spec(model, True, constraint_arrays, accumulate=False), pos0, vel0, alt,
                      dtype=np.float64)(u, samples)
    post = CrlbNumbaCost(spec, pos0, vel0, alt, dtype=np.float64, prior_uav_m=places,
                         prior_ticks=w)(u, samples)
    assert np.all(np.isfinite(post)) and np.all(post < 1e11)
    assert not np.allclose(a, post)


def test_gathered_information_weights_and_shape_checks(constraint_arrays):
    model = MODELS["alpha1"]
    spec = _spec(model, True, constraint_arrays)
    places = np.array([[0.0, 0.0, 100.0], [300.0, 50.0, 100.0]])
    target = np.array([[1000.0, 200.0], [-500.0, 700.0]])
    j = gathered_information(spec, places, [0.5, 2.0], target)
    want = 0.5 * model.fim(places[:1][None], target, True) + 2.0 * model.fim(places[1:][None],
                                                                              target, True)
    np.testing.assert_allclose(j, want, rtol=1e-12)
    assert gathered_information(spec, np.zeros((0, 3)), [], target).shape == (2, 3, 3)
    with pytest.raises(PlanningError, match="one weight per place"):
        gathered_information(spec, places, [1.0], target)
    with pytest.raises(PlanningError, match="must match"):
        CrlbNumbaCost(spec, np.zeros((1, 2)), np.zeros((1, 2)), np.ones(1),
                      prior_uav_m=places, prior_ticks=[-1.0, 1.0])


def test_planner_remembers_places_with_decay_and_reset_forgets(constraint_arrays):
    spec = dataclasses.replace(_spec(MODELS["alpha1"], False, constraint_arrays),
                               prior_decay=0.5)
    opt = build_optimizer("pso", particles=8, iterations=3, groups=1, t_m=1, t_h=1, t_g=1)
    planner = MpcSwarmPlanner(spec, opt, horizon=2)
    rng = np.random.default_rng(0)
    samples = np.full((2, 4, 2), [800.0, 300.0])
    state = SwarmState(pos_m=[[0.0, 0.0], [60.0, 0.0]], vel_mps=np.zeros((2, 2)),
                       alive=[True, False], altitude_m=[100.0, 90.0])
    for _ in range(3):
        res = planner.plan(state, samples, rng)
        state = SwarmState(pos_m=res.next_pos_m, vel_mps=res.next_vel_mps, alive=[True, False],
                           altitude_m=[100.0, 90.0])
    uav, w = planner.gathered()
    assert uav.shape == (3, 3)  # the live drone at each of the three ticks, the lost one never
    np.testing.assert_allclose(w, [0.25, 0.5, 1.0])
    np.testing.assert_allclose(uav[0], [0.0, 0.0, 100.0])
    planner.reset()
    assert planner.gathered()[0].shape == (0, 3)
    a_planner = MpcSwarmPlanner(dataclasses.replace(spec, accumulate=False), opt, horizon=2)
    a_planner.plan(state, samples, rng)
    assert a_planner.gathered()[0].shape == (0, 3)  # the A-criterion keeps none


def test_mission_objective_reaches_the_cost_spec():
    mission = load_mission("missions/single-static.yaml")
    assert cost_spec_of(mission).accumulate is False
    post = mission.model_copy(update={"planner": mission.planner.model_copy(
        update={"objective": "posterior", "prior_decay": 0.7})})
    spec = cost_spec_of(post)
    assert spec.accumulate is True and spec.prior_decay == 0.7
