"""Numba kernels of the MPC objective (:class:`gcs_loc.planning.cost.CrlbNumbaCost`).

Every kernel is compiled with ``_JIT``: ``cache=True`` (numba's on-disk cache, reused between
processes), ``nogil``, numpy's error model, and fast-math without ``nnan`` /
``ninf`` (an infinite CRLB is a meaningful value here). Units: metres, seconds, m/s, radians; the
objective is in m². "D" below is the information dtype (float32 or float64) chosen by
``CrlbNumbaCost(dtype=...)``; every other float array is float64, every array C-contiguous.
Positions are relative to the origin ``CrlbNumbaCost`` picks (the swarm's centre).

Entry points
------------
``cost_kernel_parallel(...)`` / ``cost_kernel_serial(...)`` — the objective of every candidate,
particles spread over numba's threads (``prange``) or on the calling thread; bit-identical
results. Arguments, in order (P candidates, M live drones, H horizon steps, K samples per step):

- ``u`` (P, M, H, 2): controls in [-1, 1] (clipped) of the motion map
  (:func:`gcs_loc.planning.constraints.motion_step`): the heading change and the new speed,
  each as a fraction of what the motion constraints allow this tick;
- ``pos0`` (M, 2) m and ``vel0`` (M, 2) m/s: the live drones' current state;
- ``alt2`` (M,) D: squared altitude, m²;
- ``rr``, ``cr``, ``ex``, ``ey`` (H, K) D: each emitter sample's frame, a unit bearing
  (east, north) from the origin, and the sample's components along (m) and across (m) it: a
  sample at ``rr·e + cr·e⊥`` with ``e⊥ = (ey, −ex)``. Per-epoch objective: the frame is the
  sample's own bearing (``cr = 0``); accumulated objective: trajectory k's first-step bearing
  for every step (its information sums add up in one frame);
  ``tmean`` (H, 2): each step's mean sample, m;
- ``fixed`` (F, 2): lost drones, holding, m; ``obstacles`` (O, 3): x, y, radius, m;
  ``fence`` (V, 2): geofence polygon, m ((0, 2): none);
- ``cpar`` (11,): vmax, vmin, |Δv| max per tick (m/s), heading change max per tick (rad),
  min separation, comm range, standoff (m), and an axis-aligned box (x0, y0, x1, y1) inside
  the fence (x0 > x1: none); ``connected`` (bool): the comm constraint is a connected swarm
  (longest spanning-tree edge), else every drone's nearest neighbour;
- ``info`` (6,): κ²/σ0², α²/2, κ, 1/σ0², α/2 of the RSS model and 1/n (samples per tick);
  ``consts`` (7,) D: ``info[:5]``, 1, 0; ``alpha_mode`` (int): α when α ∈ {0, 1, 2, 3, 4},
  else -1 (0, 1, 2 avoid the power ``d^(α/2)``);
- ``unknown`` (bool): p0 unknown (Schur complement); ``single`` (bool): one live drone
  (f = 1 / (n · tr J), per-epoch objective only); ``accumulate`` (bool): the information of
  step h is ``prior + Σ_{h' ≤ h} J(p_h', s_h'k)`` (posterior objective) instead of
  ``J(p_h, s_hk)``; ``prior`` (6, K) D: the information already gathered, in ticks' worth, at
  each trajectory's first-step sample and in its frame — rows a, b, c (position block), J_pp,
  J_xp, J_yp (with p0 unknown) — read only when ``accumulate``; ``decay_w`` (H,): decay^h;
- ``new_places`` (bool): scale each drone-step's information by its shadowing weight
  (:func:`gcs_loc.planning.shadowing.step_weights`, computed by ``_step_weights``); ``shadow``
  (9,): σ_sh² (dB²), 1/d_c (1/m), n (samples per step), σ0² (dB²), α, the correlation's
  cutoff (in d_c), and the count grid's first node x0, y0 and spacing (m);
  ``grid`` (ny, nx): the gathered places' correlated sample count at the nodes
  (``count_grid_kernel``) — read only when ``new_places``;
- ``dt`` (s): tick; ``penalty_w``: m² per m of violation; ``cap`` (m²): per-sample cap of f;
  ``sing_rtol``: det < sing_rtol · tr²/4 is singular (f = cap);
- ``out`` (P,): written, the objective of each candidate, m²;
- scratch, per particle: ``w_pos`` (P, M, H, 2), ``w_posf`` (P, M, H, 2) D, ``w_scr``
  (P, 7, M), ``w_k`` (P, 11, K) D, ``w_tau`` (P, M, H) D (the steps' shadowing weights),
  ``w_xy`` (P, 2, M·H) (their positions, step-major).

Helpers (``inline="always"`` but ``_particle_cost``, which the entry points call)
--------------------------------------------------------------------------------
- ``sincos(x)``: (cos x, sin x) of a float64 |x| ≤ π, abs. error < 3e-11, no libm call;
- ``_motion_scalar(vx, vy, u0, u1, vmax, vmin, dv, dhead)``: the next velocity (m/s) of one
  drone, the scalar twin of ``motion_step``;
- ``_seg_dist``: distance (m) from point q to segment a-b; ``_path_d2``: squared closest
  approach (m²) of two drones flying straight segments in step;
- ``_fence_violation(x, y, fence)``: 0 inside the polygon, else distance to it (m);
- ``_violations(pos (M, H, 2), h, ...)``: summed violation (m) of one particle at step h;
- ``_group_weight`` / ``_grid_value`` / ``_step_weights``: the new-places objective's
  shadowing weights (the pair correlations by :func:`gcs_loc.numerics.fastmath.fast_exp`);
  ``count_grid_kernel`` (an entry point of its own) fills the count grid;
- ``_particle_cost(p, ...)``: the objective of particle p (the entry points' loop body).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from gcs_loc.numerics.fastmath import FASTMATH_FLAGS, fast_exp
from gcs_loc.planning.constraints import V_EPS_MPS

__all__ = ["cost_kernel_parallel", "cost_kernel_serial", "count_grid_kernel", "sincos"]

_FASTMATH = FASTMATH_FLAGS  # no nnan/ninf: inf is meaningful here
_JIT = {"cache": True, "error_model": "numpy", "fastmath": _FASTMATH, "nogil": True}


@nb.njit(inline="always", **_JIT)
def sincos(x):
    """(cos x, sin x) for |x| ≤ π by Taylor series at x/2 and the double-angle formulas.

    Abs. error < 3e-11 (tested); no libm call, so the rollout stays cheap without SVML.
    """
    y = 0.5 * x
    y2 = y * y
    s = y * (1.0 + y2 * (-1.0 / 6.0 + y2 * (1.0 / 120.0 + y2 * (-1.0 / 5040.0 + y2 * (
        1.0 / 362880.0 + y2 * (-1.0 / 39916800.0 + y2 * (1.0 / 6227020800.0 + y2 * (
            -1.0 / 1307674368000.0))))))))
    c = 1.0 + y2 * (-0.5 + y2 * (1.0 / 24.0 + y2 * (-1.0 / 720.0 + y2 * (1.0 / 40320.0 + y2 * (
        -1.0 / 3628800.0 + y2 * (1.0 / 479001600.0 + y2 * (-1.0 / 87178291200.0 + y2 * (
            1.0 / 20922789888000.0))))))))
    return 1.0 - 2.0 * s * s, 2.0 * s * c


@nb.njit(inline="always", **_JIT)
def _motion_scalar(vx, vy, u0, u1, vmax, vmin, dv, dhead):
    """Scalar twin of :func:`gcs_loc.planning.constraints.motion_step` (rotation form)."""
    u0 = min(max(u0, -1.0), 1.0)
    u1 = min(max(u1, -1.0), 1.0)
    speed = math.sqrt(vx * vx + vy * vy)
    if speed > 0.0:
        ct = vx / speed
        st = vy / speed
    else:
        ct = 1.0
        st = 0.0
    lim = dhead if speed > V_EPS_MPS else math.pi
    if speed > dv:
        lim = min(lim, math.asin(min(dv / speed, 1.0)))
    if vmin > 0.0:
        if speed < vmin - dv:
            lim = 0.0
        elif speed <= vmin + dv:
            arg = (vmin * vmin + speed * speed - dv * dv) / (2.0 * vmin * max(speed, 1e-300))
            lim = min(lim, math.acos(min(max(arg, -1.0), 1.0)))
    delta = u0 * lim
    cd, sn = sincos(delta)
    sd = speed * sn
    disc = math.sqrt(max(dv * dv - sd * sd, 0.0))
    s_lo = max(speed * cd - disc, 0.0)
    s_hi = speed * cd + disc
    lo = max(s_lo, vmin)
    hi = min(s_hi, vmax)
    if lo <= hi:
        s_new = lo + 0.5 * (u1 + 1.0) * (hi - lo)
    else:
        s_new = min(max(0.5 * (vmin + vmax), s_lo), s_hi)
    # heading theta + delta without atan2: rotate the unit heading by delta
    return s_new * (ct * cd - st * sn), s_new * (st * cd + ct * sn)


@nb.njit(inline="always", **_JIT)
def _seg_dist(ax, ay, bx, by, qx, qy):
    abx = bx - ax
    aby = by - ay
    den = abx * abx + aby * aby
    t = 0.0
    if den > 0.0:
        t = min(max(((qx - ax) * abx + (qy - ay) * aby) / den, 0.0), 1.0)
    rx = qx - ax - t * abx
    ry = qy - ay - t * aby
    return math.sqrt(rx * rx + ry * ry)


@nb.njit(inline="always", **_JIT)
def _path_d2(xi, yi, qx, qy, xj, yj, px, py):
    """Squared closest approach of drones i (q → (xi, yi)) and j (p → (xj, yj)) flying their
    straight segments in step: r(t) = r0 + t·dr, t = clip(−r0·dr / |dr|², 0, 1)."""
    r0x = qx - px
    r0y = qy - py
    drx = (xi - xj) - r0x
    dry = (yi - yj) - r0y
    a = r0x * drx + r0y * dry
    b = drx * drx + dry * dry
    t = min(max(-a / (b + 1e-12), 0.0), 1.0)
    # |r0 + t·dr|² = |r0|² + t (2 r0·dr + t |dr|²)
    return r0x * r0x + r0y * r0y + t * (2.0 * a + t * b)


@nb.njit(inline="always", **_JIT)
def _fence_violation(x, y, fence):
    nv = fence.shape[0]
    if nv == 0:
        return 0.0
    inside = False
    for i in range(nv):
        j = (i + 1) % nv
        ay, by = fence[i, 1], fence[j, 1]
        if (ay > y) != (by > y):
            ax, bx = fence[i, 0], fence[j, 0]
            if x < ax + (y - ay) * (bx - ax) / (by - ay):
                inside = not inside
    if inside:
        return 0.0
    best = np.inf
    for i in range(nv):
        j = (i + 1) % nv
        best = min(best, _seg_dist(fence[i, 0], fence[i, 1], fence[j, 0], fence[j, 1], x, y))
    return best


@nb.njit(inline="always", **_JIT)
def _violations(pos, h, pos0, fixed, obstacles, fence, tmean, cpar, connected, scratch):
    """Violation (m) of the positions at step h of one particle; pos (M, H, 2).

    Exact early-outs keep the large-M cost down: an obstacle is measured only when it is within
    its radius of the step's bounding box; the communication constraint is skipped when the
    swarm's bounding-box diagonal is within range (then every pair is, so every nearest
    neighbour and every spanning-tree edge is too); the separation pass over pairs is a
    branch-free sum over contiguous copies (vectorised) and sums violations only for a drone that has one.
    """
    m = pos.shape[0]
    minsep, comm, standoff = cpar[4], cpar[5], cpar[6]
    total = 0.0
    xmin = np.inf
    xmax = -np.inf
    ymin = np.inf
    ymax = -np.inf
    xs = scratch[3]
    ys = scratch[4]
    pxs = scratch[5]  # start of the step
    pys = scratch[6]
    for i in range(m):
        xi, yi = pos[i, h, 0], pos[i, h, 1]
        xs[i] = xi
        ys[i] = yi
        xmin = min(xmin, xi)
        xmax = max(xmax, xi)
        ymin = min(ymin, yi)
        ymax = max(ymax, yi)
        if h == 0:
            px, py = pos0[i, 0], pos0[i, 1]
        else:
            px, py = pos[i, h - 1, 0], pos[i, h - 1, 1]
        pxs[i] = px
        pys[i] = py
        sx0 = min(px, xi)
        sx1 = max(px, xi)
        sy0 = min(py, yi)
        sy1 = max(py, yi)
        for o in range(obstacles.shape[0]):
            ox, oy, r = obstacles[o, 0], obstacles[o, 1], obstacles[o, 2]
            if ox < sx0 - r or ox > sx1 + r or oy < sy0 - r or oy > sy1 + r:
                continue  # farther than r from the segment's bounding box: no violation
            d = _seg_dist(px, py, xi, yi, ox, oy)
            total += max(r - d, 0.0)
        if not (cpar[7] <= xi <= cpar[9] and cpar[8] <= yi <= cpar[10]):
            total += _fence_violation(xi, yi, fence)  # outside the fence's inner box
        if standoff > 0.0:
            d = math.sqrt((xi - tmean[h, 0]) ** 2 + (yi - tmean[h, 1]) ** 2)
            total += max(standoff - d, 0.0)
        for j in range(fixed.shape[0]):  # a lost drone holds: distance to its point
            d = _seg_dist(px, py, xi, yi, fixed[j, 0], fixed[j, 1])
            total += max(minsep - d, 0.0)
    if m < 2:
        return total
    # separation along the step (continuous time): each pair moves in step along straight
    # segments from the previous positions; its closest approach r0 + s·dr, s in [0, 1], must
    # keep the minimum separation — as the service's setpoint guard checks. A branch-free pass
    # per drone first; square roots only for a drone with a pair too close.
    minsep2 = minsep * minsep
    for i in range(m - 1):
        xi, yi, qx, qy = xs[i], ys[i], pxs[i], pys[i]
        close = 0.0
        for j in range(i + 1, m):  # branch-free over contiguous copies: vectorises
            close += max(minsep2 - _path_d2(xi, yi, qx, qy, xs[j], ys[j], pxs[j], pys[j]), 0.0)
        if close > 0.0:  # rare: some pair of drone i is too close somewhere along the step
            for j in range(i + 1, m):
                d2 = _path_d2(xi, yi, qx, qy, xs[j], ys[j], pxs[j], pys[j])
                if d2 < minsep2:
                    total += minsep - math.sqrt(max(d2, 0.0))  # d2 may round below 0
    if (xmax - xmin) ** 2 + (ymax - ymin) ** 2 <= comm * comm:
        return total  # every pair within range: both communication modes hold
    if not connected:
        near2 = scratch[0]
        for i in range(m):
            near2[i] = np.inf
        for i in range(m):
            xi, yi = pos[i, h, 0], pos[i, h, 1]
            for j in range(i + 1, m):
                d2 = (xi - pos[j, h, 0]) ** 2 + (yi - pos[j, h, 1]) ** 2
                near2[i] = min(near2[i], d2)
                near2[j] = min(near2[j], d2)
        comm2 = comm * comm
        for i in range(m):
            if near2[i] > comm2:
                total += math.sqrt(near2[i]) - comm
        return total
    # Prim's minimum spanning tree: the longest edge must be within range
    best = scratch[1]
    used = scratch[2]
    for j in range(m):
        best[j] = math.sqrt((pos[0, h, 0] - pos[j, h, 0]) ** 2 + (pos[0, h, 1] - pos[j, h, 1]) ** 2)
        used[j] = 0.0
    used[0] = 1.0
    longest = 0.0
    for _ in range(m - 1):
        jb = -1
        dbest = np.inf
        for j in range(m):
            if used[j] == 0.0 and best[j] < dbest:
                dbest = best[j]
                jb = j
        longest = max(longest, dbest)
        used[jb] = 1.0
        for j in range(m):
            d = math.sqrt((pos[jb, h, 0] - pos[j, h, 0]) ** 2 + (pos[jb, h, 1] - pos[j, h, 1]) ** 2)
            best[j] = min(best[j], d)
    total += max(longest - comm, 0.0)
    return total


@nb.njit(inline="always", **_JIT)
def _group_weight(n_prev, n, var, var_sh):
    """Scalar twin of :func:`gcs_loc.rss.shadowing.group_weight` (n > 0)."""
    tot = n_prev + n
    info = tot / (var + tot * var_sh) - n_prev / (var + n_prev * var_sh)
    return min(1.0, info * var / n)


@nb.njit(**_JIT)
def count_grid_kernel(places, x0, y0, cell, inv_dc, cutoff, grid):
    """The gathered places' correlated sample count at every grid node, into ``grid``
    (ny, nx), zeroed first: ``Σ_g n_g exp(−Δ/d_c)`` over the places (G, 3: x, y (m), n_g) closer
    than ``cutoff`` (m); node (j, i) is at ``(x0 + i·cell, y0 + j·cell)``
    (:class:`gcs_loc.planning.shadowing.CountField`)."""
    ny, nx = grid.shape
    grid[:, :] = 0.0
    reach = int(math.ceil(cutoff / cell))
    cut2 = cutoff * cutoff
    for g in range(places.shape[0]):
        px = places[g, 0]
        py = places[g, 1]
        ng = places[g, 2]
        ci = int(math.floor((px - x0) / cell))
        cj = int(math.floor((py - y0) / cell))
        for j in range(max(0, cj - reach), min(ny, cj + reach + 2)):
            dy = y0 + j * cell - py
            for i in range(max(0, ci - reach), min(nx, ci + reach + 2)):
                dx = x0 + i * cell - px
                d2 = dx * dx + dy * dy
                if d2 < cut2:
                    grid[j, i] += ng * math.exp(-math.sqrt(d2) * inv_dc)


@nb.njit(inline="always", **_JIT)
def _grid_value(grid, x0, y0, cell, x, y):
    """Bilinear value of ``grid`` at (x, y) (the twin of ``CountField.__call__``)."""
    ny, nx = grid.shape
    fx = (x - x0) / cell
    fy = (y - y0) / cell
    ix = min(max(int(math.floor(fx)), 0), nx - 2)
    iy = min(max(int(math.floor(fy)), 0), ny - 2)
    tx = min(max(fx - ix, 0.0), 1.0)
    ty = min(max(fy - iy, 0.0), 1.0)
    return ((1.0 - ty) * ((1.0 - tx) * grid[iy, ix] + tx * grid[iy, ix + 1])
            + ty * ((1.0 - tx) * grid[iy + 1, ix] + tx * grid[iy + 1, ix + 1]))


@nb.njit(**_JIT)
def _step_weights(pos, alt2, tmean, grid, shadow, tau, xs, ys):
    """New-places objective: each drone-step's shadowing weight of one particle, into ``tau``
    (M, H) — the twin of :func:`gcs_loc.planning.shadowing.step_weights` (module docstring).
    ``xs``, ``ys`` (M·H,): scratch, the steps' positions step-major (the steps before step k
    are then the first k, one contiguous, branch-free loop)."""
    var_sh, inv_dc, n, s0sq, alpha, cutoff = (shadow[0], shadow[1], shadow[2], shadow[3],
                                               shadow[4], shadow[5])
    gx0, gy0, gcell = shadow[6], shadow[7], shadow[8]
    m, h_count, _ = pos.shape
    for h in range(h_count):
        for i in range(m):
            xs[h * m + i] = pos[i, h, 0]
            ys[h * m + i] = pos[i, h, 1]
    for k in range(m * h_count):
        h = k // m
        i = k - h * m
        x = xs[k]
        y = ys[k]
        near = 0.0
        for j in range(k):
            dx = x - xs[j]
            dy = y - ys[j]
            r = min(math.sqrt(dx * dx + dy * dy) * inv_dc, cutoff)
            e = fast_exp(-r)
            near += e if r < cutoff else 0.0
        n_prev = _grid_value(grid, gx0, gy0, gcell, x, y) + n * near
        tx = x - tmean[h, 0]
        ty = y - tmean[h, 1]
        d = math.sqrt(max(tx * tx + ty * ty + np.float64(alt2[i]), 1.0))
        tau[i, h] = _group_weight(n_prev, n, s0sq * d ** alpha, var_sh)


@nb.njit(**_JIT)
def _particle_cost(
    p, w_pos, w_posf, w_scr, w_k, w_tau, w_xy,
    u, pos0, vel0, alt2, rr, cr, ex, ey, tmean, fixed, obstacles, fence, cpar, connected,
    info, consts, alpha_mode, unknown, single, accumulate, prior, decay_w, new_places, shadow,
    grid, dt, penalty_w, cap, sing_rtol,
):  # fmt: skip
    """Objective of particle p (everything in the module docstring, for one row of u)."""
    p_count, m, h_count, _ = u.shape
    k_count = rr.shape[1]
    inv_n = info[5]
    k32 = consts[0]
    ha32 = consts[1]
    kp32 = consts[2]
    is32 = consts[3]
    hal32 = consts[4]
    one = consts[5]
    zero = consts[6]
    pos = w_pos[p]
    posf = w_posf[p]
    scratch = w_scr[p]
    kb = w_k[p]
    acc_a, acc_b, acc_c, acc_p, acc_x, acc_y = kb[0], kb[1], kb[2], kb[3], kb[4], kb[5]
    tdx, tdy, tdd, tdc, tq = kb[6], kb[7], kb[8], kb[9], kb[10]
    # rollout (float64), step-major: consecutive motion steps belong to different drones and
    # are independent, so the CPU overlaps them (drone-major, each step waited for the previous
    # one's sqrt/asin/division chain); the state lives in the scratch rows until the penalties
    rvx, rvy, rx, ry = scratch[0], scratch[1], scratch[2], scratch[3]
    for i in range(m):
        rvx[i] = vel0[i, 0]
        rvy[i] = vel0[i, 1]
        rx[i] = pos0[i, 0]
        ry[i] = pos0[i, 1]
    for h in range(h_count):
        for i in range(m):
            vx, vy = _motion_scalar(
                rvx[i], rvy[i], u[p, i, h, 0], u[p, i, h, 1], cpar[0], cpar[1], cpar[2], cpar[3]
            )
            x = rx[i] + vx * dt
            y = ry[i] + vy * dt
            rvx[i] = vx
            rvy[i] = vy
            rx[i] = x
            ry[i] = y
            pos[i, h, 0] = x
            pos[i, h, 1] = y
            posf[i, h, 0] = x
            posf[i, h, 1] = y
    tau = w_tau[p]
    if new_places:
        _step_weights(pos, alt2, tmean, grid, shadow, tau, w_xy[p, 0], w_xy[p, 1])
    total = 0.0
    for h in range(h_count):
        if not accumulate:
            kb[:6] = zero
        elif h == 0:
            kb[:6] = prior
        for i in range(m):
            ux = posf[i, h, 0]
            uy = posf[i, h, 1]
            a2 = alt2[i]
            tw = tau[i, h] if new_places else one
            if alpha_mode == 1 and not unknown:
                # the common case (alpha = 1, known p0) in one fused, branch-free loop
                rr_h = rr[h]
                cr_h = cr[h]
                ex_h = ex[h]
                ey_h = ey[h]
                for k in range(k_count):
                    dx = rr_h[k] - (ex_h[k] * ux + ey_h[k] * uy)
                    dy = ey_h[k] * ux - ex_h[k] * uy - cr_h[k]
                    dd = dx * dx + dy * dy + a2
                    dc = max(dd, one)
                    w = tw * (k32 / math.sqrt(dc) + ha32) / (dc * dc)
                    w = zero if dd < one else w
                    wx = w * dx
                    acc_a[k] += wx * dx
                    acc_b[k] += wx * dy
                    acc_c[k] += w * dy * dy
                continue
            # general case: each loop below is branch-free so that it vectorises
            for k in range(k_count):
                # range components along / across the bearing from the swarm's centre to the
                # sample: the 2x2 sums then stay well conditioned (no ac - b² cancellation)
                dx = rr[h, k] - (ex[h, k] * ux + ey[h, k] * uy)
                dy = ey[h, k] * ux - ex[h, k] * uy - cr[h, k]
                dd = dx * dx + dy * dy + a2
                tdx[k] = dx
                tdy[k] = dy
                tdd[k] = dd
                tdc[k] = max(dd, one)
            if alpha_mode == 1:
                for k in range(k_count):
                    tq[k] = math.sqrt(tdc[k])
            elif alpha_mode == 0:
                for k in range(k_count):
                    tq[k] = one
            elif alpha_mode == 2:
                for k in range(k_count):
                    tq[k] = tdc[k]
            else:
                for k in range(k_count):
                    tq[k] = tdc[k] ** hal32
            for k in range(k_count):
                dc = tdc[k]
                w = tw * (k32 / tq[k] + ha32) / (dc * dc)
                w = zero if tdd[k] < one else w
                wx = w * tdx[k]
                acc_a[k] += wx * tdx[k]
                acc_b[k] += wx * tdy[k]
                acc_c[k] += w * tdy[k] * tdy[k]
            if unknown:
                for k in range(k_count):
                    iv = tw * is32 / tq[k]
                    acc_p[k] += iv
                    t = kp32 * iv / tdc[k]
                    t = zero if tdd[k] < one else t
                    acc_x[k] -= t * tdx[k]
                    acc_y[k] -= t * tdy[k]
        fsum = 0.0
        for k in range(k_count):
            a = np.float64(acc_a[k])
            b = np.float64(acc_b[k])
            c = np.float64(acc_c[k])
            if unknown:
                jp = np.float64(acc_p[k])
                if jp > 0.0:
                    bx = np.float64(acc_x[k])
                    by = np.float64(acc_y[k])
                    a -= bx * bx / jp
                    b -= bx * by / jp
                    c -= by * by / jp
            tr = a + c
            if single and not accumulate:
                f = inv_n / tr if tr > 0.0 else cap
            else:
                det = a * c - b * b
                if det > sing_rtol * 0.25 * tr * tr and tr > 0.0:
                    f = tr / det * inv_n
                else:
                    f = cap
            fsum += min(f, cap)
        total += decay_w[h] * fsum / k_count
        if penalty_w != 0.0:
            total += penalty_w * _violations(
                pos, h, pos0, fixed, obstacles, fence, tmean, cpar, connected, scratch
            )
    return total


@nb.njit(parallel=True, **_JIT)
def cost_kernel_parallel(
    u, pos0, vel0, alt2, rr, cr, ex, ey, tmean, fixed, obstacles, fence, cpar, connected,
    info, consts, alpha_mode, unknown, single, accumulate, prior, decay_w, new_places, shadow,
    grid, dt, penalty_w, cap, sing_rtol, out, w_pos, w_posf, w_scr, w_k, w_tau, w_xy,
):  # fmt: skip
    for p in nb.prange(u.shape[0]):
        out[p] = _particle_cost(
            p, w_pos, w_posf, w_scr, w_k, w_tau, w_xy, u, pos0, vel0, alt2, rr, cr, ex, ey, tmean,
            fixed, obstacles, fence, cpar, connected, info, consts, alpha_mode, unknown, single,
            accumulate, prior, decay_w, new_places, shadow, grid, dt, penalty_w, cap,
            sing_rtol,
        )  # fmt: skip


@nb.njit(**_JIT)
def cost_kernel_serial(
    u, pos0, vel0, alt2, rr, cr, ex, ey, tmean, fixed, obstacles, fence, cpar, connected,
    info, consts, alpha_mode, unknown, single, accumulate, prior, decay_w, new_places, shadow,
    grid, dt, penalty_w, cap, sing_rtol, out, w_pos, w_posf, w_scr, w_k, w_tau, w_xy,
):  # fmt: skip
    for p in range(u.shape[0]):
        out[p] = _particle_cost(
            p, w_pos, w_posf, w_scr, w_k, w_tau, w_xy, u, pos0, vel0, alt2, rr, cr, ex, ey, tmean,
            fixed, obstacles, fence, cpar, connected, info, consts, alpha_mode, unknown, single,
            accumulate, prior, decay_w, new_places, shadow, grid, dt, penalty_w, cap,
            sing_rtol,
        )  # fmt: skip
