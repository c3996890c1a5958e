"""Constraints of paper §5.2: the motion map that satisfies the kinematic ones by construction,
and vectorised violation measures (metres) for the spatial ones.

Parametrisation (``docs/planner.md``): the decision variable of drone m at step h is a pair
``u = (u_turn, u_speed)`` in ``[-1, 1]²``. Given the current velocity ``v`` (speed ``s``), the new
velocity is ``w = s' (cos(θ + δ), sin(θ + δ))`` with ``δ = u_turn · δ_lim`` and ``s'`` the point
``(u_speed + 1)/2`` of the way along the interval of speeds that keeps ``|w − v| ≤ dvmax`` and
``vmin ≤ |w| ≤ vmax``. ``δ_lim`` is the largest turn for which that interval is not empty, capped
at ``dheading_max``. So every candidate satisfies the motion constraints (|Δv|, speed band,
heading change) exactly; separation, communication, obstacles, geofence and standoff are
penalised in the cost and checked on the returned step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.errors import PlanningError

__all__ = [
    "ConstraintArrays",
    "V_EPS_MPS",
    "TOL_M",
    "motion_step",
    "rollout",
    "path_separation_violation",
    "pair_path_min_distance",
    "comm_violation",
    "obstacle_violation",
    "geofence_violation",
    "standoff_violation",
    "motion_violations",
    "check_positions",
]

# Below this speed a drone has no heading: the heading-change limit does not apply.
V_EPS_MPS = 1e-3
# Tolerance of the checks (metres, and m/s for speeds): rounding, not slack.
TOL_M = 1e-6


@dataclass(frozen=True)
class ConstraintArrays:
    """The mission's constraints as plain numbers and arrays (SI units).

    Attributes
    ----------
    obstacles_m : ndarray, shape (O, 3)
        ``(x, y, radius + margin)`` of each circular no-fly zone.
    fence_m : ndarray, shape (V, 2)
        Geofence polygon vertices (V = 0: no geofence).
    """

    vmax_mps: float
    vmin_mps: float
    dvmax_mps: float
    dheading_max_rad: float
    min_separation_m: float
    comm_range_m: float
    comm_connected: bool
    standoff_m: float
    obstacles_m: NDArray[np.float64]
    fence_m: NDArray[np.float64]

    @classmethod
    def from_mission(cls, c) -> ConstraintArrays:
        """Build from a :class:`gcs_loc.mission.Constraints`."""
        obs = np.array(
            [[o.x_m, o.y_m, o.radius_m + c.obstacle_margin_m] for o in c.obstacles],
            dtype=np.float64,
        ).reshape(-1, 3)
        fence = np.array(c.geofence if c.geofence is not None else [], dtype=np.float64)
        return cls(
            vmax_mps=float(c.vmax_mps),
            vmin_mps=float(c.vmin_mps),
            dvmax_mps=float(c.dvmax_mps),
            dheading_max_rad=float(np.deg2rad(c.dheading_max_deg)),
            min_separation_m=float(c.min_separation_m),
            comm_range_m=float(c.comm_range_m),
            comm_connected=c.comm_mode == "connected",
            standoff_m=float(c.standoff_m),
            obstacles_m=obs,
            fence_m=fence.reshape(-1, 2),
        )


# -- motion: satisfied by construction ---------------------------------------------------------
def turn_limit_rad(speed: NDArray, c: ConstraintArrays) -> NDArray:
    """Largest heading change δ_lim (rad) that leaves a feasible speed, for current ``speed``."""
    dv, vmin = c.dvmax_mps, c.vmin_mps
    lim = np.where(speed > V_EPS_MPS, c.dheading_max_rad, np.pi)
    # the disc |w - v| <= dv seen from the origin: |δ| <= asin(dv / s) when s > dv
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        disk = np.where(speed > dv, np.arcsin(np.clip(dv / np.maximum(speed, 1e-300), 0, 1)), np.pi)
        lim = np.minimum(lim, disk)
        if vmin > 0:
            # the ray must still reach |w| >= vmin inside the disc
            arg = (vmin * vmin + speed * speed - dv * dv) / (2.0 * vmin * np.maximum(speed, 1e-300))
            vlim = np.where(
                speed > vmin + dv, np.pi, np.where(speed < vmin - dv, 0.0, np.arccos(np.clip(arg, -1, 1)))
            )
            lim = np.minimum(lim, vlim)
    return lim


def motion_step(v_mps: ArrayLike, u: ArrayLike, c: ConstraintArrays) -> NDArray[np.float64]:
    """Map controls to the next velocity (the motion constraints hold by construction).

    Parameters
    ----------
    v_mps : array_like, shape (..., 2)
        Current velocities.
    u : array_like, shape (..., 2)
        ``(u_turn, u_speed)``, clipped to ``[-1, 1]``.

    Returns
    -------
    ndarray, shape (..., 2)
        New velocities, m/s.
    """
    v = np.asarray(v_mps, dtype=np.float64)
    uu = np.clip(np.asarray(u, dtype=np.float64), -1.0, 1.0)
    speed = np.hypot(v[..., 0], v[..., 1])
    # at rest the heading is 0 (as in the kernel): atan2(-0, -0) = -π would flip the turn
    theta = np.where(speed > 0.0, np.arctan2(v[..., 1], v[..., 0]), 0.0)
    delta = uu[..., 0] * turn_limit_rad(speed, c)
    cd = np.cos(delta)
    disc = np.sqrt(np.maximum(c.dvmax_mps**2 - (speed * np.sin(delta)) ** 2, 0.0))
    s_lo = np.maximum(speed * cd - disc, 0.0)
    s_hi = speed * cd + disc
    lo = np.maximum(s_lo, c.vmin_mps)
    hi = np.minimum(s_hi, c.vmax_mps)
    frac = 0.5 * (uu[..., 1] + 1.0)
    # empty band (a start outside the speed limits): the reachable speed closest to the band
    s_new = np.where(
        lo <= hi, lo + frac * (hi - lo), np.clip(0.5 * (c.vmin_mps + c.vmax_mps), s_lo, s_hi)
    )
    phi = theta + delta
    return np.stack([s_new * np.cos(phi), s_new * np.sin(phi)], axis=-1)


def rollout(
    u: ArrayLike, pos0_m: ArrayLike, vel0_mps: ArrayLike, dt_s: float, c: ConstraintArrays
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Roll the drones forward: ``v ← map(v, u_h)``, ``p ← p + v·dt``.

    Parameters
    ----------
    u : array_like, shape (P, M, H, 2)
    pos0_m, vel0_mps : array_like, shape (M, 2)
    dt_s : float

    Returns
    -------
    pos_m : ndarray, shape (P, M, H, 2)
        Positions after each step.
    vel_mps : ndarray, shape (P, M, H, 2)
        Velocities held during each step.
    """
    uu = np.asarray(u, dtype=np.float64)
    p_count, m, h_count, _ = uu.shape
    pos = np.empty_like(uu)
    vel = np.empty_like(uu)
    p = np.broadcast_to(np.asarray(pos0_m, dtype=np.float64), (p_count, m, 2))
    v = np.broadcast_to(np.asarray(vel0_mps, dtype=np.float64), (p_count, m, 2))
    for h in range(h_count):  # the horizon is sequential; everything else is one array op
        v = motion_step(v, uu[:, :, h], c)
        p = p + v * dt_s
        pos[:, :, h] = p
        vel[:, :, h] = v
    return pos, vel


def motion_violations(v_prev: NDArray, v_new: NDArray, c: ConstraintArrays) -> list[str]:
    """Motion constraints of one step for each drone, as sentences (empty: satisfied).

    ``v_prev``, ``v_new``: shape (M, 2), m/s.
    """
    out = []
    tol = 1e-6
    dv = np.hypot(*(v_new - v_prev).T)
    s_prev = np.hypot(*v_prev.T)
    s_new = np.hypot(*v_new.T)
    for i in np.flatnonzero(dv > c.dvmax_mps * (1 + tol) + tol):
        out.append(f"drone {i}: |dv| {dv[i]:.3f} m/s exceeds {c.dvmax_mps:.3f}")
    for i in np.flatnonzero(s_new > c.vmax_mps * (1 + tol) + tol):
        out.append(f"drone {i}: speed {s_new[i]:.3f} m/s exceeds vmax {c.vmax_mps:.3f}")
    for i in np.flatnonzero(s_new < c.vmin_mps * (1 - tol) - tol):
        out.append(f"drone {i}: speed {s_new[i]:.3f} m/s below vmin {c.vmin_mps:.3f}")
    turn = np.abs(
        np.angle(np.exp(1j * (np.arctan2(v_new[:, 1], v_new[:, 0]) - np.arctan2(v_prev[:, 1], v_prev[:, 0]))))
    )
    moving = (s_prev > V_EPS_MPS) & (s_new > V_EPS_MPS)
    for i in np.flatnonzero(moving & (turn > c.dheading_max_rad * (1 + tol) + tol)):
        out.append(
            f"drone {i}: heading change {np.rad2deg(turn[i]):.2f} deg exceeds "
            f"{np.rad2deg(c.dheading_max_rad):.2f}"
        )
    return out


# -- spatial constraints: violation in metres, vectorised over a batch --------------------------
def _pairwise(pos: NDArray) -> NDArray:
    d = pos[..., :, None, :] - pos[..., None, :, :]
    return np.sqrt(np.sum(d * d, axis=-1))


def pair_path_min_distance(prev_m: NDArray, next_m: NDArray) -> NDArray[np.float64]:
    """Closest approach of every pair of drones flying straight, in step, from ``prev_m`` to
    ``next_m`` over the same time.

    With ``r(s) = r0 + s·(r1 − r0)``, ``r0``/``r1`` the pair's offsets at the start and end,
    the minimum over ``s ∈ [0, 1]`` is at ``s* = clip(−r0·dr / |dr|², 0, 1)``.

    Parameters
    ----------
    prev_m, next_m : ndarray, shape (..., M, 2)

    Returns
    -------
    ndarray, shape (..., M, M)
        Symmetric, zero diagonal, metres.
    """
    r0 = prev_m[..., :, None, :] - prev_m[..., None, :, :]
    dr = (next_m[..., :, None, :] - next_m[..., None, :, :]) - r0
    den = np.sum(dr * dr, axis=-1)
    s = np.clip(-np.sum(r0 * dr, axis=-1) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    closest = r0 + s[..., None] * dr
    return np.sqrt(np.sum(closest * closest, axis=-1))


def path_separation_violation(
    prev_m: NDArray, next_m: NDArray, min_sep_m: float, fixed_m: NDArray | None = None,
    allow_opening: bool = True,
) -> NDArray:
    """Σ over pairs of ``max(0, min(min_sep, d0) − closest approach)`` along one step
    (continuous time), ``d0`` the pair's distance at the start.

    A pair that starts closer than ``min_sep`` (a drone that left the plan hovers near one
    that is in it, a drone came back from a fault) violates only if the step brings it closer
    still: without that, every step of such a pair — holding included — would violate, and the
    plan could never open the gap again.

    Parameters
    ----------
    prev_m, next_m : ndarray, shape (..., M, 2)
        Positions at the start and the end of the step.
    fixed_m : ndarray, shape (L, 2), optional
        Drones outside the plan (they hold): distance from each moving drone's segment to
        each point.
    allow_opening : bool
        False: the plain ``max(0, min_sep − closest approach)`` whatever the start distance
        (the planner's soft penalty over the horizon, which pushes a close pair apart; its
        numba kernel computes the same).

    Returns
    -------
    ndarray, shape (...)
        Metres; at least the same sum of the distances at ``next_m`` (the end is on the path)
        for the pairs that start at least ``min_sep`` apart.
    """
    m = next_m.shape[-2]
    iu = np.triu_indices(m, 1)
    d = pair_path_min_distance(prev_m, next_m)[..., iu[0], iu[1]]
    d0 = _pairwise(prev_m)[..., iu[0], iu[1]] if allow_opening else np.inf
    out = np.sum(np.maximum(np.minimum(min_sep_m, d0) - d, 0.0), axis=-1)
    if fixed_m is not None and len(fixed_m):
        a = prev_m[..., :, None, :]
        ab = next_m[..., :, None, :] - a
        den = np.sum(ab * ab, axis=-1)
        t = np.clip(np.sum((fixed_m - a) * ab, axis=-1) / np.where(den > 0, den, 1.0), 0.0, 1.0)
        r = fixed_m - a - t[..., None] * ab
        dist = np.sqrt(np.sum(r * r, axis=-1))
        start = np.sqrt(np.sum((fixed_m - a) ** 2, axis=-1)) if allow_opening else np.inf
        out = out + np.sum(np.maximum(np.minimum(min_sep_m, start) - dist, 0.0), axis=(-1, -2))
    return out


def _mst_max_edge(dist: NDArray) -> NDArray:
    """Longest edge of the minimum spanning tree (Prim), batched: dist (..., M, M) -> (...)."""
    m = dist.shape[-1]
    batch = dist.shape[:-2]
    in_tree = np.zeros(batch + (m,), dtype=bool)
    in_tree[..., 0] = True
    best = dist[..., 0, :].copy()
    longest = np.zeros(batch)
    for _ in range(m - 1):  # M-1 growth steps of Prim's algorithm, each vectorised over the batch
        cand = np.where(in_tree, np.inf, best)
        j = np.argmin(cand, axis=-1)
        dj = np.take_along_axis(cand, j[..., None], -1)[..., 0]
        longest = np.maximum(longest, dj)
        np.put_along_axis(in_tree, j[..., None], True, -1)
        best = np.minimum(best, np.take_along_axis(dist, j[..., None, None], -2)[..., 0, :])
    return longest


def comm_violation(pos_m: NDArray, comm_range_m: float, connected: bool) -> NDArray:
    """Communication violation (m): 0 when satisfied.

    ``any``: Σ over drones of ``max(0, nearest-neighbour distance − range)``; ``connected``: the
    excess of the longest minimum-spanning-tree edge over the range (the swarm graph with edges
    ≤ range is connected iff that edge ≤ range). Fewer than two drones: no constraint.

    Parameters
    ----------
    pos_m : ndarray, shape (..., M, 2)

    Returns
    -------
    ndarray, shape (...)
    """
    m = pos_m.shape[-2]
    if m < 2:
        return np.zeros(pos_m.shape[:-2])
    dist = _pairwise(pos_m)
    if connected:
        return np.maximum(_mst_max_edge(dist) - comm_range_m, 0.0)
    dist = dist + np.diag(np.full(m, np.inf))
    return np.sum(np.maximum(np.min(dist, axis=-1) - comm_range_m, 0.0), axis=-1)


def _segment_point_distance(a: NDArray, b: NDArray, q: NDArray) -> NDArray:
    """Distance from points q (..., 2) to segments a→b (..., 2) (broadcasting)."""
    ab = b - a
    aq = q - a
    den = np.sum(ab * ab, axis=-1)
    t = np.clip(np.sum(aq * ab, axis=-1) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    t = np.where(den > 0, t, 0.0)
    r = aq - t[..., None] * ab
    return np.sqrt(np.sum(r * r, axis=-1))


def obstacle_violation(start_m: NDArray, end_m: NDArray, obstacles_m: NDArray) -> NDArray:
    """Σ over obstacles of ``max(0, radius+margin − distance(segment start→end, centre))``.

    Parameters
    ----------
    start_m, end_m : ndarray, shape (..., 2)
    obstacles_m : ndarray, shape (O, 3)

    Returns
    -------
    ndarray, shape (...)
    """
    if len(obstacles_m) == 0:
        return np.zeros(np.broadcast_shapes(start_m.shape, end_m.shape)[:-1])
    d = _segment_point_distance(start_m[..., None, :], end_m[..., None, :], obstacles_m[:, :2])
    return np.sum(np.maximum(obstacles_m[:, 2] - d, 0.0), axis=-1)


def geofence_violation(pos_m: NDArray, fence_m: NDArray) -> NDArray:
    """Distance (m) outside the geofence polygon (0 inside or on it; no fence: 0).

    Parameters
    ----------
    pos_m : ndarray, shape (..., 2)
    fence_m : ndarray, shape (V, 2)

    Returns
    -------
    ndarray, shape (...)
    """
    if len(fence_m) == 0:
        return np.zeros(pos_m.shape[:-1])
    a = fence_m
    b = np.roll(fence_m, -1, axis=0)
    x = pos_m[..., None, 0]
    y = pos_m[..., None, 1]
    crosses = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    inside = np.sum(crosses & (x < xint), axis=-1) % 2 == 1
    edge = np.min(_segment_point_distance(a, b, pos_m[..., None, :]), axis=-1)
    return np.where(inside, 0.0, edge)


def standoff_violation(pos_m: NDArray, target_m: NDArray, standoff_m: float) -> NDArray:
    """Σ over drones of ``max(0, standoff − horizontal distance to target)``.

    ``pos_m`` (..., M, 2), ``target_m`` (..., 2) -> (...).
    """
    if standoff_m <= 0:
        return np.zeros(pos_m.shape[:-2])
    d = np.sqrt(np.sum((pos_m - target_m[..., None, :]) ** 2, axis=-1))
    return np.sum(np.maximum(standoff_m - d, 0.0), axis=-1)


# -- the service's pre-send check ---------------------------------------------------------------
def check_positions(prev_pos_m: ArrayLike, next_pos_m: ArrayLike, constraints, alive: ArrayLike) -> list[str]:
    """Check a step before it is sent: geofence, obstacles and separation (along the segments).

    Parameters
    ----------
    prev_pos_m, next_pos_m : array_like, shape (M, 2)
        Positions now and commanded for the end of the tick, local metres.
    constraints : gcs_loc.mission.Constraints or ConstraintArrays
    alive : array_like of bool, shape (M,)
        Drones outside the plan hold at ``prev_pos_m``: the separation is checked along every
        live drone's straight segment (continuous time, the pair flying in step) against them
        too. A pair that starts closer than ``min_separation_m`` passes when the step does not
        bring it closer (it may open the gap; holding keeps it).

    Returns
    -------
    list of str
        One sentence per violation; empty when the step is safe.
    """
    c = constraints if isinstance(constraints, ConstraintArrays) else ConstraintArrays.from_mission(constraints)
    prev = np.asarray(prev_pos_m, dtype=np.float64)
    nxt = np.asarray(next_pos_m, dtype=np.float64)
    live = np.asarray(alive, dtype=bool)
    if prev.shape != nxt.shape or prev.ndim != 2 or prev.shape[1] != 2 or live.shape != prev.shape[:1]:
        raise PlanningError(
            f"check_positions needs prev/next (M, 2) and alive (M,), got {prev.shape}, {nxt.shape}, {live.shape}"
        )
    if not (np.all(np.isfinite(prev)) and np.all(np.isfinite(nxt))):
        return ["positions are not finite"]
    out = []
    idx = np.flatnonzero(live)
    fence = geofence_violation(nxt[idx], c.fence_m)
    for i, v in zip(idx, fence, strict=True):
        if v > TOL_M:
            out.append(f"drone {i}: {v:.2f} m outside the geofence")
    for i in idx:
        for o in c.obstacles_m:
            d = float(_segment_point_distance(prev[i], nxt[i], o[:2]))
            if d < o[2] - TOL_M:
                out.append(
                    f"drone {i}: passes {d:.1f} m from the obstacle at ({o[0]:.0f}, {o[1]:.0f}) m, "
                    f"closer than {o[2]:.1f} m"
                )
    # separation along the step (a drone outside the plan holds at its position); a pair
    # already closer than the minimum may open the gap, not close it further
    d = pair_path_min_distance(prev, np.where(live[:, None], nxt, prev))
    d0 = _pairwise(prev)
    for i in range(len(nxt)):
        for j in range(i + 1, len(nxt)):
            if not (live[i] or live[j]):
                continue
            if d0[i, j] < c.min_separation_m:
                if d[i, j] < d0[i, j] - TOL_M:
                    out.append(
                        f"drones {i} and {j}, {d0[i, j]:.1f} m apart (minimum "
                        f"{c.min_separation_m:.1f} m), would close to {d[i, j]:.1f} m"
                    )
            elif d[i, j] < c.min_separation_m - TOL_M:
                out.append(
                    f"the paths of drones {i} and {j} pass {d[i, j]:.1f} m apart "
                    f"(minimum {c.min_separation_m:.1f} m)"
                )
    return out
