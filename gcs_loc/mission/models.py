"""Pydantic models of a mission file (``docs/contracts.md`` §6).

Every section forbids unknown keys; every number is finite and range-checked, so that a typo or a
NaN is a precise error with its key path rather than a silently ignored setting.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

from gcs_loc.mission.channel import Channel

__all__ = [
    "Safety",
    "Mission",
    "Origin",
    "Vehicle",
    "Emitter",
    "Planner",
    "Predictor",
    "Estimator",
    "Obstacle",
    "Constraints",
    "Scenario",
    "EmitterStart",
    "Segment",
    "SimSettings",
    "Channel",
    "MAX_TICKS",
    "identity_problem",
    "ticks_problem",
]

# Coordinates beyond this (m) from the origin are not a local mission any more.
MAX_LOCAL_M = 1.0e6
# A mission of more ticks than this is a unit mistake (a tick of microseconds), not a plan.
MAX_TICKS = 1_000_000
# Distances (m) and speeds (m/s) beyond these are not a drone mission; they would overflow
# the planner's squares and products.
MAX_RANGE_M = 1.0e7
MAX_SPEED_MPS = 1000.0
Speed = Annotated[float, Field(gt=0, le=MAX_SPEED_MPS, allow_inf_nan=False)]
Dist = Annotated[float, Field(ge=0, le=MAX_RANGE_M, allow_inf_nan=False)]
Coord = Annotated[float, Field(ge=-MAX_LOCAL_M, le=MAX_LOCAL_M, allow_inf_nan=False)]


def identity_problem(ids: list[str], sysids: list[int]) -> str | None:
    """The first problem with the vehicles' ids and sysids (repeats, the GCS's 255), or None."""
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        return f"vehicle ids must be unique, repeated: {', '.join(dup)}"
    dups = sorted({i for i in sysids if sysids.count(i) > 1})
    if dups:
        return f"vehicle sysids must be unique, repeated: {dups}"
    if 255 in sysids:
        return "sysid 255 is the ground station's"
    return None


def ticks_problem(duration_s: float, tick_s: float) -> str | None:
    """Why ``duration_s / tick_s`` is not a usable number of ticks, or None."""
    n = duration_s / tick_s
    if not math.isfinite(n) or n > MAX_TICKS:
        return (f"duration_s / planner.tick_s = {n:.3g} ticks: at most {MAX_TICKS} "
                "(is tick_s in seconds?)")
    return None


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, str_strip_whitespace=True)


class Origin(_Strict):
    """Origin of the local East-North-Up frame."""

    lat_deg: Annotated[float, Field(ge=-90, le=90, allow_inf_nan=False)]
    lon_deg: Annotated[float, Field(ge=-180, le=180, allow_inf_nan=False)]
    alt_m: Annotated[float, Field(ge=-500, le=10000, allow_inf_nan=False)] = 0.0


class Vehicle(_Strict):
    """One drone: its MAVLink identity, link and start position in the local frame."""

    id: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
    sysid: Annotated[int, Field(ge=1, le=254)]
    connection: Annotated[str, Field(min_length=1, max_length=256)]
    start_x_m: Annotated[float, Field(ge=-MAX_LOCAL_M, le=MAX_LOCAL_M, allow_inf_nan=False)]
    start_y_m: Annotated[float, Field(ge=-MAX_LOCAL_M, le=MAX_LOCAL_M, allow_inf_nan=False)]
    altitude_m: Annotated[float, Field(gt=0, le=5000, allow_inf_nan=False)] = 100.0


class Emitter(_Strict):
    """Path-loss model of the emitter: ``p0 − 10 γ log10 d`` dBm, noise σ0²·d^α."""

    p0_dbm: float | Literal["unknown"] = 30.0
    p0_guess_dbm: Annotated[float, Field(ge=-100, le=100, allow_inf_nan=False)] = 30.0
    gamma: Annotated[float, Field(ge=1e-6, le=10, allow_inf_nan=False)] = 2.5
    alpha: Annotated[float, Field(ge=0, le=4, allow_inf_nan=False)] = 1.0
    sigma0_db: Annotated[float, Field(ge=1e-9, le=20, allow_inf_nan=False)] = 0.13
    rss_name: Annotated[str, Field(min_length=1, max_length=10)] = "RSS"
    # the plausibility gate on the wire (docs/contracts.md §3.3): RSS outside is rejected
    rss_min_dbm: Annotated[float, Field(ge=-1000, le=1000, allow_inf_nan=False)] = -200.0
    rss_max_dbm: Annotated[float, Field(ge=-1000, le=1000, allow_inf_nan=False)] = 50.0

    @model_validator(mode="after")
    def _rss_range(self) -> Emitter:
        if self.rss_min_dbm >= self.rss_max_dbm:
            raise ValueError("rss_min_dbm must be below rss_max_dbm")
        return self

    @field_validator("p0_dbm")
    @classmethod
    def _p0(cls, v: float | str) -> float | str:
        if isinstance(v, str):
            return v
        if not math.isfinite(v) or not -100 <= v <= 100:
            raise ValueError("must be a finite power in [-100, 100] dBm or 'unknown'")
        return v

    @property
    def unknown_p0(self) -> bool:
        return self.p0_dbm == "unknown"

    @property
    def p0_for_model_dbm(self) -> float:
        """The p0 the model uses: the known value, or the guess when it is estimated."""
        return self.p0_guess_dbm if isinstance(self.p0_dbm, str) else float(self.p0_dbm)


class Planner(_Strict):
    """MPC horizon, objective and optimiser settings.

    ``kind``: ``mpc`` (the paper's: the optimiser searches the horizon's trajectories) or
    ``ring`` (a baseline without optimisation: every tick each drone steps towards its slot of
    the ideal static configuration around the predictor's first step, radius ``ring_radius_m``,
    default ``h·sqrt(2/(2+alpha))`` at the drones' mean altitude; :mod:`gcs_loc.planning.ring`).

    ``objective``: ``a-criterion`` (the paper's: each horizon step's CRLB from that step's
    samples alone) or ``posterior`` (the CRLB of the information gathered at the places flown
    so far, weighted ``prior_decay^age``, plus the plan's up to that step;
    :mod:`gcs_loc.planning.cost`) or ``new-places`` (the posterior objective under the
    estimator's correlated shadowing, ``estimator.shadowing_sd_db`` > 0 and
    ``shadowing_decorrelation_m``: samples taken close to where samples were taken count only
    what the shared shadowing leaves of them, so the swarm values moving to new places).
    """

    kind: Literal["mpc", "ring"] = "mpc"
    ring_radius_m: Annotated[float, Field(gt=0, le=MAX_RANGE_M, allow_inf_nan=False)] | None = None
    tick_s: Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)] = 60.0
    horizon: Annotated[int, Field(ge=1, le=50)] = 5
    decay: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.8
    objective: Literal["a-criterion", "posterior", "new-places"] = "a-criterion"
    prior_decay: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.8
    samples: Annotated[int, Field(ge=1, le=4096)] = 64
    optimizer: Literal["hpso", "pso", "ipso", "hpso8020"] = "hpso"
    particles: Annotated[int, Field(ge=2, le=10000)] = 60
    iterations: Annotated[int, Field(ge=1, le=100000)] = 100
    groups: Annotated[int, Field(ge=1, le=1000)] = 6
    t_m: Annotated[int, Field(ge=1, le=100000)] = 3
    t_h: Annotated[int, Field(ge=1, le=100000)] = 9
    t_g: Annotated[int, Field(ge=1, le=100000)] = 30
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0

    @model_validator(mode="after")
    def _groups_fit(self) -> Planner:
        if self.groups > self.particles:
            raise ValueError(f"groups ({self.groups}) must not exceed particles ({self.particles})")
        return self


class Predictor(_Strict):
    """Target-motion predictor: the paper's CNN+RNN (``nn``) or a baseline (``imm``, ``cv``,
    ``last-fix``: no prediction, the last fix held over the horizon).

    ``window``: the fixes kept and given to the predictor (default 6, the paper's "current and
    previous five"). The shipped ``nn`` weights hold a 6-fix and a 12-fix network and use the
    longest that fits: ``window: 12`` gives the 12-fix one once 12 fixes exist.
    """

    method: Literal["nn", "imm", "cv", "last-fix"] = "nn"
    weights: Annotated[str, Field(min_length=1, max_length=4096)] | None = None
    window: Annotated[int, Field(ge=3, le=120)] = 6


class Estimator(_Strict):
    """The emitter estimator (``docs/estimation.md``).

    ``particle`` (the default): a Rao-Blackwellised particle filter over position and velocity
    that learns the channel — p0 when ``emitter.p0_dbm`` is ``unknown``, γ when ``gamma`` is
    ``unknown`` (prior: ``emitter.gamma`` ± ``gamma_sd``), the noise scale when ``sigma`` is
    ``unknown`` (around ``emitter.sigma0_db``), and a per-drone receiver offset when
    ``receiver_offset_sd_db`` > 0; with ``shadowing_sd_db`` > 0 samples taken within about
    ``shadowing_decorrelation_m`` of each other share their shadowing and count only as much as
    their mean tells. Its prior over position is uniform over ``region`` (a polygon,
    m), else the geofence, else a square of ``region_margin_m`` around the drones' starts.
    ``ml-kalman``: the per-tick robust ML fix fused by a constant-velocity Kalman filter (the
    earlier estimator, a baseline). ``ml-imm``: the same ML fix fused by an IMM-EKF over CV, CA and
    CT motion (the paper's IMM-EKF localiser, a baseline; :mod:`gcs_loc.estimation.imm_tracker`).

    Motion: constant velocity with white acceleration ``accel_sd_mps2``, velocity prior
    ``speed_sd_mps`` per axis, speeds capped at ``vmax_mps``; ``static_fraction`` of the
    particles do not move (the prior probability of a static emitter); ``mcmc_steps``
    Metropolis–Hastings moves of those static particles after every tick, each judged by the
    whole history (resample-move: against depletion, and a way out of a wrong mode).

    ``plan_on``: ``posterior`` — the planner's target samples are the predictor's predicted
    displacement applied to draws from the posterior (planning against the whole ring early on);
    ``track`` — the predictor's samples alone (as with ``ml-kalman``).
    """

    method: Literal["particle", "ml-kalman", "ml-imm"] = "particle"
    particles: Annotated[int, Field(ge=100, le=1_000_000)] = 20000
    gamma: Literal["known", "unknown"] = "known"
    gamma_sd: Annotated[float, Field(gt=0, le=3, allow_inf_nan=False)] = 0.5
    sigma: Literal["known", "unknown"] = "known"
    p0_sd_db: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] = 20.0
    receiver_offset_sd_db: Annotated[float, Field(ge=0, le=30, allow_inf_nan=False)] = 0.0
    shadowing_sd_db: Annotated[float, Field(ge=0, le=30, allow_inf_nan=False)] = 0.0
    shadowing_decorrelation_m: Annotated[float, Field(gt=0, le=MAX_LOCAL_M,
                                                      allow_inf_nan=False)] = 100.0
    accel_sd_mps2: Annotated[float, Field(ge=0, le=20, allow_inf_nan=False)] = 0.003
    vmax_mps: Annotated[float, Field(gt=0, le=300, allow_inf_nan=False)] = 15.0
    speed_sd_mps: Annotated[float, Field(gt=0, le=300, allow_inf_nan=False)] = 2.0
    static_fraction: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.0
    mcmc_steps: Annotated[int, Field(ge=0, le=100)] = 0
    n_eff_max: Annotated[float, Field(ge=1, le=1e6, allow_inf_nan=False)] | None = None
    region: Annotated[list[tuple[Coord, Coord]], Field(min_length=3, max_length=1000)] | None = None
    region_margin_m: Annotated[float, Field(gt=0, le=MAX_LOCAL_M, allow_inf_nan=False)] = 5000.0
    plan_on: Literal["posterior", "track"] = "posterior"
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0

    @property
    def ml_fix(self) -> bool:
        """Whether the estimator fuses per-tick ML fixes (``ml-kalman``, ``ml-imm``): it then
        takes the channel (γ, noise) as given and learns none of it, whatever ``gamma``,
        ``sigma`` and ``receiver_offset_sd_db`` say."""
        return self.method in ("ml-kalman", "ml-imm")


class Obstacle(_Strict):
    """A circular no-fly zone in the local frame."""

    x_m: Annotated[float, Field(ge=-MAX_LOCAL_M, le=MAX_LOCAL_M, allow_inf_nan=False)]
    y_m: Annotated[float, Field(ge=-MAX_LOCAL_M, le=MAX_LOCAL_M, allow_inf_nan=False)]
    radius_m: Annotated[float, Field(gt=0, le=MAX_LOCAL_M, allow_inf_nan=False)]


class Constraints(_Strict):
    """Motion, obstacle, communication and collision constraints (paper §5.2)."""

    vmax_mps: Speed = 200.0 / 60.0
    vmin_mps: Annotated[float, Field(ge=0, le=MAX_SPEED_MPS, allow_inf_nan=False)] = 0.0
    dvmax_mps: Speed = 2.0
    dheading_max_deg: Annotated[float, Field(gt=0, le=180, allow_inf_nan=False)] = 90.0
    min_separation_m: Dist = 30.0
    comm_range_m: Annotated[float, Field(gt=0, le=MAX_RANGE_M, allow_inf_nan=False)] = 3000.0
    comm_mode: Literal["any", "connected"] = "any"
    standoff_m: Dist = 0.0
    obstacle_margin_m: Dist = 20.0
    obstacles: Annotated[list[Obstacle], Field(max_length=1000)] = []
    geofence: Annotated[list[tuple[Coord, Coord]], Field(max_length=1000)] | None = None

    @model_validator(mode="after")
    def _ranges(self) -> Constraints:
        if self.vmin_mps > self.vmax_mps:
            raise ValueError(f"vmin_mps ({self.vmin_mps}) must not exceed vmax_mps ({self.vmax_mps})")
        if self.geofence is not None and len(self.geofence) < 3:
            raise ValueError("geofence needs at least 3 vertices")
        return self


class EmitterStart(_Strict):
    """Where the simulated emitter starts and how it moves at first."""

    x_m: Annotated[float, Field(ge=-MAX_LOCAL_M, le=MAX_LOCAL_M, allow_inf_nan=False)] = 0.0
    y_m: Annotated[float, Field(ge=-MAX_LOCAL_M, le=MAX_LOCAL_M, allow_inf_nan=False)] = 0.0
    speed_mps: Annotated[float, Field(ge=0, le=100, allow_inf_nan=False)] = 0.0
    heading_deg: Annotated[float, Field(ge=-360, le=360, allow_inf_nan=False)] = 0.0


class Segment(_Strict):
    """One scripted motion segment: ``cv``, ``ct`` (turn rate) or ``ca`` (acceleration)."""

    mode: Literal["cv", "ct", "ca"]
    duration_s: Annotated[float, Field(ge=1e-9, le=1e6, allow_inf_nan=False)]
    turn_rate_dps: Annotated[float, Field(ge=-180, le=180, allow_inf_nan=False)] = 0.0
    accel_mps2: Annotated[float, Field(ge=-10, le=10, allow_inf_nan=False)] = 0.0

    @model_validator(mode="after")
    def _mode_params(self) -> Segment:
        if self.mode == "ct" and self.turn_rate_dps == 0.0:
            raise ValueError("a 'ct' segment needs a non-zero turn_rate_dps")
        if self.mode == "ca" and self.accel_mps2 == 0.0:
            raise ValueError("a 'ca' segment needs a non-zero accel_mps2")
        if self.mode != "ct" and self.turn_rate_dps != 0.0:
            raise ValueError(f"turn_rate_dps is only for 'ct' segments, not '{self.mode}'")
        if self.mode != "ca" and self.accel_mps2 != 0.0:
            raise ValueError(f"accel_mps2 is only for 'ca' segments, not '{self.mode}'")
        return self


class Scenario(_Strict):
    """The simulated emitter's truth (``gcs-loc sim`` and ``sitl-sim --scenario``)."""

    emitter_start: EmitterStart = EmitterStart()
    segments: Annotated[list[Segment], Field(min_length=1, max_length=10000)]
    channel: Channel = Channel()        # the simulated RF channel (docs/contracts.md §6.5)
    segments: Annotated[list[Segment], Field(min_length=1, max_length=1000)]


class SimSettings(_Strict):
    """Settings of the built-in SITL swarm used by ``gcs-loc sim``."""

    # the ranges of sitl-sim, which runs this swarm
    speedup: Annotated[float, Field(ge=1e-3, le=10000, allow_inf_nan=False)] = 60.0
    rss_rate_hz: Annotated[float, Field(ge=1e-3, le=100, allow_inf_nan=False)] = 1.0
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0


class Safety(_Strict):
    """The pre-flight's checks and the return home (docs/contracts.md §6.2, ``safety``)."""

    min_battery_pct: Annotated[float, Field(ge=0, le=100, allow_inf_nan=False)] = 50.0
    max_start_distance_m: Annotated[float, Field(gt=0, le=MAX_LOCAL_M, allow_inf_nan=False)] = \
        1000.0
    # None: the separation limit for a mission of two or more drones, 0 for one (§3.4)
    return_stagger_m: Annotated[float, Field(ge=0, le=100, allow_inf_nan=False)] | None = None
    return_battery_pct: Annotated[float, Field(ge=0, le=100, allow_inf_nan=False)] = 0.0


def return_stagger_of(mission: Mission) -> float:
    """The spacing of the return altitudes, m: ``safety.return_stagger_m``, or when it is not
    given, ``constraints.min_separation_m`` for two or more drones (0 for one)."""
    given = mission.safety.return_stagger_m
    if given is not None:
        return float(given)
    return float(mission.constraints.min_separation_m) if len(mission.vehicles) > 1 else 0.0


class Mission(_Strict):
    """A whole mission file."""

    name: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
    origin: Origin
    vehicles: Annotated[list[Vehicle], Field(min_length=1, max_length=250)]
    emitter: Emitter = Emitter()
    planner: Planner = Planner()
    predictor: Predictor = Predictor()
    estimator: Estimator = Estimator()
    constraints: Constraints = Constraints()
    duration_s: Annotated[float, Field(gt=0, le=30 * 86400, allow_inf_nan=False)]
    scenario: Scenario | None = None
    sim: SimSettings = SimSettings()
    signing_key: Annotated[str, Field(min_length=1, max_length=4096)] | None = None
    safety: Safety = Safety()

    @model_validator(mode="after")
    def _unique(self) -> Mission:
        msg = identity_problem([v.id for v in self.vehicles], [v.sysid for v in self.vehicles])
        msg = msg or ticks_problem(self.duration_s, self.planner.tick_s)
        if msg is None and self.planner.objective == "new-places" and not (
                self.estimator.shadowing_sd_db > 0):
            msg = ("planner.objective new-places needs the channel's correlated shadowing: set "
                   "estimator.shadowing_sd_db > 0 (and shadowing_decorrelation_m)")
        if msg is not None:
            raise ValueError(msg)
        return self

    @property
    def ticks(self) -> int:
        """Number of planning ticks in the mission."""
        return max(1, int(round(self.duration_s / self.planner.tick_s)))
