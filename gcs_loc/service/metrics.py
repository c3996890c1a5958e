"""Mission figures computed from the drones' reported positions and the per-tick errors.

Everything here is pure and vectorised; :class:`SummaryAccumulator` gathers tick by tick what
``summary.json`` (``docs/contracts.md`` §5.4) reports.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.mission import Constraints

__all__ = [
    "pairwise_min_separation_m",
    "connected_fraction",
    "inside_polygon",
    "count_violations",
    "SummaryAccumulator",
]


def pairwise_min_separation_m(pos_m: ArrayLike) -> float:
    """Smallest distance between two drones at the same instant.

    Parameters
    ----------
    pos_m : array_like, shape (M, T, D)
        Positions of M drones at T common instants (NaN where unknown), metres.

    Returns
    -------
    float
        The minimum over instants and pairs (inf when no instant has two known drones).
    """
    p = np.asarray(pos_m, dtype=np.float64)
    m = p.shape[0]
    if m < 2:
        return float("inf")
    d = np.linalg.norm(p[:, None] - p[None, :], axis=-1)  # (M, M, T)
    iu = np.triu_indices(m, 1)
    d = d[iu]
    d = d[np.isfinite(d)]
    return float(d.min()) if d.size else float("inf")


def connected_fraction(pos_m: ArrayLike, comm_range_m: float) -> tuple[int, int]:
    """How many instants the drones' communication graph is connected.

    Parameters
    ----------
    pos_m : array_like, shape (M, T, D)
        Positions (NaN rows for drones not known at an instant are left out of that instant).
    comm_range_m : float
        Two drones hear each other within this distance.

    Returns
    -------
    (connected, instants) : tuple of int
        Instants with at least one known drone, and those whose graph is connected.
    """
    p = np.asarray(pos_m, dtype=np.float64)
    m, t = p.shape[0], p.shape[1]
    if m == 0 or t == 0:
        return 0, 0
    known = np.all(np.isfinite(p), axis=-1).T  # (T, M)
    d = np.linalg.norm(p[:, None] - p[None, :], axis=-1).transpose(2, 0, 1)  # (T, M, M)
    adj = (d <= comm_range_m) & known[:, :, None] & known[:, None, :]
    adj |= np.eye(m, dtype=bool)[None]
    reach = adj.astype(np.int64)
    for _ in range(int(np.ceil(np.log2(max(m, 2))))):
        reach = (np.matmul(reach, reach) > 0).astype(np.int64)
    need = known[:, :, None] & known[:, None, :]
    ok = np.all(~need | (reach > 0), axis=(1, 2))
    any_known = np.any(known, axis=1)
    return int(np.count_nonzero(ok & any_known)), int(np.count_nonzero(any_known))


def inside_polygon(xy_m: ArrayLike, polygon_m: ArrayLike) -> NDArray[np.bool_]:
    """Even-odd rule point-in-polygon test.

    Parameters
    ----------
    xy_m : array_like, shape (..., 2)
    polygon_m : array_like, shape (V, 2)

    Returns
    -------
    ndarray of bool, shape (...)
    """
    pts = np.asarray(xy_m, dtype=np.float64)
    poly = np.asarray(polygon_m, dtype=np.float64)
    x, y = pts[..., 0][..., None], pts[..., 1][..., None]
    x1, y1 = poly[:, 0], poly[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    crosses = (y1 > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
    hit = crosses & (x < x_at)
    return (np.count_nonzero(hit, axis=-1) % 2) == 1


def count_violations(pos_m: ArrayLike, constraints: Constraints) -> tuple[int, int]:
    """Drones that were inside an obstacle / outside the geofence during the instants given.

    Parameters
    ----------
    pos_m : array_like, shape (M, T, D)
        Reported positions (NaN where unknown), metres; only east/north are used.

    Returns
    -------
    (obstacle, geofence) : tuple of int
        Number of drones with at least one violating instant (so, summed over ticks, the number
        of drone-ticks with a violation).
    """
    p = np.asarray(pos_m, dtype=np.float64)[..., :2]
    known = np.all(np.isfinite(p), axis=-1)  # (M, T)
    obstacle = 0
    if constraints.obstacles:
        c = np.array([[o.x_m, o.y_m] for o in constraints.obstacles])
        r = np.array([o.radius_m for o in constraints.obstacles])
        d = np.linalg.norm(p[:, :, None, :] - c[None, None], axis=-1)  # (M, T, O)
        bad = np.any(d < r, axis=-1) & known
        obstacle = int(np.count_nonzero(np.any(bad, axis=1)))
    geofence = 0
    if constraints.geofence is not None:
        inside = inside_polygon(np.where(known[..., None], p, 0.0), constraints.geofence)
        geofence = int(np.count_nonzero(np.any(~inside & known, axis=1)))
    return obstacle, geofence


def _nan_to_none(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


class SummaryAccumulator:
    """Collects tick by tick what ``summary.json`` reports.

    Parameters
    ----------
    constraints : Constraints
        For connectivity range, obstacles and the geofence.
    n_vehicles : int
    """

    def __init__(self, constraints: Constraints, n_vehicles: int) -> None:
        self.constraints = constraints
        self.n_vehicles = int(n_vehicles)
        self.errors_m: list[float] = []
        self.crlb_rmse_m: list[float] = []
        self.plan_ms: list[float] = []
        self.has_estimate: list[bool] = []
        self.min_separation_m = float("inf")
        self.max_speed_mps = 0.0
        self.connected = 0
        self.instants = 0
        self.obstacle_violations = 0
        self.geofence_violations = 0
        self.lost_sysids: set[int] = set()

    @property
    def ticks(self) -> int:
        return len(self.errors_m)

    def add_tick(self, err_m: float, crlb_rmse_m: float, has_estimate: bool) -> None:
        """One tick's error against the truth (NaN when unknown) and its CRLB bound."""
        self.errors_m.append(float(err_m))
        self.crlb_rmse_m.append(float(crlb_rmse_m))
        self.has_estimate.append(bool(has_estimate))

    def add_plan_ms(self, plan_ms: float) -> None:
        self.plan_ms.append(float(plan_ms))

    def add_flight(self, pos_m: ArrayLike, speeds_mps: Sequence[float] | ArrayLike) -> None:
        """Reported positions (M, T, D) at common instants and reported ground speeds (any
        shape) of one stretch of flight."""
        p = np.asarray(pos_m, dtype=np.float64)
        self.min_separation_m = min(self.min_separation_m, pairwise_min_separation_m(p))
        s = np.asarray(speeds_mps, dtype=np.float64).ravel()
        s = s[np.isfinite(s)]
        if s.size:
            self.max_speed_mps = max(self.max_speed_mps, float(s.max()))
        c, n = connected_fraction(p, self.constraints.comm_range_m)
        self.connected += c
        self.instants += n
        o, g = count_violations(p, self.constraints)
        self.obstacle_violations += o
        self.geofence_violations += g

    def figures(self) -> dict[str, float | int | None]:
        """The numeric part of the summary (None where not known)."""
        err = np.asarray(self.errors_m, dtype=np.float64)
        has = np.asarray(self.has_estimate, dtype=bool)
        first = int(np.argmax(has)) if has.any() else err.size
        after = err[first:]
        after = after[np.isfinite(after)]
        rmse = float(np.sqrt(np.mean(after**2))) if after.size else float("nan")
        last = err[has][-10:] if has.any() else err[:0]
        last = last[np.isfinite(last)]
        final = float(np.mean(last)) if last.size else float("nan")
        crlb = np.asarray(self.crlb_rmse_m, dtype=np.float64)
        crlb = crlb[np.isfinite(crlb)]
        plan = np.asarray(self.plan_ms, dtype=np.float64)
        return {
            "rmse_m": _nan_to_none(rmse),
            "final_error_m": _nan_to_none(final),
            "crlb_rmse_m": _nan_to_none(float(np.mean(crlb)) if crlb.size else float("nan")),
            "min_separation_m": _nan_to_none(self.min_separation_m),
            "max_speed_mps": float(self.max_speed_mps),
            "comm_connected_fraction": (
                float(self.connected / self.instants) if self.instants else None
            ),
            "obstacle_violations": int(self.obstacle_violations),
            "geofence_violations": int(self.geofence_violations),
            "plan_ms_median": float(np.median(plan)) if plan.size else None,
            "plan_ms_p95": float(np.percentile(plan, 95)) if plan.size else None,
        }
