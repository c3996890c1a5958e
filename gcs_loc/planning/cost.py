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
- ``viol_h`` is the sum, in metres, of the separation and obstacle violations along the step
  from h−1 to h (continuous time: the drones' closest approach while they fly their straight
  segments in step, as the service's setpoint guard checks), and the communication, geofence
  and standoff violations at step h, weighted by ``W`` (m² per m).

Two implementations of the contract ``cost(candidates (P, M, H, 2), samples (H, K, 2)) -> (P,)``:
:class:`CrlbReferenceCost` (float64, loops, the RSS core's ``a_criterion``: obviously correct)
and :class:`CrlbNumbaCost` (one parallel numba kernel, float32 information sums with a float64
determinant, float64 rollout and penalties); tests hold them to 1e-5 relative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.errors import PlanningError
from gcs_loc.planning.constraints import (
    V_EPS_MPS,
    ConstraintArrays,
    comm_violation,
    geofence_violation,
    obstacle_violation,
    path_separation_violation,
    rollout,
    standoff_violation,
)
from gcs_loc.rss import LogDistanceRssModel
from gcs_loc.rss.model import SINGULAR_RTOL

__all__ = ["CostSpec", "CrlbReferenceCost", "CrlbNumbaCost", "CAP_M2", "check_samples"]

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
    """

    model: LogDistanceRssModel
    unknown_p0: bool
    n_per_tick: float
    decay: float
    dt_s: float
    constraints: ConstraintArrays
    penalty_weight: float = DEFAULT_PENALTY_WEIGHT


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


class _CostBase:
    """Shared state of a cost bound to one tick: the live drones' state and the lost ones."""

    def __init__(
        self,
        spec: CostSpec,
        pos0_m: ArrayLike,
        vel0_mps: ArrayLike,
        altitude_m: ArrayLike,
        fixed_m: ArrayLike | None = None,
    ):
        self.spec = spec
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
        for p in range(p_count):
            total = 0.0
            prev = self.pos0_m
            for h in range(h_count):
                uav = np.column_stack([pos[p, :, h], self.altitude_m])  # (M, 3)
                if m >= 2:
                    f = model.a_criterion(uav[None], s[h], unknown_p0=sp.unknown_p0) / sp.n_per_tick
                else:
                    j = model.fim(uav[None], s[h], unknown_p0=False)
                    f = 1.0 / (sp.n_per_tick * np.trace(j, axis1=-2, axis2=-1))
                f = np.minimum(np.nan_to_num(f, nan=CAP_M2, posinf=CAP_M2), CAP_M2)
                viol = (
                    path_separation_violation(prev, pos[p, :, h], c.min_separation_m,
                                              self.fixed_m)
                    + comm_violation(pos[p, :, h], c.comm_range_m, c.comm_connected)
                    + np.sum(geofence_violation(pos[p, :, h], c.fence_m))
                    + standoff_violation(pos[p, :, h], s[h].mean(axis=0), c.standoff_m)
                    + np.sum(obstacle_violation(prev, pos[p, :, h], c.obstacles_m))
                )
                total += sp.decay**h * float(np.mean(f)) + sp.penalty_weight * float(viol)
                prev = pos[p, :, h]
            out[p] = total
        return out


# -- the fast kernel -----------------------------------------------------------------------------
_FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}  # no nnan/ninf: inf is meaningful here
_JIT = {"cache": True, "error_model": "numpy", "fastmath": _FASTMATH, "nogil": True}


@nb.njit(inline="always", **_JIT)
def _sincos(x):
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
    cd, sn = _sincos(delta)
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


@nb.njit(**_JIT)
def _particle_cost(
    p, w_pos, w_posf, w_scr, w_k,
    u, pos0, vel0, alt2, rr, ex, ey, tmean, fixed, obstacles, fence, cpar, connected,
    info, consts, alpha_mode, unknown, single, decay_w, dt, penalty_w, cap, sing_rtol,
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
    total = 0.0
    for h in range(h_count):
        kb[:6] = zero
        for i in range(m):
            ux = posf[i, h, 0]
            uy = posf[i, h, 1]
            a2 = alt2[i]
            if alpha_mode == 1 and not unknown:
                # the common case (alpha = 1, known p0) in one fused, branch-free loop
                rr_h = rr[h]
                ex_h = ex[h]
                ey_h = ey[h]
                for k in range(k_count):
                    dx = rr_h[k] - (ex_h[k] * ux + ey_h[k] * uy)
                    dy = ey_h[k] * ux - ex_h[k] * uy
                    dd = dx * dx + dy * dy + a2
                    dc = max(dd, one)
                    w = (k32 / math.sqrt(dc) + ha32) / (dc * dc)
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
                dy = ey[h, k] * ux - ex[h, k] * uy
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
                w = (k32 / tq[k] + ha32) / (dc * dc)
                w = zero if tdd[k] < one else w
                wx = w * tdx[k]
                acc_a[k] += wx * tdx[k]
                acc_b[k] += wx * tdy[k]
                acc_c[k] += w * tdy[k] * tdy[k]
            if unknown:
                for k in range(k_count):
                    iv = is32 / tq[k]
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
            if single:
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
def _cost_kernel_parallel(
    u, pos0, vel0, alt2, rr, ex, ey, tmean, fixed, obstacles, fence, cpar, connected,
    info, consts, alpha_mode, unknown, single, decay_w, dt, penalty_w, cap, sing_rtol, out,
    w_pos, w_posf, w_scr, w_k,
):  # fmt: skip
    for p in nb.prange(u.shape[0]):
        out[p] = _particle_cost(
            p, w_pos, w_posf, w_scr, w_k, u, pos0, vel0, alt2, rr, ex, ey, tmean, fixed, obstacles, fence, cpar, connected,
            info, consts, alpha_mode, unknown, single, decay_w, dt, penalty_w, cap, sing_rtol,
        )  # fmt: skip


@nb.njit(**_JIT)
def _cost_kernel_serial(
    u, pos0, vel0, alt2, rr, ex, ey, tmean, fixed, obstacles, fence, cpar, connected,
    info, consts, alpha_mode, unknown, single, decay_w, dt, penalty_w, cap, sing_rtol, out,
    w_pos, w_posf, w_scr, w_k,
):  # fmt: skip
    for p in range(u.shape[0]):
        out[p] = _particle_cost(
            p, w_pos, w_posf, w_scr, w_k, u, pos0, vel0, alt2, rr, ex, ey, tmean, fixed, obstacles, fence, cpar, connected,
            info, consts, alpha_mode, unknown, single, decay_w, dt, penalty_w, cap, sing_rtol,
        )  # fmt: skip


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
        parallel: bool = True,
    ):
        super().__init__(spec, pos0_m, vel0_mps, altitude_m, fixed_m)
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
            ))  # fmt: skip
        return self._work[2]

    def _prepare(self, s: NDArray) -> tuple:
        """Per-sample arrays of the kernel (bearing frames), cached for repeated calls."""
        if self._prepared is not None and np.array_equal(self._prepared[0], s):
            return self._prepared[1]
        rel = s - self._origin
        rr = np.hypot(rel[..., 0], rel[..., 1])
        safe = np.where(rr > 0, rr, 1.0)
        ex = np.ascontiguousarray(np.where(rr > 0, rel[..., 0] / safe, 1.0), dtype=self._dtype)
        ey = np.ascontiguousarray(np.where(rr > 0, rel[..., 1] / safe, 0.0), dtype=self._dtype)
        rr = np.ascontiguousarray(rr, dtype=self._dtype)
        tmean = np.ascontiguousarray(rel.mean(axis=1))
        decay_w = self.spec.decay ** np.arange(s.shape[0], dtype=np.float64)
        arrays = (rr, ex, ey, tmean, decay_w)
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
        rr, ex, ey, tmean, decay_w = arrays
        self._k = k
        out = np.empty(u.shape[0])
        kernel = _cost_kernel_parallel if self.parallel else _cost_kernel_serial
        kernel(
            u, self._pos0, self._vel0, self._alt2, rr, ex, ey, tmean,
            self._fixed, self._obstacles, self._fence, self._cpar,
            bool(self.spec.constraints.comm_connected), self._info, self._consts, self._alpha_mode,
            bool(self.spec.unknown_p0), self._single, decay_w, float(self.spec.dt_s),
            float(self.spec.penalty_weight), CAP_M2, self._sing_rtol, out, *self._workspace(u.shape),
        )  # fmt: skip
        return out
