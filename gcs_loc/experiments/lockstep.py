"""A mission flown in process: the service's per-tick logic against the simulator in lockstep.

No sockets, and simulated time steps the loop (the wall clock only times the work): the swarm's
kinematics (:class:`sitl_sim.physics.PointMassSwarmModel`,
the very model ``sitl_sim`` flies, with its default airframe limits), the emitter's truth
(:class:`sitl_sim.Scenario`) and the RSS sensor (:meth:`gcs_loc.rss.LogDistanceRssModel.simulate`
at ``sim.rss_rate_hz``, on true 3-D positions) are stepped at the physics rate, and the ground
station's side runs the same objects as ``gcs-loc sim`` (:class:`gcs_loc.estimation.EstimationPipeline`
with the ML localiser and the CV Kalman tracker, the mission's predictor and planner,
:class:`gcs_loc.guidance.safety.SetpointGuard`, :class:`gcs_loc.service.metrics.SummaryAccumulator`).

Every tick goes through the service's own tick core (:mod:`gcs_loc.service.tick`, built by
:func:`gcs_loc.assembly.build_core`), so experiments fly exactly as the service does by
construction; this module only steps the world and schedules the ticks as the runner does
(``tests/service/test_tick_core.py`` flies the runner over a :class:`gcs_loc.link.fake.FakeLink`
on this world and gets the same ticks):

* the tick ``[t0, t1)`` is closed ``close_grace_s`` after ``t1`` and handed to the core with the
  drones' positions at ``t1`` and their velocities at the close; the last tick is estimated
  but not planned;
* the solution is applied from the next setpoint stream on (``stream_period_s`` later): the
  core vets it and flies it by pure pursuit, or holds; setpoints are streamed every
  ``stream_period_s``.

What differs from the wire: planning takes no simulated time (the service keeps streaming the old
step while the planner thinks), the ground station knows each drone's position exactly at each
RSS sample (the service interpolates ``GLOBAL_POSITION_INT``), and the drones start at altitude
over their start points at ``t = 0`` (no take-off).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from gcs_loc.assembly import build_core, build_planner, build_solver, rss_model_of
from gcs_loc.estimation import TickBatch
from gcs_loc.mission import Mission
from gcs_loc.planning import SwarmState
from gcs_loc.planning.base import SwarmPlanner
from gcs_loc.prediction.base import MotionPredictor
from gcs_loc.service.outputs import TrackRow
from gcs_loc.service.runner import RunnerSettings
from gcs_loc.service.tick import TickInput, TickSolution

if TYPE_CHECKING:
    from gcs_loc.experiments.base import RunTask

__all__ = ["LockstepSettings", "LockstepWorld", "fly_lockstep", "fly_or_fail"]


@dataclass(frozen=True)
class LockstepSettings:
    """Timing of the lockstep loop (sim seconds).

    Attributes
    ----------
    runner : RunnerSettings
        The service's tick-loop settings (stream period, close grace, feed-forward share, speed
        fraction): the very defaults ``gcs-loc sim`` flies with.
    physics_dt_s : float
        Physics step (``sitl_sim`` default 0.1 s).
    max_speed_mps, max_accel_mps2 : float
        Airframe limits (``sitl_sim.VehicleConfig`` defaults).
    """

    runner: RunnerSettings = field(default_factory=RunnerSettings)
    physics_dt_s: float = 0.1
    max_speed_mps: float = 12.0
    max_accel_mps2: float = 3.0


class LockstepWorld:
    """The simulated side: drones (sitl_sim kinematics in GUIDED flight), emitter, RSS sensor.

    Parameters
    ----------
    mission : Mission
        Vehicles (start points, altitudes), emitter model, scenario, ``sim.rss_rate_hz``.
    rng : numpy.random.Generator
        RSS noise.
    settings : LockstepSettings
    """

    def __init__(self, mission: Mission, rng: np.random.Generator,
                 settings: LockstepSettings = LockstepSettings()) -> None:
        from sitl_sim import Scenario
        from sitl_sim.physics import POS, PointMassSwarmModel

        if mission.scenario is None:
            self.scenario = Scenario.stationary(0.0, 0.0)
        else:
            self.scenario = Scenario.from_dict(mission.scenario.model_dump(exclude_defaults=True))
        m = len(mission.vehicles)
        s = settings
        start = np.array([[v.start_x_m, v.start_y_m] for v in mission.vehicles], dtype=np.float64)
        self.model = PointMassSwarmModel(
            start, vmax_mps=np.full(m, s.max_speed_mps), amax_mps2=np.full(m, s.max_accel_mps2),
            climb_mps=np.full(m, 2.5), descent_mps=np.full(m, 1.5),
            battery_mah=np.full(m, 20000.0), hover_current_a=np.full(m, 12.0))
        alt = np.array([v.altitude_m for v in mission.vehicles], dtype=np.float64)
        self.model.pos_m[:, 2] = alt
        self.model.target_m[:] = self.model.pos_m
        self.model.mode[:] = POS
        self.model.armed[:] = True
        self.altitude_m = alt
        self.rss_model = rss_model_of(mission)
        self.rng = rng
        # the scenario's simulated RF channel (sitl_sim.channel), as gcs-loc sim flies it; its
        # seed is drawn from the RSS stream only when it is on, so without one the stream is
        # what it always was
        chan = getattr(self.scenario, "channel", None)
        self.channel = None
        if chan is not None and chan.enabled:
            from sitl_sim.channel import Channel

            self.channel = Channel(chan, m, np.random.SeedSequence(int(rng.integers(2**63))))
        self.dt_s = float(s.physics_dt_s)
        self.step_count = 0

    @property
    def t_s(self) -> float:
        return self.step_count * self.dt_s

    def step(self) -> None:
        self.model.step(self.dt_s)
        self.step_count += 1

    def pos_xy(self) -> NDArray[np.float64]:
        """(M, 2) true east/north positions, m."""
        return self.model.pos_m[:, :2].copy()

    def vel_xy(self) -> NDArray[np.float64]:
        return self.model.vel_mps[:, :2].copy()

    def positions_m(self) -> NDArray[np.float64]:
        """(M, 3) true east/north/up positions, m."""
        return self.model.pos_m.copy()

    def velocities_mps(self) -> NDArray[np.float64]:
        """(M, 3) true east/north/up velocities, m/s."""
        return self.model.vel_mps.copy()

    def set_targets(self, pos_m: NDArray, vel_mps: NDArray) -> None:
        """A guided setpoint for every drone: position (M, 2) at its altitude, feed-forward."""
        self.model.target_m[:, :2] = pos_m
        self.model.target_m[:, 2] = self.altitude_m
        self.model.ff_mps[:, :2] = vel_mps
        self.model.ff_mps[:, 2] = 0.0

    def rss(self) -> tuple[NDArray, NDArray]:
        """One RSS epoch: (M,) dBm of every drone (NaN: not received, with a channel) and its
        (M, 3) true position."""
        tgt = self.truth(self.t_s)
        pos = self.model.pos_m.copy()
        rss = self.rss_model.simulate(pos, tgt, self.rng)
        if self.channel is not None:  # NaN where the receiver got nothing (dropped by _cut)
            m = self.model
            rss = self.channel.apply(rss, self.t_s, pos, m.vel_mps, m.acc_mps2, m.yaw_rad, tgt)
        return rss, pos

    def truth(self, t_s: float) -> NDArray[np.float64]:
        return np.asarray(self.scenario.emitter_truth(t_s), dtype=np.float64)


def _steps(t_s: float, dt_s: float) -> int:
    return int(round(t_s / dt_s))


def fly_lockstep(
    mission: Mission,
    predictor: MotionPredictor,
    planner: SwarmPlanner,
    seeds: np.random.SeedSequence,
    ticks: int | None = None,
    settings: LockstepSettings = LockstepSettings(),
) -> dict[str, Any]:
    """Fly ``mission`` in lockstep with the given predictor and planner.

    Parameters
    ----------
    mission : Mission
    predictor : MotionPredictor
        ``predict_samples`` and ``mode_of`` (``docs/interfaces.md``).
    planner : SwarmPlanner
        ``plan(state, samples, rng)`` and ``reset()``.
    seeds : numpy.random.SeedSequence
        Spawns the RSS-noise stream and the ground station's stream (predictor samples and
        planner, one generator as in the service).
    ticks : int, optional
        Planning ticks to fly (default ``mission.ticks``).
    settings : LockstepSettings

    Returns
    -------
    dict
        Per tick (lists of length T): ``t_s``, ``err_m`` (NaN before the first track),
        ``crlb_rmse_m``, ``mode``, ``est_x_m``, ``est_y_m``, ``true_x_m``, ``true_y_m``,
        ``est_ms``, ``predict_ms``, ``plan_ms`` (NaN when not planned), ``uav_m`` (T, M, 2),
        ``nees`` (eᵀ C⁻¹ e of the estimate's error under its covariance; ≤ 5.991 inside the
        95 % ellipse), ``cep50_m``, ``n_modes``;
        and the service's summary figures (``rmse_m``, ``final_error_m``, ``crlb_rmse_m_mean``,
        ``min_separation_m``, ``max_speed_mps``, ``comm_connected_fraction``,
        ``obstacle_violations``, ``geofence_violations``), ``holds``, ``refused``,
        ``total_time_s`` (estimation + prediction + planning, wall seconds) and
        ``time_per_point_s``.
    """
    rss_ss, gcs_ss, est_ss = seeds.spawn(3)  # the first two as before a third stream existed
    world = LockstepWorld(mission, np.random.default_rng(rss_ss), settings)
    n_ticks = int(ticks) if ticks is not None else mission.ticks
    m = len(mission.vehicles)
    sysids = np.array([v.sysid for v in mission.vehicles], dtype=np.int64)
    tick_s = float(mission.planner.tick_s)
    solver = build_solver(mission, rng=np.random.default_rng(gcs_ss),
                          stages=(predictor, planner), warm=True,
                          estimator_rng=np.random.default_rng(est_ss))
    core = build_core(mission, solver, settings.runner)
    alive = np.ones(m, dtype=bool)

    dt = world.dt_s
    rss_every = max(1, _steps(1.0 / mission.sim.rss_rate_hz, dt))
    stream_every = max(1, _steps(settings.runner.stream_period_s, dt))
    tick_steps = _steps(tick_s, dt)
    grace_steps = _steps(settings.runner.close_grace_s, dt)
    here = world.pos_xy()
    for i in range(m):
        core.pursuit.command(i, world.t_s, here[i], here[i])
    world.set_targets(*core.carrot(here, world.t_s))

    rows: dict[str, list] = {k: [] for k in (
        "t_s", "err_m", "crlb_rmse_m", "mode", "est_x_m", "est_y_m", "true_x_m", "true_y_m",
        "est_ms", "predict_ms", "plan_ms", "uav_m", "nees", "cep50_m", "n_modes")}
    samples_t: list[float] = []
    samples_rss: list[NDArray] = []
    samples_pos: list[NDArray] = []
    flight_t: list[float] = []
    flight_pos: list[NDArray] = []
    flight_speed: list[NDArray] = []
    snap_pos: NDArray = here
    pending: tuple[int, TickSolution, NDArray] | None = None  # (apply step, solution, start)
    total_steps = n_ticks * tick_steps + grace_steps
    t_start_s = 0.0
    tick = 0
    for k in range(1, total_steps + 1):
        world.step()
        t = world.t_s
        if k % rss_every == 0:
            rss, pos3 = world.rss()
            samples_t.append(t)
            samples_rss.append(rss)
            samples_pos.append(pos3)
        if k % stream_every == 0:
            flight_t.append(t)
            flight_pos.append(world.pos_xy())
            flight_speed.append(np.hypot(*world.vel_xy().T))
        if k % tick_steps == 0:
            snap_pos = world.pos_xy()  # the drones' positions at the tick's end
        if tick < n_ticks and k == (tick + 1) * tick_steps + grace_steps:
            t_end_s = t_start_s + tick_s
            batch, kept = _cut(samples_t, samples_rss, samples_pos, sysids, t_start_s, t_end_s)
            samples_t, samples_rss, samples_pos = kept
            n_fl = sum(1 for ft in flight_t if ft < t_end_s - 1e-9)
            if n_fl:
                core.add_flight(np.stack(flight_pos[:n_fl], axis=1),
                                np.concatenate(flight_speed[:n_fl]))
            flight_t, flight_pos = flight_t[n_fl:], flight_pos[n_fl:]
            flight_speed = flight_speed[n_fl:]
            plan = tick < n_ticks - 1
            state = SwarmState(pos_m=snap_pos, vel_mps=world.vel_xy(), alive=alive,
                               altitude_m=world.altitude_m) if plan else None
            sol = core.solve(TickInput(batch, plan=plan, state=state))
            _record(rows, core.record(sol, world.truth(t_end_s), snap_pos), sol)
            if plan:
                pending = (k + stream_every, sol, snap_pos)
            t_start_s = t_end_s
            tick += 1
        if pending is not None and k == pending[0]:
            _, sol, start = pending
            pending = None
            here = world.pos_xy()
            core.apply(sol, here, world.t_s, alive, start)
            world.set_targets(*core.carrot(here, world.t_s))
        elif k % stream_every == 0:
            world.set_targets(*core.carrot(world.pos_xy(), world.t_s))

    figs = core.acc.figures()
    plan_s = np.array(rows["plan_ms"], dtype=np.float64) / 1e3
    work_s = (np.array(rows["est_ms"]) + np.nan_to_num(np.array(rows["predict_ms"]))) / 1e3 \
        + np.nan_to_num(plan_s)
    planned = np.isfinite(plan_s)
    rec: dict[str, Any] = {k: v for k, v in rows.items()}
    rec["uav_m"] = np.asarray(rows["uav_m"]).tolist()
    rec.update({
        "rmse_m": _num(figs["rmse_m"]),
        "final_error_m": _num(figs["final_error_m"]),
        "crlb_rmse_m_mean": _num(figs["crlb_rmse_m"]),
        "min_separation_m": _num(figs["min_separation_m"]),
        "max_speed_mps": _num(figs["max_speed_mps"]),
        "comm_connected_fraction": _num(figs["comm_connected_fraction"]),
        "obstacle_violations": int(figs["obstacle_violations"] or 0),
        "geofence_violations": int(figs["geofence_violations"] or 0),
        "holds": int(core.holds),
        "separation_stops": int(core.pursuit.separation_stops),
        "refused": int(core.guard.refused),
        "ticks": len(rows["t_s"]),
        "total_time_s": float(np.sum(work_s)),
        "time_per_point_s": float(np.mean(work_s[planned])) if planned.any() else math.nan,
    })
    return rec


def fly_or_fail(
    mission: Mission,
    task: RunTask,
    stages: Callable[[], tuple[MotionPredictor, SwarmPlanner]] | None = None,
) -> dict[str, Any]:
    """One experiment run: :func:`fly_lockstep`, or a ``failed`` record if it crashes.

    A crashed run is recorded and the others go on, so an experiment's definitions call this
    rather than :func:`fly_lockstep` directly.

    Parameters
    ----------
    mission : Mission
        The method's mission.
    task : RunTask
        The run: its seeds (``task.seeds``), the ticks to fly (``task.options.ticks``), and the
        ``method`` and ``index`` a failed record carries.
    stages : callable, optional
        Builds the ``(predictor, planner)`` to fly, inside the guard (a build that raises gives a
        failed record too). Default: the mission's own,
        :func:`gcs_loc.prediction.build_predictor` of ``mission.predictor`` and
        :func:`gcs_loc.assembly.build_planner` of ``mission``.

    Returns
    -------
    dict
        The :func:`fly_lockstep` record, or ``{"method", "index", "failed"}`` with ``failed``
        the exception as ``"<Type>: <message>"``. Only a failed record has the key ``failed``.
    """
    try:
        predictor, planner = _mission_stages(mission) if stages is None else stages()
        return fly_lockstep(mission, predictor, planner, task.seeds, ticks=task.options.ticks)
    except Exception as exc:  # noqa: BLE001 - a crashed run is recorded, the others go on
        return {"method": task.method, "index": task.index,
                "failed": f"{type(exc).__name__}: {exc}"}


def _mission_stages(mission: Mission) -> tuple[MotionPredictor, SwarmPlanner]:
    """The mission's own predictor and planner (torch loads only here)."""
    from gcs_loc.prediction import build_predictor

    return build_predictor(mission.predictor), build_planner(mission)


def _num(v: Any) -> float:
    return float(v) if v is not None else math.nan


def _cut(t_l: list[float], rss_l: list[NDArray], pos_l: list[NDArray], sysids: NDArray,
         t0: float, t1: float) -> tuple[TickBatch, tuple[list, list, list]]:
    """The batch of epochs with ``t0 <= t < t1`` (sample order: time, then sysid) and the rest."""
    eps = 1e-9
    take = [j for j, t in enumerate(t_l) if t0 - eps <= t < t1 - eps]
    rest = [j for j, t in enumerate(t_l) if t >= t1 - eps]
    m = sysids.size
    if take:
        t_a = np.repeat(np.array([t_l[j] for j in take]), m)
        rss = np.concatenate([rss_l[j] for j in take])
        uav = np.concatenate([pos_l[j] for j in take])
        sid = np.tile(sysids, len(take))
        ok = np.isfinite(rss)
        batch = TickBatch(t0, t1, sid[ok], t_a[ok], rss[ok], uav[ok])
    else:
        batch = TickBatch(t0, t1, np.zeros(0, np.int64), np.zeros(0), np.zeros(0),
                          np.zeros((0, 3)))
    kept = ([t_l[j] for j in rest], [rss_l[j] for j in rest], [pos_l[j] for j in rest])
    return batch, kept


def _record(rows: dict[str, list], row: TrackRow, sol: TickSolution) -> None:
    """One tick's row (the service's ``track.csv`` columns) and timings into ``rows``."""
    rows["t_s"].append(float(row.t_s))
    rows["err_m"].append(float(row.err_m))
    rows["crlb_rmse_m"].append(float(row.crlb_rmse_m))
    rows["mode"].append(row.mode)
    rows["est_x_m"].append(float(row.est_m[0]))
    rows["est_y_m"].append(float(row.est_m[1]))
    rows["true_x_m"].append(float(row.true_m[0]))
    rows["true_y_m"].append(float(row.true_m[1]))
    rows["est_ms"].append(float(sol.est_ms))
    rows["predict_ms"].append(float(sol.predict_ms))
    rows["plan_ms"].append(float(sol.plan_ms))
    rows["uav_m"].append(np.asarray(row.uav_m, dtype=np.float64).copy())
    u = row.uncertainty
    e = np.asarray(row.est_m, dtype=np.float64) - np.asarray(row.true_m, dtype=np.float64)
    nees = math.nan
    if "cov_xx_m2" in u and np.all(np.isfinite(e)):
        cov = np.array([[u["cov_xx_m2"], u["cov_xy_m2"]], [u["cov_xy_m2"], u["cov_yy_m2"]]])
        try:
            nees = float(e @ np.linalg.solve(cov, e))
        except np.linalg.LinAlgError:
            nees = math.inf
    rows["nees"].append(nees)
    rows["cep50_m"].append(float(u.get("cep50_m", math.nan)))
    rows["n_modes"].append(int(u.get("n_modes", 0)))
