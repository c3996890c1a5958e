"""The mission runner: pre-flight, then one planning tick after another on vehicle time.

Per tick ``[t_start, t_end)`` of vehicle time::

    stream setpoints every stream_period_s  ──►  at t_end + grace: cut the tick's batch
    worker: TickCore.solve (localise → track → predict → plan; gcs_loc.service.tick)
    solution ready → TickCore.record (row, summary) → TickCore.apply (SetpointGuard,
    pursuit segments) → new carrots (streamed while the next tick runs)

The runner only schedules ticks and feeds the tick core (:mod:`gcs_loc.service.tick`), which the
replay and the lockstep experiments feed too. The link's reader threads never wait for anything
here; the numeric tick runs on a worker thread (and, with
:class:`gcs_loc.service.worker.ProcessTickSolver`, in a process of its own) while the
main thread keeps streaming ``SET_POSITION_TARGET_GLOBAL_INT`` to every drone, so no drone is
left without a command stream while the planner thinks. Each drone flies its step by pure pursuit:
its setpoint lies on the straight segment from where it was commanded to the planned point,
half a second of travel ahead of the drone, with half the segment's velocity (at most
``0.75 vmax``) as feed-forward — so the vehicle's own speed limit is never the one that
binds, and a lagging vehicle is never made to sprint.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_loc.assembly import gate_of
from gcs_loc.errors import GcsLocError
from gcs_loc.estimation import InterpolatingRssIngest
from gcs_loc.geo import LocalFrame
from gcs_loc.guidance.ending import (
    COPTER_LAND,
    COPTER_RTL,
    DroneEnd,
    EndingSettings,
    ReturnArea,
    return_and_land,
)
from gcs_loc.link.base import copter_mode_name
from gcs_loc.link.protocol import VehicleLink
from gcs_loc.mission import Mission
from gcs_loc.mission.models import return_stagger_of
from gcs_loc.planning import SwarmState
from gcs_loc.service.clock import HubVehicleClock, VehicleClock
from gcs_loc.service.commands import CommandQueue, OperatorAbort, OperatorCommand
from gcs_loc.service.live import LiveView, NullView
from gcs_loc.service.monitor import SafetyMonitor
from gcs_loc.service.outputs import RunOutputs, TrackRow, rejected_samples
from gcs_loc.service.preflight import PreflightSettings, run_preflight
from gcs_loc.service.tick import TickCore, TickInput, TickSolution

__all__ = ["MissionRunner", "RunnerSettings", "RunResult", "LAG_LIMIT_S", "name_drones"]

# "drone 3" in the planner's and the guard's sentences: the drone's 0-based index in the mission
_DRONE_INDEX = re.compile(r"\bdrone (\d+)\b")


def name_drones(text: str, vehicles: Any) -> str:
    """The planner's sentences number drones by their 0-based index in the mission
    (``drone 1``); an operator knows them by id and sysid: ``uav2 (sysid 2)``."""
    def name(m: re.Match[str]) -> str:
        i = int(m.group(1))
        if not 0 <= i < len(vehicles):
            return m.group(0)
        return f"{vehicles[i].id} (sysid {vehicles[i].sysid})"

    return _DRONE_INDEX.sub(name, text)

Truth = Callable[[float], tuple[float, float]]
# A tick closes once every live drone has reported its end (plus the grace), but waits for a
# lagging drone at most this long (vehicle seconds) beyond that.
LAG_LIMIT_S = 10.0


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
    ending : EndingSettings
        The return-and-land sequence at every ending (time-outs, staggered altitudes).
    solver_process : bool
        Run the numeric tick in a worker process of its own
        (:class:`gcs_loc.service.worker.ProcessTickSolver`), away from the link's MAVLink
        parsing (``benchmarks/bench_inloop.py``); False: on a thread of this process.
    sim_swarm_nice : int
        ``gcs-loc sim`` only: niceness of the SITL swarm's process (the simulated autopilots
        yield the CPU to the ground station's planner on a small machine; 0: equal priority).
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
    ending: EndingSettings = field(default_factory=EndingSettings)
    solver_process: bool = True
    sim_swarm_nice: int = 10


@dataclass
class RunResult:
    """How a run ended."""

    status: str
    summary: dict[str, Any]
    error: BaseException | None = None


@dataclass
class _Pending:
    """A closed tick whose numeric work runs on the worker."""

    t_end_s: float
    state: SwarmState | None
    future: Future


class _InlineExecutor:
    """Runs each job at once on the calling thread (deterministic tests with a fake link)."""

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        fut: Future = Future()
        try:
            fut.set_result(fn(*args))
        except BaseException as exc:  # noqa: BLE001 - handed to whoever reads the future
            fut.set_exception(exc)
        return fut

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        """Nothing runs in the background."""


class MissionRunner:
    """Flies a mission: schedules its ticks on vehicle time and feeds them to the tick core.

    Parameters
    ----------
    mission : Mission
        Vehicles (sysids, altitudes), ticks, origin; the pre-flight's checks.
    link : VehicleLink
        The drones (:class:`gcs_loc.link.LinkHub`, entered by the caller, or a
        :class:`gcs_loc.link.fake.FakeLink`).
    core : TickCore
        The per-tick rules (:func:`gcs_loc.assembly.build_core`).
    outputs : RunOutputs
    clock : VehicleClock
    view : LiveView, optional
        ``tick(dict)``, ``say(str)``, ``close()``; default silent.
    truth : callable, optional
        ``truth(t_s) -> (x_m, y_m)`` of the emitter (sim only).
    settings : RunnerSettings
    warm_up : callable, optional
        Run on the worker before the first tick (e.g. ``TickSolver.warm_up``), while the
        pre-flight runs; None when the solver is already warm.
    inline : bool
        Run each tick's numeric work on the calling thread instead of a worker thread (a
        deterministic run against a fake link; never over a real link, whose setpoint stream
        must not stop while the planner thinks).
    confirm : callable, optional
        ``confirm(plan_text) -> bool``, the operator's go before arming; None does not ask.
    commands : CommandQueue, optional
        The operator's commands from the live map (``--ui``): Abort, Hold/Resume, return one
        drone; drained where the link is pumped, each logged in ``operator_commands``
        (docs/contracts.md §4.7, §5.4). None: an empty queue (nothing comes).
    """

    def __init__(
        self,
        mission: Mission,
        link: VehicleLink,
        core: TickCore,
        outputs: RunOutputs,
        clock: VehicleClock,
        view: LiveView | None = None,
        truth: Truth | None = None,
        settings: RunnerSettings = RunnerSettings(),
        warm_up: Callable[[], None] | None = None,
        inline: bool = False,
        confirm: Callable[[str], bool] | None = None,
        commands: CommandQueue | None = None,
    ) -> None:
        self.mission = mission
        self.commands = commands if commands is not None else CommandQueue()
        self.operator_hold = False  # the operator's Hold: no plan is flown until Resume
        self.hub = link
        self.core = core
        self.outputs = outputs
        self.clock = clock
        self.view: LiveView = view if view is not None else NullView()
        self.truth = truth
        self.settings = settings
        self._warm_up = warm_up
        self._confirm = confirm
        self.frame = LocalFrame(mission.origin.lat_deg, mission.origin.lon_deg,
                                mission.origin.alt_m)
        self.sysids = [v.sysid for v in mission.vehicles]
        self.m = len(self.sysids)
        self.altitude_m = np.array([v.altitude_m for v in mission.vehicles], dtype=np.float64)
        self.tick_s = float(mission.planner.tick_s)
        self.ingest = InterpolatingRssIngest(self.frame, self.sysids, gate=gate_of(mission))
        self._rejected_said = 0
        self.alive = np.zeros(self.m, dtype=bool)
        self.lost_ever: set[int] = set()
        # drones that went home alone mid-mission (their own failsafe, or a low battery): out of
        # the plan and no longer commanded; the others fly on (docs/contracts.md §3.6)
        self.retired: set[int] = set()
        self._flying = False
        self._last_sent: list[tuple[float, float, float] | None] = [None] * self.m
        self.echo_misses = 0
        self.plans_skipped = 0
        self.setpoints_sent = 0
        self.ticks_done = 0
        self.t_mission_start_s = math.nan
        self._t_catch = math.nan  # start of the oldest tick not yet cut (NaN: no RSS yet)
        self.status = "running"
        self.error: str | None = None
        self.ends: list[DroneEnd] | None = None  # set by the return-and-land sequence
        # what the drones did that this station did not command (docs/contracts.md §3.7)
        self.monitor = SafetyMonitor(self.sysids, mission.constraints.min_separation_m,
                                     self.view.say)
        self._let_go: set[int] = set()
        if isinstance(clock, HubVehicleClock) and clock.on_event is None:
            clock.on_event = self._watch  # noticed while vehicle time stands still
        self._executor: Any = (_InlineExecutor() if inline else
                               ThreadPoolExecutor(max_workers=1, thread_name_prefix="planner"))

    @property
    def holds(self) -> int:
        """Ticks on which the swarm held (or the guard refused a plan)."""
        return self.core.holds

    @property
    def last_track(self) -> Any:
        return self.core.last_track

    # ------------------------------------------------------------------ I/O helpers
    def _goes_home(self, st: Any) -> bool:
        """Whether the drone leaves the mission now: it flies RTL/LAND on its own (a failsafe),
        or its battery fell below ``safety.return_battery_pct`` (then it is sent RTL here)."""
        if st.armed and st.custom_mode in (COPTER_RTL, COPTER_LAND):
            self.view.say(f"vehicle {st.sysid} returns home on its own "
                          f"(mode {copter_mode_name(st.custom_mode)}): "
                          f"it leaves the plan, the other drones fly on")
            return True
        limit = self.mission.safety.return_battery_pct
        if st.armed and 0 <= st.battery_remaining_pct < limit:
            self.view.say(f"vehicle {st.sysid}: battery {st.battery_remaining_pct} % < "
                          f"{limit:g} %: sending it home alone, the other drones fly on")
            try:
                self.hub.rtl(st.sysid)
            except GcsLocError as exc:
                self.view.say(f"vehicle {st.sysid}: RTL not confirmed ({exc})")
            return True
        return False

    def _watch(self) -> None:
        """Hand the link's events to the safety monitor; RTL a drone whose sysid has a second
        source (the policy of docs/contracts.md §3.7)."""
        t_s = self.clock.now_s()
        for ev in self.monitor.link_events(self.hub.drain_events(), t_s):
            if ev.kind != "duplicate_sysid" or ev.sysid is None:
                continue
            try:
                self.hub.rtl(ev.sysid)
                self.view.say(f"vehicle {ev.sysid}: a second source claims its sysid: RTL sent")
            except GcsLocError as exc:
                self.view.say(f"vehicle {ev.sysid}: RTL after the duplicate failed ({exc})")

    def _sample_separation(self) -> None:
        states = [self.hub.state(s) for s in self.sysids]
        t_s = max((st.position_time_boot_ms for st in states), default=-1) / 1000.0
        lat = np.array([st.lat_deg for st in states])
        lon = np.array([st.lon_deg for st in states])
        xy = np.asarray(self.frame.to_local(lat, lon), dtype=np.float64).reshape(-1, 3)[:, :2]
        self.monitor.positions(xy, [st.relative_alt_m for st in states], t_s)

    # ------------------------------------------------------------------ operator's commands
    def _take_commands(self) -> None:
        """Carry out the operator's commands queued since the last pump (this thread only)."""
        for cmd in self.commands.drain():
            t_s = self.clock.now_s()
            result = self._carry_out(cmd, t_s)
            self.commands.record(cmd, t_s, result)
            who = f" {self._drone_name(cmd.sysid)}" if cmd.sysid is not None else ""
            self.view.say(f"operator: {cmd.command}{who}: {result}")
            if cmd.command == "abort":
                raise OperatorAbort("aborted by the operator on the map")

    def _drone_name(self, sysid: int) -> str:
        for v in self.mission.vehicles:
            if v.sysid == sysid:
                return f"{v.id} (sysid {sysid})"
        return f"sysid {sysid}"

    def _carry_out(self, cmd: OperatorCommand, t_s: float) -> str:
        """One command's effect, and the sentence of its result."""
        if cmd.command == "abort":
            return "every drone returns to launch and lands"
        if cmd.command == "hold":
            self.operator_hold = True
            if self._flying:
                self.core.hold_all(self._here_m(t_s), t_s)
            return "the swarm holds where it is until Resume"
        if cmd.command == "resume":
            if not self.operator_hold:
                return "nothing to resume: the swarm was not held"
            self.operator_hold = False
            return "the swarm flies the plan again from the next tick"
        if cmd.command == "return":
            if cmd.sysid not in self.sysids:
                return f"refused: no drone has sysid {cmd.sysid}"
            i = self.sysids.index(cmd.sysid)
            if not self._flying:
                return "refused: the mission is not flying"
            if i in self.retired or cmd.sysid in self._let_go:
                return "refused: it has already left the plan"
            self.retired.add(i)
            self.core.release(i)
            self.alive[i] = False
            try:
                self.hub.rtl(cmd.sysid)
            except GcsLocError as exc:
                return f"out of the plan, RTL not confirmed ({exc})"
            return "RTL sent: it leaves the plan, the other drones fly on"
        return f"refused: unknown command {cmd.command!r}"

    def _pump(self) -> None:
        """Drain the link's samples into the ingest; follow the drones' links and the safety
        monitor (a drone someone else flies leaves the plan and gets no more setpoints); carry
        out the operator's commands."""
        self._take_commands()
        self.ingest.add_positions(self.hub.drain_positions())
        self.ingest.add_rss(self.hub.drain_rss())
        self._watch()
        self._sample_separation()
        for i, s in enumerate(self.sysids):
            st = self.hub.state(s)
            lost = bool(st.lost)
            # a drone going home on its own (a failsafe) is that, before it is "someone else's"
            if i in self.retired or (self._flying and not lost and s not in self._let_go
                                     and self._goes_home(st)):
                if i not in self.retired:
                    self.retired.add(i)
                    self.core.release(i)
                self.alive[i] = False
                continue
            if s in self.monitor.released:
                if s not in self._let_go:
                    self._let_go.add(s)
                    self.core.release(i)
                    self.view.say(f"vehicle {s} is not under this station's control: it "
                                  "leaves the plan and gets no more setpoints")
                self.alive[i] = False
                continue
            if lost and self.alive[i]:
                self.lost_ever.add(s)
                self.view.say(f"{self.mission.vehicles[i].id} (sysid {s}) lost: it leaves the plan "
                              "and holds")
                t_s = self.clock.now_s()
                self.core.hold(i, self._here_m(t_s), t_s)
            elif not lost and not self.alive[i] and self.ticks_done > 0:
                self.view.say(f"{self.mission.vehicles[i].id} (sysid {s}) regained: it rejoins the "
                              "plan")
            self.alive[i] = not lost

    def _reported_xy(self, i: int) -> NDArray[np.float64]:
        st = self.hub.state(self.sysids[i])
        return self.frame.to_local(st.lat_deg, st.lon_deg)[:2]

    def _here_m(self, t_s: float) -> NDArray[np.float64]:
        """(M, 2) each drone's reported position, moved on to ``t_s`` with its reported
        velocity (the telemetry's age), NaN when unknown."""
        states = [self.hub.state(s) for s in self.sysids]
        lat = np.array([st.lat_deg for st in states])
        lon = np.array([st.lon_deg for st in states])
        out = np.asarray(self.frame.to_local(lat, lon), dtype=np.float64).reshape(-1, 3)[:, :2]
        for i, st in enumerate(states):  # one vectorised conversion for the whole swarm
            age = t_s - st.position_time_boot_ms / 1000.0 if st.position_time_boot_ms >= 0 else 0
            v = np.array([st.ve_mps, st.vn_mps])
            if np.all(np.isfinite(v)) and 0.0 < age < 2.0:
                out[i] = out[i] + v * age
        return out

    def _stream(self, t_s: float) -> None:
        """Send every drone its setpoint."""
        pos, vel = self.core.carrot(self._here_m(t_s), t_s)
        lat, lon, _ = self.frame.to_geodetic(pos[:, 0], pos[:, 1], 0.0)
        lat, lon = np.atleast_1d(lat), np.atleast_1d(lon)
        for i, s in enumerate(self.sysids):
            if not self.core.pursuit.has_cmd[i] or i in self.retired or s in self.monitor.released:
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

    # ------------------------------------------------------------------ ticks
    def _by_sysid(self, text: str) -> str:
        return name_drones(text, self.mission.vehicles)

    def _apply(self, t_s: float, pending: _Pending) -> None:
        """The worker finished a tick: write its row, vet its plan and fly it (or hold)."""
        sol: TickSolution = pending.future.result()  # the solver keeps GcsLocErrors inside
        plan_m = sol.result.trajectory_m if sol.result is not None else None
        if self.operator_hold and sol.result is not None:  # planned before Hold was pressed
            sol = dataclasses.replace(sol, result=None, why="the operator holds the swarm")
        true = self.truth(pending.t_end_s) if self.truth is not None else None
        row = self.core.record(sol, true, self.ingest.positions_at(pending.t_end_s)[:, 0, :2])
        t_s = max(t_s, self.clock.now_s())
        here = self._here_m(t_s)
        if pending.state is not None:
            alive = self.alive & np.asarray(pending.state.alive, bool)
            start = np.asarray(pending.state.pos_m)
        else:
            alive, start = self.alive.copy(), here
        decision = self.core.apply(sol, here, t_s, alive, start)
        if decision.fallback:
            self.view.say(f"planner fallback: {self._by_sysid(str(decision.fallback))}")
        if decision.reasons:
            self.view.say("refusing the plan (" + "; ".join(map(self._by_sysid, decision.reasons))
                          + "): holding")
        if decision.action == "hold" and decision.why is not None:
            self.view.say(f"{decision.why}: the swarm holds")
        self._stream(t_s)  # the new step goes out at once, before the outputs are written
        self._write_row(row, sol, None if self.operator_hold else plan_m)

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
                self.core.add_flight(pos, np.concatenate(speeds))
        return batch

    def _rejected(self) -> dict[str, int]:
        return rejected_samples(self.hub.counters, self.ingest.counters.rejected())

    def _say_rejected(self) -> None:
        """One line when the plausibility gates kept more samples from the estimate."""
        rejected = self._rejected()
        total = sum(rejected.values())
        if total > self._rejected_said:
            self._rejected_said = total
            self.view.say("implausible samples kept from the estimate so far: " + ", ".join(
                f"{n} {reason.replace('_', ' ')}" for reason, n in rejected.items() if n))

    def _write_row(self, row: TrackRow, sol: TickSolution | None = None,
                   plan_m: NDArray[np.float64] | None = None) -> None:
        self._say_rejected()
        self.outputs.write_row(row)
        self.ticks_done += 1
        self.hub.flush_tlog()
        self.outputs.write_summary(self.summary("running"))
        self.view.tick({
            "tick": self.ticks_done, "ticks": self.mission.ticks, "t_s": row.t_s,
            "est_m": row.est_m, "err_m": row.err_m, "plan_ms": row.plan_ms, "mode": row.mode,
            "drones": [(s, self.hub.state(s)) for s in self.sysids],
            "crlb_rmse_m": row.crlb_rmse_m,
            "est_vel_mps": row.est_vel_mps, "est_cov_m2": row.est_cov_m2, "uav_m": row.uav_m,
            # for the live map (gcs_loc.service.ui): the truth, the plan over the horizon
            # (M, H, 2), the predicted emitter path (H, 2) and its spread (H, 2, 2), the
            # posterior's modes, the safety events, the operator's state
            "true_m": row.true_m, "plan_m": plan_m,
            "predicted_m": sol.predicted_m if sol is not None else None,
            "predicted_cov_m2": sol.predicted_cov_m2 if sol is not None else None,
            "modes": (sol.est.posterior.modes if sol is not None and sol.est.posterior
                      is not None else ()),
            "safety_events": self.monitor.summary_fields()["safety_events"],
            "held": self.operator_hold,
            "left_plan": sorted(self.sysids[i] for i in self.retired) + sorted(self._let_go),
        })

    def _lagging(self, t_s: float) -> bool:
        """Whether a live drone has not yet reported vehicle time ``t_s``."""
        return any(self.alive[i] and self.hub.state(s).time_boot_ms < t_s * 1000.0
                   for i, s in enumerate(self.sysids))

    def _plan_state(self, t_s: float) -> SwarmState | None:
        """Where the swarm is at ``t_s`` (the planner's start), None when a position is unknown."""
        pos = self.ingest.positions_at(t_s)[:, 0, :2]
        vel = np.zeros((self.m, 2))
        carrot = None
        for i, s in enumerate(self.sysids):
            st = self.hub.state(s)
            if not np.all(np.isfinite(pos[i])):
                pos[i] = self._reported_xy(i)
            if not np.all(np.isfinite(pos[i])) and self.core.pursuit.has_cmd[i]:
                if carrot is None:
                    carrot = self.core.carrot(self._here_m(t_s), t_s)[0]
                pos[i] = carrot[i]
            v = np.array([st.ve_mps, st.vn_mps])
            vel[i] = v if np.all(np.isfinite(v)) else 0.0
        if not np.all(np.isfinite(pos)):
            return None
        return SwarmState(pos_m=pos, vel_mps=vel, alive=self.alive.copy(),
                          altitude_m=self.altitude_m.copy())

    def _submit(self, t_start: float, t_end: float, plan: bool) -> _Pending:
        batch = self._cut(t_start, t_end, record=True)
        live = int(self.alive.sum())
        need = min(self.settings.min_live_drones, self.m)
        hold = None
        if self.operator_hold:
            hold = "the operator holds the swarm"
            t_now = self.clock.now_s()
            self.core.hold_all(self._here_m(t_now), t_now)
        elif live < need:
            hold = f"only {live} of {self.m} drones are live and a fix needs {need}"
            self.view.say(f"{hold}: the swarm holds")
            t_now = self.clock.now_s()
            self.core.hold_all(self._here_m(t_now), t_now)
        if plan and self.clock.now_s() > t_end + self.tick_s:
            # more than a tick behind vehicle time: estimate only, keep flying the last step
            plan = False
            self.plans_skipped += 1
        state = self._plan_state(t_end) if plan and hold is None else None
        fut = self._executor.submit(self.core.solve, TickInput(batch, plan, state, hold))
        return _Pending(t_end, state, fut)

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
            fut = self._executor.submit(self.core.solve, TickInput(batch))
            fut.add_done_callback(self._absorb)
            self._t_catch += tick

    def _absorb(self, fut: Future) -> None:
        if fut.exception() is None:
            self.core.absorb(fut.result())

    def _pump_preflight(self) -> None:
        self._pump()
        self._catch_up(None)

    def _mission_loop(self) -> None:
        tick = self.tick_s
        self._flying = True
        t_now = self.clock.now_s()
        self.t_mission_start_s = t_now
        here = self._here_m(t_now)
        for i in range(self.m):
            self.core.hold(i, here, t_now)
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
        """The ``summary.json`` object as of now (with the safety monitor's keys); after the
        return, with ``vehicles_landed`` and each drone's end (``vehicle_end_states``,
        docs/contracts.md §5.4)."""
        out = self.core.summary(status, mission=self.mission.name, frame=self.frame,
                                vehicles_lost=len(self.lost_ever),
                                counters=dict(self.hub.counters), error=error,
                                rejected=self._rejected())
        out.update(self.monitor.summary_fields())
        out["operator_commands"] = self.commands.log()
        if self.ends is not None:
            out["vehicles_landed"] = sum(e.state == "landed" for e in self.ends)
            out["vehicle_end_states"] = [e.as_dict() for e in self.ends]
        forwarder = getattr(self.hub, "forwarder", None)
        if forwarder is not None:  # --forward (docs/contracts.md §5.4): always the last key
            out["forward"] = forwarder.summary()
        return out

    def _return_area(self) -> ReturnArea:
        """The obstacles, margin, geofence and separation the paths home keep."""
        c = self.mission.constraints
        obstacles = np.array([[o.x_m, o.y_m, o.radius_m] for o in c.obstacles],
                             dtype=np.float64).reshape(-1, 3)
        fence = None if c.geofence is None else np.asarray(c.geofence, dtype=np.float64)
        return ReturnArea(obstacles, float(c.obstacle_margin_m), fence,
                          float(c.min_separation_m))

    def _return_and_land(self) -> BaseException | None:
        """Every drone home, landed and disarmed (or timed out): the same at every ending.
        Writes nothing; returns a stop signal that came while waiting (the wait went on)."""
        ending = self.settings.ending
        stagger_m = return_stagger_of(self.mission)
        if stagger_m > 0:
            ending = dataclasses.replace(ending, stagger_m=stagger_m)
        self._flying = False
        ends, late = return_and_land(
            self.hub, self.clock, self.sysids, self.frame, float(self.mission.constraints.vmax_mps),
            self.view.say, ending, altitude_m=self.altitude_m, area=self._return_area())
        self.ends = ends
        landed = sum(e.state == "landed" for e in ends)
        self.view.say(f"{landed} of {self.m} drones landed and disarmed")
        return late

    def _record_outputs_error(self, status: str, err: BaseException | None,
                              exc: BaseException) -> tuple[str, BaseException | None]:
        self.view.say(str(exc))
        if status != "failed":
            return "failed", exc
        return status, err

    def run(self) -> RunResult:
        """Fly the mission; always ends with RTL for every drone and a final summary.

        Returns
        -------
        RunResult
            ``status`` is ``completed``, ``completed_with_events`` (completed, but the safety
            monitor reported something), ``aborted`` (Ctrl-C) or ``failed``; a failure's
            exception is in ``error`` (the command re-raises it).
        """
        err: BaseException | None = None
        status = "failed"
        if self._warm_up is not None:
            self._executor.submit(self._warm_up)
        try:
            run_preflight(self.hub, self.mission, self.clock, self._pump_preflight,
                          self.view.say, self.settings.preflight, self._confirm)
            self._pump()
            self._mission_loop()
            status = "completed"
        except KeyboardInterrupt as exc:  # Ctrl-C, or a stop signal (gcs_loc.cli.run)
            status, err = "aborted", exc
            why = str(exc) or "interrupted by the operator"
            self.view.say(f"{why}: returning every drone to launch")
        except Exception as exc:  # noqa: BLE001 - any failure ends the mission safely
            status, err = "failed", exc
            # the sentence itself is the command's error line (printed once, by the caller)
            self.view.say(f"mission failed ({type(exc).__name__}): returning every drone to "
                          "launch")
        finally:
            self._executor.shutdown(wait=False, cancel_futures=True)
        late = self._return_and_land()
        for cmd in self.commands.drain():  # came while the drones were returning
            self.commands.record(cmd, self.clock.now_s(),
                                 "ignored: every drone is already returning to launch")
        if late is not None and status == "completed":
            status, err = "aborted", late
        self._watch()
        status = self.monitor.status(status)  # "completed" only when nothing happened
        # only now the files: a full disk is recorded after the drones are down, never instead
        try:
            self.hub.flush_tlog()
        except (GcsLocError, OSError) as exc:
            status, err = self._record_outputs_error(status, err, exc)
        error = None
        if status == "failed":
            error = str(err) if isinstance(err, GcsLocError) else f"{type(err).__name__}: {err}"
        summary = self.summary(status, error)
        try:
            self.outputs.write_summary(summary)
        except (GcsLocError, OSError) as exc:
            status, err = self._record_outputs_error(status, err, exc)
            summary["status"] = status
        try:
            self.outputs.write_final(self.mission, f"{self.mission.name} ({status})", error)
        except (GcsLocError, OSError) as exc:
            self.view.say(str(exc))
        self.view.close()
        return RunResult(status, summary, err)
