"""Maximum-likelihood emitter fix from RSS samples.

The negative log-likelihood of the model in :mod:`gcs_loc.rss.model` is, up to a constant,

    2·NLL(θ) = Σ_i e_i² + α ln d_i,   e_i = (r_i − p0 + κ ln d_i) / (σ0 d_i^(α/2))

and since ``d_i ≥ 1`` every term of ``α ln d_i`` is ≥ 0, so the exact NLL is a sum of squares of
the residuals ``[e_i, sqrt(α ln d_i)]``. It is minimised as a least-squares problem
— a Levenberg–Marquardt iteration with the analytic Jacobian, batched over starts
(:func:`refine`, which also trims outliers) — from given starts (:func:`locate_near`, e.g. a
track's prediction) or from the best few local minima of a coarse grid (:func:`locate`), so a
single bad initial guess cannot trap it. With unknown p0 the grid profiles p0 out in closed form
(it enters the mean linearly) and the refinement estimates (x, y, p0) jointly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.errors import EstimationError
from gcs_loc.rss.model import D_MIN_M, LogDistanceRssModel, slant_geometry

__all__ = ["Fix", "Refits", "locate", "locate_near", "refine", "capped_nll"]

GRID_N = 61
N_STARTS = 6
#: samples are grouped for the start grid in cells of this fraction of its spacing
GROUP_CELL_OF_GRID = 0.25
#: robust fits (``outlier_sigma``, :func:`refine`): refits after setting outliers aside, at most
MAX_TRIM_ROUNDS = 3
#: ... and never more than this share of the samples set aside
MAX_REJECT_FRACTION = 0.25


@dataclass(frozen=True)
class Fix:
    """One emitter fix.

    Attributes
    ----------
    pos_m : ndarray, shape (2,)
        East/north position, metres.
    cov_m2 : ndarray, shape (2, 2)
        Covariance: the CRLB (inverse FIM, position block) at the fix; ``inf`` if singular.
    p0_dbm : float
        p0 used (the model's) or estimated (unknown-p0 variant).
    nll : float
        Negative log-likelihood at the fix (without the constant term).
    n_samples : int
        Number of finite samples used.
    p0_estimated : bool
        Whether p0 was estimated.
    """

    pos_m: NDArray[np.float64]
    cov_m2: NDArray[np.float64]
    p0_dbm: float
    nll: float
    n_samples: int
    p0_estimated: bool = False
    extra: dict = field(default_factory=dict, compare=False)

    @property
    def crlb_rmse_m(self) -> float:
        """sqrt(trace cov): the bound on the RMS position error at this geometry (m)."""
        tr = float(np.trace(self.cov_m2))
        return float(np.sqrt(tr)) if np.isfinite(tr) else float("inf")


def _nll(model: LogDistanceRssModel, rss: NDArray, d: NDArray, p0: NDArray | float) -> NDArray:
    mu = np.asarray(p0)[..., None] - 10.0 * model.gamma * np.log10(d)
    var = model.var_db2(d)
    return 0.5 * np.sum((rss - mu) ** 2 / var + np.log(var), axis=-1)


def _grid_nll(
    model: LogDistanceRssModel, rss: NDArray, uav: NDArray, grid: NDArray, unknown_p0: bool,
    cell_m: float,
) -> tuple[NDArray, NDArray]:
    """NLL (G,) and (profiled) p0 (G,) on the start grid, from samples grouped by position.

    Samples whose drone positions fall in one cell of ``cell_m`` (a fraction of the grid
    spacing) share the distance of the group's mean position, and the sums over a group reduce
    exactly to its count ``n``, mean ``r̄`` and scatter ``S = Σ (r − r̄)²``:

        Σ_group (r − μ)² / v + ln v  =  (S + n (r̄ − μ)²) / v + n ln v,
        p0_profile = Σ_g n_g w_g (r̄_g + κ' log10 d_g) / Σ_g n_g w_g,   w = 1 / v(d).

    So the grid costs O(G × groups) instead of O(G × N): a drone hovering for a 120 s tick at
    1 Hz is one group, not 120 (10 drones: 1,200 samples → ~10–100 groups). Only the grid uses
    the grouping; the refinement runs on every sample.
    """
    q = np.floor(uav / max(cell_m, 1e-6)).astype(np.int64)
    _, inv, n = np.unique(q, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    g = n.size
    nf = n.astype(np.float64)
    pos = np.zeros((g, uav.shape[1]))
    np.add.at(pos, inv, uav)
    pos /= nf[:, None]
    rbar = np.bincount(inv, weights=rss, minlength=g) / nf
    scatter = np.bincount(inv, weights=(rss - rbar[inv]) ** 2, minlength=g)
    d, _ = slant_geometry(pos[None], grid)  # (G, groups)
    var = model.var_db2(d)
    loss = 10.0 * model.gamma * np.log10(d)
    if unknown_p0:
        w = nf / var
        p0 = np.sum(w * (rbar + loss), axis=-1) / np.sum(w, axis=-1)
    else:
        p0 = np.full(len(grid), model.p0_dbm)
    mu = p0[:, None] - loss
    nll = 0.5 * np.sum((scatter + nf * (rbar - mu) ** 2) / var + nf * np.log(var), axis=-1)
    return nll, p0


def _finite_samples(
    rss_dbm: ArrayLike, uav_m: ArrayLike, unknown_p0: bool, who: str
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The finite samples of ``rss_dbm`` (N,) dBm and ``uav_m`` (N, 2|3) m, checked for shape
    and number (≥ 4 with unknown p0, else ≥ 3); raises :class:`EstimationError` otherwise."""
    rss = np.asarray(rss_dbm, dtype=np.float64).reshape(-1)
    uav = np.asarray(uav_m, dtype=np.float64)
    if uav.ndim != 2 or uav.shape[0] != rss.shape[0] or uav.shape[1] not in (2, 3):
        raise EstimationError(
            f"{who} needs rss (N,) and uav positions (N, 2|3); got {rss.shape} and {uav.shape}"
        )
    ok = np.isfinite(rss) & np.all(np.isfinite(uav), axis=1)
    rss, uav = rss[ok], uav[ok]
    need = _min_samples(unknown_p0)
    if rss.size < need:
        raise EstimationError(
            f"a fix needs at least {need} finite RSS samples, got {rss.size}"
        )
    return rss, uav


def _min_samples(unknown_p0: bool) -> int:
    """Samples a fix needs: one more than the unknowns (x, y[, p0])."""
    return 4 if unknown_p0 else 3


def locate(
    rss_dbm: ArrayLike,
    uav_m: ArrayLike,
    model: LogDistanceRssModel,
    unknown_p0: bool = False,
    rng: np.random.Generator | None = None,
    search_radius_m: float | None = None,
    outlier_sigma: float | None = None,
) -> Fix:
    """Maximum-likelihood emitter position from RSS samples, optionally robust to outliers.

    A coarse grid search for starts, then :func:`locate_near` from the best few of them.

    Parameters
    ----------
    rss_dbm : array_like, shape (N,)
        RSS samples, dBm. Non-finite samples are dropped.
    uav_m : array_like, shape (N, 2|3)
        The receiving drone's position at each sample (east, north[, altitude]) in metres: one
        epoch of M drones, or a window of a moving drone set — it is the same problem.
    model : LogDistanceRssModel
    unknown_p0 : bool
        Estimate p0 jointly (needs ≥ 4 samples) instead of using ``model.p0_dbm`` (needs ≥ 3).
    rng : numpy.random.Generator, optional
        If given, the grid is jittered by it (a randomised multi-start); otherwise deterministic.
    search_radius_m : float, optional
        Half-width of the start grid around the drones' centroid. Default: from the ranges the
        RSS implies (known p0) or 5× the drones' spread, at least 3 km (unknown p0).
    outlier_sigma : float, optional
        Robust fit (:func:`refine`): samples whose standardised residual exceeds this are set
        aside and each start refitted; the fix minimises the capped objective
        (:func:`capped_nll`), which is then ``Fix.nll``, and ``Fix.extra["rejected"]`` counts
        the samples set aside. None: the plain Gaussian ML fit.

    Returns
    -------
    Fix

    Raises
    ------
    EstimationError
        Too few finite samples, or inconsistent shapes.
    """
    rss, uav = _finite_samples(rss_dbm, uav_m, unknown_p0, "locate")

    centre = uav[:, :2].mean(axis=0)
    spread = float(np.max(np.linalg.norm(uav[:, :2] - centre, axis=1)))
    if search_radius_m is None:
        if unknown_p0:
            radius = max(5.0 * spread, 3000.0)
        else:
            d_hat = np.clip(model.range_from_rss_m(rss), D_MIN_M, 1e6)
            h = uav[:, 2] if uav.shape[1] == 3 else 0.0
            horiz = np.sqrt(np.maximum(d_hat**2 - h**2, 0.0))
            radius = float(np.max(horiz)) * 1.5 + spread + 10.0
    else:
        radius = float(search_radius_m)

    # --- coarse grid, vectorised over grid points x samples -----------------------------------
    axis = np.linspace(-radius, radius, GRID_N)
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    grid = centre + np.stack([gx.ravel(), gy.ravel()], axis=-1)  # (G, 2)
    if rng is not None:
        grid = grid + rng.uniform(-0.5, 0.5, grid.shape) * (axis[1] - axis[0])
    nll_grid, p0_grid = _grid_nll(model, rss, uav, grid, unknown_p0,
                                  cell_m=(axis[1] - axis[0]) * GROUP_CELL_OF_GRID)
    # starts: the best grid-local minima (each no worse than its 8 neighbours), so that a narrow
    # valley next to a broad one still gets its own start
    field_ = nll_grid.reshape(GRID_N, GRID_N)
    padded = np.pad(field_, 1, constant_values=np.inf)
    neigh = np.stack(
        [padded[1 + i : GRID_N + 1 + i, 1 + j : GRID_N + 1 + j]
         for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0)]
    )
    is_min = np.all(field_ <= neigh, axis=0).ravel() & np.isfinite(nll_grid)
    cand = np.flatnonzero(is_min)
    if cand.size == 0:
        cand = np.argsort(nll_grid)[:1]
    starts = cand[np.argsort(nll_grid[cand])][:N_STARTS]
    thetas = grid[starts]
    if unknown_p0:
        thetas = np.column_stack([thetas, p0_grid[starts]])
    return locate_near(rss, uav, model, thetas, unknown_p0=unknown_p0,
                       outlier_sigma=outlier_sigma)


def locate_near(
    rss_dbm: ArrayLike,
    uav_m: ArrayLike,
    model: LogDistanceRssModel,
    start_theta: ArrayLike,
    unknown_p0: bool = False,
    outlier_sigma: float | None = None,
    method: str = "lm",
) -> Fix:
    """The fix of :func:`refine` from given starts: the best of the local optima reached.

    :func:`locate` calls this from the starts of its grid search; a tracker's caller from the
    track's prediction (the likelihood's mode next to it, when the likelihood has several).

    Parameters
    ----------
    rss_dbm : array_like, shape (N,)
        RSS samples, dBm. Non-finite samples are dropped.
    uav_m : array_like, shape (N, 2|3)
        The receiving drone's position at each sample (east, north[, altitude]), metres.
    model : LogDistanceRssModel
    start_theta : array_like, shape (S, 2|3) or (2|3,)
        Starts: east, north (m)[, p0 (dBm)]. With ``unknown_p0`` and two columns p0 starts at
        ``model.p0_dbm``; with a known p0 a third column is ignored.
    unknown_p0 : bool
        Estimate p0 jointly (needs ≥ 4 samples) instead of using ``model.p0_dbm`` (needs ≥ 3).
    outlier_sigma : float, optional
        The robust fit of :func:`refine`; None: the plain Gaussian ML fit.
    method : {"lm", "trf"}
        The refiner (:func:`refine`).

    Returns
    -------
    Fix
        ``cov_m2`` is the CRLB at the fix of the samples it used (all of them without
        ``outlier_sigma``); ``nll`` the objective :func:`refine` minimised (Gaussian NLL, or
        the capped one); ``n_samples`` counts every finite sample, and with ``outlier_sigma``
        ``extra["rejected"]`` those set aside.

    Raises
    ------
    EstimationError
        Too few finite samples, inconsistent shapes, or no start reached a finite objective.
    """
    rss, uav = _finite_samples(rss_dbm, uav_m, unknown_p0, "locate_near")
    fits = refine(rss, uav, model, start_theta, unknown_p0=unknown_p0,
                  outlier_sigma=outlier_sigma, method=method)
    finite = np.isfinite(fits.objective) & np.all(np.isfinite(fits.theta), axis=1)
    if not np.any(finite):
        raise EstimationError("every refinement of the fix diverged")
    k = int(np.argmin(np.where(finite, fits.objective, np.inf)))
    pos = np.asarray(fits.theta[k, :2], dtype=np.float64)
    p0 = float(fits.theta[k, 2]) if unknown_p0 else model.p0_dbm
    fit_model = LogDistanceRssModel(p0, model.gamma, model.alpha, model.sigma0_db)
    used = fits.keep[k]
    return Fix(
        pos_m=pos,
        cov_m2=fit_model.crlb(uav[used], pos, unknown_p0=unknown_p0),
        p0_dbm=p0,
        nll=float(fits.objective[k]),
        n_samples=int(rss.size),
        p0_estimated=unknown_p0,
        extra={"rejected": int(rss.size - used.sum())} if outlier_sigma is not None else {},
    )


@dataclass(frozen=True)
class Refits:
    """Local optima of :func:`refine`, one per start.

    Attributes
    ----------
    theta : ndarray, shape (S, 2|3)
        East, north (m)[, p0 (dBm) with unknown p0] reached from each start.
    objective : ndarray, shape (S,)
        Over every sample: the Gaussian NLL (without ``outlier_sigma``) or the capped one
        (:func:`capped_nll`), both without the constant term (``Fix.nll``).
    keep : ndarray of bool, shape (S, N)
        The samples each fit used (all True without ``outlier_sigma``).
    """

    theta: NDArray[np.float64]
    objective: NDArray[np.float64]
    keep: NDArray[np.bool_]


def refine(
    rss_dbm: ArrayLike,
    uav_m: ArrayLike,
    model: LogDistanceRssModel,
    start_theta: ArrayLike,
    unknown_p0: bool = False,
    outlier_sigma: float | None = None,
    method: str = "lm",
) -> Refits:
    """Refine the exact ML fit from S starts at once, optionally trimming outliers.

    Each start is refined on the exact negative log-likelihood as a sum of squares (module
    docstring), with the analytic Jacobian, by ``method``: ``"lm"``, Levenberg–Marquardt
    batched over the starts (fast for the many starts of :func:`locate`), or ``"trf"``, scipy's
    trust-region reflective solver start by start, which keeps descending along the flat
    valleys of a far emitter's likelihood where the LM's stopping rule gives up early (the
    refinement from a track's prediction needs that: ``tests/service/test_tracker.py``). With
    ``outlier_sigma`` = k each fit then sets aside the samples with ``|e_i| > k``, ``e_i =
    (r_i − μ(d_i)) / σ(d_i)``, and is refitted on the rest, until its set no longer changes
    (at most :data:`MAX_TRIM_ROUNDS` refits); a set that would leave fewer than
    ``1 − MAX_REJECT_FRACTION`` of the samples (or fewer than a fix needs) is not taken — the
    data, not a few samples, disagree with the model — and that fit keeps its previous set.

    This is a hard-redescending M-estimator (0/1 weights, iteratively trimmed ML). Its fits are
    scored on the *capped* objective over every sample (:func:`capped_nll`): with outliers the
    Gaussian likelihood can prefer a far, flat mode (a huge distance makes σ(d) swallow the
    outliers) that the capped one rejects.

    Parameters
    ----------
    rss_dbm : array_like, shape (N,)
        RSS samples, dBm; all finite (:func:`locate_near` drops the others).
    uav_m : array_like, shape (N, 2|3)
        The receiving drone's position at each sample (east, north[, altitude]), metres; finite.
    model : LogDistanceRssModel
    start_theta : array_like, shape (S, 2|3) or (2|3,)
        Starts: east, north (m)[, p0 (dBm)]. With ``unknown_p0`` and two columns p0 starts at
        ``model.p0_dbm``; with a known p0 a third column is ignored.
    unknown_p0 : bool
        Estimate p0 jointly with the position.
    outlier_sigma : float, optional
        k, the standardised residual beyond which a sample is set aside (> 0); None: the plain
        Gaussian ML fit.
    method : {"lm", "trf"}
        The refiner (above).

    Returns
    -------
    Refits
        θ (S, 2|3), objective (S,), keep (S, N).

    Raises
    ------
    EstimationError
        Inconsistent shapes or non-finite samples.
    ValueError
        ``outlier_sigma`` not > 0.
    """
    rss = np.asarray(rss_dbm, dtype=np.float64).reshape(-1)
    uav = np.asarray(uav_m, dtype=np.float64)
    if uav.ndim != 2 or uav.shape[0] != rss.shape[0] or uav.shape[1] not in (2, 3):
        raise EstimationError(
            f"refine needs rss (N,) and uav positions (N, 2|3); got {rss.shape} and {uav.shape}"
        )
    if not (np.all(np.isfinite(rss)) and np.all(np.isfinite(uav))):
        raise EstimationError("refine needs finite samples (locate_near drops the others)")
    if outlier_sigma is not None and not outlier_sigma > 0:
        raise ValueError(f"outlier_sigma must be > 0 or None, got {outlier_sigma}")
    solve = {"lm": _levenberg_marquardt, "trf": _trust_region}.get(method)
    if solve is None:
        raise ValueError(f"method must be 'lm' or 'trf', got {method!r}")
    theta = np.atleast_2d(np.asarray(start_theta, dtype=np.float64))
    if theta.ndim != 2 or theta.shape[1] not in (2, 3):
        raise EstimationError(f"start_theta must be (S, 2|3), got {theta.shape}")
    theta = theta[:, :2] if not unknown_p0 else (
        theta if theta.shape[1] == 3 else np.column_stack([theta, np.full(len(theta),
                                                                          model.p0_dbm)]))
    n = rss.size
    theta, _ = solve(model, rss, uav, theta, unknown_p0)
    keep = np.ones((len(theta), n), dtype=bool)
    if outlier_sigma is None:
        objective, _ = capped_nll(model, rss, uav, theta, unknown_p0, np.inf)
        return Refits(theta, objective, keep)
    k = float(outlier_sigma)
    floor_n = max(_min_samples(unknown_p0), int(np.ceil((1.0 - MAX_REJECT_FRACTION) * n)))
    for _ in range(MAX_TRIM_ROUNDS):
        _, e = capped_nll(model, rss, uav, theta, unknown_p0, k)
        new = np.isfinite(e) & (np.abs(e) <= k)
        change = (new.sum(axis=1) >= floor_n) & np.any(new != keep, axis=1)
        if not np.any(change):
            break
        keep[change] = new[change]
        theta[change], _ = solve(model, rss, uav, theta[change], unknown_p0,
                                 keep=keep[change].astype(np.float64))
    objective, _ = capped_nll(model, rss, uav, theta, unknown_p0, k)
    return Refits(theta, objective, keep)


def capped_nll(
    model: LogDistanceRssModel, rss: NDArray, uav: NDArray, theta: NDArray, unknown_p0: bool,
    outlier_sigma: float,
) -> tuple[NDArray, NDArray]:
    """The robust objective of S parameter sets on every sample, and the standardised residuals.

    ``½ Σ_i min(e_i², k²) + ln v_i``, ``e_i = (r_i − μ(d_i)) / σ(d_i)``, k = ``outlier_sigma``
    (``inf``: the Gaussian NLL).

    Parameters
    ----------
    model : LogDistanceRssModel
    rss : ndarray, shape (N,)
        RSS samples, dBm.
    uav : ndarray, shape (N, 2|3)
        Drone positions, metres.
    theta : ndarray, shape (S, 2|3)
        East, north (m)[, p0 (dBm) when ``unknown_p0``].
    unknown_p0 : bool
    outlier_sigma : float
        k, the cap of ``|e|``.

    Returns
    -------
    objective : ndarray, shape (S,)
    e : ndarray, shape (S, N)
    """
    d, _ = slant_geometry(uav[None], theta[:, :2])
    p0 = theta[:, 2:3] if unknown_p0 else model.p0_dbm
    var = model.var_db2(d)
    e = (rss - (p0 - 10.0 * model.gamma * np.log10(d))) / np.sqrt(var)
    return 0.5 * np.sum(np.minimum(e * e, outlier_sigma**2) + np.log(var), axis=-1), e


def _residuals_and_jacobian(
    model: LogDistanceRssModel, rss: NDArray, uav: NDArray, theta: NDArray, unknown_p0: bool,
    keep: NDArray | None = None,
) -> tuple[NDArray, NDArray]:
    """Residuals (S, 2N) = [e_i, sqrt(α ln d_i)] and their Jacobian (S, 2N, n) for S parameter
    sets; ``keep`` (S, N) of 0/1 drops samples per set (their rows become zero)."""
    d, g = slant_geometry(uav[None], theta[:, :2])  # (S, N), (S, N, 2)
    p0 = theta[:, 2:3] if unknown_p0 else model.p0_dbm
    sig = np.sqrt(model.var_db2(d))
    kappa, alpha = model.kappa, model.alpha
    e = (rss - p0 + kappa * np.log(d)) / sig
    s = np.sqrt(np.maximum(alpha * np.log(d), 0.0))
    de_dd = kappa / (d * sig) - e * 0.5 * alpha / d
    ds_dd = np.where(s > 1e-9, alpha / (2.0 * d * np.where(s > 1e-9, s, 1.0)), 0.0)
    n_s, n = d.shape
    jac = np.zeros((n_s, 2 * n, theta.shape[1]))
    jac[:, :n, :2] = de_dd[..., None] * g
    jac[:, n:, :2] = ds_dd[..., None] * g
    if unknown_p0:
        jac[:, :n, 2] = -1.0 / sig
    r = np.concatenate([e, s], axis=1)
    if keep is not None:
        k2 = np.concatenate([keep, keep], axis=1)
        r = r * k2
        jac = jac * k2[..., None]
    return r, jac


def _trust_region(
    model: LogDistanceRssModel,
    rss: NDArray,
    uav: NDArray,
    theta0: NDArray,
    unknown_p0: bool,
    keep: NDArray | None = None,
) -> tuple[NDArray, NDArray]:
    """Minimise ½‖r(θ)‖² from every row of ``theta0`` (S, n), one row after the other, by
    scipy's trust-region reflective least squares; returns (θ (S, n), cost (S,))."""
    from scipy.optimize import least_squares

    theta = theta0.astype(np.float64).copy()
    cost = np.empty(len(theta))
    for j in range(len(theta)):
        kj = None if keep is None else keep[j:j + 1]

        def fun(x: NDArray, kj: NDArray | None = kj) -> NDArray:
            return _residuals_and_jacobian(model, rss, uav, x[None], unknown_p0, kj)[0][0]

        def jac(x: NDArray, kj: NDArray | None = kj) -> NDArray:
            return _residuals_and_jacobian(model, rss, uav, x[None], unknown_p0, kj)[1][0]

        res = least_squares(fun, theta[j], jac=jac, method="trf", x_scale="jac", max_nfev=200)
        theta[j] = res.x
        cost[j] = res.cost if np.all(np.isfinite(res.x)) else np.inf
    return theta, cost


def _levenberg_marquardt(
    model: LogDistanceRssModel,
    rss: NDArray,
    uav: NDArray,
    theta0: NDArray,
    unknown_p0: bool,
    max_iter: int = 100,
    keep: NDArray | None = None,
) -> tuple[NDArray, NDArray]:
    """Minimise ½‖r(θ)‖² from every row of ``theta0`` (S, n) at once; returns (θ (S, n), cost (S,)).

    ``keep`` (S, N) of 0/1: the samples each row fits (None: all)."""
    theta = theta0.astype(np.float64).copy()
    r, jac = _residuals_and_jacobian(model, rss, uav, theta, unknown_p0, keep)
    cost = 0.5 * np.sum(r * r, axis=1)
    lam = np.full(len(theta), 1e-3)
    eye = np.eye(theta.shape[1])
    active = np.ones(len(theta), bool)
    for _ in range(max_iter):
        jt = jac.transpose(0, 2, 1)
        a = jt @ jac  # (S, n, n) normal matrix, batched BLAS (einsum here was a third of a fix)
        grad = (jt @ r[..., None])[..., 0]
        diag = np.einsum("snn->sn", a)
        damped = a + lam[:, None, None] * (diag[:, :, None] * eye + 1e-12 * eye)
        try:
            step = -np.linalg.solve(damped, grad[..., None])[..., 0]
        except np.linalg.LinAlgError:
            step = -grad / np.maximum(diag, 1e-12)
        step = np.where(active[:, None] & np.all(np.isfinite(step), axis=1, keepdims=True), step, 0.0)
        trial = theta + step
        r_new, jac_new = _residuals_and_jacobian(model, rss, uav, trial, unknown_p0, keep)
        cost_new = 0.5 * np.sum(r_new * r_new, axis=1)
        better = np.isfinite(cost_new) & (cost_new < cost) & active
        theta = np.where(better[:, None], trial, theta)
        r = np.where(better[:, None], r_new, r)
        jac = np.where(better[:, None, None], jac_new, jac)
        small = np.all(np.abs(step) <= 1e-7 * (1.0 + np.abs(theta)), axis=1)
        rel_gain = (cost - np.where(better, cost_new, cost)) <= 1e-12 * (1.0 + cost)
        cost = np.where(better, cost_new, cost)
        lam = np.where(better, np.maximum(lam / 3.0, 1e-9), lam * 4.0)
        active &= ~((better & (small | rel_gain)) | (lam > 1e12))
        if not np.any(active):
            break
    return theta, cost
