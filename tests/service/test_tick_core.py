"""The one tick core: the live runner, the lockstep experiments and a worker process agree.

* The runner (:class:`MissionRunner`, pre-flight, vehicle-time scheduling, ingest with
  position interpolation, setpoint streaming) flown over a :class:`FakeLink` on a lockstep world
  gives the same ticks as :func:`fly_lockstep` on an identical world with the same seeds:
  same modes, the same plans flown (drone positions within 0.5 m: the plans follow the
  estimates' millimetre differences continuously), estimates within 1e-3 of
  their CRLB (the link reports positions in WGS-84 degrees, which the runner converts back,
  the lockstep loop knows them exactly; the ML fit's convergence tolerance does the rest).
* :class:`ProcessTickSolver` gives the same solutions as the in-process :class:`TickSolver`.
* The replay's offline plan of a log uses the same solver (``test_replay.py`` covers its rows).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs_loc.assembly import build_core, build_planner, build_solver
from gcs_loc.estimation import TickBatch
from gcs_loc.experiments.lockstep import LockstepSettings, LockstepWorld, fly_lockstep
from gcs_loc.geo import LocalFrame
from gcs_loc.link.fake import FakeLink
from gcs_loc.link.protocol import VehicleLink
from gcs_loc.mission import load_mission
from gcs_loc.planning import SwarmState
from gcs_loc.prediction import build_predictor
from gcs_loc.service.clock import HubVehicleClock
from gcs_loc.service.outputs import RunOutputs
from gcs_loc.service.runner import MissionRunner
from gcs_loc.service.tick import TickInput, TickSolution

SMALL = Path(__file__).resolve().parents[1] / "experiments" / "small.yaml"


def _fly_runner_on_fake(mission, seeds, tmp_path, ticks):
    """MissionRunner over a FakeLink whose world is the lockstep world of ``seeds``."""
    rss_ss, gcs_ss, est_ss = seeds.spawn(3)  # as fly_lockstep spawns them
    settings = LockstepSettings()
    world = LockstepWorld(mission, np.random.default_rng(rss_ss), settings)
    frame = LocalFrame(mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m)
    link = FakeLink(world, frame, [v.sysid for v in mission.vehicles],
                    rss_period_s=1.0 / mission.sim.rss_rate_hz)
    solver = build_solver(mission, rng=np.random.default_rng(gcs_ss),
                          stages=(build_predictor(mission.predictor), build_planner(mission)),
                          warm=True, estimator_rng=np.random.default_rng(est_ss))
    core = build_core(mission, solver, settings.runner)
    outputs = RunOutputs(tmp_path, len(mission.vehicles))
    flown = mission.model_copy(update={"duration_s": ticks * mission.planner.tick_s})
    runner = MissionRunner(flown, link, core, outputs,
                           HubVehicleClock(link, [v.sysid for v in mission.vehicles]),
                           truth=world.truth, settings=settings.runner, inline=True)
    result = runner.run()
    outputs.close()
    return result, link, runner


def test_fake_link_is_a_vehicle_link() -> None:
    mission = load_mission(SMALL)
    world = LockstepWorld(mission, np.random.default_rng(0))
    frame = LocalFrame(mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m)
    assert isinstance(FakeLink(world, frame, [v.sysid for v in mission.vehicles]), VehicleLink)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_runner_on_a_fake_link_flies_the_lockstep_ticks(seed, tmp_path) -> None:
    # the runner's samples come through the link (positions as WGS-84 degrees, 1e-7 deg
    # steps), the lockstep loop's straight from the world: centimetres apart. The deterministic
    # ml-kalman estimator turns that into estimates ~1e-4 of the CRLB apart; the particle
    # filter's resampling is chaotic in its inputs (a weight moved by 1e-9 can pick another
    # parent), so the scheduling is compared tick for tick with ml-kalman
    mission = load_mission(SMALL)
    mission = mission.model_copy(update={"estimator": mission.estimator.model_copy(
        update={"method": "ml-kalman"})})
    ticks = 6
    seeds = np.random.SeedSequence([7, seed])
    rec = fly_lockstep(mission, build_predictor(mission.predictor), build_planner(mission),
                       seeds, ticks=ticks)
    result, link, runner = _fly_runner_on_fake(mission, np.random.SeedSequence([7, seed]),
                                               tmp_path, ticks)
    assert result.status == "completed", result.error
    track = np.genfromtxt(tmp_path / "track.csv", delimiter=",", names=True, dtype=None,
                          encoding="utf-8")
    assert len(track) == ticks == len(rec["t_s"])
    np.testing.assert_allclose(track["t_s"], rec["t_s"])
    # estimates agree to the ML fit's convergence: a flat likelihood stops its refinement
    # within ~1e-4 of its CRLB of the answer; 1e-3 of it (≥ 5 cm) is the bound checked
    tol_m = np.maximum(1e-3 * np.asarray(rec["crlb_rmse_m"]), 0.05)
    assert np.all(np.abs(track["est_x_m"] - rec["est_x_m"]) <= tol_m)
    assert np.all(np.abs(track["est_y_m"] - rec["est_y_m"]) <= tol_m)
    np.testing.assert_allclose(track["true_x_m"], rec["true_x_m"], atol=1e-3)  # csv: mm
    modes = [str(m) if str(m) not in ("", "nan") else "" for m in track["mode"]]
    assert modes == rec["mode"]
    # the drones flew the same plans: their positions at each tick's end agree
    uav = np.array(rec["uav_m"])
    for i in range(len(mission.vehicles)):
        np.testing.assert_allclose(track[f"uav{i + 1}_x_m"], uav[:, i, 0], atol=0.5)
        np.testing.assert_allclose(track[f"uav{i + 1}_y_m"], uav[:, i, 1], atol=0.5)
    assert result.summary["rmse_m"] == pytest.approx(rec["rmse_m"], rel=1e-3)
    assert runner.holds == rec["holds"]
    # the runner ended the flight as a flight ends: every drone brought home and down (LAND
    # over home after its guided route, or the vehicle's RTL as the fallback; §3.6)
    assert sorted({s for c, s in link.commands if c in ("land", "rtl")}) == [
        v.sysid for v in mission.vehicles]
    assert not any(link.armed)


def _world_batches(mission, seed: int, ticks: int) -> tuple[list[TickBatch], SwarmState]:
    """``ticks`` 60 s batches of a lockstep world's RSS (drones hovering where they start),
    and the swarm's state at the end."""
    world = LockstepWorld(mission, np.random.default_rng(seed))
    batches = []
    m = len(mission.vehicles)
    sysids = np.array([v.sysid for v in mission.vehicles])
    for tick in range(ticks):
        rss, pos, t = [], [], []
        for _k in range(60):
            for _ in range(10):
                world.step()
            r, p = world.rss()
            rss.append(r)
            pos.append(p)
            t.append(np.full(m, world.t_s))
        batches.append(TickBatch(60.0 * tick, 60.0 * (tick + 1), np.tile(sysids, 60),
                                 np.concatenate(t), np.concatenate(rss), np.concatenate(pos)))
    state = SwarmState(world.pos_xy(), np.zeros((m, 2)), np.ones(m, bool), world.altitude_m)
    return batches, state


@pytest.mark.integration
def test_a_worker_process_solves_exactly_as_in_process() -> None:
    from gcs_loc.service.worker import ProcessTickSolver

    mission = load_mission(SMALL)
    local = build_solver(mission, rng=np.random.default_rng(11), warm=True)
    batches, state = _world_batches(mission, 3, 4)
    planned = 0
    with ProcessTickSolver(mission, seed=11, warm=True) as remote:
        remote.wait_ready()
        for b in batches:
            inp = TickInput(b, plan=True, state=state)
            a, r = local.solve(inp), remote.solve(inp)
            assert (a.est.track is None) == (r.est.track is None)
            if a.est.track is not None:
                np.testing.assert_array_equal(a.est.track.pos_m, r.est.track.pos_m)
            assert a.mode == r.mode and a.why == r.why
            if a.result is not None:
                planned += 1
                np.testing.assert_array_equal(a.result.next_pos_m, r.result.next_pos_m)
                # the predicted path for the live map comes back through the pipe too
                assert r.predicted_m is not None and r.predicted_cov_m2 is not None
                np.testing.assert_array_equal(a.predicted_m, r.predicted_m)
                np.testing.assert_array_equal(a.predicted_cov_m2, r.predicted_cov_m2)
            else:
                assert r.result is None
    assert planned >= 2  # the comparison covered plans, not only estimates


class _SeeingPlanner:
    """The mission's own planner, remembering the target samples it is given."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.seen: list[np.ndarray] = []

    def plan(self, state, samples, rng):
        self.seen.append(np.array(samples, dtype=np.float64))
        return self.inner.plan(state, samples, rng)

    def reset(self) -> None:
        self.inner.reset()


def test_a_planned_tick_carries_the_mean_and_spread_of_the_planners_samples() -> None:
    """``TickSolution.predicted_m`` is the per-step mean of the (H, K, 2) samples the planner
    planned against (the live map's predicted path), ``predicted_cov_m2`` their covariance;
    both None on a tick that is not planned or holds."""
    mission = load_mission(SMALL)
    solver = build_solver(mission, rng=np.random.default_rng(5))
    spy = _SeeingPlanner(solver.planner)
    solver.planner = spy
    batches, state = _world_batches(mission, 4, 4)
    h, k = mission.planner.horizon, mission.planner.samples
    first = solver.solve(TickInput(batches[0], plan=False))
    assert first.predicted_m is None and first.predicted_cov_m2 is None
    held = solver.solve(TickInput(batches[1], plan=True, state=state, hold="too few drones"))
    assert held.result is None and held.predicted_m is None and not spy.seen
    for b in batches[2:]:
        sol = solver.solve(TickInput(b, plan=True, state=state))
        assert sol.result is not None, sol.why
        samples = spy.seen[-1]
        assert samples.shape == (h, k, 2)
        assert sol.predicted_m.shape == (h, 2) and sol.predicted_cov_m2.shape == (h, 2, 2)
        np.testing.assert_allclose(sol.predicted_m, samples.mean(axis=1), rtol=0, atol=1e-9)
        for step in (0, h - 1):
            np.testing.assert_allclose(sol.predicted_cov_m2[step],
                                       np.cov(samples[step].T), rtol=1e-9, atol=1e-9)
    assert len(spy.seen) == 2


def test_a_refused_mode_change_stops_the_fake_flight_before_any_tick(tmp_path) -> None:
    """The fake link's seam in a service unit test: a drone that refuses GUIDED ends the
    pre-flight with CommandRejected naming it; no tick is flown, every drone is sent home."""
    from gcs_loc.errors import CommandRejected

    mission = load_mission(SMALL)
    world = LockstepWorld(mission, np.random.default_rng(0))
    frame = LocalFrame(mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m)
    sysids = [v.sysid for v in mission.vehicles]
    link = FakeLink(world, frame, sysids, refuse={sysids[1]: {"mode"}})
    solver = build_solver(mission, stages=(None, None))  # never asked to plan here
    core = build_core(mission, solver, LockstepSettings().runner)
    outputs = RunOutputs(tmp_path, len(sysids))
    result = MissionRunner(mission, link, core, outputs, HubVehicleClock(link, sysids),
                           inline=True).run()
    outputs.close()
    assert result.status == "failed" and isinstance(result.error, CommandRejected)
    assert result.error.sysid == sysids[1]
    # no tick flown (the return home that follows moves vehicle time on: guided routes, §3.6)
    assert result.summary["ticks"] == 0 and not (tmp_path / "track.csv").read_text().strip(
        ).splitlines()[1:]
    assert sorted({s for c, s in link.commands if c in ("land", "rtl")}) == sysids
    assert not any(link.armed)


@pytest.mark.integration
def test_a_bad_weights_file_fails_the_flight_before_any_drone_hears_from_us(tmp_path) -> None:
    """The worker process builds the predictor: its WeightsError (exit 2) reaches the caller
    as itself, before the link is opened (nothing sent, no tlog)."""
    import socket

    from gcs_loc.errors import WeightsError, exit_code_for
    from gcs_loc.service.session import fly_mission

    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(0.5)
    port = listener.getsockname()[1]
    mission = load_mission(SMALL)
    mission = mission.model_copy(update={
        "predictor": mission.predictor.model_copy(update={"weights": str(tmp_path / "no.pt")}),
        "vehicles": [v.model_copy(update={"connection": f"udpout:127.0.0.1:{port}"})
                     for v in mission.vehicles]})
    with pytest.raises(WeightsError) as info:
        fly_mission(mission, tmp_path / "run")
    assert exit_code_for(info.value) == 2 and "no.pt" in str(info.value)
    assert not (tmp_path / "run" / "telemetry.tlog").exists()
    with pytest.raises(TimeoutError):
        listener.recvfrom(2048)  # the vehicles' port never heard a frame
    listener.close()


def _plan_of(next_pos_m: np.ndarray) -> TickSolution:
    from gcs_loc.estimation.pipeline import TickEstimate
    from gcs_loc.planning import PlanResult

    m = len(next_pos_m)
    res = PlanResult(next_pos_m=next_pos_m, next_vel_mps=np.zeros((m, 2)),
                     trajectory_m=next_pos_m[:, None, :], cost=0.0, feasible=True,
                     fallback=None, evaluations=0)
    return TickSolution(TickEstimate(None, None, False, None, None), planned=True, result=res)


def test_a_drone_let_go_is_vetted_where_it_is_and_gets_no_more_steps() -> None:
    """Drone 2 was holding at (60, 0) when it left the plan (it flies home on its own); it is
    reported at (60, 400) now. Drone 1's step passes 20 m from (60, 0): vetted against the
    stale setpoint it would be refused on every tick (the swarm held to the mission's end);
    vetted where drone 2 is, it flies. Drone 2 itself is never commanded again."""
    from gcs_loc.service.runner import RunnerSettings

    mission = load_mission(SMALL)
    core = build_core(mission, solver=None, pursuit_settings=RunnerSettings())
    start = np.array([[0.0, 0.0], [60.0, 0.0], [0.0, 60.0]])
    for i in range(3):
        core.hold(i, start, 0.0)
    now = np.array([[0.0, 0.0], [60.0, 400.0], [0.0, 60.0]])
    core.release(1)
    alive = np.array([True, False, True])
    plan = np.array([[60.0, -20.0], [60.0, 0.0], [0.0, 160.0]])
    decision = core.apply(_plan_of(plan), now, 1.0, alive, now)
    assert decision.action == "plan" and decision.reasons == [], decision
    assert np.allclose(core.pursuit.to_m[0], plan[0]) and np.allclose(core.pursuit.to_m[2], plan[2])
    assert not core.pursuit.has_cmd[1]
    core.hold_all(now, 2.0)
    assert not core.pursuit.has_cmd[1]
    # not released (a lost drone holds at its setpoint): vetted there, and refused
    core2 = build_core(mission, solver=None, pursuit_settings=RunnerSettings())
    for i in range(3):
        core2.hold(i, start, 0.0)
    decision = core2.apply(_plan_of(plan), now, 1.0, alive, now)
    assert decision.reasons and "drones 0 and 1" in decision.reasons[0], decision
