"""The MPC objective: decayed expected trace of the CRLB over the horizon, plus penalties.

For candidates ``u`` (P, M, H, 2) (see :mod:`gcs_loc.planning.constraints` for the
parametrisation) and emitter samples ``s`` (H, K, 2)::

    cost(u) = Σ_h decay^h · mean_k f(p_h(u), s_hk)  +  W · Σ_h viol_h(u)

with ``p_h`` the drone positions at the end of step h (rolled forward from the current state) and

- ``f = min(tr CRLB / n, CAP)`` where CRLB is the inverse of the one-epoch FIM of the RSS model
  (slant ranges at each drone's altitude; with unknown p0 the Schur complement eliminates p0) and
  ``n = tick_s · rss_rate_hz`` the RSS samples a drone takes per tick (a constant factor: it does
  not change the argmin, it makes the cost read as the CRLB after one tick's measurements);
- with a single live drone the FIM has rank one and the CRLB is infinite everywhere, so
  ``f = 1 / (n · tr J)`` (the inverse total information) is used instead — documented degenerate
  mode, it drives the drone towards the informative range;
- the **posterior** objective (``CostSpec.accumulate``) counts the information already
  gathered: step h's bound is the CRLB of ``J_prior + Σ_{h' ≤ h} J(p_h', s_h'k)`` (in ticks'
  worth: ``J_prior = Σ_g w_g J(u_g, s_0k)`` over the places u_g where samples were taken, each
  weighing w_g ticks of samples), so a step is worth what it adds to what is known — a drone
  goes where the geometry lacks, and one drone alone has a finite bound (no degenerate mode);
- the **new-places** objective (the posterior one with ``CostSpec.shadowing_sd_db`` > 0) adds
  spatially correlated shadowing: every place's information — a gathered place's and each
  horizon step's (one tick of samples at the step's end) — is scaled by the weight
  :func:`gcs_loc.rss.shadowing.group_weight` of its samples given the correlated samples taken
  before it (``N_prev = Σ_j n_j exp(−Δ_j/d_c)`` over the gathered places, in time order, then
  the plan's earlier steps, step-major, drones in order within a step; correlation counted out
  to ``CORRELATION_CUTOFF`` d_c; the gathered places' part read from a grid,
  :class:`gcs_loc.planning.shadowing.CountField`), with the noise variance at the range from
  the place to the step's mean sample (a gathered place: the first step's). A step that
  re-measures where the swarm has been, or where another drone of the plan measures, is worth
  ever less — the swarm goes to new places, as the particle filter (which weighs its samples
  the same way) can use.
  The objective is multiplied by the weight of a first visit from the swarm's centre
  (:meth:`_CostBase.objective_scale`, one constant per tick) so that it reads on the CRLB's
  scale and the penalties keep their weight against it;
- ``viol_h`` is the sum, in metres, of the separation and obstacle violations along the step
  from h−1 to h (continuous time: the drones' closest approach while they fly their straight
  segments in step, as the service's setpoint guard checks), and the communication, geofence
  and standoff violations at step h, weighted by ``W`` (m² per m).

Two implementations of the contract ``cost(candidates (P, M, H, 2), samples (H, K, 2)) -> (P,)``:
:class:`CrlbReferenceCost` (float64, loops, the RSS core's ``a_criterion``: obviously correct)
and :class:`CrlbNumbaCost` (one parallel numba kernel, float32 information sums with a float64
determinant, float64 rollout and penalties; the kernels and their contract are in
:mod:`gcs_loc.planning.kernels`); tests hold them to 1e-5 relative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.errors import PlanningError
from gcs_loc.planning.constraints import (
    ConstraintArrays,
    comm_violation,
    geofence_violation,
    obstacle_violation,
    path_separation_violation,
    rollout,
    standoff_violation,
)
from gcs_loc.planning.kernels import cost_kernel_parallel, cost_kernel_serial
from gcs_loc.planning.kernels import sincos as _sincos  # noqa: F401 - re-exported (tests)
from gcs_loc.planning.shadowing import CountField, place_weights, sample_var, step_weights
from gcs_loc.rss import LogDistanceRssModel
from gcs_loc.rss.model import SINGULAR_RTOL, inverse_trace_2x2
from gcs_loc.rss.shadowing import CORRELATION_CUTOFF, group_weight

__all__ = ["CostSpec", "CrlbReferenceCost", "CrlbNumbaCost", "CAP_M2", "check_samples",
           "gathered_information"]

# Per-sample cap of the objective (m²): keeps singular geometries finite and comparable.
CAP_M2 = 1.0e12
DEFAULT_PENALTY_WEIGHT = 1.0e8


@dataclass(frozen=True)
class CostSpec:
    """Everything the objective needs that does not change between ticks.

    Attributes
    ----------
    model : LogDistanceRssModel
    unknown_p0 : bool
    n_per_tick : float
        RSS samples per drone per tick (information scale).
    decay : float
        Weight ``decay^h`` of horizon step h.
    dt_s : float
        Tick length, seconds.
    constraints : ConstraintArrays
    penalty_weight : float
        W, m² of objective per metre of violation.
    accumulate : bool
        The posterior objective (module docstring): information adds up over the horizon, on
        top of the gathered information a cost is given (``prior_uav_m``); False: the paper's
        per-epoch A-criterion.
    prior_decay : float
        Posterior objective: a place's samples count ``prior_decay^age`` (age in ticks) of their
        information — in (0, 1]; below 1 for an emitter that moves (what was learnt of where it
        was says less of where it is).
    shadowing_sd_db : float
        Posterior objective: σ_sh of the correlated shadowing (dB); > 0 makes it the new-places
        objective (module docstring), 0 (default) counts every sample as independent.
    shadowing_decorrelation_m : float
        d_c, the distance over which the shadowing decorrelates, m.
    """

    model: LogDistanceRssModel
    unknown_p0: bool
    n_per_tick: float
    decay: float
    dt_s: float
    constraints: ConstraintArrays
    penalty_weight: float = DEFAULT_PENALTY_WEIGHT
    accumulate: bool = False
    prior_decay: float = 1.0
    shadowing_sd_db: float = 0.0
    shadowing_decorrelation_m: float = 100.0

    def __post_init__(self) -> None:
        if not (self.shadowing_sd_db >= 0.0 and math.isfinite(self.shadowing_sd_db)):
            raise PlanningError(f"shadowing_sd_db must be finite and >= 0, got "
                                f"{self.shadowing_sd_db}")
        if not (self.shadowing_decorrelation_m > 0.0
                and math.isfinite(self.shadowing_decorrelation_m)):
            raise PlanningError(f"shadowing_decorrelation_m must be finite and > 0, got "
                                f"{self.shadowing_decorrelation_m}")

    @property
    def new_places(self) -> bool:
        """The new-places objective: posterior and correlated shadowing."""
        return self.accumulate and self.shadowing_sd_db > 0.0


def check_samples(samples_m: ArrayLike) -> NDArray[np.float64]:
    """Validate target samples: shape (H, K, 2), H ≥ 1, K ≥ 1, all finite."""
    s = np.asarray(samples_m, dtype=np.float64)
    if s.ndim != 3 or s.shape[2] != 2:
        raise PlanningError(f"samples_m must have shape (H, K, 2), got {s.shape}")
    if s.shape[0] < 1 or s.shape[1] < 1:
        raise PlanningError(f"samples_m needs at least one horizon step and one sample, got {s.shape}")
    if not np.all(np.isfinite(s)):
        raise PlanningError("samples_m contains NaN or inf predicted emitter positions")
    return s


def gathered_information(spec: CostSpec, uav_m: ArrayLike, weight_ticks: ArrayLike,
                         target_m: ArrayLike) -> NDArray[np.float64]:
    """Information already gathered about emitter positions, in ticks' worth.

    Parameters
    ----------
    spec : CostSpec
    uav_m : array_like, shape (G, 3)
        Where samples were taken: east, north (m) and altitude above the emitter's ground (m).
    weight_ticks : array_like, shape (G,)
        The samples taken at each place, in ticks' worth (samples / ``n_per_tick``).
    target_m : array_like, shape (K, 2)
        Emitter positions, m.

    Returns
    -------
    ndarray, shape (K, 2, 2) or (K, 3, 3)
        ``Σ_g w_g J(u_g, t_k)`` (the one-sample FIM of the RSS model; (x, y, p0) with p0
        unknown), 1/m² in the position block.
    """
    u = np.asarray(uav_m, dtype=np.float64).reshape(-1, 3)
    w = np.asarray(weight_ticks, dtype=np.float64).reshape(-1)
    t = np.asarray(target_m, dtype=np.float64).reshape(-1, 2)
    size = 3 if spec.unknown_p0 else 2
    if u.shape[0] != w.shape[0]:
        raise PlanningError(f"gathered information needs one weight per place, got {u.shape[0]} "
                            f"places and {w.shape[0]} weights")
    if u.shape[0] == 0:
        return np.zeros((t.shape[0], size, size))
    j = spec.model.fim(u[:, None, None, :], t[None], unknown_p0=spec.unknown_p0)  # (G, K, s, s)
    return np.einsum("g,gkij->kij", w, j)


class _CostBase:
    """Shared state of a cost bound to one tick: the live drones' state, the lost ones, and
    (posterior objective) where samples were taken before."""

    def __init__(
        self,
        spec: CostSpec,
        pos0_m: ArrayLike,
        vel0_mps: ArrayLike,
        altitude_m: ArrayLike,
        fixed_m: ArrayLike | None = None,
        prior_uav_m: ArrayLike | None = None,
        prior_ticks: ArrayLike | None = None,
    ):
        self.spec = spec
        self.prior_uav_m = (np.zeros((0, 3)) if prior_uav_m is None
                            else np.asarray(prior_uav_m, dtype=np.float64).reshape(-1, 3))
        self.prior_ticks = (np.zeros(0) if prior_ticks is None
                            else np.asarray(prior_ticks, dtype=np.float64).reshape(-1))
        if self.prior_uav_m.shape[0] != self.prior_ticks.shape[0] or not (
                np.all(np.isfinite(self.prior_uav_m)) and np.all(self.prior_ticks >= 0)):
            raise PlanningError("prior_uav_m (G, 3) and prior_ticks (G,) must match, be finite "
                                "and the weights >= 0")
        self.pos0_m = np.asarray(pos0_m, dtype=np.float64).reshape(-1, 2)
        self.vel0_mps = np.asarray(vel0_mps, dtype=np.float64).reshape(-1, 2)
        self.altitude_m = np.asarray(altitude_m, dtype=np.float64).reshape(-1)
        self.fixed_m = (
            np.zeros((0, 2)) if fixed_m is None else np.asarray(fixed_m, dtype=np.float64).reshape(-1, 2)
        )
        m = self.pos0_m.shape[0]
        if m < 1 or self.vel0_mps.shape != (m, 2) or self.altitude_m.shape != (m,):
            raise PlanningError("cost needs pos0 (M, 2), vel0 (M, 2) and altitude (M,) with M >= 1")
        self.evaluations = 0
        self._fields: dict[int, CountField] = {}

    def count_field(self, horizon: int) -> CountField:
        """New-places objective: the gathered places' correlated samples
        (:class:`gcs_loc.planning.shadowing.CountField`, counts ``n_per_tick`` × their weights
        in ticks) over the box the live drones can reach in ``horizon`` steps."""
        if horizon not in self._fields:
            sp, c = self.spec, self.spec.constraints
            speed = max(float(c.vmax_mps), float(np.max(np.hypot(*self.vel0_mps.T))))
            reach = (speed + float(c.dvmax_mps)) * float(sp.dt_s) * horizon + 1.0
            self._fields[horizon] = CountField.build(
                self.prior_uav_m[:, :2], self.prior_ticks * sp.n_per_tick,
                self.pos0_m.min(axis=0) - reach, self.pos0_m.max(axis=0) + reach,
                sp.shadowing_decorrelation_m)
        return self._fields[horizon]

    def prior_weights(self, samples_m: NDArray) -> NDArray[np.float64]:
        """The gathered places' weights in ticks' worth (G,): ``prior_ticks``, and with the
        new-places objective each scaled by its shadowing weight (:func:`place_weights`, at the
        range to the first step's mean sample)."""
        if not self.spec.new_places:
            return self.prior_ticks
        return self.prior_ticks * place_weights(self.spec, self.prior_uav_m, self.prior_ticks,
                                                samples_m[0].mean(axis=0))

    def objective_scale(self, samples_m: NDArray) -> float:
        """The factor of the objective: 1, and with the new-places objective the weight of a
        first visit (``group_weight(0, n_per_tick, σ²)``) at the slant range from the live
        drones' centre to the first step's mean sample — the CRLB's scale for the objective,
        so that the penalties weigh what they weigh with the other objectives."""
        sp = self.spec
        if not sp.new_places:
            return 1.0
        var = sample_var(sp, self.pos0_m.mean(axis=0) - samples_m[0].mean(axis=0),
                          float(self.altitude_m.mean()))
        return float(group_weight(0.0, sp.n_per_tick, var, float(sp.shadowing_sd_db) ** 2))

    def _check(self, candidates: ArrayLike, samples_m: ArrayLike) -> tuple[NDArray, NDArray]:
        u = np.asarray(candidates, dtype=np.float64)
        m = self.pos0_m.shape[0]
        s = check_samples(samples_m)
        if u.ndim != 4 or u.shape[1] != m or u.shape[3] != 2 or u.shape[2] != s.shape[0]:
            raise PlanningError(
                f"candidates must have shape (P, {m}, {s.shape[0]}, 2), got {u.shape}"
            )
        self.evaluations += u.shape[0]
        return u, s

    def bind(self, samples_m: ArrayLike):
        """``cost(u (P, M, H, 2)) -> (P,)`` for these samples, validated (and copied) once."""
        s = check_samples(samples_m).copy()
        return lambda candidates: self(candidates, s)


class CrlbReferenceCost(_CostBase):
    """Slow, obviously correct float64 objective (loops over particles and steps)."""

    def __call__(self, candidates: ArrayLike, samples_m: ArrayLike) -> NDArray[np.float64]:
        """cost(candidates (P, M, H, 2), samples (H, K, 2)) -> (P,)."""
        u, s = self._check(candidates, samples_m)
        sp, c = self.spec, self.spec.constraints
        model = sp.model
        pos, _ = rollout(u, self.pos0_m, self.vel0_mps, sp.dt_s, c)
        p_count, m, h_count, _ = u.shape
        out = np.zeros(p_count)
        scale = self.objective_scale(s)
        if sp.accumulate:
            prior = gathered_information(sp, self.prior_uav_m, self.prior_weights(s), s[0])
            field = self.count_field(h_count) if sp.new_places else None
            tmean = s.mean(axis=1)
        for p in range(p_count):
            total = 0.0
            prev = self.pos0_m
            if sp.accumulate:
                j_acc = prior.copy()
                tau = step_weights(sp, pos[p], self.altitude_m, tmean, field)
            for h in range(h_count):
                uav = np.column_stack([pos[p, :, h], self.altitude_m])  # (M, 3)
                if sp.accumulate:
                    # trajectory k's information adds up along the horizon, at its own samples,
                    # each drone's step weighted by what the shadowing leaves of it
                    for i in range(m):
                        j_acc = j_acc + tau[i, h] * model.fim(uav[i:i + 1][None], s[h],
                                                              unknown_p0=sp.unknown_p0)
                    jp = j_acc[:, :2, :2]
                    if sp.unknown_p0:
                        cross = j_acc[:, :2, 2]
                        jp = jp - cross[:, :, None] * cross[:, None, :] / j_acc[:, 2, 2][:, None, None]
                    f = inverse_trace_2x2(jp[:, 0, 0], jp[:, 0, 1], jp[:, 1, 1]) / sp.n_per_tick
                elif m >= 2:
                    f = model.a_criterion(uav[None], s[h], unknown_p0=sp.unknown_p0) / sp.n_per_tick
                else:
                    j = model.fim(uav[None], s[h], unknown_p0=False)
                    f = 1.0 / (sp.n_per_tick * np.trace(j, axis1=-2, axis2=-1))
                f = np.minimum(np.nan_to_num(f * scale, nan=CAP_M2, posinf=CAP_M2), CAP_M2)
                viol = (
                    path_separation_violation(prev, pos[p, :, h], c.min_separation_m,
                                              self.fixed_m, allow_opening=False)
                    + comm_violation(pos[p, :, h], c.comm_range_m, c.comm_connected)
                    + np.sum(geofence_violation(pos[p, :, h], c.fence_m))
                    + standoff_violation(pos[p, :, h], s[h].mean(axis=0), c.standoff_m)
                    + np.sum(obstacle_violation(prev, pos[p, :, h], c.obstacles_m))
                )
                total += sp.decay**h * float(np.mean(f)) + sp.penalty_weight * float(viol)
                prev = pos[p, :, h]
            out[p] = total
        return out


def _inner_box(fence: NDArray) -> tuple[float, float, float, float]:
    """An axis-aligned box inside the geofence polygon (x0, y0, x1, y1), or an empty one.

    Points in it are inside the fence without the polygon test. Only an axis-aligned rectangle
    fence (the common case) gets its own box; any other fence gets an empty box (x0 > x1).
    """
    if len(fence) == 4:
        xs, ys = np.unique(fence[:, 0]), np.unique(fence[:, 1])
        edges_axis = all(
            fence[i, 0] == fence[(i + 1) % 4, 0] or fence[i, 1] == fence[(i + 1) % 4, 1]
            for i in range(4)
        )
        if len(xs) == 2 and len(ys) == 2 and edges_axis:
            return float(xs[0]), float(ys[0]), float(xs[1]), float(ys[1])
    return 1.0, 1.0, 0.0, 0.0


class CrlbNumbaCost(_CostBase):
    """The fast objective: one parallel numba kernel over particles (see module docstring).

    Parameters
    ----------
    dtype : {numpy.float64, numpy.float32}
        Precision of the information sums (the rollout, penalties and determinants are always
        float64). float64 matches the reference to ~1e-12. float32 (the planner's default) works
        in a frame rotated onto each sample's bearing, so ``ac − b²`` does not cancel, and
        matches to ~1e-7; it calls a geometry singular (cost ``CAP_M2``) when
        ``det < 1e-5 · tr²/4`` instead of the core's 1e-12 (a swarm subtending < ~0.2° or an
        unidentifiable unknown p0).
    parallel : bool
        Spread the particles over numba's threads (``NUMBA_NUM_THREADS``) or run on the calling
        thread (better when the cores are busy with other work).
    """

    def __init__(
        self, spec: CostSpec, pos0_m, vel0_mps, altitude_m, fixed_m=None, dtype=np.float64,
        parallel: bool = True, prior_uav_m=None, prior_ticks=None,
    ):
        super().__init__(spec, pos0_m, vel0_mps, altitude_m, fixed_m, prior_uav_m, prior_ticks)
        self.parallel = bool(parallel)
        self._dtype = np.dtype(dtype)
        if self._dtype not in (np.float32, np.float64):
            raise PlanningError(f"dtype must be float32 or float64, got {self._dtype}")
        model = spec.model
        c = spec.constraints
        # Work relative to the swarm's centre so that float32 differences keep their precision.
        self._origin = self.pos0_m.mean(axis=0)
        self._pos0 = np.ascontiguousarray(self.pos0_m - self._origin)
        self._vel0 = np.ascontiguousarray(self.vel0_mps)
        self._fixed = np.ascontiguousarray(self.fixed_m - self._origin)
        obs = c.obstacles_m.copy()
        obs[:, :2] -= self._origin
        self._obstacles = np.ascontiguousarray(obs)
        self._fence = np.ascontiguousarray(c.fence_m - self._origin) if len(c.fence_m) else np.zeros((0, 2))
        self._alt2 = (self.altitude_m**2).astype(self._dtype)
        self._cpar = np.array(
            [c.vmax_mps, c.vmin_mps, c.dvmax_mps, c.dheading_max_rad, c.min_separation_m,
             c.comm_range_m, c.standoff_m, *_inner_box(self._fence)]
        )  # fmt: skip
        alpha = float(model.alpha)
        self._alpha_mode = int(alpha) if alpha in (0.0, 1.0, 2.0, 3.0, 4.0) else -1
        self._info = np.array(
            [model.kappa**2 / model.sigma0_db**2, 0.5 * alpha**2, model.kappa,
             1.0 / model.sigma0_db**2, 0.5 * alpha, 1.0 / spec.n_per_tick]
        )  # fmt: skip
        self._consts = self._info[[0, 1, 2, 3, 4]].tolist() + [1.0, 0.0]
        self._consts = np.array(self._consts, dtype=self._dtype)
        self._single = self.pos0_m.shape[0] == 1
        # singularity threshold on det / (tr²/4): the RSS core's in float64; in float32 the sums
        # carry ~1e-7 relative rounding, so a matrix is called singular below 1e-5
        self._sing_rtol = SINGULAR_RTOL if self._dtype == np.float64 else 1e-5
        self._prepared: tuple | None = None
        self._work: tuple | None = None
        self._k = 0

    def _workspace(self, shape: tuple[int, ...]) -> tuple:
        """Scratch arrays of the kernel for candidates of ``shape``, reused between calls."""
        if self._work is None or self._work[0] != shape or self._work[1] != self._k:
            p, m, h, _ = shape
            self._work = (shape, self._k, (
                np.empty((p, m, h, 2)), np.empty((p, m, h, 2), dtype=self._dtype),
                np.empty((p, 7, m)), np.empty((p, 11, self._k), dtype=self._dtype),
                np.empty((p, m, h), dtype=self._dtype), np.empty((p, 2, m * h)),
            ))  # fmt: skip
        return self._work[2]

    def _prepare(self, s: NDArray) -> tuple:
        """Per-sample arrays of the kernel (bearing frames; with the posterior objective the
        gathered information in them), cached for repeated calls."""
        if self._prepared is not None and np.array_equal(self._prepared[0], s):
            return self._prepared[1]
        rel = s - self._origin
        acc = self.spec.accumulate
        # the frame: each sample's own bearing, or (posterior objective: one frame per
        # trajectory, its sums add up over the steps) its trajectory's first-step bearing
        ref = np.broadcast_to(rel[:1], rel.shape) if acc else rel
        r0 = np.hypot(ref[..., 0], ref[..., 1])
        safe = np.where(r0 > 0, r0, 1.0)
        ex64 = np.where(r0 > 0, ref[..., 0] / safe, 1.0)
        ey64 = np.where(r0 > 0, ref[..., 1] / safe, 0.0)
        rr64 = rel[..., 0] * ex64 + rel[..., 1] * ey64 if acc else r0
        cr64 = rel[..., 0] * ey64 - rel[..., 1] * ex64 if acc else np.zeros_like(rr64)
        ex, ey, rr, cr = (np.ascontiguousarray(a, dtype=self._dtype)
                          for a in (ex64, ey64, rr64, cr64))
        tmean = np.ascontiguousarray(rel.mean(axis=1))
        decay_w = self.spec.decay ** np.arange(s.shape[0], dtype=np.float64)
        prior = np.zeros((6, s.shape[1]), dtype=self._dtype)
        if acc:
            j = gathered_information(self.spec, self.prior_uav_m, self.prior_weights(s), s[0])
            e0, e1 = ex64[0], ey64[0]
            rot = np.stack([np.stack([e0, e1], -1), np.stack([-e1, e0], -1)], -2)  # (K, 2, 2)
            jr = rot @ j[:, :2, :2] @ np.swapaxes(rot, -1, -2)
            prior[0], prior[1], prior[2] = jr[:, 0, 0], jr[:, 0, 1], jr[:, 1, 1]
            if self.spec.unknown_p0:
                cross = np.einsum("kij,kj->ki", rot, j[:, :2, 2])
                prior[3], prior[4], prior[5] = j[:, 2, 2], cross[:, 0], cross[:, 1]
        shadow = np.zeros(9)
        grid = np.zeros((2, 2))
        if self.spec.new_places:
            field = self.count_field(s.shape[0])
            dc = float(self.spec.shadowing_decorrelation_m)
            shadow = np.array([float(self.spec.shadowing_sd_db) ** 2, 1.0 / dc,
                               float(self.spec.n_per_tick), float(self.spec.model.sigma0_db) ** 2,
                               float(self.spec.model.alpha), CORRELATION_CUTOFF,
                               field.x0_m - self._origin[0], field.y0_m - self._origin[1],
                               field.cell_m])
            grid = field.grid
        info = self._info.copy()
        info[5] *= self.objective_scale(s)
        arrays = (rr, cr, ex, ey, tmean, decay_w, prior, shadow, grid, info)
        self._prepared = (s.copy(), arrays)
        return arrays

    def bind(self, samples_m: ArrayLike):
        """``cost(u (P, M, H, 2)) -> (P,)`` for these samples: validated and prepared once.

        The optimiser's inner loop calls this ~100 times a tick; checking and preparing the
        samples once saves their per-call cost (the samples are copied, so later changes to
        ``samples_m`` do not leak in).
        """
        s = check_samples(samples_m).copy()
        arrays = self._prepare(s)
        k = s.shape[1]
        h = s.shape[0]
        m = self.pos0_m.shape[0]

        def cost(candidates: ArrayLike) -> NDArray[np.float64]:
            u = np.ascontiguousarray(candidates, dtype=np.float64)
            if u.ndim != 4 or u.shape[1] != m or u.shape[2] != h or u.shape[3] != 2:
                raise PlanningError(f"candidates must have shape (P, {m}, {h}, 2), got {u.shape}")
            self.evaluations += u.shape[0]
            return self._run(u, arrays, k)

        return cost

    def __call__(self, candidates: ArrayLike, samples_m: ArrayLike) -> NDArray[np.float64]:
        """cost(candidates (P, M, H, 2), samples (H, K, 2)) -> (P,)."""
        u, s = self._check(candidates, samples_m)
        return self._run(np.ascontiguousarray(u), self._prepare(s), s.shape[1])

    def _run(self, u: NDArray, arrays: tuple, k: int) -> NDArray[np.float64]:
        """The kernel on validated, contiguous candidates and prepared sample arrays."""
        rr, cr, ex, ey, tmean, decay_w, prior, shadow, grid, info = arrays
        self._k = k
        out = np.empty(u.shape[0])
        kernel = cost_kernel_parallel if self.parallel else cost_kernel_serial
        kernel(
            u, self._pos0, self._vel0, self._alt2, rr, cr, ex, ey, tmean,
            self._fixed, self._obstacles, self._fence, self._cpar,
            bool(self.spec.constraints.comm_connected), info, self._consts, self._alpha_mode,
            bool(self.spec.unknown_p0), self._single, bool(self.spec.accumulate), prior, decay_w,
            bool(self.spec.new_places), shadow, grid, float(self.spec.dt_s),
            float(self.spec.penalty_weight), CAP_M2, self._sing_rtol, out, *self._workspace(u.shape),
        )  # fmt: skip
        return out
