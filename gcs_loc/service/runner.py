"""The mission runner: pre-flight, then one planning tick after another on vehicle time.

Per tick ``[t_start, t_end)`` of vehicle time::

    stream setpoints every stream_period_s  ──►  at t_end + grace: close the tick
    ingest → localise → track → row, summary  ──►  worker: predict → plan
    plan ready → SetpointGuard → new carrots (streamed while the next tick runs)

The hub's reader threads never wait for anything here; planning runs on a worker thread while the
main thread keeps streaming ``SET_POSITION_TARGET_GLOBAL_INT`` to every drone, so no drone is
left without a command stream while the planner thinks. Each drone flies its step by pure pursuit:
its setpoint lies on the straight segment from where it was commanded to the planned point,
half a second of travel ahead of the drone, with half the segment's velocity (at most
``0.75 vmax``) as feed-forward — so the vehicle's own speed limit is never the one that
binds, and a lagging vehicle is never made to sprint.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_loc.errors import GcsLocError
from gcs_loc.estimation import EstimationPipeline, InterpolatingRssIngest, TickEstimate
from gcs_loc.estimation.base import Localiser, Tracker
from gcs_loc.geo import LocalFrame
from gcs_loc.mission import Mission
from gcs_loc.rss import LogDistanceRssModel
from gcs_loc.service.clock import VehicleClock
from gcs_loc.service.live import NullView
from gcs_loc.service.metrics import SummaryAccumulator
from gcs_loc.service.outputs import RunOutputs, TrackRow
from gcs_loc.service.preflight import PreflightSettings, run_preflight
from gcs_loc.service.pursuit import PursuitCommander
from gcs_loc.service.safety import SetpointGuard, return_all_to_launch

__all__ = ["MissionRunner", "RunnerSettings", "RunResult", "model_of", "warm_up", "LAG_LIMIT_S"]

Truth = Callable[[float], tuple[float, float]]
# A tick closes once every live drone has reported its end (plus the grace), but waits for a
# lagging drone at most this long (vehicle seconds) beyond that.
LAG_LIMIT_S = 10.0


def model_of(mission: Mission) -> LogDistanceRssModel:
    """The mission's path-loss model (p0 is the guess when it is ``unknown``)."""
    em = mission.emitter
    return LogDistanceRssModel(em.p0_for_model_dbm, em.gamma, em.alpha, em.sigma0_db)


@dataclass(frozen=True)
class RunnerSettings:
    """Timing and safety settings of the tick loop (vehicle seconds unless said otherwise).

    Attributes
    ----------
    stream_period_s : float
        Between two setpoint streams to every drone.
    feedforward_fraction : float
        Share of the step's speed sent as velocity feed-forward; the rest comes from the
        position setpoint leading the drone by ``(1 - share) / kp`` seconds of travel, so a
        vehicle whose position loop has gain ``kp`` flies at the step's speed, and one whose
        setpoints come late (a busy link) slows down or stops instead of overshooting.
    vehicle_kp_per_s : float
        The vehicles' horizontal position gain (ArduCopter ``PSC_POSXY_P``, default 1/s).
    speed_fraction : float
        Commanded speeds are at most this fraction of ``vmax_mps``, leaving room for the
        vehicle's tracking (``kp·lead``) and acceleration transients.
    close_grace_s : float
        After a tick's end, before its batch is cut (lets the last samples arrive).
    min_live_drones : int
        Below this many live drones the swarm holds.
    echo_tol_m : float
        A POSITION_TARGET_GLOBAL_INT echo within this distance confirms a setpoint.
    stall_timeout_s : float
        Wall seconds vehicle time may stand still before the mission fails.
    preflight : PreflightSettings
    """

    stream_period_s: float = 1.0
    feedforward_fraction: float = 0.5
    vehicle_kp_per_s: float = 1.0
    speed_fraction: float = 0.75
    close_grace_s: float = 1.0
    min_live_drones: int = 3
    echo_tol_m: float = 1.0
    stall_timeout_s: float = 10.0
    preflight: PreflightSettings = field(default_factory=PreflightSettings)


@dataclass
class RunResult:
    """How a run ended."""

    status: str
    summary: dict[str, Any]
    error: BaseException | None = None


@dataclass
class _Pending:
    """A closed tick whose estimation (and plan) runs on the worker."""

    t_end_s: float
    batch: Any
    state: Any
    future: Future


@dataclass
class _JobOut:
    """What the worker made of a tick."""

    est: TickEstimate
    mode: str = ""
    result: Any = None
    plan_ms: float = math.nan
    why: str | None = None


def warm_up(mission: Mission, predictor: Any, planner: Any, swarm_state: Callable) -> None:
    """Run the predictor and planner once on a made-up tick (JIT compilation, caches), then
    make the planner forget it, so that the first real tick is not late."""
    rng = np.random.default_rng(0)
    start = np.array([[v.start_x_m, v.start_y_m] for v in mission.vehicles], float)
    target = start.mean(axis=0) + np.array([1000.0, 500.0])
    # a full window, so that the predictor's own path runs (with fewer fixes the nn predictor
    # falls back to the CV filter and torch's first call would land on the first real tick)
    n_fix = max(3, int(mission.predictor.window))
    fixes = target + np.arange(n_fix)[:, None] * np.array([10.0, 0.0])
    p = mission.planner
    tick = float(p.tick_s)
    try:
        samples = predictor.predict_samples(fixes, tick, p.horizon, p.samples, rng,
                                            cov_m2=np.tile(np.eye(2) * 1e4, (n_fix, 1, 1)))
        state = swarm_state(pos_m=start, vel_mps=np.zeros_like(start),
                            alive=np.ones(len(start), bool),
                            altitude_m=np.array([v.altitude_m for v in mission.vehicles]))
        planner.plan(state, samples, rng)
    finally:
        planner.reset()


class MissionRunner:
    """Flies a mission: everything it needs comes in through the constructor.

    Parameters
    ----------
    mission : Mission
    hub : LinkHub
        Entered (started) by the caller.
    localiser : Localiser
    tracker : Tracker
    predictor : MotionPredictor
        ``predict_samples`` and ``mode_of`` (``docs/interfaces.md``).
    planner : SwarmPlanner
        ``plan(state, samples, rng) -> PlanResult``.
    outputs : RunOutputs
    clock : VehicleClock
    check_positions : callable
        ``gcs_loc.planning.check_positions``.
    swarm_state : callable
        ``gcs_loc.planning.SwarmState`` (the constructor).
    view : live view, optional
        ``tick(dict)`` and ``say(str)``; default silent.
    truth : callable, optional
        ``truth(t_s) -> (x_m, y_m)`` of the emitter (sim only).
    rng : numpy.random.Generator, optional
        For the predictor's samples and the planner; default seeded by ``planner.seed``.
    settings : RunnerSettings
    warmed : bool
        The predictor and planner were already run once (see :func:`warm_up`); otherwise
        that happens on the worker during the pre-flight.
    """

    def __init__(
        self,
        mission: Mission,
        hub: Any,
        localiser: Localiser,
        tracker: Tracker,
        predictor: Any,
        planner: Any,
        outputs: RunOutputs,
        clock: VehicleClock,
        check_positions: Callable[..., list[str]],
        swarm_state: Callable[..., Any],
        view: Any = None,
        truth: Truth | None = None,
        rng: np.random.Generator | None = None,
        settings: RunnerSettings = RunnerSettings(),
        warmed: bool = False,
    ) -> None:
        self.warmed = bool(warmed)
        self.mission = mission
        self.hub = hub
        self.predictor = predictor
        self.planner = planner
        self.outputs = outputs
        self.clock = clock
        self.view = view if view is not None else NullView()
        self.truth = truth
        self.rng = rng if rng is not None else np.random.default_rng(mission.planner.seed)
        self.settings = settings
        self._swarm_state = swarm_state
        self.frame = LocalFrame(mission.origin.lat_deg, mission.origin.lon_deg,
                                mission.origin.alt_m)
        self.sysids = [v.sysid for v in mission.vehicles]
        self.m = len(self.sysids)
        self.altitude_m = np.array([v.altitude_m for v in mission.vehicles], dtype=np.float64)
        self.tick_s = float(mission.planner.tick_s)
        self.vmax_mps = float(mission.constraints.vmax_mps)
        self.model = model_of(mission)
        self.ingest = InterpolatingRssIngest(self.frame, self.sysids)
        self.pipeline = EstimationPipeline(self.ingest, localiser, tracker, self.model,
                                           mission.emitter.unknown_p0)
        self.guard = SetpointGuard(mission.constraints, check_positions)
        self.acc = SummaryAccumulator(mission.constraints, self.m)
        self.window: deque[tuple[NDArray, NDArray]] = deque(maxlen=mission.predictor.window)
        self.alive = np.zeros(self.m, dtype=bool)
        self.lost_ever: set[int] = set()
        # commanded segments, flown by pure pursuit (shared with the lockstep experiments)
        self.pursuit = PursuitCommander(self.m, self.tick_s, self.vmax_mps,
                                        mission.constraints.min_separation_m, self.settings)
        self.has_cmd = self.pursuit.has_cmd
        self._last_sent: list[tuple[float, float, float] | None] = [None] * self.m
        self.echo_misses = 0
        self.plans_skipped = 0
        self.setpoints_sent = 0
        self.holds = 0
        self.ticks_done = 0
        self.t_mission_start_s = math.nan
        self._t_catch = math.nan  # start of the oldest tick not yet cut (NaN: no RSS yet)
        self.last_track: Any = None
        self.status = "running"
        self.error: str | None = None
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="planner")

    # ------------------------------------------------------------------ I/O helpers
    def _pump(self) -> None:
        """Drain the hub's samples into the ingest; follow the drones' links."""
        self.ingest.add_positions(self.hub.drain_positions())
        self.ingest.add_rss(self.hub.drain_rss())
        for i, s in enumerate(self.sysids):
            lost = bool(self.hub.state(s).lost)
            if lost and self.alive[i]:
                self.lost_ever.add(s)
                self.view.say(f"vehicle {s} lost: it leaves the plan and holds")
                self._hold(i, self.clock.now_s())
            elif not lost and not self.alive[i] and self.ticks_done > 0:
                self.view.say(f"vehicle {s} regained: it rejoins the plan")
            self.alive[i] = not lost

    def _reported_xy(self, i: int) -> NDArray[np.float64]:
        st = self.hub.state(self.sysids[i])
        return self.frame.to_local(st.lat_deg, st.lon_deg)[:2]

    def _here_m(self, t_s: float) -> NDArray[np.float64]:
        """(M, 2) each drone's reported position, moved on to ``t_s`` with its reported
        velocity (the telemetry's age), NaN when unknown."""
        out = np.full((self.m, 2), np.nan)
        for i, s in enumerate(self.sysids):
            st = self.hub.state(s)
            xy = self.frame.to_local(st.lat_deg, st.lon_deg)[:2]
            age = t_s - st.position_time_boot_ms / 1000.0 if st.position_time_boot_ms >= 0 else 0
            v = np.array([st.ve_mps, st.vn_mps])
            if np.all(np.isfinite(v)) and 0.0 < age < 2.0:
                xy = xy + v * age
            out[i] = xy
        return out

    def _carrot(self, t_s: float) -> tuple[NDArray, NDArray]:
        """(M, 2) setpoints and (M, 2) feed-forward velocities at vehicle time ``t_s``
        (:class:`PursuitCommander`, from where the drones are now)."""
        return self.pursuit.carrot(self._here_m(t_s), t_s)

    def _command(self, i: int, t_s: float, from_m: NDArray, to_m: NDArray) -> None:
        """Fly drone ``i`` along the segment ``from_m → to_m`` at the pace of a tick (never
        faster than ``speed_fraction · vmax``)."""
        self.pursuit.command(i, t_s, from_m, to_m)

    def _hold(self, i: int, t_s: float) -> None:
        here = self._carrot(t_s)[0][i] if self.has_cmd[i] else self._reported_xy(i)
        if np.all(np.isfinite(here)):
            self._command(i, t_s, here, here)

    def _stream(self, t_s: float) -> None:
        """Send every drone its setpoint."""
        pos, vel = self._carrot(t_s)
        lat, lon, _ = self.frame.to_geodetic(pos[:, 0], pos[:, 1], 0.0)
        lat, lon = np.atleast_1d(lat), np.atleast_1d(lon)
        for i, s in enumerate(self.sysids):
            if not self.has_cmd[i]:
                continue
            last = self._last_sent[i]
            if last is not None and self.alive[i] and not self.hub.echo_matches(
                s, *last, tol_m=self.settings.echo_tol_m
            ):
                self.echo_misses += 1
            alt = float(self.altitude_m[i])
            self.hub.send_position_target(
                s, float(lat[i]), float(lon[i]), alt, float(vel[i, 1]), float(vel[i, 0]), 0.0
            )
            self._last_sent[i] = (float(lat[i]), float(lon[i]), alt)
            self.setpoints_sent += 1

    def _wait_streaming(
        self, t_until_s: float, pending: _Pending | None
    ) -> _Pending | None:
        """Stream setpoints until vehicle time reaches ``t_until_s``; apply a finished plan.

        Returns the pending plan if it is still running, else None.
        """
        period = self.settings.stream_period_s
        t = self.clock.now_s()
        while True:
            t = self.clock.wait_until(min(t + period, t_until_s))
            self._pump()
            if pending is not None and pending.future.done():
                self._apply(t, pending)
                pending = None
                t = max(t, self.clock.now_s())
            self._stream(t)
            if t >= t_until_s:
                return pending

    # ------------------------------------------------------------------ worker jobs
    def _warm_up(self) -> None:
        warm_up(self.mission, self.predictor, self.planner, self._swarm_state)

    def _estimate_only(self, batch: Any) -> _JobOut:
        est = self.pipeline.estimate(batch)
        if est.track is not None:
            self.window.append((est.track.pos_m.copy(), est.track.pos_cov_m2.copy()))
            self.last_track = est.track
        return _JobOut(est, why=est.why)

    def _job(self, batch: Any, state: Any, hold: str | None, plan: bool) -> _JobOut:
        """Worker: localise → track → predict → plan for one tick."""
        out = self._estimate_only(batch)
        if not plan:
            return out
        if hold is not None:
            out.why = hold
            return out
        if not self.window or state is None:
            out.why = (f"no fix yet ({out.est.why})" if out.est.why else "no fix yet") \
                if not self.window else "a drone's position is unknown"
            return out
        p = self.mission.planner
        fixes = np.array([w[0] for w in self.window])
        cov = np.array([w[1] for w in self.window])
        out.mode = str(self.predictor.mode_of(fixes, self.tick_s, cov_m2=cov))
        samples = self.predictor.predict_samples(fixes, self.tick_s, p.horizon, p.samples,
                                                 self.rng, cov_m2=cov)
        t0 = time.perf_counter()
        out.result = self.planner.plan(state, samples, self.rng)
        out.plan_ms = (time.perf_counter() - t0) * 1e3
        return out

    def _plan_state(self, t_s: float) -> Any | None:
        pos = self.ingest.positions_at(t_s)[:, 0, :2]
        vel = np.zeros((self.m, 2))
        for i, s in enumerate(self.sysids):
            st = self.hub.state(s)
            if not np.all(np.isfinite(pos[i])):
                pos[i] = self._reported_xy(i)
            if not np.all(np.isfinite(pos[i])) and self.has_cmd[i]:
                pos[i] = self._carrot(t_s)[0][i]
            v = np.array([st.ve_mps, st.vn_mps])
            vel[i] = v if np.all(np.isfinite(v)) else 0.0
        if not np.all(np.isfinite(pos)):
            return None
        return self._swarm_state(pos_m=pos, vel_mps=vel, alive=self.alive.copy(),
                                 altitude_m=self.altitude_m.copy())

    def _apply(self, t_s: float, pending: _Pending) -> None:
        """The worker finished a tick: write its row, vet its plan and fly it (or hold)."""
        try:
            out: _JobOut = pending.future.result()
        except GcsLocError as exc:
            self.view.say(f"tick at {pending.t_end_s:.0f} s failed ({exc}): holding")
            self._hold_all(t_s)
            out = _JobOut(TickEstimate(pending.batch, None, False, None, str(exc)))
            out.why = None
        row = self._row(out.est, pending.t_end_s, out.mode, out.plan_ms)
        t_s = max(t_s, self.clock.now_s())
        if out.result is not None:
            result = out.result
            self.acc.add_plan_ms(out.plan_ms)
            if result.fallback:
                self.view.say(f"planner fallback: {result.fallback}")
            prev = np.where(self.has_cmd[:, None], self._carrot(t_s)[0], pending.state.pos_m)
            alive = self.alive & np.asarray(pending.state.alive, bool)
            step, reasons = self.guard.vet(prev, result.next_pos_m, alive)
            if reasons:
                self.view.say("refusing the plan (" + "; ".join(reasons) + "): holding")
                self.holds += 1
            for i in range(self.m):
                if alive[i]:
                    self._command(i, t_s, prev[i], step[i])
                else:
                    self._hold(i, t_s)
        elif out.why is not None:
            self.view.say(f"{out.why}: the swarm holds")
            self._hold_all(t_s)
        self._stream(t_s)  # the new step goes out at once, before the outputs are written
        self._write_row(row)

    def _hold_all(self, t_s: float) -> None:
        self.holds += 1
        for i in range(self.m):
            self._hold(i, t_s)

    # ------------------------------------------------------------------ ticks
    def _cut(self, t_start: float, t_end: float, record: bool) -> Any:
        """Cut a tick's batch (main thread: the ingest is not shared) and its flight figures."""
        batch = self.ingest.close_tick(t_start, t_end)
        if record:
            lo = max(t_start, self.t_mission_start_s)
            grid = np.arange(lo, t_end, 1.0)
            if grid.size:
                pos = self.ingest.positions_at(grid)
                speeds = [np.hypot(r[:, 4], r[:, 5])
                          for r in self.ingest.reports_between(lo, t_end)]
                self.acc.add_flight(pos, np.concatenate(speeds))
        return batch

    def _row(self, est: TickEstimate, t_end: float, mode: str, plan_ms: float) -> TrackRow:
        nan2 = np.full(2, np.nan)
        true = np.asarray(self.truth(t_end), float) if self.truth is not None else nan2
        if est.track is not None:
            pos, vel = est.track.pos_m, est.track.vel_mps
        else:
            pos, vel = nan2, nan2
        ref = true if np.all(np.isfinite(true)) else pos
        crlb = self.pipeline.crlb_rmse_m(est.batch, ref) if np.all(np.isfinite(ref)) else math.nan
        uav = self.ingest.positions_at(t_end)[:, 0, :2]
        row = TrackRow(t_end, pos.copy(), vel.copy(), true, crlb, mode, plan_ms, uav)
        self.acc.add_tick(row.err_m, crlb, est.track is not None)
        return row

    def _write_row(self, row: TrackRow) -> None:
        self.outputs.write_row(row)
        self.ticks_done += 1
        self.hub.flush_tlog()
        self.outputs.write_summary(self.summary("running"))
        self.view.tick({
            "tick": self.ticks_done, "ticks": self.mission.ticks, "t_s": row.t_s,
            "est_m": row.est_m, "err_m": row.err_m, "plan_ms": row.plan_ms, "mode": row.mode,
            "drones": [(s, self.hub.state(s)) for s in self.sysids],
            "crlb_rmse_m": row.crlb_rmse_m,
        })

    def _lagging(self, t_s: float) -> bool:
        """Whether a live drone has not yet reported vehicle time ``t_s``."""
        return any(self.alive[i] and self.hub.state(s).time_boot_ms < t_s * 1000.0
                   for i, s in enumerate(self.sysids))

    def _submit(self, t_start: float, t_end: float, plan: bool) -> _Pending:
        batch = self._cut(t_start, t_end, record=True)
        live = int(self.alive.sum())
        need = min(self.settings.min_live_drones, self.m)
        hold = None
        if live < need:
            hold = f"only {live} of {self.m} drones are live and a fix needs {need}"
            self.view.say(f"{hold}: the swarm holds")
            self._hold_all(t_end)
        if plan and self.clock.now_s() > t_end + self.tick_s:
            # more than a tick behind vehicle time: estimate only, keep flying the last step
            plan = False
            self.plans_skipped += 1
        state = self._plan_state(t_end) if plan and hold is None else None
        fut = self._executor.submit(self._job, batch, state, hold, plan)
        return _Pending(t_end, batch, state, fut)

    def _catch_up(self, upto_s: float | None) -> None:
        """Estimate (no rows) the ticks since the first RSS arrived, so that the track starts
        from the same data a replay of the log starts from.

        During the pre-flight (``upto_s`` None) a tick is cut once it is closed by the same rule
        as a mission tick (every live drone's clock past its end + grace, or LAG_LIMIT_S more):
        the worker, idle then, keeps up with them as they end, instead of facing a backlog of
        every pre-flight tick at the mission's start (at 300x with 10 drones the pre-flight
        spans hours of vehicle time, and that backlog made the first mission ticks start more
        than a tick late, unplanned). At the mission's start (``upto_s``) the rest up to it.
        """
        tick = self.tick_s
        if math.isnan(self._t_catch):
            first = self.ingest.earliest_rss_time_s()
            if not math.isfinite(first):
                return
            self._t_catch = math.floor(first / tick) * tick
        while True:
            if upto_s is not None:
                if self._t_catch >= upto_s:
                    return
            else:
                t_close = self._t_catch + tick + self.settings.close_grace_s
                now = self.clock.now_s()
                if now < t_close or (self._lagging(t_close) and now < t_close + LAG_LIMIT_S):
                    return
            batch = self._cut(self._t_catch, self._t_catch + tick, False)
            self._executor.submit(self._estimate_only, batch)
            self._t_catch += tick

    def _pump_preflight(self) -> None:
        self._pump()
        self._catch_up(None)

    def _mission_loop(self) -> None:
        tick = self.tick_s
        t_now = self.clock.now_s()
        self.t_mission_start_s = t_now
        for i in range(self.m):
            self._hold(i, t_now)
        t_start = math.floor(t_now / tick) * tick
        self._catch_up(t_start)
        pending: _Pending | None = None
        n = self.mission.ticks
        for k in range(n):
            t_end = t_start + tick
            t_close = t_end + self.settings.close_grace_s
            pending = self._wait_streaming(t_close, pending)
            # every live drone's clock past the close, so all its samples of the tick are in
            while self._lagging(t_close) and self.clock.now_s() < t_close + LAG_LIMIT_S:
                pending = self._wait_streaming(
                    self.clock.now_s() + self.settings.stream_period_s, pending)
            while pending is not None:  # the previous tick is still being worked on
                pending = self._wait_streaming(
                    self.clock.now_s() + self.settings.stream_period_s, pending)
            pending = self._submit(t_start, t_end, plan=k < n - 1)
            t_start = t_end
        while pending is not None:
            pending = self._wait_streaming(
                self.clock.now_s() + self.settings.stream_period_s, pending)

    # ------------------------------------------------------------------ run
    def summary(self, status: str, error: str | None = None) -> dict[str, Any]:
        """The ``summary.json`` object as of now."""
        c = dict(self.hub.counters)
        fin: dict[str, Any] = {"x_m": None, "y_m": None, "lat_deg": None, "lon_deg": None}
        if self.last_track is not None:
            x, y = (float(v) for v in self.last_track.pos_m)
            lat, lon, _ = self.frame.to_geodetic(x, y, 0.0)
            fin = {"x_m": x, "y_m": y, "lat_deg": float(lat), "lon_deg": float(lon)}
        out: dict[str, Any] = {
            "mission": self.mission.name,
            "ticks": self.ticks_done,
            "duration_s": self.ticks_done * self.tick_s,
            "vehicles": self.m,
            "vehicles_lost": len(self.lost_ever),
        }
        out.update(self.acc.figures())
        out.update({
            "messages_rx": int(c.get("messages_rx", 0)),
            "messages_bad": int(c.get("messages_bad", 0)),
            "messages_foreign": int(c.get("messages_foreign", 0)),
            "origin": {"lat_deg": self.mission.origin.lat_deg,
                       "lon_deg": self.mission.origin.lon_deg,
                       "alt_m": self.mission.origin.alt_m},
            "final_estimate": fin,
            "status": status,
        })
        if error is not None:
            out["error"] = error
        return out

    def run(self) -> RunResult:
        """Fly the mission; always ends with RTL for every drone and a final summary.

        Returns
        -------
        RunResult
            ``status`` is ``completed``, ``aborted`` (Ctrl-C) or ``failed``; a failure's
            exception is in ``error`` (the command re-raises it).
        """
        err: BaseException | None = None
        status = "failed"
        if not self.warmed:
            self._executor.submit(self._warm_up)
        try:
            run_preflight(self.hub, self.mission, self.clock, self._pump_preflight,
                          self.view.say, self.settings.preflight)
            self._pump()
            self._mission_loop()
            status = "completed"
        except KeyboardInterrupt as exc:
            status, err = "aborted", exc
            self.view.say("interrupted by the operator: returning every drone to launch")
        except Exception as exc:  # noqa: BLE001 - any failure ends the mission safely
            status, err = "failed", exc
            self.view.say(f"mission failed: {exc}")
        finally:
            self._executor.shutdown(wait=False, cancel_futures=True)
        problems = return_all_to_launch(self.hub, self.sysids, self.view.say)
        error = None
        if status == "failed":
            error = str(err) if isinstance(err, GcsLocError) else f"{type(err).__name__}: {err}"
        if problems:
            self.view.say("; ".join(problems))
        summary = self.summary(status, error)
        self.hub.flush_tlog()
        self.outputs.write_summary(summary)
        try:
            self.outputs.write_report(self.mission.constraints, f"{self.mission.name} ({status})")
        except GcsLocError as exc:
            self.view.say(str(exc))
        self.view.close()
        return RunResult(status, summary, err)
