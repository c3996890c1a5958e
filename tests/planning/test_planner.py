"""The planning seam end to end: every returned step is safe, lost drones hold, bad input fails."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from planning_helpers import make_mission, target_samples

from gcs_loc.assembly import build_planner
from gcs_loc.errors import PlanningError
from gcs_loc.mission import load_mission
from gcs_loc.mission.models import Obstacle
from gcs_loc.planning import PlanResult, SwarmState, check_positions
from gcs_loc.planning.constraints import ConstraintArrays, comm_violation, motion_violations
from gcs_loc.planning.mpc import shift_warm_start

OPTS = ("pso", "hpso", "ipso", "hpso8020")
#: planner.kind: the MPC and the static-ring baseline behind the same seam
KINDS = ("mpc", "ring")


def _kind(mission, kind: str):
    return mission.model_copy(update={"planner": mission.planner.model_copy(
        update={"kind": kind})})


def _state(pos, vel=None, alive=None, alt=100.0):
    pos = np.asarray(pos, dtype=float)
    m = len(pos)
    return SwarmState(
        pos_m=pos, vel_mps=np.zeros((m, 2)) if vel is None else vel,
        alive=np.ones(m, bool) if alive is None else alive, altitude_m=np.full(m, alt),
    )


def _assert_safe(mission, state, res: PlanResult, samples):
    """The returned step satisfies every hard constraint, or says why not."""
    c = ConstraintArrays.from_mission(mission.constraints)
    live = state.alive
    viol = check_positions(state.pos_m, res.next_pos_m, mission.constraints, live)
    viol += motion_violations(state.vel_mps[live], res.next_vel_mps[live], c)
    if comm_violation(res.next_pos_m[live], c.comm_range_m, c.comm_connected) > 1e-6:
        viol.append("comm")
    if c.standoff_m > 0:
        d = np.linalg.norm(res.next_pos_m[live] - samples[0].mean(0), axis=1)
        if np.any(d < c.standoff_m - 1e-6):
            viol.append("standoff")
    if res.feasible:
        assert viol == [] and res.violations == []
    else:
        assert viol and res.violations and res.fallback
    np.testing.assert_allclose(
        res.next_pos_m[live], state.pos_m[live] + res.next_vel_mps[live] * mission.planner.tick_s,
        atol=1e-6,
    )
    np.testing.assert_array_equal(res.next_pos_m[~live], state.pos_m[~live])
    np.testing.assert_array_equal(res.trajectory_m[:, 0], res.next_pos_m)


@pytest.mark.parametrize("opt", OPTS, ids=[f"opt={o}" for o in OPTS])
def test_plan_shapes_and_warm_start(opt):
    mission = make_mission(optimizer=opt, obstacles=[Obstacle(x_m=600, y_m=500, radius_m=80)])
    planner = build_planner(mission)
    rng = np.random.default_rng(0)
    state = _state([[v.start_x_m, v.start_y_m] for v in mission.vehicles])
    samples = target_samples(rng, 3, 16)
    res = planner.plan(state, samples, rng)
    assert res.next_pos_m.shape == (5, 2) and res.next_vel_mps.shape == (5, 2)
    assert res.trajectory_m.shape == (5, 3, 2)
    assert res.evaluations == 20 * 11
    assert res.feasible and res.fallback is None and np.isfinite(res.cost)
    _assert_safe(mission, state, res, samples)
    # the next tick starts from the plan's first step: the shifted plan is in its swarm
    state2 = _state(res.next_pos_m, res.next_vel_mps)
    res2 = planner.plan(state2, samples, rng)
    _assert_safe(mission, state2, res2, samples)
    x0 = shift_warm_start(planner._prev_u, state2.pos_m, state2.vel_mps, 30.0,
                          planner.spec.constraints)
    shifted_cost = planner.make_cost(state2)(x0[None], samples)
    assert res2.cost <= shifted_cost[0] + 1e-6


def test_shifted_warm_start_reproduces_the_plan():
    """Executing the first step exactly, the shifted controls replay steps 2..H of the plan and
    the new last step keeps heading and speed."""
    mission = make_mission(horizon=4)
    planner = build_planner(mission)
    rng = np.random.default_rng(6)
    state = _state([[v.start_x_m, v.start_y_m] for v in mission.vehicles])
    res = planner.plan(state, target_samples(rng, 4, 8), rng)
    state2 = _state(res.next_pos_m, res.next_vel_mps)
    c = planner.spec.constraints
    x0 = shift_warm_start(planner._prev_u, state2.pos_m, state2.vel_mps, 30.0, c)
    from gcs_loc.planning.constraints import rollout

    pos, vel = rollout(x0[None], state2.pos_m, state2.vel_mps, 30.0, c)
    np.testing.assert_allclose(pos[0, :, :3], res.trajectory_m[:, 1:], atol=1e-9)
    np.testing.assert_allclose(vel[0, :, 3], vel[0, :, 2], atol=1e-9)


def test_planner_improves_on_holding_still():
    mission = make_mission(particles=30, iterations=30)
    planner = build_planner(mission)
    rng = np.random.default_rng(1)
    state = _state([[v.start_x_m, v.start_y_m] for v in mission.vehicles])
    samples = target_samples(rng, 3, 16)
    res = planner.plan(state, samples, rng)
    cost = planner.make_cost(state)
    brake = np.zeros((1, 5, 3, 2))
    brake[..., 1] = -1.0  # from rest: stay at rest
    assert res.cost < 0.9 * cost(brake, samples)[0]


def test_fast_and_reference_planners_agree():
    """Same seed, same optimiser: the float64 reference planner and the numba one plan alike."""
    mission = make_mission(particles=10, iterations=4)
    state = _state([[v.start_x_m, v.start_y_m] for v in mission.vehicles])
    samples = target_samples(np.random.default_rng(2), 3, 16)
    fast = build_planner(mission).plan(state, samples, np.random.default_rng(9))
    ref = build_planner(mission, fast=False).plan(state, samples, np.random.default_rng(9))
    np.testing.assert_allclose(fast.next_pos_m, ref.next_pos_m, atol=1e-6)
    assert fast.cost == pytest.approx(ref.cost, rel=1e-5)


@pytest.mark.parametrize("kind", KINDS)
def test_lost_drones_hold_and_stay_obstacles(kind):
    mission = _kind(make_mission(min_separation_m=40.0), kind)
    planner = build_planner(mission)
    rng = np.random.default_rng(3)
    alive = np.array([True, False, True, True, False])
    state = _state([[0, 0], [50, 0], [100, 0], [150, 0], [200, 0]], alive=alive)
    samples = target_samples(rng, 3, 16)
    res = planner.plan(state, samples, rng)
    np.testing.assert_array_equal(res.next_pos_m[~alive], state.pos_m[~alive])
    np.testing.assert_array_equal(res.next_vel_mps[~alive], 0.0)
    np.testing.assert_array_equal(res.trajectory_m[1], np.repeat(state.pos_m[[1]], 3, axis=0))
    _assert_safe(mission, state, res, samples)
    assert res.feasible


@pytest.mark.parametrize("kind", KINDS)
def test_every_drone_lost_is_a_documented_hold(kind):
    mission = _kind(make_mission(), kind)
    res = build_planner(mission).plan(
        _state(np.zeros((5, 2)) + np.arange(5)[:, None] * 50, alive=np.zeros(5, bool)),
        target_samples(np.random.default_rng(0), 3, 4), np.random.default_rng(0))
    assert res.evaluations == 0 and res.fallback and "lost" in res.fallback
    assert res.feasible and np.all(res.next_vel_mps == 0)


@pytest.mark.parametrize("kind", KINDS)
def test_single_drone_plans(kind):
    mission = _kind(make_mission(m=1), kind)
    rng = np.random.default_rng(4)
    state = _state([[0.0, 0.0]])
    samples = target_samples(rng, 3, 8)
    res = build_planner(mission).plan(state, samples, rng)
    _assert_safe(mission, state, res, samples)
    assert res.feasible and np.linalg.norm(res.next_vel_mps) > 0


@pytest.mark.parametrize("samples", [
    np.full((3, 4, 2), np.nan), np.full((3, 4, 2), -np.inf), np.zeros((3, 0, 2)),
    np.zeros((2, 4, 2)), np.zeros((3, 4, 3)),
], ids=["nan", "inf", "k0", "wrong-horizon", "wrong-dim"])
@pytest.mark.parametrize("kind", KINDS)
def test_bad_samples_raise_planning_error(samples, kind):
    mission = _kind(make_mission(), kind)
    state = _state([[v.start_x_m, v.start_y_m] for v in mission.vehicles])
    with pytest.raises(PlanningError):
        build_planner(mission).plan(state, samples, np.random.default_rng(0))


@pytest.mark.parametrize("kind", KINDS)
def test_bad_state_raises_planning_error(kind):
    with pytest.raises(PlanningError):
        _state([[0.0, np.nan], [1.0, 2.0]])
    with pytest.raises(PlanningError):
        SwarmState(np.zeros((2, 2)), np.zeros((3, 2)), np.ones(2, bool), np.ones(2))
    with pytest.raises(PlanningError):
        build_planner(_kind(make_mission(), kind)).plan(_state(np.zeros((5, 2))),
                                                        np.zeros((3, 4, 2)), None)


def test_a_pair_starting_too_close_is_planned_apart():
    """Two drones starting 5 m apart with a 100 m separation: no step can restore it at once,
    but a step that opens the gap is feasible (the rule of
    :func:`gcs_loc.planning.constraints.path_separation_violation`): planned, not held."""
    mission = make_mission(m=2, min_separation_m=100.0, dvmax_mps=0.5)
    state = _state([[0.0, 0.0], [5.0, 0.0]])
    samples = target_samples(np.random.default_rng(0), 3, 4)
    res = build_planner(mission).plan(state, samples, np.random.default_rng(0))
    assert res.feasible and not res.violations, res.violations
    assert np.hypot(*(res.next_pos_m[0] - res.next_pos_m[1])) > 5.0
    _assert_safe(mission, state, res, samples)


def test_infeasible_start_is_reported_not_hidden():
    """A drone starting inside an obstacle's margin that it cannot leave in one step: every
    candidate violates; the least-violating action is returned and the violation named."""
    mission = make_mission(m=2, dvmax_mps=0.5, vmax_mps=1.0, obstacle_margin_m=0.0,
                           obstacles=[{"x_m": 0.0, "y_m": 0.0, "radius_m": 200.0}])
    state = _state([[0.0, 0.0], [500.0, 0.0]])
    samples = target_samples(np.random.default_rng(0), 3, 4)
    res = build_planner(mission).plan(state, samples, np.random.default_rng(0))
    assert not res.feasible and res.fallback and any("obstacle" in v for v in res.violations)


@pytest.mark.parametrize("kind", KINDS)
def test_paper_mission_tick_is_feasible(kind):
    mission = load_mission("missions/paper.yaml")
    mission = mission.model_copy(update={"planner": mission.planner.model_copy(
        update={"particles": 20, "iterations": 10, "kind": kind})})
    planner = build_planner(mission)
    rng = np.random.default_rng(0)
    state = _state([[v.start_x_m, v.start_y_m] for v in mission.vehicles])
    samples = target_samples(rng, 5, 64, centre=(2000.0, 1500.0))
    for _ in range(3):
        res = planner.plan(state, samples, rng)
        _assert_safe(mission, state, res, samples)
        assert res.feasible
        state = _state(res.next_pos_m, res.next_vel_mps)


# -- property tests: random and adversarial geometries --------------------------------------
@st.composite
def scenarios(draw):
    """A feasible start state (so that holding still is always a safe answer) and a target."""
    m = draw(st.integers(2, 6))
    kind = draw(st.sampled_from(["random", "close", "obstacle-between", "comm-barely",
                                 "target-in-obstacle"]))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    sep = draw(st.floats(10.0, 60.0))
    comm = 5000.0
    obstacles = []
    target = rng.uniform(800, 2000, 2)
    if kind == "close":  # just outside the separation distance, in a line
        pos = np.column_stack([np.arange(m) * (sep + 0.5), np.zeros(m)])
    elif kind == "comm-barely":  # a chain with links just inside the range
        comm = sep * 3.0
        pos = np.column_stack([np.arange(m) * (comm - 0.5), np.zeros(m)])
    else:
        pos = np.column_stack([np.arange(m) * (sep + 20.0), rng.uniform(-5, 5, m)])
    if kind == "obstacle-between":
        mid = 0.5 * (pos.mean(0) + target)
        obstacles = [Obstacle(x_m=mid[0], y_m=mid[1], radius_m=200.0)]
    if kind == "target-in-obstacle":
        obstacles = [Obstacle(x_m=target[0], y_m=target[1], radius_m=150.0)]
    speed = draw(st.floats(0.0, 3.0))
    vel = np.tile([speed * 0.8, speed * 0.6], (m, 1)) if kind != "comm-barely" else np.zeros((m, 2))
    mission = make_mission(
        m=m, optimizer=draw(st.sampled_from(OPTS)), particles=12, iterations=6,
        vmax_mps=draw(st.floats(3.5, 15.0)), dvmax_mps=3.0,
        dheading_max_deg=draw(st.floats(10.0, 180.0)), min_separation_m=sep, comm_range_m=comm,
        comm_mode=draw(st.sampled_from(["any", "connected"])), obstacles=obstacles,
        obstacle_margin_m=10.0, standoff_m=draw(st.sampled_from([0.0, 100.0])),
        geofence=[(-3000, -3000), (4000, -3000), (4000, 4000), (-3000, 4000)],
    )
    alive = np.ones(m, bool)
    if m > 2 and draw(st.booleans()):
        # lose a drone (in the comm chain only an end one: a lost middle link would break the
        # chain, an infeasible start that test_infeasible_start_is_reported_not_hidden covers)
        alive[draw(st.sampled_from([0, m - 1])) if kind == "comm-barely"
              else draw(st.integers(0, m - 1))] = False
    return mission, _state(pos, vel, alive), target_samples(rng, 3, 16, centre=target), seed


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_returned_step_always_satisfies_hard_constraints(case):
    mission, state, samples, seed = case
    planner = build_planner(mission)
    rng = np.random.default_rng(seed)
    for _ in range(2):  # two ticks: the second one warm-started
        res = planner.plan(state, samples, rng)
        _assert_safe(mission, state, res, samples)
        assert res.feasible, (res.fallback, res.violations)
        state = _state(res.next_pos_m, res.next_vel_mps, state.alive)


def test_kernel_threads_are_an_explicit_choice_with_the_same_plan():
    """Serial by default (no load sniffing); the parallel kernel plans exactly the same."""
    mission = make_mission(particles=12, iterations=5)
    state = _state([[v.start_x_m, v.start_y_m] for v in mission.vehicles])
    samples = target_samples(np.random.default_rng(3), 3, 16)
    default = build_planner(mission)
    assert default.parallel is False and default.make_cost(state).parallel is False
    threaded = build_planner(mission, parallel=True)
    assert threaded.make_cost(state).parallel is True
    a = default.plan(state, samples, np.random.default_rng(4))
    b = threaded.plan(state, samples, np.random.default_rng(4))
    np.testing.assert_array_equal(a.next_pos_m, b.next_pos_m)
    assert a.cost == b.cost


def test_ring_kind_builds_the_static_geometry_planner_at_the_ideal_radius():
    from gcs_loc.planning.ring import StaticGeometryPlanner, ideal_radius_m

    mission = _kind(make_mission(), "ring")
    planner = build_planner(mission)
    assert isinstance(planner, StaticGeometryPlanner)
    assert planner.radius_m == pytest.approx(ideal_radius_m(100.0, mission.emitter.alpha))
    given_r = mission.model_copy(update={"planner": mission.planner.model_copy(
        update={"ring_radius_m": 150.0})})
    assert build_planner(given_r).radius_m == 150.0
