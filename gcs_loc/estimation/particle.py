"""A recursive Bayesian estimator of the emitter: a Rao-Blackwellised particle filter that
learns the channel.

Model (``docs/estimation.md`` derives it)::

    state     s = (x, y, vx, vy)            constant velocity + white acceleration (σ_a)
    channel   γ                             a particle coordinate (when unknown)
              p0, b_j (per drone j)         linear: integrated out analytically per particle
              σ² scale s²                   inverse-gamma (when the noise scale is unknown)
    sample    r = p0 + b_j − 10 γ log10 d + e,   e ~ N(0, s² σ0² d^α)

p0 ~ N(μ0, s0²) (s0 = 0: known), b_j ~ N(0, sb²) (sb = 0: no offsets) and s² ~ IG(a0, b0) enter
linearly (or as a scale), so each particle carries the sufficient statistics ``S, T, Q`` (per
drone) of its own history and its weight is the ratio of the marginal likelihood (evidence)
after and before the tick: a Rao-Blackwellised filter (Doucet et al. 2000), exact in the channel
given the particle's trajectory and γ.

A tick's samples are grouped (consecutive samples of one drone over a stretch of its path short
against its range to the emitter; the group's mean drone position and time stand for its
samples, see :func:`group_batch`); a group's outliers (further than ``outlier_mad`` robust sds from its
median) are dropped before they reach the likelihood, and with ``n_eff_max`` a group counts as at
most that many independent samples (tempering: correlated shadowing makes 60 samples of one place
worth far fewer). The update is annealed (adaptive tempering from 0 to 1 keeping ESS ≥
``ess_fraction`` N, resample + regularise between stages), so a sharp first likelihood does not
collapse the cloud onto one particle. When even the best particle explains the tick's samples
badly (mean standardised squared residual above ``lost_chi2``) the filter says it has lost the
emitter and re-seeds part of the cloud over the region.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.estimation.base import TickBatch, TrackEstimate
from gcs_loc.estimation.particle_kernels import (
    accumulate_groups,
    log_evidence,
    normalise_weights,
    propagate_cv,
    shrink_resample,
    sq_dist_rows,
    take_columns,
    tempered_ess,
)
from gcs_loc.estimation.pipeline import TickEstimate
from gcs_loc.estimation.posterior import (
    ChannelEstimate,
    PosteriorSummary,
    cep50_m,
    ellipse_of,
    find_modes,
    mode_labels,
    weighted_moments,
)
from gcs_loc.rss import LogDistanceRssModel
from gcs_loc.rss.shadowing import group_weight

# Outlier yardstick widening for n pooled samples: × (1 + 20/n) (see group_batch).
SMALL_SAMPLE_WIDENING = 20.0

__all__ = ["ChannelPrior", "ParticleSettings", "Region", "TickGroups", "group_batch",
           "RaoBlackwellParticleEstimator"]


@dataclass(frozen=True)
class ChannelPrior:
    """What the filter knows of the channel before it hears anything.

    Attributes
    ----------
    p0_dbm, p0_sd_db : float
        Prior mean and sd of p0 (dBm at 1 m); ``p0_sd_db = 0``: p0 is known.
    gamma, gamma_sd : float
        Prior mean and sd of the path-loss exponent; ``gamma_sd = 0``: γ is known.
    gamma_min, gamma_max : float
        Range the particles' γ is kept in.
    alpha, sigma0_db : float
        The noise model σ² = σ0² d^α (σ0 is the prior guess when ``sigma_unknown``).
    sigma_unknown : bool
        Estimate a scale s² of the noise variance (inverse-gamma prior with ``sigma_prior_dof``
        degrees of freedom and mean 1): the marginal likelihood is then a Student-t.
    sigma_prior_dof : float
    offset_sd_db : float
        Prior sd of each drone's receiver offset (dB); 0: receivers are calibrated.
    shadowing_sd_db, shadowing_decorrelation_m : float
        Log-normal shadowing the samples share where they were taken close together: sd σ_sh
        (dB; 0: every sample's noise is independent) and decorrelation distance d_c (m) of an
        exponential correlation ``exp(−Δ/d_c)`` over the drones' positions. With σ_sh > 0 the
        samples of one place count only as much as their mean tells (see
        :meth:`RaoBlackwellParticleEstimator.shadowing_tau`).
    """

    p0_dbm: float = 30.0
    p0_sd_db: float = 0.0
    gamma: float = 2.5
    gamma_sd: float = 0.0
    gamma_min: float = 1.5
    gamma_max: float = 6.0
    alpha: float = 1.0
    sigma0_db: float = 0.13
    sigma_unknown: bool = False
    sigma_prior_dof: float = 4.0
    offset_sd_db: float = 0.0
    shadowing_sd_db: float = 0.0
    shadowing_decorrelation_m: float = 100.0


@dataclass(frozen=True)
class ParticleSettings:
    """Tuning of :class:`RaoBlackwellParticleEstimator`.

    Attributes
    ----------
    n_particles : int
        N.
    chunk_samples : int
        At most this many consecutive samples of one drone are evaluated at their mean position
        (a group).
    span_fraction, span_min_m : float
        A group spans at most ``max(span_min_m, span_fraction · d_near)`` of the drone's path,
        with ``d_near`` the slant range to the nearest 0.5 % of the particles.
    accel_sd_mps2 : float
        σ_a of the white-acceleration motion model, m/s².
    speed_prior_sd_mps : float
        Prior sd of each velocity component, m/s.
    static_fraction : float
        Prior probability that the emitter does not move: that fraction of the particles has
        zero velocity for good (a static/moving model mixture; resampling shifts the weight to
        the model the samples favour).
    vmax_mps : float
        Speed cap of the emitter, m/s.
    ess_fraction : float
        Resample after a tick's update when the effective sample size is below this fraction of N.
    anneal_ess_fraction : float
        Each annealing stage takes as much of the tick's likelihood as keeps the effective sample
        size at least this fraction of N.
    outlier_mad : float
        A sample further than this many robust sds (1.4826·MAD, at least 1 dB) from its group's
        median is dropped; 0 keeps every sample.
    n_eff_max : float or None
        A group counts as at most this many independent samples (None: as many as it has).
    inject_fraction : float
        Fraction of particles re-drawn over the region before each update (keeps the filter able
        to find an emitter its cloud has left).
    lost_chi2 : float
        The emitter is lost when the best particle's mean standardised squared residual of a
        tick exceeds this.
    lost_reseed_fraction : float
        Fraction of the cloud re-drawn over the region when lost.
    jitter_max_m : float
        Cap of the regularisation kernel's position sd, m.
    mode_cell_m : float
        Histogram cell of :func:`gcs_loc.estimation.posterior.find_modes`, m.
    max_stages : int
        Annealing stages per tick at most.
    mcmc_steps : int
        Metropolis–Hastings moves of the static particles after each tick (resample-move,
        Gilks & Berzuini 2001), each judged by the particle's whole history; 0: none. Undoes
        the depletion of a long static recording and lets the cloud leave a wrong mode
        (:meth:`RaoBlackwellParticleEstimator.rejuvenate`).
    mcmc_global_fraction : float
        Share of those moves proposed from the prior (uniform over the region, γ from its
        prior) instead of a local random walk: how a cloud stuck in a wrong mode finds the
        right one.
    mcmc_max_particles : int
        Each tick at most this many static particles, drawn at random, are moved (a move's
        cost is the whole history's length; moving any subset keeps the posterior).
    """

    n_particles: int = 20000
    chunk_samples: int = 60
    span_fraction: float = 0.2
    span_min_m: float = 1.0
    accel_sd_mps2: float = 0.003
    speed_prior_sd_mps: float = 2.0
    static_fraction: float = 0.0
    vmax_mps: float = 15.0
    ess_fraction: float = 0.5
    anneal_ess_fraction: float = 0.25
    outlier_mad: float = 5.0
    n_eff_max: float | None = None
    inject_fraction: float = 0.0
    lost_chi2: float = 9.0
    lost_reseed_fraction: float = 0.5
    jitter_max_m: float = 25.0
    mode_cell_m: float = 50.0
    max_stages: int = 12
    mcmc_steps: int = 0
    mcmc_global_fraction: float = 0.1
    mcmc_max_particles: int = 4000


class Region:
    """Where the emitter may be: a polygon in the local frame (m), sampled uniformly.

    Parameters
    ----------
    polygon_m : array_like, shape (V, 2)
        Vertices (not repeated at the end), m.
    """

    def __init__(self, polygon_m: ArrayLike) -> None:
        poly = np.asarray(polygon_m, dtype=np.float64)
        if poly.ndim != 2 or poly.shape[0] < 3 or poly.shape[1] != 2:
            raise ValueError(f"a region needs at least 3 vertices (V, 2), got shape {poly.shape}")
        self.polygon_m = poly
        self.lo_m = poly.min(axis=0)
        self.hi_m = poly.max(axis=0)

    @classmethod
    def box(cls, lo_m: ArrayLike, hi_m: ArrayLike) -> Region:
        (x0, y0), (x1, y1) = np.asarray(lo_m, float), np.asarray(hi_m, float)
        return cls([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])

    def contains(self, xy_m: ArrayLike) -> NDArray[np.bool_]:
        """Even-odd test of points (..., 2)."""
        p = np.asarray(xy_m, dtype=np.float64)
        x, y = p[..., 0], p[..., 1]
        inside = np.zeros(x.shape, dtype=bool)
        poly = self.polygon_m
        xj, yj = poly[-1]
        for xi, yi in poly:
            crosses = (yi > y) != (yj > y)
            with np.errstate(divide="ignore", invalid="ignore"):
                xc = (xj - xi) * (y - yi) / (yj - yi) + xi
            inside ^= crosses & (x < xc)
            xj, yj = xi, yi
        return inside

    def sample(self, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
        """``n`` points (n, 2) uniform over the polygon (rejection from its bounding box)."""
        out = np.empty((0, 2))
        while out.shape[0] < n:
            cand = rng.uniform(self.lo_m, self.hi_m, size=(max(2 * (n - out.shape[0]), 64), 2))
            out = np.concatenate([out, cand[self.contains(cand)]])
        return out[:n]


@dataclass(frozen=True)
class TickGroups:
    """A tick's samples grouped for the likelihood (G groups; see :func:`group_batch`).

    Attributes
    ----------
    sysid : ndarray of int, shape (G,)
    ux_m, uy_m, h2_m2, t_s : ndarray, shape (G,)
        Mean drone east/north (m), mean squared altitude (m²), mean time (s) of each group.
    n, s1_dbm, s2_dbm2 : ndarray, shape (G,)
        Samples kept, their sum and sum of squares.
    dropped : int
        Samples dropped as outliers.
    """

    sysid: NDArray[np.int64]
    ux_m: NDArray[np.float64]
    uy_m: NDArray[np.float64]
    h2_m2: NDArray[np.float64]
    t_s: NDArray[np.float64]
    n: NDArray[np.float64]
    s1_dbm: NDArray[np.float64]
    s2_dbm2: NDArray[np.float64]
    dropped: int

    @property
    def size(self) -> int:
        return int(self.n.shape[0])


def _median(x: NDArray[np.float64]) -> float:
    """``np.median`` of a non-empty finite 1-D array (the same value: the middle of the sorted
    array, or the mean of the two middles), without its overhead on the few samples of a
    group."""
    s = np.sort(x)
    k = s.shape[0] // 2
    return float(s[k]) if s.shape[0] % 2 else float((s[k - 1] + s[k]) / 2.0)


def group_batch(batch: TickBatch, chunk_samples: int, outlier_mad: float,
                span_m: Mapping[int, float] | float = math.inf) -> TickGroups:
    """Group a tick's samples: each drone's samples in time order, at most ``chunk_samples`` per
    group and within ``span_m`` (that drone's limit, m) of the group's first sample.

    Within a group the drone hardly moves compared with its range, so the samples share one
    mean (evaluating it at the group's mean position errs by about κ·s²/(24 d²) dB for a span s
    at range d: 0.02 dB at s = d/5). A sample further than ``outlier_mad`` robust sds
    (1.4826·MAD, floored at 1 dB) from its group's median is an outlier whatever the emitter's
    position, and is dropped (``outlier_mad = 0``: none); the robust sd is pooled over all of
    the drone's groups of the tick (1.4826 × the median absolute deviation of every sample from
    its own group's median, widened by ``1 + 20/n`` for n samples; no rejection with fewer than
    5 samples). Non-finite samples are dropped too.
    """
    k = max(1, int(chunk_samples))
    rows: list[tuple[float, ...]] = []
    sysids: list[int] = []
    dropped = 0
    for sid in np.unique(batch.sysid):
        sel = np.flatnonzero(batch.sysid == sid)
        sel = sel[np.argsort(batch.t_s[sel], kind="stable")]
        span = float(span_m if not isinstance(span_m, Mapping) else span_m.get(int(sid), 0.0))
        xs, ys = batch.uav_m[sel, 0].tolist(), batch.uav_m[sel, 1].tolist()
        starts = [0]
        for j in range(1, sel.size):
            a0 = starts[-1]
            if j - a0 >= k or not (math.hypot(xs[j] - xs[a0], ys[j] - ys[a0]) <= span):
                starts.append(j)
        starts.append(sel.size)
        spans = list(zip(starts[:-1], starts[1:], strict=False))
        r_all = batch.rss_dbm[sel]
        ok_all = np.isfinite(r_all) & np.all(np.isfinite(batch.uav_m[sel]), axis=1)
        dev = np.full(sel.size, np.nan)  # each sample's deviation from its group's median
        for a, b in spans:
            ok = ok_all[a:b]
            if ok.any():
                dev[a:b] = r_all[a:b] - _median(r_all[a:b][ok])
        # one robust scale per drone and tick (pooled over its groups: a MAD of a few samples
        # is too noisy a yardstick, and drops clean samples)
        finite = np.isfinite(dev) & ok_all
        n_fin = int(finite.sum())
        scale = 1.4826 * _median(np.abs(dev[finite])) if n_fin >= 5 else np.inf
        # a few samples' median and MAD are themselves noisy: widen the yardstick for them
        # (clean Gaussian samples dropped: 3e-5 at 10, 2e-6 at 20 samples at outlier_mad = 5)
        scale *= 1.0 + SMALL_SAMPLE_WIDENING / max(n_fin, 1)
        for a, b in spans:
            idx = sel[a:b]
            r = batch.rss_dbm[idx]
            u = batch.uav_m[idx]
            keep = ok_all[a:b].copy()
            if outlier_mad > 0 and np.isfinite(scale):
                keep &= np.abs(dev[a:b]) <= outlier_mad * max(scale, 1.0)
            dropped += int(idx.size - keep.sum())
            if not keep.any():
                continue
            r, u, t = r[keep], u[keep], batch.t_s[idx][keep]
            k_r = r.size  # x.sum() / k is np.mean's own arithmetic, without its overhead
            h2 = float((u[:, 2] ** 2).sum()) / k_r if u.shape[1] > 2 else 0.0
            rows.append((float(u[:, 0].sum()) / k_r, float(u[:, 1].sum()) / k_r, h2,
                         float(t.sum()) / k_r,
                         float(r.size), float(r.sum()), float(np.sum(r * r))))
            sysids.append(int(sid))
    arr = np.array(rows, dtype=np.float64).reshape(-1, 7)
    return TickGroups(np.array(sysids, dtype=np.int64), *(np.ascontiguousarray(arr[:, c])
                                                          for c in range(7)), dropped)


class RaoBlackwellParticleEstimator:
    """The emitter's posterior as weighted particles, updated by every RSS sample.

    Implements the estimator seam (``estimate(batch) -> TickEstimate``, ``crlb_rmse_m``) of
    :class:`gcs_loc.estimation.EstimationPipeline`, so the tick core runs either.

    Parameters
    ----------
    region : Region
        Where the emitter may be (the prior of its position is uniform over it).
    channel : ChannelPrior
    settings : ParticleSettings
    rng : numpy.random.Generator
        The filter's own stream (initial cloud, motion noise, resampling).
    model : LogDistanceRssModel, optional
        For the CRLB of the flown geometry (default: the prior's means).
    """

    def __init__(self, region: Region, channel: ChannelPrior, settings: ParticleSettings,
                 rng: np.random.Generator, model: LogDistanceRssModel | None = None) -> None:
        self.region = region
        self.channel = channel
        self.settings = settings
        self.rng = rng
        self.model = model if model is not None else LogDistanceRssModel(
            channel.p0_dbm, channel.gamma, channel.alpha, channel.sigma0_db)
        self.unknown_p0 = channel.p0_sd_db > 0
        self.t_s: float | None = None
        self.state = np.zeros((0, 4))
        self.static = np.zeros(0, dtype=bool)
        self.gamma = np.zeros(0)
        self.logw = np.zeros(0)
        self._cols: dict[int, int] = {}
        self.S = self.T = self.Q = np.zeros((0, 0))
        self.L = np.zeros(0)
        self.n_eff_total = 0.0
        self.steps = 0
        self.recoveries = 0
        self.resamples = 0
        self.stages = 0
        self.dropped = 0
        self.last: PosteriorSummary | None = None
        # where samples were taken (shadowing memory): group positions (K, 2), sample counts
        self._hist_xy = np.zeros((0, 2))
        self._hist_n = np.zeros(0)
        self._range_m: dict[int, float] = {}  # each drone's slant range to the cloud, m
        self._tau_shadow = np.ones(0)
        # every group the likelihood took (rejuvenation re-reads the whole history):
        # ux, uy, h2, t, n, s1, s2, tau, col per group
        self._hist_groups: list[NDArray[np.float64]] = []
        self.mcmc_accepted = 0
        self.mcmc_proposed = 0

    # ------------------------------------------------------------------ seam
    @property
    def initialised(self) -> bool:
        return self.t_s is not None

    def estimate(self, batch: TickBatch) -> TickEstimate:
        """Propagate to the batch's mean epoch, update with its samples, report at its end."""
        self.steps += 1
        why = None
        if batch.n == 0 and not self.initialised:
            return TickEstimate(batch, None, False, None, "no RSS samples yet")
        t_ref = batch.t_mean_s if batch.n else batch.t_end_s
        if not self.initialised:
            self._init_cloud(t_ref)
        else:
            self._propagate(t_ref)
        groups = group_batch(batch, self.settings.chunk_samples, self.settings.outlier_mad,
                             self._spans(batch))
        self.dropped += groups.dropped
        used = False
        if groups.size:
            self._ensure_columns(groups.sysid)
            self._inject(self.settings.inject_fraction)
            self._tau_shadow = self.shadowing_tau(groups)
            before = self._snapshot()
            if self._update(groups):
                # the tick is taken once: back to the cloud before it, re-seed, update again
                self._restore(before)
                self.recoveries += 1
                why = "the samples contradict the whole cloud: part of it was re-seeded"
                self._inject(self.settings.lost_reseed_fraction)
                self.logw[:] = 0.0
                self._update(groups)
            self._remember_groups(groups)
            if self.settings.mcmc_steps > 0:
                self.rejuvenate(int(self.settings.mcmc_steps))
            used = True
        else:
            why = "no RSS samples in this tick"
        summary, track = self._report(batch.t_end_s)
        self.last = summary
        return TickEstimate(batch, None, used, track, why, posterior=summary)

    def crlb_rmse_m(self, batch: TickBatch, target_m: ArrayLike) -> float:
        """sqrt(trace CRLB) of the batch's flown geometry at ``target_m`` (m; inf if degenerate,
        NaN for an empty batch), with the prior's channel."""
        if batch.n == 0:
            return float("nan")
        tr = float(self.model.a_criterion(batch.uav_m, np.asarray(target_m, float),
                                          unknown_p0=self.unknown_p0))
        return float(np.sqrt(tr)) if np.isfinite(tr) else float("inf")

    _CLOUD = ("state", "static", "gamma", "logw", "S", "T", "Q", "L")

    def _snapshot(self) -> dict[str, object]:
        """The cloud before :meth:`_update`, for :meth:`_restore`: references, not copies
        (saves copying ~3 MB a tick), which holds because ``_update`` and what it calls
        replace these arrays and never write into them (keep it so)."""
        snap: dict[str, object] = {k: getattr(self, k) for k in self._CLOUD}
        snap["n_eff_total"] = self.n_eff_total
        return snap

    def _restore(self, snap: dict[str, object]) -> None:
        for k, v in snap.items():
            setattr(self, k, v)

    def _spans(self, batch: TickBatch) -> dict[int, float]:
        """Each drone's group span limit (m): ``span_fraction`` of the slant range from its mean
        position this tick to the nearest 0.5 % of the particles (unweighted: particles of
        small weight only make the limit smaller), at least ``span_min_m``."""
        s = self.settings
        out: dict[int, float] = {}
        n = self.state.shape[0]
        k = max(0, int(0.005 * n) - 1)
        sids, centres, h2 = [], [], []
        for sid in np.unique(batch.sysid):
            u = batch.uav_m[batch.sysid == sid]
            u = u[np.all(np.isfinite(u), axis=1)]
            if u.size == 0:
                out[int(sid)] = s.span_min_m
                continue
            sids.append(int(sid))
            centres.append(u[:, :2].mean(axis=0))
            h2.append(float(np.mean(u[:, 2] ** 2)) if u.shape[1] > 2 else 0.0)
        if sids:
            c = np.array(centres)  # (D, 2): every drone against every particle at once
            d2 = np.empty((c.shape[0], n))
            sq_dist_rows(np.ascontiguousarray(self.state), c, d2)
            near = np.partition(d2, k, axis=1)[:, k]
            typical = d2 @ self.weights() if self.channel.shadowing_sd_db > 0 else near
            for sid, nr, hh, ty in zip(sids, near, h2, typical, strict=True):
                out[sid] = max(s.span_min_m, s.span_fraction * math.sqrt(float(nr) + hh))
                self._range_m[sid] = math.sqrt(float(ty) + hh)
        return out

    def shadowing_tau(self, groups: TickGroups) -> NDArray[np.float64]:
        """Each group's weight under spatially correlated shadowing (G,), in (0, 1]; the
        groups join the filter's memory of where samples were taken.

        A place's samples share one shadowing value s ~ N(0, σ_sh²): N of them, each with
        measurement noise σ² (σ0² d^α at the cloud's weighted mean slant range d from the
        drone), tell about the mean as much as ``I(N) = N / (σ² + N σ_sh²)`` — at most
        1/σ_sh², however many. A group of n samples where ``N_prev = Σ_j n_j exp(−Δ_j/d_c)``
        samples were taken before (every earlier group j at distance Δ_j, earlier groups of
        this tick and of other drones included) adds ``I(N_prev + n) − I(N_prev)``; its
        weight is that over the ``n/σ²`` its samples would add if independent. A first visit
        gives ``1 / (1 + n σ_sh²/σ²)``; a place hovered over for long gives ever less. At one
        place the sum is exactly the information of all the samples; between places it is
        conservative (0.69–1 of the exact ``1ᵀ Σ⁻¹ 1`` for two groups, worst near 2 d_c;
        ``tests/estimation/test_shadowing_tau.py``). The weight is
        :func:`gcs_loc.rss.shadowing.group_weight`, which the planner's ``new-places``
        objective shares.
        """
        c = self.channel
        g = groups.size
        if c.shadowing_sd_db <= 0 or g == 0:
            return np.ones(g)
        var_sh = float(c.shadowing_sd_db) ** 2
        xy = np.stack([groups.ux_m, groups.uy_m], axis=1)
        hist_xy = np.concatenate([self._hist_xy, xy])
        hist_n = np.concatenate([self._hist_n, groups.n])
        k0 = self._hist_xy.shape[0]
        n_prev, var = np.empty(g), np.empty(g)
        for j in range(g):
            dist = np.hypot(*(hist_xy[:k0 + j] - xy[j]).T)
            n_prev[j] = float(hist_n[:k0 + j] @ np.exp(-dist / c.shadowing_decorrelation_m))
            d_m = max(1.0, self._range_m.get(int(groups.sysid[j]), 1.0))
            var[j] = float(c.sigma0_db) ** 2 * d_m ** float(c.alpha)
        self._hist_xy, self._hist_n = hist_xy, hist_n
        return group_weight(n_prev, groups.n, var, var_sh)

    # ------------------------------------------------------------------ cloud
    def _init_cloud(self, t_s: float) -> None:
        s = self.settings
        n = int(s.n_particles)
        self.state = np.empty((n, 4))
        self.state[:, :2] = self.region.sample(n, self.rng)
        self.static = self.rng.random(n) < s.static_fraction
        self.state[:, 2:] = self._cap(self.rng.normal(0.0, s.speed_prior_sd_mps, (n, 2)))
        self.state[self.static, 2:] = 0.0
        self.gamma = self._draw_gamma(n)
        self.logw = np.zeros(n)
        self.S = np.zeros((0, n))  # (C, N): drone column-major, particles contiguous
        self.T = np.zeros((0, n))
        self.Q = np.zeros((0, n))
        self.L = np.zeros(n)
        self.t_s = float(t_s)

    def _draw_gamma(self, n: int) -> NDArray[np.float64]:
        c = self.channel
        if c.gamma_sd <= 0:
            return np.full(n, float(c.gamma))
        return np.clip(self.rng.normal(c.gamma, c.gamma_sd, n), c.gamma_min, c.gamma_max)

    def _cap(self, vel: NDArray) -> NDArray:
        speed = np.hypot(vel[:, 0], vel[:, 1])
        f = np.minimum(1.0, self.settings.vmax_mps / np.maximum(speed, 1e-12))
        return vel * f[:, None]

    def _propagate(self, t_s: float) -> None:
        dt = float(t_s) - float(self.t_s)  # type: ignore[arg-type]
        if dt > 0:
            n = self.state.shape[0]
            eps = self.rng.standard_normal((n, 2))
            state = np.ascontiguousarray(self.state)
            out = np.empty(n, dtype=bool)
            # motion (white acceleration, none for static particles), speed cap and the
            # region's test in one pass (:func:`propagate_cv`)
            k = propagate_cv(state, np.ascontiguousarray(self.static), eps, dt,
                             float(self.settings.accel_sd_mps2), float(self.settings.vmax_mps),
                             np.ascontiguousarray(self.region.polygon_m), out)
            self.state = state
            # the region is where the emitter may be: a particle that moved out of it has no
            # prior mass left (unless the whole cloud did: then the samples must decide)
            if 0 < k < n:
                self.logw[out] = -np.inf
        self.t_s = float(t_s)

    def _ensure_columns(self, sysids: NDArray[np.int64]) -> None:
        for sid in np.unique(sysids):
            if int(sid) not in self._cols:
                self._cols[int(sid)] = len(self._cols)
                z = np.zeros((1, self.S.shape[1]))
                self.S, self.T, self.Q = (np.vstack([a, z]) for a in (self.S, self.T, self.Q))

    def _inject(self, fraction: float) -> None:
        """Re-draw ``fraction`` of the particles over the region (their channel statistics are
        those of the particle they replace; their weight the cloud's mean weight)."""
        n = self.state.shape[0]
        k = int(round(fraction * n))
        if k <= 0:
            return
        idx = self.rng.choice(n, size=k, replace=False)
        self.state[idx, :2] = self.region.sample(k, self.rng)
        self.static[idx] = self.rng.random(k) < self.settings.static_fraction
        self.state[idx, 2:] = self._cap(self.rng.normal(0.0, self.settings.speed_prior_sd_mps,
                                                        (k, 2)))
        self.state[idx[self.static[idx]], 2:] = 0.0
        self.gamma[idx] = self._draw_gamma(k)
        lw = self.logw - self.logw.max()
        self.logw[idx] = self.logw.max() + np.log(np.mean(np.exp(lw)))

    # ------------------------------------------------------------------ likelihood
    def _stats_after(self, groups: TickGroups, tau: NDArray) -> tuple[NDArray, ...]:
        before = [np.ascontiguousarray(a, dtype=np.float64)
                  for a in (self.S, self.T, self.Q, self.L)]
        S, T, Q, L = (np.empty(a.shape) for a in before)  # the kernel copies `before` in
        col = np.array([self._cols[int(s)] for s in groups.sysid], dtype=np.int64)
        accumulate_groups(np.ascontiguousarray(self.state.T), np.ascontiguousarray(self.gamma),
                          float(self.t_s), groups.ux_m, groups.uy_m, groups.h2_m2, groups.t_s,
                          groups.n, groups.s1_dbm, groups.s2_dbm2, tau, col,
                          float(self.channel.sigma0_db) ** 2, float(self.channel.alpha),
                          *before, S, T, Q, L)
        return S, T, Q, L

    def _log_evidence(self, S: NDArray, T: NDArray, Q: NDArray, L: NDArray,
                      n_eff: float) -> tuple[NDArray, NDArray]:
        """Log marginal likelihood of each particle's history (up to a constant shared by all
        particles) and the residual quadratic form R (N,)."""
        c = self.channel
        lam = 1.0 / c.offset_sd_db ** 2 if c.offset_sd_db > 0 else math.inf
        lam0 = 1.0 / c.p0_sd_db ** 2 if c.p0_sd_db > 0 else 0.0
        shape, b0 = 0.0, 0.0
        if c.sigma_unknown:
            b0 = 0.5 * c.sigma_prior_dof  # a0 = b0: E[1/s²] = 1, the guess σ0 is the scale
            shape = b0 + 0.5 * n_eff
        n = S.shape[1]
        ev, R = np.empty(n), np.empty(n)
        log_evidence(*(np.ascontiguousarray(a, dtype=np.float64) for a in (S, T, Q, L)),
                     float(lam), float(c.p0_dbm), float(lam0), float(shape), float(b0), ev, R)
        return ev, R

    def _tau(self, groups: TickGroups) -> NDArray:
        m = self.settings.n_eff_max
        tau = self._tau_shadow if self._tau_shadow.shape == groups.n.shape else 1.0
        if m is None:
            return np.ones(groups.size) * tau
        return np.minimum(1.0, float(m) / groups.n) * tau

    def _increment(self, groups: TickGroups, tau: NDArray, n_batch: float,
                   before: tuple[NDArray, NDArray]
                   ) -> tuple[NDArray, NDArray, NDArray, tuple[NDArray, ...]]:
        """The tick's log-likelihood increment (N,), its residual increment (N,), the residual
        after it (N,) and the statistics after it; ``before`` is the log evidence and residual
        of the current statistics (``_log_evidence`` of them: a per-particle function, so
        after a resampling it is the parent's, indexed)."""
        after_stats = self._stats_after(groups, tau)
        after, r1 = self._log_evidence(*after_stats, self.n_eff_total + n_batch)
        return after - before[0], r1 - before[1], r1, after_stats

    def _update(self, groups: TickGroups) -> bool:
        """Annealed update with the tick's groups; True when the tick says the cloud is lost.

        The likelihood increment is taken in tempered steps β₁ < β₂ < … = 1, each as large as
        keeps ESS ≥ ``anneal_ess_fraction`` N; between steps the cloud is resampled and
        regularised and the increment is re-evaluated at the moved particles; after the last,
        the cloud is resampled when ESS < ``ess_fraction`` N.
        """
        s = self.settings
        tau = self._tau(groups)
        n_batch = float(np.sum(tau * groups.n))
        n = self.state.shape[0]
        before = self._log_evidence(self.S, self.T, self.Q, self.L, self.n_eff_total)
        inc, dR, r1, stats = self._increment(groups, tau, n_batch, before)
        beta = 0.0
        for stage in range(int(s.max_stages)):
            self.stages += 1
            left = 1.0 - beta
            step = left if stage == int(s.max_stages) - 1 else self._next_step(inc, left)
            self.logw = self.logw + step * inc  # a new array: see _snapshot
            beta += step
            if beta >= 1.0 - 1e-12:
                break
            idx = self._resample_move()
            before = (before[0][idx], before[1][idx])
            inc, dR, r1, stats = self._increment(groups, tau, n_batch, before)
        self.S, self.T, self.Q, self.L = stats
        self.n_eff_total += n_batch
        scale = self._noise_scale(r1)
        best = float(np.min(dR / max(n_batch, 1.0) / scale))
        if self.ess() < s.ess_fraction * n:
            self._resample_move()
        return bool(np.isfinite(best) and best > s.lost_chi2)

    def _noise_scale(self, R: NDArray) -> NDArray | float:
        """Each particle's posterior mean of the noise-variance scale s² (1 when known), from
        its residual quadratic form ``R`` (N,) of the current statistics."""
        if not self.channel.sigma_unknown:
            return 1.0
        a0 = 0.5 * self.channel.sigma_prior_dof
        return (a0 + 0.5 * R) / (a0 + 0.5 * self.n_eff_total - 1.0 + 1e-9)

    def _next_step(self, inc: NDArray, left: float) -> float:
        """The largest tempering step ≤ ``left`` keeping ESS ≥ anneal_ess_fraction N
        (bisection to 2⁻⁸ of ``left``: a slightly smaller step only adds a stage)."""
        target = self.settings.anneal_ess_fraction * inc.shape[0]
        logw = np.ascontiguousarray(self.logw)
        inc = np.ascontiguousarray(inc)
        if tempered_ess(logw, inc, left) >= target:
            return left
        lo, hi = 0.0, left
        for _ in range(8):
            mid = 0.5 * (lo + hi)
            if tempered_ess(logw, inc, mid) >= target:
                lo = mid
            else:
                hi = mid
        return max(lo, 1e-6 * left)

    def _weights_ess(self) -> tuple[NDArray[np.float64], float]:
        """Normalised weights (N,) and their effective sample size, in one kernel call."""
        w = np.empty(self.logw.shape[0])
        ess = normalise_weights(np.ascontiguousarray(self.logw, dtype=np.float64), w)
        return w, float(ess)

    def ess(self) -> float:
        """Effective sample size of the current weights."""
        return self._weights_ess()[1]

    def weights(self) -> NDArray[np.float64]:
        """Normalised weights (N,)."""
        return self._weights_ess()[0]

    def _resample_move(self) -> NDArray[np.int64]:
        """Systematic resampling, then a shrinkage (Liu–West) regularisation kernel per mode.

        Each particle's mode is a connected region of the weight histogram
        (:func:`gcs_loc.estimation.posterior.mode_labels`); with that mode's weighted mean μ and
        sd σ (per coordinate) a copy moves to ``a·x + (1 − a)·μ + h·σ·ε``, ``a = √(1 − h²)`` and
        h Silverman's factor, which keeps every mode's mean and variance (a plain jitter would
        add h²σ² at each resampling) and does not smear one mode towards another. Static
        particles keep zero velocity; γ gets the same kernel over the whole cloud. Returns the
        resampled indices (N,): particle i is now a moved copy of the former ``idx[i]``.
        """
        s = self.settings
        n = self.state.shape[0]
        w = self.weights()
        labels, _ = mode_labels(self.state[:, :2], w, s.mode_cell_m)
        self.resamples += 1
        h = (4.0 / (n * 6.0)) ** (1.0 / 8.0)
        a = math.sqrt(1.0 - h * h)
        u0 = float(self.rng.random())
        eps = self.rng.standard_normal((n, 4))
        out = np.empty((n, 4))
        idx = np.empty(n, dtype=np.int64)
        shrink_resample(np.ascontiguousarray(self.state), self.static, w, labels,
                        int(labels.max()) + 1, u0, eps, h, s.jitter_max_m / max(h, 1e-12),
                        float(s.vmax_mps), out, idx)
        self.state = out
        self.static = self.static[idx]
        self.gamma = self.gamma[idx]
        if self.channel.gamma_sd > 0:
            wg = np.full(n, 1.0 / n)
            g_mean = float(wg @ self.gamma)
            g_sd = float(np.sqrt(max(wg @ self.gamma ** 2 - g_mean ** 2, 0.0)))
            self.gamma = np.clip(a * self.gamma + (1.0 - a) * g_mean
                                 + h * g_sd * self.rng.normal(0.0, 1.0, n),
                                 self.channel.gamma_min, self.channel.gamma_max)
        self.S, self.T, self.Q = (self._take(a_, idx) for a_ in (self.S, self.T, self.Q))
        self.L = self.L[idx]
        self.logw = np.zeros(n)
        return idx

    @staticmethod
    def _take(a: NDArray, idx: NDArray[np.int64]) -> NDArray[np.float64]:
        """``a[:, idx]`` of a (C, N) array (:func:`take_columns`: a third of ``np.take``'s)."""
        a = np.ascontiguousarray(a, dtype=np.float64)
        out = np.empty((a.shape[0], idx.shape[0]))
        take_columns(a, np.ascontiguousarray(idx, dtype=np.int64), out)
        return out

    # ------------------------------------------------------------------ rejuvenation
    def _remember_groups(self, groups: TickGroups) -> None:
        col = np.array([self._cols[int(sid)] for sid in groups.sysid], dtype=np.float64)
        self._hist_groups.append(np.stack([groups.ux_m, groups.uy_m, groups.h2_m2, groups.t_s,
                                           groups.n, groups.s1_dbm, groups.s2_dbm2,
                                           self._tau(groups), col]))

    def _history_stats(self, h: NDArray, xy: NDArray, gamma: NDArray) -> tuple[NDArray, ...]:
        """S, T, Q (C, n) and L (n,) of static emitters at ``xy`` (n, 2) with path-loss
        exponents ``gamma`` (n,) over the groups ``h`` (9, G): every group taken so far."""
        n = xy.shape[0]
        c = self.S.shape[0]
        S, T, Q = (np.zeros((c, n)) for _ in range(3))
        L = np.zeros(n)
        st = np.zeros((4, n))
        st[:2] = xy.T
        accumulate_groups(st, np.ascontiguousarray(gamma), 0.0, *(np.ascontiguousarray(r)
                                                                  for r in h[:8]),
                          np.ascontiguousarray(h[8].astype(np.int64)),
                          float(self.channel.sigma0_db) ** 2, float(self.channel.alpha),
                          S, T, Q, L, S, T, Q, L)
        return S, T, Q, L

    def _log_target(self, stats: tuple[NDArray, ...], gamma: NDArray) -> NDArray:
        """Log posterior (up to a constant) of static particles: their whole history's
        evidence and γ's prior."""
        ev, _ = self._log_evidence(*stats, self.n_eff_total)
        c = self.channel
        if c.gamma_sd > 0:
            ev = ev - 0.5 * ((gamma - c.gamma) / c.gamma_sd) ** 2
        return ev

    def rejuvenate(self, steps: int) -> int:
        """Move the static particles (at most ``mcmc_max_particles`` of them, drawn at random)
        by ``steps`` Metropolis–Hastings steps whose target is the posterior given every sample
        so far; returns the moves accepted.

        Each static particle (position and γ) is first re-scored on the whole history (which
        also repairs the statistics of particles re-seeded by injection or recovery, whose
        statistics were another particle's). A step proposes, for a fraction
        ``mcmc_global_fraction`` of the particles, an independent draw from the prior (uniform
        over the region, γ from its prior: acceptance ``min(1, e^{ℓ' − ℓ})`` with ℓ the log
        evidence), and for the others a Gaussian random walk (sd: 0.5 × the particle's mode's
        sd per coordinate, at least 1 m; γ: 0.5 × the cloud's sd) accepted with
        ``min(1, π'/π)``, π the evidence times γ's prior. A proposal outside the region is
        rejected. Both kernels leave the posterior invariant, so the weights are kept.
        """
        idx = np.flatnonzero(self.static)
        if idx.size == 0 or not self._hist_groups or steps <= 0:
            return 0
        cap = int(self.settings.mcmc_max_particles)
        if idx.size > cap:
            idx = np.sort(self.rng.choice(idx, size=cap, replace=False))
        c, s = self.channel, self.settings
        xy = self.state[idx, :2].copy()
        gam = self.gamma[idx].copy()
        hist = np.concatenate(self._hist_groups, axis=1)
        stats = self._history_stats(hist, xy, gam)
        cur = self._log_target(stats, gam)
        w = self.weights()[idx]
        labels, _ = mode_labels(xy, w / max(w.sum(), 1e-300), s.mode_cell_m)
        n_lab = int(labels.max()) + 1
        wl = np.bincount(labels, weights=w, minlength=n_lab) + 1e-300
        mx = np.bincount(labels, weights=w * xy[:, 0], minlength=n_lab) / wl
        my = np.bincount(labels, weights=w * xy[:, 1], minlength=n_lab) / wl
        vx = np.bincount(labels, weights=w * (xy[:, 0] - mx[labels]) ** 2, minlength=n_lab) / wl
        vy = np.bincount(labels, weights=w * (xy[:, 1] - my[labels]) ** 2, minlength=n_lab) / wl
        sd_xy = 0.5 * np.maximum(np.sqrt(np.stack([vx, vy], axis=1))[labels], 1.0)
        g_sd = 0.5 * float(np.sqrt(np.cov(gam, aweights=w + 1e-300))) if (
            c.gamma_sd > 0 and gam.size > 1) else 0.0
        accepted = 0
        n = idx.size
        for _ in range(int(steps)):
            glob = self.rng.random(n) < s.mcmc_global_fraction
            prop_xy = xy + sd_xy * self.rng.standard_normal((n, 2))
            prop_g = gam + g_sd * self.rng.standard_normal(n)
            k = int(glob.sum())
            if k:
                prop_xy[glob] = self.region.sample(k, self.rng)
                prop_g[glob] = self._draw_gamma(k)
            prop_g = np.clip(prop_g, c.gamma_min, c.gamma_max)
            inside = self.region.contains(prop_xy)
            p_stats = self._history_stats(hist, prop_xy, prop_g)
            new = self._log_target(p_stats, prop_g)
            ratio = new - cur
            if c.gamma_sd > 0:  # a prior draw's acceptance is the evidence ratio alone
                prior_cur = -0.5 * ((gam - c.gamma) / c.gamma_sd) ** 2
                prior_new = -0.5 * ((prop_g - c.gamma) / c.gamma_sd) ** 2
                ratio = np.where(glob, ratio - prior_new + prior_cur, ratio)
            ok = inside & (np.log(self.rng.random(n)) < ratio)
            xy[ok], gam[ok], cur[ok] = prop_xy[ok], prop_g[ok], new[ok]
            stats = tuple(np.where(ok, b, a) for a, b in zip(stats, p_stats, strict=True))
            accepted += int(ok.sum())
        self.mcmc_proposed += n * int(steps)
        self.mcmc_accepted += accepted
        self.state[idx, :2] = xy
        self.gamma[idx] = gam
        self.S[:, idx], self.T[:, idx], self.Q[:, idx] = stats[0], stats[1], stats[2]
        self.L[idx] = stats[3]
        return accepted

    # ------------------------------------------------------------------ reports
    def particles_at(self, t_s: float) -> NDArray[np.float64]:
        """Particle positions (N, 2) moved by their velocities to ``t_s``."""
        dt = float(t_s) - float(self.t_s)  # type: ignore[arg-type]
        return self.state[:, :2] + self.state[:, 2:] * dt

    def _track_at(self, t_s: float) -> TrackEstimate:
        return self._report(t_s)[1]

    def sample_positions(self, t_s: float, k: int, rng: np.random.Generator) -> NDArray:
        """``k`` positions (k, 2) drawn from the posterior at ``t_s``."""
        idx = rng.choice(self.state.shape[0], size=int(k), p=self.weights())
        return self.particles_at(t_s)[idx]

    def channel_estimate(self, w: NDArray | None = None) -> ChannelEstimate:
        """The channel's posterior; ``w``: the normalised weights when the caller has them."""
        c = self.channel
        w = self.weights() if w is None else w
        S, T = self.S, self.T
        lam = 1.0 / c.offset_sd_db ** 2 if c.offset_sd_db > 0 else np.inf
        if c.sigma_unknown:
            a0 = 0.5 * c.sigma_prior_dof
            _, R = self._log_evidence(self.S, self.T, self.Q, self.L, self.n_eff_total)
            s2 = (a0 + 0.5 * R) / (a0 + 0.5 * self.n_eff_total - 1.0 + 1e-9)
        else:
            s2 = np.ones(S.shape[1])
        if c.p0_sd_db > 0:
            if np.isfinite(lam):
                f = lam / (S + lam)
                A, B = np.sum(S * f, axis=0), np.sum(T * f, axis=0)
            else:
                A, B = np.sum(S, axis=0), np.sum(T, axis=0)
            lam0 = 1.0 / c.p0_sd_db ** 2
            p0_i = (B + lam0 * c.p0_dbm) / (A + lam0)
            p0_var_i = s2 / (A + lam0)
        else:
            p0_i = np.full(S.shape[1], float(c.p0_dbm))
            p0_var_i = np.zeros(S.shape[1])
        p0 = float(w @ p0_i)
        p0_sd = float(np.sqrt(max(w @ (p0_var_i + p0_i ** 2) - p0 ** 2, 0.0)))
        g = float(w @ self.gamma)
        g_sd = float(np.sqrt(max(w @ self.gamma ** 2 - g * g, 0.0)))
        offs: dict[int, float] = {}
        offs_sd: dict[int, float] = {}
        if c.offset_sd_db > 0:
            for sid, j in self._cols.items():
                b_i = (T[j] - p0_i * S[j]) / (S[j] + lam)
                var_i = s2 / (S[j] + lam) + (S[j] / (S[j] + lam)) ** 2 * p0_var_i
                b = float(w @ b_i)
                offs[sid] = b
                offs_sd[sid] = float(np.sqrt(max(w @ (var_i + b_i ** 2) - b * b, 0.0)))
        sigma0 = float(c.sigma0_db * np.sqrt(w @ s2))
        return ChannelEstimate(p0, p0_sd, g, g_sd, sigma0, offs, offs_sd)

    def summary(self, t_s: float) -> PosteriorSummary:
        """The posterior at ``t_s``: mean, covariance, 95 % ellipse, CEP50, modes, channel."""
        return self._report(t_s)[0]

    def _report(self, t_s: float) -> tuple[PosteriorSummary, TrackEstimate]:
        """The posterior summary and the track at ``t_s``, from one normalisation of the
        weights and one weighted mean and covariance of the state (its position block is the
        summary's)."""
        w, ess = self._weights_ess()
        dt = float(t_s) - float(self.t_s)  # type: ignore[arg-type]
        st = self.state.copy()  # moved to t_s (particles_at), velocities kept
        st[:, 0] += st[:, 2] * dt
        st[:, 1] += st[:, 3] * dt
        xy = st[:, :2]
        mean4, cov4 = weighted_moments(st, w)
        mean, cov = mean4[:2].copy(), cov4[:2, :2].copy()
        summary = PosteriorSummary(float(t_s), mean, cov, ellipse_of(cov), cep50_m(xy, w, mean),
                                   find_modes(xy, w, self.settings.mode_cell_m),
                                   self.channel_estimate(w), ess)
        return summary, TrackEstimate(float(t_s), mean4[:2].copy(), mean4[2:].copy(), cov4)
