"""A naive offline baseline: one log-distance fit of (x, y, p0, γ) over every sample.

The model is ``rss = p0 − 10 γ log10 d + e`` with independent, equal-variance Gaussian errors
``e`` (no per-receiver offsets, no outlier handling): plain nonlinear least squares. For a fixed
emitter position p0 and γ enter linearly, so a grid over the region profiles them out in closed
form; the best local minima of that grid start a Levenberg–Marquardt refinement of all four
parameters, and the lowest residual wins. It is the reference a real-data benchmark compares
against (``docs/realdata.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from gcs_loc.errors import EstimationError

__all__ = ["LogDistanceFit", "fit_log_distance", "profile_sse"]

# Ranges below the model's 1 m reference distance are clamped to it (docs/contracts.md §7.4).
MIN_RANGE_M = 1.0


@dataclass(frozen=True)
class LogDistanceFit:
    """The fit.

    Attributes
    ----------
    pos_m : ndarray, shape (2,)
        Emitter east, north, m.
    p0_dbm : float
        Power at 1 m, in the samples' unit.
    gamma : float
        Path-loss exponent (unconstrained: it can collapse towards 0 on a bad geometry).
    rms_db : float
        Root-mean-square residual, dB.
    n_samples : int
    starts : int
        Refinements run.
    """

    pos_m: NDArray[np.float64]
    p0_dbm: float
    gamma: float
    rms_db: float
    n_samples: int
    starts: int


def _log_ranges(uav_m: NDArray, pos_m: NDArray) -> NDArray:
    """``-10 log10 d`` of every (candidate, sample): candidates (G, 2), samples (N, 3) → (G, N)."""
    dx = pos_m[:, None, 0] - uav_m[None, :, 0]
    dy = pos_m[:, None, 1] - uav_m[None, :, 1]
    d = np.sqrt(dx * dx + dy * dy + uav_m[None, :, 2] ** 2)
    return -10.0 * np.log10(np.maximum(d, MIN_RANGE_M))


def profile_sse(rss_dbm: NDArray, uav_m: NDArray, pos_m: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Sum of squared residuals at candidate positions with p0 and γ at their best.

    Parameters
    ----------
    rss_dbm : ndarray, shape (N,)
    uav_m : ndarray, shape (N, 3)
        Receiver east, north, height, m.
    pos_m : ndarray, shape (G, 2)
        Candidate emitter positions, m.

    Returns
    -------
    sse_db2, p0_dbm, gamma : ndarray, each shape (G,)
    """
    lr = _log_ranges(uav_m, pos_m)
    lm = lr.mean(axis=1, keepdims=True)
    rm = rss_dbm.mean()
    dl = lr - lm
    var = np.einsum("gn,gn->g", dl, dl)
    cov = dl @ (rss_dbm - rm)
    gamma = np.where(var > 0, cov / np.where(var > 0, var, 1.0), 0.0)
    p0 = rm - gamma * lm[:, 0]
    res = rss_dbm[None, :] - p0[:, None] - gamma[:, None] * lr
    return np.einsum("gn,gn->g", res, res), p0, gamma


def _grid_minima(sse: NDArray, shape: tuple[int, int], count: int) -> NDArray:
    """Flat indices of up to ``count`` local minima of the (ny, nx) grid, best first."""
    s = sse.reshape(shape)
    pad = np.pad(s, 1, constant_values=np.inf)
    neigh = np.stack([pad[1 + dy: 1 + dy + shape[0], 1 + dx: 1 + dx + shape[1]]
                      for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx])
    is_min = np.all(s <= neigh, axis=0) & np.isfinite(s)
    idx = np.flatnonzero(is_min.ravel())
    if idx.size == 0:
        idx = np.array([int(np.nanargmin(sse))])
    return idx[np.argsort(sse[idx])][:count]


def fit_log_distance(
    rss_dbm: ArrayLike,
    uav_m: ArrayLike,
    margin_m: float | None = None,
    grid: int = 61,
    starts: int = 8,
) -> LogDistanceFit:
    """Least-squares fit of (x, y, p0, γ) to every sample, multi-start.

    Parameters
    ----------
    rss_dbm : array_like, shape (N,)
        RSS samples, dB(m). Non-finite ones are dropped.
    uav_m : array_like, shape (N, 2) or (N, 3)
        Receiver east, north (and height above the emitter), m.
    margin_m : float, optional
        The search grid spans the receivers' bounding box widened by this on every side
        (default: the box's larger side, at least 10 m).
    grid : int
        Grid points per side.
    starts : int
        Local minima of the grid refined (the best ones).

    Returns
    -------
    LogDistanceFit

    Raises
    ------
    EstimationError
        Fewer than 4 finite samples, or shapes that do not match.
    """
    rss = np.asarray(rss_dbm, dtype=np.float64).reshape(-1)
    uav = np.asarray(uav_m, dtype=np.float64)
    if uav.ndim != 2 or uav.shape[0] != rss.size or uav.shape[1] not in (2, 3):
        raise EstimationError(f"uav_m must be (N, 2|3) with N = {rss.size}, got {uav.shape}")
    if uav.shape[1] == 2:
        uav = np.column_stack([uav, np.zeros(rss.size)])
    ok = np.isfinite(rss) & np.all(np.isfinite(uav), axis=1)
    rss, uav = rss[ok], uav[ok]
    if rss.size < 4:
        raise EstimationError(f"a log-distance fit needs at least 4 finite samples, got {rss.size}")
    lo, hi = uav[:, :2].min(axis=0), uav[:, :2].max(axis=0)
    margin = float(margin_m) if margin_m is not None else max(float(np.max(hi - lo)), 10.0)
    xs = np.linspace(lo[0] - margin, hi[0] + margin, grid)
    ys = np.linspace(lo[1] - margin, hi[1] + margin, grid)
    gx, gy = np.meshgrid(xs, ys)
    cand = np.column_stack([gx.ravel(), gy.ravel()])
    sse, p0, gamma = profile_sse(rss, uav, cand)
    best_idx = _grid_minima(sse, gx.shape, starts)

    def residual(theta: NDArray) -> NDArray:
        lr = _log_ranges(uav, theta[None, :2])[0]
        return rss - theta[2] - theta[3] * lr

    best: tuple[float, NDArray] | None = None
    for i in best_idx:
        x0 = np.array([cand[i, 0], cand[i, 1], p0[i], gamma[i]])
        sol = least_squares(residual, x0, method="lm", x_scale=[margin, margin, 10.0, 1.0])
        cost = float(np.sum(sol.fun ** 2))
        if best is None or cost < best[0]:
            best = (cost, sol.x)
    assert best is not None  # at least one start
    cost, theta = best
    return LogDistanceFit(pos_m=theta[:2].copy(), p0_dbm=float(theta[2]), gamma=float(theta[3]),
                          rms_db=float(np.sqrt(cost / rss.size)), n_samples=int(rss.size),
                          starts=int(best_idx.size))
