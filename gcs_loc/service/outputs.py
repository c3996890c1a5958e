"""The output folder (``docs/contracts.md`` §5, contract): ``track.csv``, ``summary.json`` and
``report.png``.

``telemetry.tlog`` is written by the link layer into the same folder.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_loc.errors import OutputError
from gcs_loc.mission import Constraints

__all__ = [
    "TRACK_COLUMNS",
    "SUMMARY_KEYS",
    "REJECT_REASONS",
    "rejected_samples",
    "TrackRow",
    "RunOutputs",
    "track_columns",
    "default_out_dir",
    "render_report",
]

TRACK_COLUMNS = (
    "t_s", "est_x_m", "est_y_m", "est_vx_mps", "est_vy_mps", "true_x_m", "true_y_m", "err_m",
    "crlb_rmse_m", "mode", "plan_ms",
)
SUMMARY_KEYS = (
    "mission", "ticks", "duration_s", "vehicles", "vehicles_lost", "rmse_m", "final_error_m",
    "crlb_rmse_m", "min_separation_m", "max_speed_mps", "comm_connected_fraction",
    "obstacle_violations", "geofence_violations", "plan_ms_median", "plan_ms_p95",
    "messages_rx", "messages_bad", "messages_foreign", "origin", "final_estimate", "status",
    "rejected_samples",
)
# Why a sample on the wire was kept from the estimate (summary.json ``rejected_samples``,
# docs/contracts.md §5.4): a clock running ahead, a non-finite or out-of-range RSS, an
# impossible lat/lon, a fix far outside the mission's region.
REJECT_REASONS = ("clock_ahead", "rss_not_finite", "rss_out_of_range", "position_invalid",
                  "position_out_of_region")


def rejected_samples(*counts: Mapping[str, int]) -> dict[str, int]:
    """``{reason: count}`` over :data:`REJECT_REASONS`, summed over ``counts`` (the link's
    ``rejected_<reason>`` counters or the ingest's ``<reason>`` counters)."""
    out = dict.fromkeys(REJECT_REASONS, 0)
    for c in counts:
        for r in REJECT_REASONS:
            out[r] += int(c.get(r, 0)) + int(c.get(f"rejected_{r}", 0))
    return out


def track_columns(n_vehicles: int) -> list[str]:
    """The header of ``track.csv`` for ``n_vehicles`` drones (uav1 … uavM)."""
    cols = list(TRACK_COLUMNS)
    for i in range(1, n_vehicles + 1):
        cols += [f"uav{i}_x_m", f"uav{i}_y_m"]
    return cols


def default_out_dir(mission_name: str, root: Path = Path("runs")) -> Path:
    """``runs/<mission-name>-<UTC timestamp>/``."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return root / f"{mission_name}-{stamp}"


@dataclass(frozen=True)
class TrackRow:
    """One planning tick as written to ``track.csv``.

    Attributes
    ----------
    t_s : float
        Vehicle time at the tick's end, seconds.
    est_m, est_vel_mps : ndarray, shape (2,)
        Emitter estimate (NaN before the first fix).
    true_m : ndarray, shape (2,)
        Truth (NaN when unknown).
    crlb_rmse_m : float
        sqrt(trace CRLB) of the tick's flown geometry.
    mode : str
        Motion mode the predictor recognised ("" when unknown).
    plan_ms : float
        Wall time of the tick's plan, ms (NaN when no plan was made).
    uav_m : ndarray, shape (M, 2)
        Drones' reported positions at the tick's end (NaN when unknown).
    """

    t_s: float
    est_m: NDArray[np.float64]
    est_vel_mps: NDArray[np.float64]
    true_m: NDArray[np.float64]
    crlb_rmse_m: float
    mode: str
    plan_ms: float
    uav_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))

    @property
    def err_m(self) -> float:
        """Distance between estimate and truth (NaN if either is unknown)."""
        return float(np.hypot(*(np.asarray(self.est_m) - np.asarray(self.true_m))))

    def cells(self) -> list[str]:
        vals: list[Any] = [
            self.t_s, *self.est_m, *self.est_vel_mps, *self.true_m, self.err_m,
            self.crlb_rmse_m, self.mode, self.plan_ms,
        ]
        for xy in np.asarray(self.uav_m, dtype=np.float64).reshape(-1, 2):
            vals += [xy[0], xy[1]]
        return [_cell(v) for v in vals]


def _cell(v: Any) -> str:
    if isinstance(v, str):
        return v
    f = float(v)
    if not math.isfinite(f):
        return ""
    return f"{f:.3f}"


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


class RunOutputs:
    """Writes ``track.csv`` (flushed every tick), ``summary.json`` (atomically rewritten) and
    ``report.png`` into one folder.

    Parameters
    ----------
    out_dir : Path
        Created if missing.
    n_vehicles : int
    """

    def __init__(self, out_dir: Path, n_vehicles: int) -> None:
        self.out_dir = Path(out_dir)
        self.n_vehicles = int(n_vehicles)
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.out_dir / "track.csv", "w", newline="", encoding="utf-8")
        except OSError as exc:
            raise OutputError(f"cannot write the output folder {self.out_dir}: {exc}") from exc
        self._csv = csv.writer(self._fh)
        self._csv.writerow(track_columns(self.n_vehicles))
        self._fh.flush()
        self.rows: list[TrackRow] = []

    @property
    def tlog_path(self) -> Path:
        return self.out_dir / "telemetry.tlog"

    def write_row(self, row: TrackRow) -> None:
        """Append a tick to ``track.csv`` and flush it."""
        if np.asarray(row.uav_m).reshape(-1, 2).shape[0] != self.n_vehicles:
            raise OutputError(
                f"track row has {np.asarray(row.uav_m).reshape(-1, 2).shape[0]} drones, "
                f"expected {self.n_vehicles}"
            )
        try:
            self._csv.writerow(row.cells())
            self._fh.flush()
        except OSError as exc:
            raise OutputError(f"cannot write {self.out_dir / 'track.csv'}: {exc}") from exc
        self.rows.append(row)

    def write_summary(self, summary: dict[str, Any]) -> Path:
        """Atomically (re)write ``summary.json``."""
        path = self.out_dir / "summary.json"
        tmp = path.with_suffix(".json.tmp")
        try:
            tmp.write_text(json.dumps(_jsonable(summary), indent=2) + "\n", encoding="utf-8")
            os.replace(tmp, path)
        except OSError as exc:
            raise OutputError(f"cannot write {path}: {exc}") from exc
        return path

    def write_extra_csv(self, name: str, header: Sequence[str], rows: Sequence[Sequence[Any]]):
        """A further CSV in the folder (e.g. replay's ``plan.csv``)."""
        path = self.out_dir / name
        try:
            with open(path, "w", newline="", encoding="utf-8") as fh:
                w = csv.writer(fh)
                w.writerow(list(header))
                for r in rows:
                    w.writerow([_cell(v) for v in r])
        except OSError as exc:
            raise OutputError(f"cannot write {path}: {exc}") from exc
        return path

    def write_report(self, constraints: Constraints | None, title: str) -> Path:
        """Render ``report.png`` from the rows written so far."""
        return render_report(self.rows, self.out_dir / "report.png", constraints, title)

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> RunOutputs:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def render_report(
    rows: Sequence[TrackRow], path: Path, constraints: Constraints | None, title: str
) -> Path:
    """Map of the true and estimated emitter tracks and the drone paths, and error over time.

    Uses matplotlib's Agg canvas directly (no pyplot, no global figure state).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Polygon

    fig = Figure(figsize=(11, 5), dpi=100)
    FigureCanvasAgg(fig)
    ax_map = fig.add_subplot(1, 2, 1)
    ax_err = fig.add_subplot(1, 2, 2)
    if rows:
        t = np.array([r.t_s for r in rows])
        est = np.array([r.est_m for r in rows])
        tru = np.array([r.true_m for r in rows])
        uav = np.stack([np.asarray(r.uav_m, float).reshape(-1, 2) for r in rows], axis=1)
        for i, path_m in enumerate(uav):
            ax_map.plot(path_m[:, 0], path_m[:, 1], "-", lw=1.0, alpha=0.8, label=f"uav{i + 1}")
        if np.isfinite(tru).any():
            ax_map.plot(tru[:, 0], tru[:, 1], "k-", lw=2.0, label="emitter (truth)")
        ax_map.plot(est[:, 0], est[:, 1], "r.--", lw=1.0, ms=4, label="emitter (estimate)")
        err = np.array([r.err_m for r in rows])
        crlb = np.array([r.crlb_rmse_m for r in rows])
        if np.isfinite(err).any():
            ax_err.plot(t, err, "r.-", label="error")
        if np.isfinite(crlb).any():
            ax_err.plot(t, np.where(np.isfinite(crlb), crlb, np.nan), "b--", label="sqrt(tr CRLB)")
        if ax_err.get_legend_handles_labels()[0]:
            ax_err.legend(loc="upper right", fontsize=8)
    if constraints is not None:
        for o in constraints.obstacles:
            ax_map.add_patch(Circle((o.x_m, o.y_m), o.radius_m, color="grey", alpha=0.4))
        if constraints.geofence is not None:
            ax_map.add_patch(Polygon(np.asarray(constraints.geofence), closed=True, fill=False,
                                     ls=":", color="grey"))
    if rows:  # frame the flight and the tracks, not the (usually much larger) geofence
        pts = np.concatenate([uav.reshape(-1, 2), est, tru])
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if pts.size:
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            pad = 0.15 * float(max(np.max(hi - lo), 200.0))
            half = 0.5 * float(np.max(hi - lo)) + pad
            mid = 0.5 * (lo + hi)
            ax_map.set_xlim(mid[0] - half, mid[0] + half)
            ax_map.set_ylim(mid[1] - half, mid[1] + half)
    ax_map.set_aspect("equal", adjustable="box")
    ax_map.set_xlabel("east (m)")
    ax_map.set_ylabel("north (m)")
    ax_map.set_title(title)
    if ax_map.get_legend_handles_labels()[0]:
        ax_map.legend(loc="best", fontsize=7)
    ax_err.set_xlabel("vehicle time (s)")
    ax_err.set_ylabel("m")
    ax_err.set_title("localisation error")
    fig.tight_layout()
    try:
        fig.savefig(path)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc}") from exc
    return Path(path)
