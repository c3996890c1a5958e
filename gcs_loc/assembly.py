"""The composition root: a :class:`gcs_loc.mission.Mission` in, the pipeline's parts out.

Every stage takes its own parameters (an RSS model, a :class:`~gcs_loc.planning.cost.CostSpec`,
:class:`~gcs_loc.service.tick.TickSettings`, ...); only this module reads a whole mission, so the
live service, the replay and the lockstep experiments are wired the same way::

    Mission ─► rss_model_of ─► LogDistanceRssModel
            ├► build_estimator ─► RaoBlackwellParticleEstimator (estimator.method: particle)
            │                  └► build_estimation ─► EstimationPipeline (ml-kalman: ML localiser
            │                                         + CV Kalman tracker; ml-imm: + IMM-EKF)
            ├► build_predictor (mission.predictor)
            ├► cost_spec_of ─► build_planner ─► MpcSwarmPlanner (planner.kind: mpc)
            │                               └► StaticGeometryPlanner (ring: baseline)
            ├► build_solver ─► TickSolver (estimation + predictor + planner + window + rng)
            └► build_core ─► TickCore (solver + SetpointGuard + PursuitCommander + summary)
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from gcs_loc.estimation import (
    ConstantVelocityKalmanTracker,
    EstimationPipeline,
    InterpolatingRssIngest,
    MaximumLikelihoodLocaliser,
    PlausibilityGate,
)
from gcs_loc.estimation.base import Estimator
from gcs_loc.estimation.particle import (
    ChannelPrior,
    ParticleSettings,
    RaoBlackwellParticleEstimator,
    Region,
)
from gcs_loc.mission import Mission
from gcs_loc.rss import LogDistanceRssModel

if TYPE_CHECKING:  # the stages are imported where they are built (torch, numba load late)
    from gcs_loc.planning import SwarmPlanner
    from gcs_loc.planning.cost import CostSpec
    from gcs_loc.service.runner import RunnerSettings
    from gcs_loc.service.tick import Solver, TickCore, TickSettings, TickSolver

__all__ = [
    "rss_model_of",
    "cost_spec_of",
    "build_planner",
    "build_estimation",
    "build_estimator",
    "region_of",
    "channel_prior_of",
    "tick_settings_of",
    "build_solver",
    "build_core",
    "start_of",
    "gate_of",
    "REGION_MARGIN_M",
]

# A drone's position fix farther than this beyond the mission's area (its origin, geofence,
# obstacles, starts and scripted emitter start) is implausible (docs/contracts.md §3.3).
REGION_MARGIN_M = 50_000.0


def rss_model_of(mission: Mission) -> LogDistanceRssModel:
    """The mission's path-loss model (p0 is the guess when it is ``unknown``)."""
    em = mission.emitter
    return LogDistanceRssModel(em.p0_for_model_dbm, em.gamma, em.alpha, em.sigma0_db)


def gate_of(mission: Mission) -> PlausibilityGate:
    """The plausibility gate of samples on the wire: the emitter's RSS range and the region
    (a circle about the origin reaching ``REGION_MARGIN_M`` beyond the mission's area)."""
    c = mission.constraints
    pts = [(0.0, 0.0)] + [(v.start_x_m, v.start_y_m) for v in mission.vehicles]
    pts += [tuple(p) for p in (c.geofence or [])]
    pts += [(o.x_m, o.y_m) for o in c.obstacles]
    if mission.scenario is not None:
        pts.append((mission.scenario.emitter_start.x_m, mission.scenario.emitter_start.y_m))
    reach_m = float(np.max(np.hypot(*np.asarray(pts, dtype=np.float64).T)))
    return PlausibilityGate(rss_min_dbm=float(mission.emitter.rss_min_dbm),
                            rss_max_dbm=float(mission.emitter.rss_max_dbm),
                            region_radius_m=reach_m + REGION_MARGIN_M)


def cost_spec_of(mission: Mission) -> CostSpec:
    """The planner's objective and constraints (:class:`gcs_loc.planning.cost.CostSpec`).

    Uses ``emitter`` (RSS model, known or unknown p0), ``planner`` (tick, decay, objective;
    ``new-places`` takes the shadowing from ``estimator``),
    ``sim.rss_rate_hz`` (RSS samples per tick: the information scale of the objective) and
    ``constraints``.
    """
    from gcs_loc.planning.constraints import ConstraintArrays
    from gcs_loc.planning.cost import CostSpec

    p = mission.planner
    return CostSpec(
        model=rss_model_of(mission),
        unknown_p0=bool(mission.emitter.unknown_p0),
        n_per_tick=max(1.0, float(p.tick_s * mission.sim.rss_rate_hz)),
        decay=float(p.decay),
        dt_s=float(p.tick_s),
        constraints=ConstraintArrays.from_mission(mission.constraints),
        accumulate=p.objective in ("posterior", "new-places"),
        prior_decay=float(p.prior_decay),
        shadowing_sd_db=(float(mission.estimator.shadowing_sd_db)
                         if p.objective == "new-places" else 0.0),
        shadowing_decorrelation_m=float(mission.estimator.shadowing_decorrelation_m),
    )


def build_planner(mission: Mission, *, fast: bool = True, warm_start: bool = True,
                  parallel: bool | None = None) -> SwarmPlanner:
    """The planner a mission asks for: ``planner.kind`` ``mpc``
    (:class:`gcs_loc.planning.MpcSwarmPlanner`) or ``ring``
    (:class:`gcs_loc.planning.ring.StaticGeometryPlanner`, the static-geometry baseline).

    Parameters
    ----------
    mission : Mission
        ``planner`` (tick, horizon, decay, optimiser and its settings) and what
        :func:`cost_spec_of` reads.
    fast : bool
        Numba kernel (default) or the float64 reference objective.
    warm_start : bool
        MPC warm start from the previous tick's plan.
    parallel : bool or None
        Run the cost kernel on numba's threads (``True``) or on the calling thread (``False``;
        ``None``, the default, is serial: the safe choice on a machine shared with other work).
    """
    from gcs_loc.planning import MpcSwarmPlanner
    from gcs_loc.planning.optimizers import build_optimizer

    p = mission.planner
    if p.kind == "ring":
        from gcs_loc.planning.ring import StaticGeometryPlanner, ideal_radius_m

        alt = float(np.mean([v.altitude_m for v in mission.vehicles]))
        radius = (float(p.ring_radius_m) if p.ring_radius_m is not None
                  else ideal_radius_m(alt, mission.emitter.alpha))
        return StaticGeometryPlanner(mission.constraints, p.tick_s, p.horizon, radius)
    opt = build_optimizer(p.optimizer, p.particles, p.iterations, p.groups, p.t_m, p.t_h, p.t_g)
    return MpcSwarmPlanner(cost_spec_of(mission), opt, p.horizon, fast=fast,
                           warm_start=warm_start, parallel=parallel)


def build_estimation(mission: Mission, ingest: InterpolatingRssIngest | None = None
                     ) -> EstimationPipeline:
    """Localiser (robust ML) → tracker with the mission's RSS model: the CV Kalman tracker, or
    with ``estimator.method: ml-imm`` the IMM-EKF (CV/CA/CT) tracker."""
    from gcs_loc.estimation.imm_tracker import ImmEkfTracker

    model = rss_model_of(mission)
    unknown = bool(mission.emitter.unknown_p0)
    tracker = (ImmEkfTracker() if mission.estimator.method == "ml-imm"
               else ConstantVelocityKalmanTracker())
    return EstimationPipeline(ingest, MaximumLikelihoodLocaliser(model, unknown),
                              tracker, model, unknown)


def region_of(mission: Mission) -> Region:
    """Where the emitter may be: ``estimator.region``, else the geofence, else a square of
    ``estimator.region_margin_m`` around the drones' starts."""
    est = mission.estimator
    if est.region is not None:
        return Region(est.region)
    if mission.constraints.geofence is not None:
        return Region(mission.constraints.geofence)
    start, _ = start_of(mission)
    margin = float(est.region_margin_m)
    return Region.box(start.min(axis=0) - margin, start.max(axis=0) + margin)


def channel_prior_of(mission: Mission) -> ChannelPrior:
    """The particle filter's channel prior: the emitter section's values, with the unknowns
    the mission names (``emitter.p0_dbm: unknown``, ``estimator.gamma``/``sigma: unknown``,
    ``estimator.receiver_offset_sd_db``)."""
    em, est = mission.emitter, mission.estimator
    return ChannelPrior(
        p0_dbm=float(em.p0_for_model_dbm),
        p0_sd_db=float(est.p0_sd_db) if em.unknown_p0 else 0.0,
        gamma=float(em.gamma), gamma_sd=float(est.gamma_sd) if est.gamma == "unknown" else 0.0,
        alpha=float(em.alpha), sigma0_db=float(em.sigma0_db),
        sigma_unknown=est.sigma == "unknown",
        offset_sd_db=float(est.receiver_offset_sd_db),
        shadowing_sd_db=float(est.shadowing_sd_db),
        shadowing_decorrelation_m=float(est.shadowing_decorrelation_m))


def build_estimator(mission: Mission, rng: np.random.Generator | None = None) -> Estimator:
    """The estimator the mission asks for (``estimator.method``).

    Parameters
    ----------
    mission : Mission
    rng : numpy.random.Generator, optional
        The particle filter's own stream (default seeded by ``estimator.seed``).
    """
    est = mission.estimator
    if est.ml_fix:
        return build_estimation(mission)
    settings = ParticleSettings(n_particles=int(est.particles),
                                accel_sd_mps2=float(est.accel_sd_mps2),
                                vmax_mps=float(est.vmax_mps),
                                speed_prior_sd_mps=float(est.speed_sd_mps),
                                static_fraction=float(est.static_fraction),
                                mcmc_steps=int(est.mcmc_steps),
                                n_eff_max=est.n_eff_max)
    return RaoBlackwellParticleEstimator(
        region_of(mission), channel_prior_of(mission), settings,
        rng if rng is not None else np.random.default_rng(est.seed), rss_model_of(mission))


def tick_settings_of(mission: Mission) -> TickSettings:
    """:class:`gcs_loc.service.tick.TickSettings` of the mission."""
    from gcs_loc.service.tick import TickSettings

    p = mission.planner
    return TickSettings(tick_s=float(p.tick_s), horizon=int(p.horizon), samples=int(p.samples),
                        window=int(mission.predictor.window))


def start_of(mission: Mission) -> tuple[np.ndarray, np.ndarray]:
    """(M, 2) start points and (M,) altitudes of the mission's drones, m."""
    start = np.array([[v.start_x_m, v.start_y_m] for v in mission.vehicles], dtype=np.float64)
    alt = np.array([v.altitude_m for v in mission.vehicles], dtype=np.float64)
    return start, alt


def build_solver(mission: Mission, rng: np.random.Generator | None = None,
                 stages: tuple[Any, Any] | None = None, warm: bool = False,
                 estimator_rng: np.random.Generator | None = None) -> TickSolver:
    """The numeric tick of the mission (:class:`gcs_loc.service.tick.TickSolver`).

    Parameters
    ----------
    mission : Mission
    rng : numpy.random.Generator, optional
        The ground station's stream (predictor samples and planner); default seeded by
        ``planner.seed``.
    stages : (predictor, planner), optional
        Built here from the mission when not given.
    warm : bool
        Run the predictor and planner once on a made-up tick first.
    estimator_rng : numpy.random.Generator, optional
        The estimator's own stream (:func:`build_estimator`).
    """
    from gcs_loc.prediction import build_predictor
    from gcs_loc.service.tick import TickSolver

    predictor, planner = stages if stages is not None else (
        build_predictor(mission.predictor), build_planner(mission))
    solver = TickSolver(build_estimator(mission, estimator_rng), predictor, planner,
                        tick_settings_of(mission),
                        rng if rng is not None else np.random.default_rng(mission.planner.seed),
                        plan_on_posterior=mission.estimator.plan_on == "posterior")
    if warm:
        solver.warm_up(*start_of(mission))
    return solver


def build_core(mission: Mission, solver: Solver, pursuit_settings: RunnerSettings) -> TickCore:
    """The per-tick rules (:class:`gcs_loc.service.tick.TickCore`) around ``solver``.

    Parameters
    ----------
    mission : Mission
    solver : TickSolver or ProcessTickSolver
    pursuit_settings : gcs_loc.service.runner.RunnerSettings
        ``speed_fraction``, ``feedforward_fraction``, ``vehicle_kp_per_s``, ``stream_period_s``.
    """
    from gcs_loc.guidance import PursuitCommander, SetpointGuard
    from gcs_loc.planning import check_positions
    from gcs_loc.service.tick import TickCore

    c = mission.constraints
    m = len(mission.vehicles)
    tick_s = float(mission.planner.tick_s)
    crlb = build_estimation(mission).crlb_rmse_m
    return TickCore(solver, m, c, SetpointGuard(c, check_positions),
                    PursuitCommander(m, tick_s, c.vmax_mps, c.min_separation_m, pursuit_settings),
                    crlb, tick_s, sysids=[v.sysid for v in mission.vehicles],
                    estimator=mission.estimator.method)
