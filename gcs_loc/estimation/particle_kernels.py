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

The kernels over every particle are compiled with ``error_model="numpy"`` (a division by zero
gives inf/nan instead of raising: the check would keep LLVM from vectorising the loop) and use
:func:`~gcs_loc.numerics.fastmath.fast_ln` / :func:`~gcs_loc.numerics.fastmath.fast_exp`,
branch-free polynomial logarithm and exponential that LLVM vectorises (numba has no vector
``log``/``exp`` without Intel's SVML: a ``math.log`` call per element keeps a loop scalar, 5–6×
slower on AVX2).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from gcs_loc.numerics.fastmath import FASTMATH_FLAGS, fast_exp, fast_ln

__all__ = ["accumulate_groups", "log_evidence", "tempered_ess", "normalise_weights",
           "propagate_cv", "take_columns", "sq_dist_rows", "shrink_resample", "grid_bin",
           "label_points", "label_moments", "weighted_lower_median"]

_LOG10E = 1.0 / math.log(10.0)
_LN2PI = math.log(2.0 * math.pi)
_FASTMATH = FASTMATH_FLAGS
_BLOCK = 512  # particles per block of accumulate_groups


@nb.njit(cache=True, nogil=True, fastmath=_FASTMATH, error_model="numpy")
def accumulate_groups(state: np.ndarray, gamma: np.ndarray, t_ref: float,
                      ux: np.ndarray, uy: np.ndarray, h2: np.ndarray, tg: np.ndarray,
                      n: np.ndarray, s1: np.ndarray, s2: np.ndarray, tau: np.ndarray,
                      col: np.ndarray, sigma0_sq: float, alpha: float,
                      S0: np.ndarray, T0: np.ndarray, Q0: np.ndarray, L0: np.ndarray,
                      S: np.ndarray, T: np.ndarray, Q: np.ndarray, L: np.ndarray) -> None:
    """``S, T, Q, L = S0, T0, Q0, L0 +`` the groups' statistics: (C, N) and (N,).

    The copy is taken block by block with the sums (one pass over memory instead of a copy
    and then the sums); the inputs may be the outputs themselves (then: added in place).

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
    S0, T0, Q0 : ndarray, shape (C, N)
        The statistics before: precision, precision-weighted residual sum and its square sum.
    L0 : ndarray, shape (N,)
        The log normalising constants before.
    S, T, Q : ndarray, shape (C, N)
        Written: ``S0, T0, Q0`` plus the groups'.
    L : ndarray, shape (N,)
        Written: ``L0`` plus the groups'.
    """
    n_p = state.shape[1]
    ln_s0 = math.log(sigma0_sq)
    # blocks of particles, every group over a block: the block's state and statistics stay
    # in L1 across the groups (a pass per group over all N streams ~2 MB from L3 each time).
    # The inner loops run over views from index 0 (numba then knows the index is not negative
    # and emits no wrap-around test) and read no array element that a store could alias:
    # both are what lets LLVM vectorise them.
    for i0 in range(0, n_p, _BLOCK):
        i1 = min(i0 + _BLOCK, n_p)
        x, y, vx, vy = state[0, i0:i1], state[1, i0:i1], state[2, i0:i1], state[3, i0:i1]
        gam = gamma[i0:i1]
        l_b = L[i0:i1]
        l_b[:] = L0[i0:i1]
        for c in range(S.shape[0]):
            S[c, i0:i1] = S0[c, i0:i1]
            T[c, i0:i1] = T0[c, i0:i1]
            Q[c, i0:i1] = Q0[c, i0:i1]
        for g in range(ux.shape[0]):
            c = col[g]
            s_b, t_b, q_b = S[c, i0:i1], T[c, i0:i1], Q[c, i0:i1]
            dt = tg[g] - t_ref
            ng = n[g]
            a1 = s1[g]
            a2 = s2[g]
            tau_g = tau[g]
            l_coef = -0.5 * tau_g * ng
            ux_g = ux[g]
            uy_g = uy[g]
            h2_g = h2[g]
            for k in range(i1 - i0):
                dx = x[k] + vx[k] * dt - ux_g
                dy = y[k] + vy[k] * dt - uy_g
                d2 = max(dx * dx + dy * dy + h2_g, 1.0)
                lnd = 0.5 * fast_ln(d2)
                pl = 10.0 * _LOG10E * gam[k] * lnd
                if alpha == 1.0:
                    w = tau_g / (sigma0_sq * math.sqrt(d2))
                elif alpha == 0.0:
                    w = tau_g / sigma0_sq
                else:
                    w = tau_g * fast_exp(-alpha * lnd) / sigma0_sq
                s_b[k] += ng * w
                t_b[k] += w * (a1 + ng * pl)
                q_b[k] += w * (a2 + 2.0 * pl * a1 + ng * pl * pl)
                l_b[k] += l_coef * (_LN2PI + ln_s0 + alpha * lnd)


@nb.njit(cache=True, nogil=True, fastmath=_FASTMATH, error_model="numpy")
def log_evidence(S: np.ndarray, T: np.ndarray, Q: np.ndarray, L: np.ndarray, lam: float,
                 mu0: float, lam0: float, shape: float, b0: float, ev: np.ndarray,
                 R: np.ndarray) -> None:
    """Each particle's log marginal likelihood (evidence, up to a constant shared by all
    particles) and residual quadratic form from its statistics.

    With per-drone offsets of prior precision λ (``lam``; inf: no offsets) integrated out::

        A = Σ_c S λ/(S + λ),  B = Σ_c T λ/(S + λ),  C = Σ_c (Q − T²/(S + λ)),
        log det = Σ_c ln(1 + S/λ)                       (λ = inf: A, B, C = Σ S, Σ T, Σ Q; 0)

    then p0 ~ N(μ0, 1/λ0) (``lam0``; 0: p0 = μ0 known)::

        R = C + λ0 μ0² − (B + λ0 μ0)² / (A + λ0),  log det += ln(1 + A/λ0)
        R = C − 2 μ0 B + μ0² A                          (λ0 = 0)

    R is floored at 0 and the evidence is ``−½ R − ½ log det + L`` (Gaussian noise of known
    scale, ``shape = 0``) or ``−½ log det − shape · ln(b0 + ½ R) + L`` (an inverse-gamma
    noise scale IG(a0, b0): a Student-t, ``shape = a0 + ½ n_eff``).

    Parameters
    ----------
    S, T, Q : ndarray, shape (C, N)
        Statistics per drone column (see :func:`accumulate_groups`).
    L : ndarray, shape (N,)
    lam : float
        λ, the offsets' prior precision (1/dB²), or inf.
    mu0, lam0 : float
        p0's prior mean (dBm) and precision (1/dB², 0: known).
    shape, b0 : float
        ``a0 + ½ n_eff`` and ``b0`` of the noise scale's posterior (shape 0: known scale).
    ev, R : ndarray, shape (N,)
        Written: the log evidence and R.
    """
    n_c, n = S.shape
    A = np.zeros(n)
    B = np.zeros(n)
    C = np.zeros(n)
    ld = np.zeros(n)
    offsets = lam < np.inf
    for c in range(n_c):
        s_c, t_c, q_c = S[c], T[c], Q[c]
        if offsets:
            for i in range(n):
                sl = s_c[i] + lam
                f = lam / sl
                A[i] += s_c[i] * f
                B[i] += t_c[i] * f
                C[i] += q_c[i] - t_c[i] * t_c[i] / sl
                ld[i] += math.log1p(s_c[i] / lam)
        else:
            for i in range(n):
                A[i] += s_c[i]
                B[i] += t_c[i]
                C[i] += q_c[i]
    for i in range(n):
        if lam0 > 0.0:
            m = B[i] + lam0 * mu0
            r = C[i] + lam0 * mu0 * mu0 - m * m / (A[i] + lam0)
            ld[i] += math.log1p(A[i] / lam0)
        else:
            r = C[i] - 2.0 * mu0 * B[i] + mu0 * mu0 * A[i]
        r = max(r, 0.0)
        R[i] = r
        if shape > 0.0:
            ev[i] = -0.5 * ld[i] - shape * math.log(b0 + 0.5 * r) + L[i]
        else:
            ev[i] = -0.5 * r - 0.5 * ld[i] + L[i]


@nb.njit(cache=True, nogil=True, fastmath=_FASTMATH, error_model="numpy")
def tempered_ess(logw: np.ndarray, inc: np.ndarray, beta: float) -> float:
    """Effective sample size ``(Σ w)² / Σ w²`` of the weights ``w ∝ exp(logw + β·inc)``, in
    two passes (the maximum, then exponential, sum and sum of squares together).

    Parameters
    ----------
    logw : ndarray, shape (N,)
        Log weights (−inf: no weight), any offset.
    inc : ndarray, shape (N,)
        Log-likelihood increment, finite.
    beta : float
        Tempering exponent of the increment, ≥ 0.

    Returns
    -------
    float
        The ESS, in [1, N] (nan when no particle has weight).
    """
    n = logw.shape[0]
    m = -np.inf
    for i in range(n):
        m = max(m, logw[i] + beta * inc[i])
    s1 = 0.0
    s2 = 0.0
    for i in range(n):
        w = fast_exp(logw[i] + beta * inc[i] - m)
        s1 += w
        s2 += w * w
    return s1 * s1 / s2


@nb.njit(cache=True, nogil=True, fastmath=_FASTMATH, error_model="numpy")
def normalise_weights(logw: np.ndarray, out: np.ndarray) -> float:
    """Normalised weights ``exp(logw − max) / Σ`` into ``out`` and their effective sample size.

    Parameters
    ----------
    logw : ndarray, shape (N,)
        Log weights (−inf: no weight), any offset.
    out : ndarray, shape (N,)
        Written: the weights, summing to 1 (nan when no particle has weight).

    Returns
    -------
    float
        The ESS ``1 / Σ w²`` of the normalised weights, in [1, N].
    """
    n = logw.shape[0]
    m = -np.inf
    for i in range(n):
        m = max(m, logw[i])
    s1 = 0.0
    for i in range(n):
        w = fast_exp(logw[i] - m)
        out[i] = w
        s1 += w
    inv = 1.0 / s1
    s2 = 0.0
    for i in range(n):
        w = out[i] * inv
        out[i] = w
        s2 += w * w
    return 1.0 / s2


@nb.njit(cache=True, nogil=True, fastmath=_FASTMATH, error_model="numpy")
def propagate_cv(state: np.ndarray, static: np.ndarray, eps: np.ndarray, dt: float,
                 accel_sd: float, vmax: float, poly: np.ndarray, outside: np.ndarray) -> int:
    """Move every particle by the constant-velocity model with white acceleration, cap its
    speed and test it against the region, in one pass.

    ``a = σ_a ε`` (0 for static particles); ``p += v dt + ½ a dt²``, ``v += a dt``, then
    ``v`` is scaled down to ``vmax`` when faster; the moved position is outside when the
    even-odd (crossing-number) test of the polygon says so.

    Parameters
    ----------
    state : ndarray, shape (N, 4)
        x, y (m), vx, vy (m/s): moved in place.
    static : ndarray of bool, shape (N,)
        Particles of the static model (no acceleration: their zero velocity stays zero).
    eps : ndarray, shape (N, 2)
        Standard normal draws.
    dt : float
        Time step, s.
    accel_sd : float
        σ_a, m/s².
    vmax : float
        Speed cap, m/s.
    poly : ndarray, shape (V, 2)
        The region's vertices, m (not repeated at the end).
    outside : ndarray of bool, shape (N,)
        Written: the particle is outside the region after the move.

    Returns
    -------
    int
        The number of particles outside.
    """
    n = state.shape[0]
    nv = poly.shape[0]
    half_dt2 = 0.5 * dt * dt
    count = 0
    for i in range(n):
        ax = 0.0 if static[i] else accel_sd * eps[i, 0]
        ay = 0.0 if static[i] else accel_sd * eps[i, 1]
        x = state[i, 0] + state[i, 2] * dt + ax * half_dt2
        y = state[i, 1] + state[i, 3] * dt + ay * half_dt2
        vx = state[i, 2] + ax * dt
        vy = state[i, 3] + ay * dt
        sp = math.sqrt(vx * vx + vy * vy)
        f = vmax / sp if sp > vmax else 1.0
        state[i, 0] = x
        state[i, 1] = y
        state[i, 2] = vx * f
        state[i, 3] = vy * f
        inside = False
        xj, yj = poly[nv - 1, 0], poly[nv - 1, 1]
        for v in range(nv):
            xv, yv = poly[v, 0], poly[v, 1]
            if (yv > y) != (yj > y):
                if x < (xj - xv) * (y - yv) / (yj - yv) + xv:
                    inside = not inside
            xj, yj = xv, yv
        outside[i] = not inside
        count += 0 if inside else 1
    return count


@nb.njit(cache=True, nogil=True, error_model="numpy")
def sq_dist_rows(state: np.ndarray, centres: np.ndarray, out: np.ndarray) -> None:
    """Squared horizontal distance of every particle from every centre.

    Compiled without fastmath: the same arithmetic (and rounding) as the numpy
    ``(x − cx)² + (y − cy)²`` it replaces.

    Parameters
    ----------
    state : ndarray, shape (N, ≥ 2)
        x, y (m) in the first two columns.
    centres : ndarray, shape (D, 2)
        m.
    out : ndarray, shape (D, N)
        Written: m².
    """
    n = state.shape[0]
    for d in range(centres.shape[0]):
        cx = centres[d, 0]
        cy = centres[d, 1]
        row = out[d]
        for i in range(n):
            dx = state[i, 0] - cx
            dy = state[i, 1] - cy
            row[i] = dx * dx + dy * dy


@nb.njit(cache=True, nogil=True)
def take_columns(a: np.ndarray, idx: np.ndarray, out: np.ndarray) -> None:
    """``out[:, i] = a[:, idx[i]]``: the columns (particles) of a row-major (R, N) array.

    Parameters
    ----------
    a : ndarray, shape (R, N)
    idx : ndarray of int64, shape (M,)
        Column indices, each in 0 .. N − 1 (not checked).
    out : ndarray, shape (R, M)
        Written.
    """
    for r in range(a.shape[0]):
        for i in range(idx.shape[0]):
            out[r, i] = a[r, idx[i]]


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
def label_points(flat: np.ndarray, cell_label: np.ndarray, w: np.ndarray, lab_of: np.ndarray,
                 lab_w: np.ndarray) -> None:
    """Each point's label from its cell's, and each label's summed weight, in one pass
    (``cell_label[flat]`` and ``np.bincount(…, weights=w)``).

    Parameters
    ----------
    flat : ndarray of int64, shape (N,)
        Each point's cell (see :func:`grid_bin`).
    cell_label : ndarray of int, shape (K,)
        Each cell's label, 0 .. L.
    w : ndarray, shape (N,)
        The points' weights.
    lab_of : ndarray of int64, shape (N,)
        Written: each point's label.
    lab_w : ndarray, shape (L + 1,)
        Written: each label's summed weight.
    """
    lab_w[:] = 0.0
    for i in range(flat.shape[0]):
        lab = np.int64(cell_label[flat[i]])
        lab_of[i] = lab
        lab_w[lab] += w[i]


@nb.njit(cache=True, nogil=True, error_model="numpy")
def label_moments(x: np.ndarray, w: np.ndarray, labels: np.ndarray, n_lab: int,
                  wsum: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> None:
    """Each label's weight, weighted mean and weighted covariance of points, in two passes
    (sums of w and w·x, then of w·(x − μ)(x − μ)ᵀ about the label's mean: no cancellation
    for a tight cloud far from the origin).

    Parameters
    ----------
    x : ndarray, shape (N, D)
        Points (m, m/s: any units).
    w : ndarray, shape (N,)
        Non-negative weights, any scale.
    labels : ndarray of int64, shape (N,)
        Each point's label, 0 .. n_lab − 1.
    n_lab : int
    wsum : ndarray, shape (n_lab,)
        Written: each label's summed weight.
    mean : ndarray, shape (n_lab, D)
        Written: ``Σ w x / Σ w`` over the label's points (nan for a label without weight).
    cov : ndarray, shape (n_lab, D, D)
        Written: ``Σ w (x − μ)(x − μ)ᵀ / Σ w`` (symmetric; nan for a label without weight).
    """
    n, d = x.shape
    wsum[:] = 0.0
    mean[:] = 0.0
    cov[:] = 0.0
    for i in range(n):
        lab = labels[i]
        wi = w[i]
        wsum[lab] += wi
        for a in range(d):
            mean[lab, a] += wi * x[i, a]
    for lab in range(n_lab):
        for a in range(d):
            mean[lab, a] /= wsum[lab]
    for i in range(n):
        lab = labels[i]
        wi = w[i]
        for a in range(d):
            da = x[i, a] - mean[lab, a]
            for b in range(a + 1):
                cov[lab, a, b] += wi * da * (x[i, b] - mean[lab, b])
    for lab in range(n_lab):
        for a in range(d):
            for b in range(a + 1):
                v = cov[lab, a, b] / wsum[lab]
                cov[lab, a, b] = v
                cov[lab, b, a] = v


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
