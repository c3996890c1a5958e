"""The one tick core: what every scheduler (live, replay, lockstep) does with a closed tick.

::

    scheduler                          TickSolver (numeric; may run in a worker process)
    ─────────                          ──────────
    cut the tick's batch  ─TickInput─► estimate → fix window → mode → samples → plan
                          ◄─TickSolution─
    TickCore.record(solution, truth, uav)  → TrackRow + summary figures
    TickCore.apply(solution, here, t)      → vet (SetpointGuard) → pursuit segments (or hold)
    TickCore.carrot(here, t)               → the setpoints to stream

:class:`gcs_loc.service.runner.MissionRunner` (live threads), :func:`gcs_loc.service.replay.replay_log`
(a recorded log) and :func:`gcs_loc.experiments.lockstep.fly_lockstep` (simulated steps) only
cut ticks, schedule them and feed this core, so experiments fly exactly as the service does by
construction (``tests/service/test_tick_core.py`` flies the runner and the lockstep loop on one
simulated world and compares their ticks).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.errors import GcsLocError
from gcs_loc.estimation import Estimator, TickBatch, TickEstimate
from gcs_loc.estimation.base import TrackEstimate
from gcs_loc.geo import LocalFrame
from gcs_loc.guidance import PursuitCommander, SetpointGuard
from gcs_loc.mission import Constraints
from gcs_loc.planning import PlanResult, SwarmState
from gcs_loc.planning.base import SwarmPlanner
from gcs_loc.prediction.base import MotionPredictor
from gcs_loc.service.metrics import SummaryAccumulator
from gcs_loc.service.outputs import TrackRow, rejected_samples

__all__ = [
    "TickSettings",
    "TickInput",
    "TickSolution",
    "sample_summary",
    "Solver",
    "TickSolver",
    "Decision",
    "TickCore",
    "uncertainty_of",
    "final_uncertainty_of",
]


@dataclass(frozen=True)
class TickSettings:
    """What the numeric tick needs of the mission.

    Attributes
    ----------
    tick_s : float
        Planning tick, vehicle seconds (the fixes' spacing for the predictor).
    horizon : int
        H, steps the predictor and the planner look ahead.
    samples : int
        K, predicted emitter positions per horizon step.
    window : int
        Track positions kept as the predictor's window of fixes.
    """

    tick_s: float
    horizon: int
    samples: int
    window: int


@dataclass(frozen=True)
class TickInput:
    """A closed tick as its scheduler hands it over.

    Attributes
    ----------
    batch : TickBatch
        The tick's aligned samples.
    plan : bool
        Whether this tick is to be planned (False: estimate only — the last tick, a tick the
        scheduler is too late for, or a pre-mission tick).
    state : SwarmState or None
        Where the swarm is, for the planner (None: a drone's position is unknown).
    hold : str or None
        Why the swarm must hold instead of planning (e.g. too few live drones).
    """

    batch: TickBatch
    plan: bool = False
    state: SwarmState | None = None
    hold: str | None = None


@dataclass
class TickSolution:
    """What the numeric tick made of a :class:`TickInput`.

    Attributes
    ----------
    est : TickEstimate
        Localisation and track (``est.track`` None before the first usable fix).
    planned : bool
        The input asked for a plan.
    mode : str
        The predictor's motion mode of the fix window ("" when not planned).
    result : PlanResult or None
        The plan (None: not planned, or planning was impossible — ``why`` says why).
    why : str or None
        Why a planned tick has no plan, as a sentence.
    est_ms, predict_ms, plan_ms : float
        Wall milliseconds of estimation, prediction and planning (NaN when not run).
    predicted_m : ndarray, shape (H, 2), or None
        The predicted emitter path over the horizon: the mean over the K target samples the
        planner was given, per step (steps ``tick_s, 2 tick_s, ... H tick_s`` after the tick's
        end), m. None when no samples were made (not planned, a hold, no fix yet, or the
        predictor failed).
    predicted_cov_m2 : ndarray, shape (H, 2, 2), or None
        The samples' covariance per step (their spread about ``predicted_m``), m²; None with
        ``predicted_m``.
    """

    est: TickEstimate
    planned: bool = False
    mode: str = ""
    result: PlanResult | None = None
    why: str | None = None
    est_ms: float = math.nan
    predict_ms: float = math.nan
    plan_ms: float = math.nan
    predicted_m: NDArray[np.float64] | None = None
    predicted_cov_m2: NDArray[np.float64] | None = None


def sample_summary(samples_m: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The mean path and per-step covariance of target samples over a horizon.

    Parameters
    ----------
    samples_m : array_like, shape (H, K, 2)
        K predicted emitter positions at each of H steps, m.

    Returns
    -------
    mean_m : ndarray, shape (H, 2)
        The samples' mean per step, m.
    cov_m2 : ndarray, shape (H, 2, 2)
        The samples' covariance per step (divisor K − 1; zeros for K = 1), m².
    """
    x = np.asarray(samples_m, dtype=np.float64)
    mean = x.mean(axis=1)
    d = x - mean[:, None, :]
    cov = np.einsum("hki,hkj->hij", d, d) / max(x.shape[1] - 1, 1)
    return mean, cov


class Solver(Protocol):
    """The numeric tick's seam: :class:`TickSolver` here, or
    :class:`gcs_loc.service.worker.ProcessTickSolver` in a worker process."""

    def solve(self, inp: TickInput) -> TickSolution: ...


class TickSolver:
    """The numeric tick: estimate → fix window → mode → samples → plan.

    Holds the estimation state (tracker), the window of the last ``settings.window`` track
    positions with their covariances, the planner's warm start and the generator; nothing here
    touches a link, a clock (other than timing the work) or a thread, so it may run in a worker
    process (:class:`gcs_loc.service.worker.ProcessTickSolver`).

    Parameters
    ----------
    pipeline : Estimator
        The estimation stage (particle filter or ML + Kalman pipeline).
    predictor : MotionPredictor
    planner : SwarmPlanner
    settings : TickSettings
    rng : numpy.random.Generator
        The predictor's samples and the planner, one stream as in the service.
    plan_on_posterior : bool
        When the estimator can draw from its posterior (``sample_positions``), the planner's
        target samples are the predictor's samples moved by posterior draws less the window's
        last fix: ``samples[h, k] + (draw_k − fix_now)`` — the predictor gives the motion, the
        posterior the uncertainty of where the emitter is now (the paper's §3.3 "frequency
        instead of probability", taken literally: early on the swarm plans against the ring).
    """

    def __init__(self, pipeline: Estimator, predictor: MotionPredictor,
                 planner: SwarmPlanner, settings: TickSettings, rng: np.random.Generator,
                 plan_on_posterior: bool = False) -> None:
        self.pipeline = pipeline
        self.predictor = predictor
        self.planner = planner
        self.settings = settings
        self.rng = rng
        self.plan_on_posterior = bool(plan_on_posterior)
        self.window: deque[tuple[NDArray, NDArray]] = deque(maxlen=int(settings.window))

    def warm_up(self, start_m: ArrayLike, altitude_m: ArrayLike) -> None:
        """Run the predictor and planner once on a made-up tick (JIT compilation, caches), then
        make the planner forget it, so that the first real tick is not late.

        Parameters
        ----------
        start_m : array_like, shape (M, 2)
            The drones' start points, m.
        altitude_m : array_like, shape (M,)
        """
        rng = np.random.default_rng(0)
        start = np.asarray(start_m, dtype=np.float64)
        target = start.mean(axis=0) + np.array([1000.0, 500.0])
        # a full window, so that the predictor's own path runs (with fewer fixes the nn
        # predictor falls back to the CV filter and torch's first call would land on the
        # first real tick)
        n_fix = max(3, int(self.settings.window))
        fixes = target + np.arange(n_fix)[:, None] * np.array([10.0, 0.0])
        s = self.settings
        try:
            samples = self.predictor.predict_samples(
                fixes, float(s.tick_s), s.horizon, s.samples, rng,
                cov_m2=np.tile(np.eye(2) * 1e4, (n_fix, 1, 1)))
            state = SwarmState(pos_m=start, vel_mps=np.zeros_like(start),
                               alive=np.ones(len(start), bool),
                               altitude_m=np.asarray(altitude_m, dtype=np.float64))
            self.planner.plan(state, samples, rng)
        finally:
            self.planner.reset()

    def solve(self, inp: TickInput) -> TickSolution:
        """One tick. A :class:`gcs_loc.errors.GcsLocError` of estimation or planning does not
        escape: the solution then has no track (estimation) or no plan (``why`` says why)."""
        t0 = time.perf_counter()
        try:
            est = self.pipeline.estimate(inp.batch)
        except GcsLocError as exc:
            est = TickEstimate(inp.batch, None, False, None, f"estimation failed ({exc})")
        sol = TickSolution(est, planned=bool(inp.plan),
                           est_ms=(time.perf_counter() - t0) * 1e3)
        if est.track is not None:
            self.window.append((est.track.pos_m.copy(), est.track.pos_cov_m2.copy()))
        if not inp.plan:
            return sol
        if inp.hold is not None:
            sol.why = inp.hold
        elif not self.window:
            sol.why = f"no fix yet ({est.why})" if est.why else "no fix yet"
        elif inp.state is None:
            sol.why = "a drone's position is unknown"
        else:
            self._plan(inp.state, sol, inp.batch.t_end_s)
        return sol

    def _plan(self, state: SwarmState, sol: TickSolution, t_s: float) -> None:
        s = self.settings
        tick_s = float(s.tick_s)
        fixes = np.array([w[0] for w in self.window])
        cov = np.array([w[1] for w in self.window])
        try:
            t1 = time.perf_counter()
            sol.mode = str(self.predictor.mode_of(fixes, tick_s, cov_m2=cov))
            samples = self.predictor.predict_samples(fixes, tick_s, s.horizon, s.samples,
                                                     self.rng, cov_m2=cov)
            draw = getattr(self.pipeline, "sample_positions", None)
            if self.plan_on_posterior and draw is not None:
                spread = draw(t_s, samples.shape[1], self.rng) - fixes[-1]
                samples = samples + spread[None, :, :]
            sol.predicted_m, sol.predicted_cov_m2 = sample_summary(samples)
            t2 = time.perf_counter()
            sol.predict_ms = (t2 - t1) * 1e3
            sol.result = self.planner.plan(state, samples, self.rng)
            sol.plan_ms = (time.perf_counter() - t2) * 1e3
        except GcsLocError as exc:
            sol.result = None
            sol.why = f"no plan ({exc})"


def _gaussian_cep50_m(cov_m2: NDArray) -> float:
    """CEP50 of a 2-D Gaussian: 0.5887 (σ1 + σ2), within 3 % for σ2/σ1 ≥ 0.3 (Ignagni 2010)."""
    vals = np.linalg.eigvalsh(0.5 * (cov_m2 + cov_m2.T))
    return float(0.5887 * np.sum(np.sqrt(np.maximum(vals, 0.0))))


def uncertainty_of(est: TickEstimate) -> tuple[dict[str, float], dict[int, float]]:
    """The ``track.csv`` uncertainty cells of a tick (:data:`~gcs_loc.service.outputs.
    UNCERTAINTY_COLUMNS`) and the receiver offsets by sysid.

    From the particle filter's posterior; from the tracker's Gaussian otherwise (CEP50 by the
    Gaussian approximation, one mode, p0 from the tick's fix).
    """
    from gcs_loc.estimation.posterior import ellipse_of

    post = est.posterior
    if post is not None:
        cov, ell, ch = post.cov_m2, post.ellipse95, post.channel
        out = {"cep50_m": post.cep50_m, "n_modes": post.n_modes, "p0_dbm": ch.p0_dbm,
               "p0_sd_db": ch.p0_sd_db, "gamma": ch.gamma, "gamma_sd": ch.gamma_sd,
               "sigma0_db": ch.sigma0_db}
        offsets = dict(ch.offsets_db)
    elif est.track is not None:
        cov = est.track.pos_cov_m2
        ell = ellipse_of(cov)
        out = {"cep50_m": _gaussian_cep50_m(cov), "n_modes": 1}
        if est.fix is not None:
            out["p0_dbm"] = float(est.fix.p0_dbm)
        offsets = {}
    else:
        return {}, {}
    out.update({"cov_xx_m2": float(cov[0, 0]), "cov_xy_m2": float(cov[0, 1]),
                "cov_yy_m2": float(cov[1, 1]), "ellipse95_semi_major_m": ell.semi_major_m,
                "ellipse95_semi_minor_m": ell.semi_minor_m,
                "ellipse95_orientation_deg": ell.orientation_deg})
    return out, offsets


def final_uncertainty_of(est: TickEstimate | None) -> dict[str, Any]:
    """``final_estimate``'s ``cov_m2``, ``ellipse95``, ``cep50_m`` and ``modes`` (§5.4)."""
    if est is None or est.track is None:
        return {}
    unc, _ = uncertainty_of(est)
    cov = est.posterior.cov_m2 if est.posterior is not None else est.track.pos_cov_m2
    out: dict[str, Any] = {
        "cov_m2": [[float(cov[0, 0]), float(cov[0, 1])], [float(cov[1, 0]), float(cov[1, 1])]],
        "ellipse95": {"semi_major_m": unc["ellipse95_semi_major_m"],
                      "semi_minor_m": unc["ellipse95_semi_minor_m"],
                      "orientation_deg": unc["ellipse95_orientation_deg"]},
        "cep50_m": unc["cep50_m"],
    }
    if est.posterior is not None:
        out["modes"] = [{"weight": float(m.weight), "x_m": float(m.mean_m[0]),
                         "y_m": float(m.mean_m[1])} for m in est.posterior.modes]
    return out


@dataclass(frozen=True)
class Decision:
    """What :meth:`TickCore.apply` did with a solution.

    Attributes
    ----------
    action : str
        ``"plan"`` (the vetted step is flown), ``"hold"`` (every drone holds) or ``"keep"``
        (not a planned tick: the drones keep flying their last step).
    reasons : list of str
        Why the guard refused (part of) the plan; those drones hold.
    fallback : str or None
        The planner's fallback sentence, if it fell back.
    why : str or None
        Why the swarm holds.
    """

    action: str
    reasons: list[str] = field(default_factory=list)
    fallback: str | None = None
    why: str | None = None


class TickCore:
    """The per-tick rules every scheduler shares: rows and summary figures, vetting, pursuit.

    Parameters
    ----------
    solver : Solver
        ``solve(TickInput) -> TickSolution`` (called from one worker thread at a time).
    m : int
        Number of drones.
    constraints : gcs_loc.mission.Constraints
        The guard's and the summary's constraints.
    guard : SetpointGuard
    pursuit : PursuitCommander
    crlb_rmse_m : callable
        ``crlb_rmse_m(batch, target_m) -> float``, sqrt(tr CRLB) of a batch's flown geometry
        (:meth:`gcs_loc.estimation.EstimationPipeline.crlb_rmse_m`).
    tick_s : float
    sysids : sequence of int, optional
        The drones' system ids in mission order (for the per-drone channel columns).
    estimator : str
        The estimator's name, for the summary.
    """

    def __init__(self, solver: Solver, m: int, constraints: Constraints, guard: SetpointGuard,
                 pursuit: PursuitCommander, crlb_rmse_m: Callable[[TickBatch, NDArray], float],
                 tick_s: float, sysids: Sequence[int] | None = None,
                 estimator: str = "") -> None:
        self.solver = solver
        self.m = int(m)
        self.sysids = [int(v) for v in sysids] if sysids is not None else list(range(1, m + 1))
        self.estimator = str(estimator)
        self.last_est: TickEstimate | None = None
        self.guard = guard
        self.pursuit = pursuit
        self.crlb_rmse_m = crlb_rmse_m
        self.tick_s = float(tick_s)
        self.acc = SummaryAccumulator(constraints, self.m)
        self.last_track: TrackEstimate | None = None
        self.holds = 0
        #: drones this station no longer commands (gone home, flown by someone else)
        self.released = np.zeros(self.m, dtype=bool)

    # ------------------------------------------------------------------ numeric tick
    def solve(self, inp: TickInput) -> TickSolution:
        """The numeric tick (on whatever thread or process the solver runs)."""
        return self.solver.solve(inp)

    def absorb(self, sol: TickSolution) -> None:
        """Take note of a solution that makes no row (a pre-mission tick)."""
        if sol.est.track is not None:
            self.last_track = sol.est.track
            self.last_est = sol.est

    # ------------------------------------------------------------------ rows
    def record(self, sol: TickSolution, true_m: ArrayLike | None, uav_m: ArrayLike) -> TrackRow:
        """The tick's ``track.csv`` row, added to the summary figures.

        Parameters
        ----------
        sol : TickSolution
        true_m : array_like, shape (2,), or None
            The emitter's truth at the tick's end (sim and lockstep); None or NaN: unknown,
            and the row's CRLB is evaluated at the estimate instead.
        uav_m : array_like, shape (M, 2)
            The drones' positions at the tick's end.
        """
        self.absorb(sol)
        nan2 = np.full(2, np.nan)
        true = nan2 if true_m is None else np.asarray(true_m, dtype=np.float64).reshape(2)
        track = sol.est.track
        pos, vel = (track.pos_m, track.vel_mps) if track is not None else (nan2, nan2)
        ref = true if np.all(np.isfinite(true)) else pos
        batch = sol.est.batch
        crlb = float(self.crlb_rmse_m(batch, ref)) if np.all(np.isfinite(ref)) else math.nan
        unc, offs = uncertainty_of(sol.est)
        row = TrackRow(float(batch.t_end_s), np.array(pos, dtype=np.float64),
                       np.array(vel, dtype=np.float64), true, crlb, sol.mode, sol.plan_ms,
                       np.asarray(uav_m, dtype=np.float64)[:, :2].copy(), uncertainty=unc,
                       offsets_db=np.array([offs.get(s, np.nan) for s in self.sysids]),
                       est_cov_m2=track.pos_cov_m2.copy() if track is not None
                       else np.full((2, 2), np.nan))
        self.acc.add_tick(row.err_m, crlb, track is not None)
        if sol.result is not None:
            self.acc.add_plan_ms(sol.plan_ms)
        return row

    def add_flight(self, pos_m: ArrayLike, speeds_mps: ArrayLike) -> None:
        """Flown positions (M, T, 2|3) and speeds of a tick, for the summary figures."""
        self.acc.add_flight(pos_m, speeds_mps)

    # ------------------------------------------------------------------ guidance
    def carrot(self, here_m: NDArray, t_s: float) -> tuple[NDArray, NDArray]:
        """(M, 2) setpoints and (M, 2) feed-forward velocities for drones at ``here_m``."""
        return self.pursuit.carrot(here_m, t_s)

    def release(self, i: int) -> None:
        """Drone ``i`` leaves this station's command for good (it flies home on its own, or
        someone else flies it): it gets no more steps, and the plan is vetted against where it
        is reported (the plan's start), not against its last setpoint."""
        self.released[i] = True
        self.pursuit.has_cmd[i] = False
        self.pursuit.speed_mps[i] = 0.0  # its own motion is unknown here, not our last step

    def _hold_at(self, i: int, carrot_m: NDArray, here_m: NDArray, t_s: float) -> None:
        """Drone ``i`` holds at its setpoint ``carrot_m[i]`` (at ``here_m[i]`` without one)."""
        if self.released[i]:
            return
        where = carrot_m[i] if self.pursuit.has_cmd[i] else here_m[i]
        if np.all(np.isfinite(where)):
            self.pursuit.command(i, t_s, where, where)

    def hold(self, i: int, here_m: NDArray, t_s: float) -> None:
        """Drone ``i`` holds where its setpoint is now (or at ``here_m[i]`` without one)."""
        carrot = self.carrot(here_m, t_s)[0] if self.pursuit.has_cmd[i] else here_m
        self._hold_at(i, carrot, here_m, t_s)

    def hold_all(self, here_m: NDArray, t_s: float) -> None:
        """Every drone holds (counted in ``holds``)."""
        self.holds += 1
        carrot = self.carrot(here_m, t_s)[0]
        for i in range(self.m):
            self._hold_at(i, carrot, here_m, t_s)

    def apply(self, sol: TickSolution, here_m: NDArray, t_s: float, alive: ArrayLike,
              plan_pos_m: NDArray) -> Decision:
        """Fly a solution from ``t_s``: its vetted step, or a hold.

        Parameters
        ----------
        sol : TickSolution
        here_m : ndarray, shape (M, 2)
            Where the drones are now (NaN where unknown).
        t_s : float
            Now, vehicle seconds.
        alive : array_like of bool, shape (M,)
            Drones that may fly the plan (the others hold).
        plan_pos_m : ndarray, shape (M, 2)
            Where the plan started from (a drone's step starts there when it has no setpoint;
            a released drone is vetted there).
        """
        if sol.result is None:
            if not sol.planned:
                return Decision("keep")
            self.hold_all(here_m, t_s)
            return Decision("hold", why=sol.why)
        carrot = self.carrot(here_m, t_s)[0]
        prev = np.where(self.pursuit.has_cmd[:, None], carrot, plan_pos_m)
        ok = np.asarray(alive, dtype=bool) & ~self.released
        step, reasons = self.guard.vet(prev, sol.result.next_pos_m, ok)
        if reasons:
            self.holds += 1
        for i in range(self.m):
            if ok[i]:
                self.pursuit.command(i, t_s, prev[i], step[i])
            else:
                self._hold_at(i, carrot, here_m, t_s)
        return Decision("plan", reasons=list(reasons), fallback=sol.result.fallback)

    # ------------------------------------------------------------------ summary
    def summary(self, status: str, *, mission: str, frame: LocalFrame, vehicles_lost: int,
                counters: Mapping[str, int], error: str | None = None,
                rejected: Mapping[str, int] | None = None) -> dict[str, Any]:
        """The ``summary.json`` object as of now (``docs/contracts.md`` §5).

        Parameters
        ----------
        status : str
            ``running``, ``completed``, ``aborted`` or ``failed``.
        mission : str
            The mission's name.
        frame : LocalFrame
            The mission's local frame (origin, and the final estimate in lat/lon).
        vehicles_lost : int
        counters : mapping
            ``messages_rx``, ``messages_bad``, ``messages_foreign``.
        error : str, optional
        rejected : mapping, optional
            ``rejected_samples``: samples the plausibility gates kept from the estimate, by
            reason (:func:`gcs_loc.service.outputs.rejected_samples`); zeros when omitted.
        """
        fin: dict[str, Any] = {"x_m": None, "y_m": None, "lat_deg": None, "lon_deg": None}
        channel: dict[str, Any] | None = None
        if self.last_track is not None:
            x, y = (float(v) for v in self.last_track.pos_m)
            lat, lon, _ = frame.to_geodetic(x, y, 0.0)
            fin = {"x_m": x, "y_m": y, "lat_deg": float(lat), "lon_deg": float(lon)}
            fin.update(final_uncertainty_of(self.last_est))
            post = self.last_est.posterior if self.last_est is not None else None
            if post is not None:
                channel = post.channel.as_dict()
        ticks = self.acc.ticks
        out: dict[str, Any] = {
            "mission": mission,
            "ticks": ticks,
            "duration_s": ticks * self.tick_s,
            "vehicles": self.m,
            "vehicles_lost": int(vehicles_lost),
        }
        out.update(self.acc.figures())
        out.update({
            "messages_rx": int(counters.get("messages_rx", 0)),
            "messages_bad": int(counters.get("messages_bad", 0)),
            "messages_foreign": int(counters.get("messages_foreign", 0)),
            "origin": {"lat_deg": frame.lat0_deg, "lon_deg": frame.lon0_deg,
                       "alt_m": frame.alt0_m},
            "final_estimate": fin,
            "status": status,
            "channel": channel,
            "estimator": self.estimator,
            "rejected_samples": rejected_samples(rejected or {}),
        })
        if error is not None:
            out["error"] = error
        return out
