"""Maximum-likelihood emitter fix from RSS samples.

The negative log-likelihood of the model in :mod:`gcs_loc.rss.model` is, up to a constant,

    2·NLL(θ) = Σ_i e_i² + α ln d_i,   e_i = (r_i − p0 + κ ln d_i) / (σ0 d_i^(α/2))

and since ``d_i ≥ 1`` every term of ``α ln d_i`` is ≥ 0, so the exact NLL is a sum of squares of
the residuals ``[e_i, sqrt(α ln d_i)]``. It is minimised as a least-squares problem
— here a Levenberg–Marquardt iteration with the analytic Jacobian, batched over starts — from
the best few local minima of a coarse grid, so a single bad
initial guess cannot trap it. With unknown p0 the grid profiles p0 out in closed form (it enters
the mean linearly) and the refinement estimates (x, y, p0) jointly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.errors import EstimationError
from gcs_loc.rss.model import D_MIN_M, LogDistanceRssModel, slant_geometry

__all__ = ["Fix", "locate", "capped_nll"]

GRID_N = 61
N_STARTS = 6
#: samples are grouped for the start grid in cells of this fraction of its spacing
GROUP_CELL_OF_GRID = 0.25
#: robust fits (``outlier_sigma``): refits after setting outliers aside, at most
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
        Robust fit (:func:`_trimmed_refits`): samples whose standardised residual exceeds this
        are set aside and each start refitted; the fix minimises the capped objective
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
    rss = np.asarray(rss_dbm, dtype=np.float64).reshape(-1)
    uav = np.asarray(uav_m, dtype=np.float64)
    if uav.ndim != 2 or uav.shape[0] != rss.shape[0] or uav.shape[1] not in (2, 3):
        raise EstimationError(
            f"locate needs rss (N,) and uav positions (N, 2|3); got {rss.shape} and {uav.shape}"
        )
    ok = np.isfinite(rss) & np.all(np.isfinite(uav), axis=1)
    rss, uav = rss[ok], uav[ok]
    need = 4 if unknown_p0 else 3
    if rss.size < need:
        raise EstimationError(
            f"a fix needs at least {need} finite RSS samples, got {rss.size}"
        )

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
    starts = [int(i) for i in cand[np.argsort(nll_grid[cand])][:N_STARTS]]

    thetas = grid[starts]
    if unknown_p0:
        thetas = np.column_stack([thetas, p0_grid[starts]])
    theta, cost = _levenberg_marquardt(model, rss, uav, thetas, unknown_p0)
    finite = np.isfinite(cost) & np.all(np.isfinite(theta), axis=1)
    if not np.any(finite):  # every refinement failed: keep the best grid point
        theta, cost = thetas, nll_grid[starts]
        finite = np.ones(len(starts), bool)
    rejected = np.zeros(len(theta), dtype=np.int64)
    if outlier_sigma is not None:
        theta, cost, rejected = _trimmed_refits(model, rss, uav, theta, unknown_p0,
                                                float(outlier_sigma))
        finite = np.isfinite(cost) & np.all(np.isfinite(theta), axis=1)
    k = int(np.argmin(np.where(finite, cost, np.inf)))

    theta = theta[k]
    pos = np.asarray(theta[:2], dtype=np.float64)
    p0 = float(theta[2]) if unknown_p0 else model.p0_dbm
    fit_model = LogDistanceRssModel(p0, model.gamma, model.alpha, model.sigma0_db)
    cov = fit_model.crlb(uav, pos, unknown_p0=unknown_p0)
    d_fit, _ = slant_geometry(uav, pos)
    nll = (float(cost[k]) if outlier_sigma is not None
           else float(_nll(model, rss, d_fit, p0)))
    return Fix(
        pos_m=pos,
        cov_m2=cov,
        p0_dbm=p0,
        nll=nll,
        n_samples=int(rss.size),
        p0_estimated=unknown_p0,
        extra={"rejected": int(rejected[k])} if outlier_sigma is not None else {},
    )


def capped_nll(
    model: LogDistanceRssModel, rss: NDArray, uav: NDArray, theta: NDArray, unknown_p0: bool,
    outlier_sigma: float,
) -> tuple[NDArray, NDArray]:
    """The robust objective of S parameter sets (S, 2|3) on every sample, and the standardised
    residuals: ``½ Σ_i min(e_i², k²) + ln v_i``, ``e_i = (r_i − μ(d_i)) / σ(d_i)``, k =
    ``outlier_sigma``. Returns (objective (S,), e (S, N))."""
    d, _ = slant_geometry(uav[None], theta[:, :2])
    p0 = theta[:, 2:3] if unknown_p0 else model.p0_dbm
    var = model.var_db2(d)
    e = (rss - (p0 - 10.0 * model.gamma * np.log10(d))) / np.sqrt(var)
    return 0.5 * np.sum(np.minimum(e * e, outlier_sigma**2) + np.log(var), axis=-1), e


def _trimmed_refits(
    model: LogDistanceRssModel, rss: NDArray, uav: NDArray, theta: NDArray, unknown_p0: bool,
    outlier_sigma: float,
) -> tuple[NDArray, NDArray, NDArray]:
    """From each refined start: set aside the samples with ``|e| > outlier_sigma`` and refit,
    until the set no longer changes (at most :data:`MAX_TRIM_ROUNDS`), never setting aside more
    than :data:`MAX_REJECT_FRACTION`. Returns (θ (S, n), capped objective (S,), rejected (S,)).

    A hard-redescending M-estimator (0/1 weights, iteratively trimmed ML). Every start is
    trimmed and the starts are compared on the *capped* objective over every sample
    (:func:`capped_nll`): with outliers the Gaussian likelihood can prefer a far, flat mode (a
    huge distance makes σ(d) swallow the outliers) that the capped one rejects.
    """
    n = rss.size
    floor_n = int(np.ceil((1.0 - MAX_REJECT_FRACTION) * n))
    keep = np.ones((len(theta), n))
    for _ in range(MAX_TRIM_ROUNDS):
        _, e = capped_nll(model, rss, uav, theta, unknown_p0, outlier_sigma)
        new = (np.isfinite(e) & (np.abs(e) <= outlier_sigma)).astype(np.float64)
        too_many = new.sum(axis=1) < floor_n
        new[too_many] = keep[too_many]  # the data disagree with the model: keep that set
        if np.array_equal(new, keep):
            break
        keep = new
        theta, _ = _levenberg_marquardt(model, rss, uav, theta, unknown_p0, keep=keep)
    cost, _ = capped_nll(model, rss, uav, theta, unknown_p0, outlier_sigma)
    return theta, cost, (n - keep.sum(axis=1)).astype(np.int64)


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
