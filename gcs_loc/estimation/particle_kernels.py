"""Numba kernel of the particle filter's measurement update (:mod:`gcs_loc.estimation.particle`).

One call adds a tick's grouped RSS statistics to every particle's sufficient statistics of the
channel's linear unknowns (p0 and the per-drone receiver offsets). Shapes: N particles, G groups
(consecutive samples of one drone, see :func:`gcs_loc.estimation.particle.group_batch`), C drone
columns. Units: metres, seconds, dB.

For particle i and group g (drone column ``col[g]``), with the particle's position moved to the
group's mean time, ``p = (x_i + vx_i·(t_g − t_ref), y_i + vy_i·(t_g − t_ref))``::

    d   = max(1, sqrt(|p − u_g|² + h_g²))          slant range, m
    g   = 10 γ_i log10 d                            path loss, dB
    var = σ0² d^α                                   noise variance, dB²
    w   = τ_g / var                                 tempered precision of one sample

and the group's ``n_g`` samples r (sum ``s1_g``, sum of squares ``s2_g``) add, with r + g the
residual that must equal p0 + b_col + noise::

    S[i, col] += n_g w
    T[i, col] += w (s1_g + n_g g)
    Q[i, col] += w (s2_g + 2 g s1_g + n_g g²)
    L[i]      += −½ τ_g n_g ln(2π var)
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["accumulate_groups", "shrink_resample", "grid_bin", "weighted_lower_median"]

_LOG10E = 1.0 / math.log(10.0)
_LN2PI = math.log(2.0 * math.pi)


@nb.njit(cache=True, nogil=True, fastmath={"nsz", "arcp", "contract", "afn", "reassoc"})
def accumulate_groups(state: np.ndarray, gamma: np.ndarray, t_ref: float,
                      ux: np.ndarray, uy: np.ndarray, h2: np.ndarray, tg: np.ndarray,
                      n: np.ndarray, s1: np.ndarray, s2: np.ndarray, tau: np.ndarray,
                      col: np.ndarray, sigma0_sq: float, alpha: float,
                      S: np.ndarray, T: np.ndarray, Q: np.ndarray, L: np.ndarray) -> None:
    """Add the groups' statistics to ``S``, ``T``, ``Q`` (C, N) and ``L`` (N,) in place.

    Parameters
    ----------
    state : ndarray, shape (4, N)
        x, y (m), vx, vy (m/s) of each particle at ``t_ref`` (component-major: the inner loop
        runs over contiguous particles).
    gamma : ndarray, shape (N,)
        Each particle's path-loss exponent.
    t_ref : float
        The particles' epoch, s.
    ux, uy, h2, tg : ndarray, shape (G,)
        Each group's mean drone position east/north (m), squared altitude (m²), mean time (s).
    n, s1, s2, tau : ndarray, shape (G,)
        Samples in the group, their sum (dBm) and sum of squares (dBm²), the group's tempering
        exponent (1: every sample counts fully).
    col : ndarray of int64, shape (G,)
        The group's drone column.
    sigma0_sq, alpha : float
        σ0² (dB²) and α of the noise model.
    """
    n_p = state.shape[1]
    ln_s0 = math.log(sigma0_sq)
    for g in range(ux.shape[0]):
        c = col[g]
        dt = tg[g] - t_ref
        ng = n[g]
        a1 = s1[g]
        a2 = s2[g]
        tau_g = tau[g]
        l_coef = -0.5 * tau_g * ng
        for i in range(n_p):
            dx = state[0, i] + state[2, i] * dt - ux[g]
            dy = state[1, i] + state[3, i] * dt - uy[g]
            d2 = dx * dx + dy * dy + h2[g]
            if d2 < 1.0:
                d2 = 1.0
            lnd = 0.5 * math.log(d2)
            pl = 10.0 * _LOG10E * gamma[i] * lnd
            if alpha == 1.0:
                w = tau_g / (sigma0_sq * math.sqrt(d2))
            elif alpha == 0.0:
                w = tau_g / sigma0_sq
            else:
                w = tau_g * math.exp(-alpha * lnd) / sigma0_sq
            S[c, i] += ng * w
            T[c, i] += w * (a1 + ng * pl)
            Q[c, i] += w * (a2 + 2.0 * pl * a1 + ng * pl * pl)
            L[i] += l_coef * (_LN2PI + ln_s0 + alpha * lnd)


@nb.njit(cache=True, nogil=True)
def shrink_resample(state: np.ndarray, static: np.ndarray, w: np.ndarray, labels: np.ndarray,
                    n_lab: int, u0: float, eps: np.ndarray, h: float, pos_sd_cap: float,
                    vmax: float, out: np.ndarray, idx: np.ndarray) -> None:
    """Systematic resampling and a per-mode shrinkage (Liu–West) kernel in one pass.

    Parameters
    ----------
    state : ndarray, shape (N, 4)
        x, y (m), vx, vy (m/s) before resampling.
    static : ndarray of bool, shape (N,)
        Particles of the static model (zero velocity, kept zero).
    w : ndarray, shape (N,)
        Normalised weights.
    labels : ndarray of int64, shape (N,)
        Each particle's mode, 0 .. n_lab − 1.
    u0 : float
        The systematic resampler's offset in [0, 1).
    eps : ndarray, shape (N, 4)
        Standard normal draws.
    h : float
        Kernel bandwidth factor; the shrinkage is ``a = sqrt(1 − h²)``.
    pos_sd_cap : float
        Cap of a mode's position sd used by the kernel, m.
    vmax : float
        Speed cap, m/s.
    out : ndarray, shape (N, 4)
        Written: the moved copies. ``out[i]`` is a copy of ``state[idx[i]]``,
        moved to ``a·x + (1 − a)·μ + h·σ·ε`` with the mode's weighted mean μ and sd σ (velocity
        moments over the mode's moving particles).
    idx : ndarray of int64, shape (N,)
        Written: the resampled indices.
    """
    n = state.shape[0]
    a = math.sqrt(1.0 - h * h)
    sw = np.zeros((n_lab, 2))
    m1 = np.zeros((n_lab, 4))
    m2 = np.zeros((n_lab, 4))
    for j in range(n):
        lab = labels[j]
        wj = w[j]
        sw[lab, 0] += wj
        for c in range(2):
            m1[lab, c] += wj * state[j, c]
            m2[lab, c] += wj * state[j, c] * state[j, c]
        if not static[j]:
            sw[lab, 1] += wj
            for c in range(2, 4):
                m1[lab, c] += wj * state[j, c]
                m2[lab, c] += wj * state[j, c] * state[j, c]
    mean = np.zeros((n_lab, 4))
    sd = np.zeros((n_lab, 4))
    for lab in range(n_lab):
        for c in range(4):
            tot = sw[lab, 0] if c < 2 else sw[lab, 1]
            if tot > 0.0:
                mu = m1[lab, c] / tot
                mean[lab, c] = mu
                var = m2[lab, c] / tot - mu * mu
                sd[lab, c] = math.sqrt(var) if var > 0.0 else 0.0
        for c in range(2):
            if sd[lab, c] > pos_sd_cap:
                sd[lab, c] = pos_sd_cap
    # systematic resampling: the i-th pointer (u0 + i) / n walks the cumulative weights once
    cum = 0.0
    j = 0
    for i in range(n):
        u = (u0 + i) / n
        while j < n - 1 and cum + w[j] < u:
            cum += w[j]
            j += 1
        idx[i] = j
    for i in range(n):
        j = idx[i]
        lab = labels[j]
        for c in range(2):
            out[i, c] = a * state[j, c] + (1.0 - a) * mean[lab, c] + h * sd[lab, c] * eps[i, c]
        if static[j]:
            out[i, 2] = 0.0
            out[i, 3] = 0.0
            continue
        vx = a * state[j, 2] + (1.0 - a) * mean[lab, 2] + h * sd[lab, 2] * eps[i, 2]
        vy = a * state[j, 3] + (1.0 - a) * mean[lab, 3] + h * sd[lab, 3] * eps[i, 3]
        sp = math.sqrt(vx * vx + vy * vy)
        if sp > vmax:
            vx *= vmax / sp
            vy *= vmax / sp
        out[i, 2] = vx
        out[i, 3] = vy


@nb.njit(cache=True, nogil=True)
def grid_bin(xy: np.ndarray, w: np.ndarray, cell_m: float, max_cells: int
             ) -> tuple[np.ndarray, np.ndarray]:
    """Bin weighted points on a grid over their bounding box, in two passes.

    The cell is ``max(cell_m, span / max_cells, 1e-6)`` with ``span`` the larger side of the
    box, so that neither side has more than ``max_cells`` + 1 cells; a point's cell is
    ``floor((p − lo) / cell)`` per coordinate (the box's far edge falls in the last cell).

    Parameters
    ----------
    xy : ndarray, shape (N, 2)
        Points, m (N ≥ 1).
    w : ndarray, shape (N,)
        Their weights.
    cell_m : float
        The wanted cell side, m.
    max_cells : int
        Most cells along either side.

    Returns
    -------
    flat : ndarray of int64, shape (N,)
        Each point's cell, ``ix · ny + iy``.
    hist : ndarray, shape (nx, ny)
        Each cell's summed weight.
    """
    n = xy.shape[0]
    x_lo, x_hi, y_lo, y_hi = xy[0, 0], xy[0, 0], xy[0, 1], xy[0, 1]
    for i in range(1, n):
        x, y = xy[i, 0], xy[i, 1]
        if x < x_lo:
            x_lo = x
        elif x > x_hi:
            x_hi = x
        if y < y_lo:
            y_lo = y
        elif y > y_hi:
            y_hi = y
    sx, sy = x_hi - x_lo, y_hi - y_lo
    cell = max(cell_m, max(sx, sy) / max_cells, 1e-6)
    kx, ky = int(sx / cell), int(sy / cell)
    nx, ny = kx + 1, ky + 1
    flat = np.empty(n, dtype=np.int64)
    hist = np.zeros((nx, ny))
    for i in range(n):
        ix = min(int((xy[i, 0] - x_lo) / cell), kx)
        iy = min(int((xy[i, 1] - y_lo) / cell), ky)
        flat[i] = ix * ny + iy
        hist[ix, iy] += w[i]
    return flat, hist


@nb.njit(cache=True, nogil=True)
def weighted_lower_median(r: np.ndarray, w: np.ndarray, frac: float) -> float:
    """The smallest value v of ``r`` with ``Σ w[r ≤ v] ≥ frac · Σ w`` (a weighted quantile;
    ``frac`` = 0.5: the weighted lower median), by three-way quickselect in O(N).

    Parameters
    ----------
    r : ndarray, shape (N,)
        Values (N ≥ 1), not modified.
    w : ndarray, shape (N,)
        Non-negative weights.
    frac : float
        The quantile in (0, 1].
    """
    n = r.shape[0]
    v = r.copy()
    u = w.copy()
    target = frac * np.sum(u)
    if not target > 0.0:  # no weight: the smallest value, as a cumulative sum would give
        return np.min(v)
    lo, hi = 0, n  # the window still undecided, v[lo:hi]
    acc = 0.0  # weight of the values known to lie below the window
    seed = 12345
    while hi - lo > 1:
        seed = (seed * 1103515245 + 12345) % 2147483648  # a fixed pivot sequence
        pivot = v[lo + seed % (hi - lo)]
        # three-way partition: [lo, lt) < pivot, [lt, i) == pivot, (gt, hi) > pivot
        lt, i, gt = lo, lo, hi - 1
        w_lt, w_eq = 0.0, 0.0
        while i <= gt:
            if v[i] < pivot:
                v[lt], v[i] = v[i], v[lt]
                u[lt], u[i] = u[i], u[lt]
                w_lt += u[lt]
                lt += 1
                i += 1
            elif v[i] > pivot:
                v[gt], v[i] = v[i], v[gt]
                u[gt], u[i] = u[i], u[gt]
                gt -= 1
            else:
                w_eq += u[i]
                i += 1
        if acc + w_lt >= target and lt > lo:
            hi = lt
        elif acc + w_lt + w_eq >= target or gt + 1 >= hi:
            return pivot
        else:
            acc += w_lt + w_eq
            lo = gt + 1
    return v[lo] if hi > lo else v[n - 1]
