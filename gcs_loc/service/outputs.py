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
from gcs_loc.geo import LocalFrame
from gcs_loc.mission import Constraints, Mission
from gcs_loc.service.exports import (
    ellipse_ring_m,
    error_ellipse,
    export_features,
    write_geojson,
    write_kml,
)

__all__ = [
    "TRACK_COLUMNS",
    "UNCERTAINTY_COLUMNS",
    "SUMMARY_KEYS",
    "REJECT_REASONS",
    "rejected_samples",
    "TrackRow",
    "RunOutputs",
    "track_columns",
    "default_out_dir",
    "claim_out_dir",
    "RUN_FILES",
    "render_report",
    "build_report_figure",
    "nothing_to_plot_sentence",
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
# Columns after the ``uav<i>_*`` ones (docs/contracts.md §5.3): the estimate's uncertainty and
# the channel's estimates, then each drone's receiver offset (``uav<i>_offset_db``).
UNCERTAINTY_COLUMNS = (
    "cov_xx_m2", "cov_xy_m2", "cov_yy_m2", "ellipse95_semi_major_m", "ellipse95_semi_minor_m",
    "ellipse95_orientation_deg", "cep50_m", "n_modes", "p0_dbm", "p0_sd_db", "gamma",
    "gamma_sd", "sigma0_db",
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
    cols += list(UNCERTAINTY_COLUMNS)
    cols += [f"uav{i}_offset_db" for i in range(1, n_vehicles + 1)]
    return cols


def default_out_dir(mission_name: str, root: Path = Path("runs")) -> Path:
    """``runs/<mission-name>-<UTC timestamp>/`` (the name only; :func:`claim_out_dir` makes it)."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return root / f"{mission_name}-{stamp}"


#: The files a run writes (§5.1); a folder holding any of them holds a run.
RUN_FILES = ("telemetry.tlog", "track.csv", "summary.json", "report.png", "plan.csv")


def claim_out_dir(out: Path | None, name: str, overwrite: bool = False,
                  root: Path = Path("runs")) -> Path:
    """The output folder of a new run, created (``docs/contracts.md`` §5.1).

    Parameters
    ----------
    out : Path or None
        ``--out``. ``None``: a new ``runs/<name>-<stamp>/``, with ``-2``, ``-3``, ... added
        while that name is taken (created atomically, so two runs never share one).
    name : str
        The mission (or log) name of the default folder.
    overwrite : bool
        ``--overwrite``: an ``out`` that holds a run is reused and its files replaced.

    Raises
    ------
    InputError
        ``out`` holds a run's files and ``overwrite`` is not given, or is not a folder.
    OutputError
        The folder cannot be created.
    """
    from gcs_loc.errors import InputError

    try:
        if out is None:
            base = default_out_dir(name, root)
            base.parent.mkdir(parents=True, exist_ok=True)
            for n in range(1, 10_000):
                path = base if n == 1 else base.with_name(f"{base.name}-{n}")
                try:
                    path.mkdir()
                    return path
                except FileExistsError:
                    continue
            raise OutputError(f"no free output folder named {base}-N in {base.parent}")
        out = Path(out)
        if out.exists() and not out.is_dir():
            raise InputError(f"--out {out} exists and is not a folder")
        held = [f for f in RUN_FILES if (out / f).exists()] if out.is_dir() else []
        if held and not overwrite:
            raise InputError(f"--out {out} already holds a run ({', '.join(held)}); give "
                             "--overwrite to replace it, or choose another folder")
        out.mkdir(parents=True, exist_ok=True)
        return out
    except OSError as exc:
        raise OutputError(f"cannot create the output folder {out or name}: {exc}") from exc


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
    uncertainty : dict
        The :data:`UNCERTAINTY_COLUMNS` values that are known (the rest are empty cells).
    offsets_db : ndarray, shape (M,)
        Each drone's estimated receiver offset, dB (NaN when not estimated).
    est_cov_m2 : ndarray, shape (2, 2)
        Covariance of the estimate's position, m² (NaN before the first fix); not a
        ``track.csv`` column: the exports' and the report's 95 % ellipse.
    """

    t_s: float
    est_m: NDArray[np.float64]
    est_vel_mps: NDArray[np.float64]
    true_m: NDArray[np.float64]
    crlb_rmse_m: float
    mode: str
    plan_ms: float
    uav_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    uncertainty: dict[str, float] = field(default_factory=dict)
    offsets_db: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    est_cov_m2: NDArray[np.float64] = field(default_factory=lambda: np.full((2, 2), np.nan))

    @property
    def err_m(self) -> float:
        """Distance between estimate and truth (NaN if either is unknown)."""
        return float(np.hypot(*(np.asarray(self.est_m) - np.asarray(self.true_m))))

    def cells(self) -> list[str]:
        vals: list[Any] = [
            self.t_s, *self.est_m, *self.est_vel_mps, *self.true_m, self.err_m,
            self.crlb_rmse_m, self.mode, self.plan_ms,
        ]
        uav = np.asarray(self.uav_m, dtype=np.float64).reshape(-1, 2)
        for xy in uav:
            vals += [xy[0], xy[1]]
        vals += [self.uncertainty.get(c, math.nan) for c in UNCERTAINTY_COLUMNS]
        offs = np.full(uav.shape[0], np.nan)
        o = np.asarray(self.offsets_db, dtype=np.float64).reshape(-1)
        offs[:min(o.size, offs.size)] = o[:offs.size]
        vals += list(offs)
        return [_cell(v) for v in vals]


def _cell(v: Any) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, int | np.integer) and not isinstance(v, bool):
        return str(int(v))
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

    def write_report(self, constraints: Constraints | None, title: str,
                     frame: LocalFrame | None = None, note: str | None = None) -> Path:
        """Render ``report.png`` from the rows written so far."""
        return render_report(self.rows, self.out_dir / "report.png", constraints, title,
                             frame, note)

    def write_final(self, mission: Mission, title: str, note: str | None = None) -> list[Path]:
        """The end-of-run files: ``report.png``, ``emitter.geojson`` and ``emitter.kml``
        (``docs/contracts.md`` §5.5, §5.7), from the rows written so far.

        Each file is attempted even if another fails; then one :class:`OutputError` names
        every failure.
        """
        frame = LocalFrame(mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m)
        written: list[Path] = []
        problems: list[str] = []
        try:
            written.append(self.write_report(mission.constraints, title, frame, note))
        except OutputError as exc:
            problems.append(str(exc))
        feats = export_features(self.rows, frame, mission.constraints,
                                [v.id for v in mission.vehicles])
        for write, name in ((write_geojson, "emitter.geojson"), (write_kml, "emitter.kml")):
            try:
                written.append(write(self.out_dir / name, feats, title))
            except OutputError as exc:
                problems.append(str(exc))
        if problems:
            raise OutputError("; ".join(problems))
        return written

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> RunOutputs:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def render_report(
    rows: Sequence[TrackRow], path: Path, constraints: Constraints | None, title: str,
    frame: LocalFrame | None = None, note: str | None = None,
) -> Path:
    """Write ``report.png`` (:func:`build_report_figure`) to ``path``."""
    fig = build_report_figure(rows, constraints, title, frame, note)
    try:
        fig.savefig(path)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc}") from exc
    return Path(path)


def nothing_to_plot_sentence(note: str | None = None) -> str:
    """The sentence a report without any tick shows instead of empty axes."""
    why = f" ({note})" if note else ""
    return f"Nothing to plot: the run ended before its first tick{why}."


def build_report_figure(
    rows: Sequence[TrackRow], constraints: Constraints | None, title: str,
    frame: LocalFrame | None = None, note: str | None = None,
) -> Any:
    """The report's figure (``docs/contracts.md`` §5.5).

    Map (local frame, with a lat/lon scale on the top and right axes when ``frame`` is given):
    the true and estimated emitter tracks, the drone paths, the final fix and its 95 % ellipse,
    the obstacles (labelled by their index in the mission) and the geofence; beside it, the
    error and sqrt(trace CRLB) over vehicle time. Without any row the figure is one sentence
    (:func:`nothing_to_plot_sentence`), with ``note`` (e.g. the failure) in it.

    Uses matplotlib's Agg canvas directly (no pyplot, no global figure state).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not rows:
        fig = Figure(figsize=(8, 3), dpi=100)
        FigureCanvasAgg(fig)
        fig.text(0.5, 0.62, title, ha="center", va="center", fontsize=13, weight="bold")
        fig.text(0.5, 0.42, nothing_to_plot_sentence(note), ha="center", va="center",
                 fontsize=10, wrap=True)
        return fig
    fig = Figure(figsize=(12, 5.5), dpi=100)
    FigureCanvasAgg(fig)
    ax_map = fig.add_subplot(1, 2, 1)
    ax_err = fig.add_subplot(1, 2, 2)
    _draw_map(ax_map, rows, constraints)
    ax_map.set_title(title)
    if frame is not None:
        _latlon_scale(ax_map, frame)
    t = np.array([r.t_s for r in rows])
    err = np.array([r.err_m for r in rows])
    crlb = np.array([r.crlb_rmse_m for r in rows])
    if np.isfinite(err).any():
        ax_err.plot(t, err, "r.-", label="error")
    if np.isfinite(crlb).any():
        ax_err.plot(t, crlb, "b--", label="sqrt(tr CRLB)")
    if ax_err.get_legend_handles_labels()[0]:
        ax_err.legend(loc="upper right", fontsize=8)
    else:
        ax_err.text(0.5, 0.5, "No error to plot: the truth is unknown and no bound was "
                    "computed.", ha="center", va="center", transform=ax_err.transAxes,
                    fontsize=9, wrap=True)
    ax_err.set_xlabel("vehicle time (s)")
    ax_err.set_ylabel("m")
    ax_err.set_title("localisation error")
    fig.tight_layout()
    return fig


def _draw_map(ax: Any, rows: Sequence[TrackRow], constraints: Constraints | None) -> None:
    from matplotlib.patches import Circle, Polygon

    est = np.array([r.est_m for r in rows], dtype=np.float64).reshape(-1, 2)
    tru = np.array([r.true_m for r in rows], dtype=np.float64).reshape(-1, 2)
    uav = np.stack([np.asarray(r.uav_m, float).reshape(-1, 2) for r in rows], axis=1)
    for i, path_m in enumerate(uav):
        ax.plot(path_m[:, 0], path_m[:, 1], "-", lw=1.0, alpha=0.8, label=f"uav{i + 1}")
    if np.isfinite(tru).any():
        ax.plot(tru[:, 0], tru[:, 1], "k-", lw=2.0, label="emitter (truth)")
    ok = np.all(np.isfinite(est), axis=1)
    ell_pts = np.zeros((0, 2))
    if ok.any():
        ax.plot(est[:, 0], est[:, 1], "r.--", lw=1.0, ms=4, label="emitter (estimate)")
        last = rows[int(np.flatnonzero(ok)[-1])]
        fix = np.asarray(last.est_m, dtype=np.float64)
        ax.plot(fix[0], fix[1], "r*", ms=14, mec="k", mew=0.8, zorder=5,
                label=f"final fix (t = {last.t_s:.0f} s)")
        ell = error_ellipse(last.est_cov_m2)
        if ell is not None:
            ell_pts = ellipse_ring_m(fix, ell)
            ax.add_patch(Polygon(ell_pts, closed=True, fill=True, fc=(1, 0, 0, 0.12), ec="r",
                                 lw=1.2, label=f"95 % ellipse (semi-axes {ell.semi_major_m:.0f}"
                                               f" × {ell.semi_minor_m:.0f} m)"))
    if constraints is not None:
        for k, o in enumerate(constraints.obstacles, start=1):
            ax.add_patch(Circle((o.x_m, o.y_m), o.radius_m, color="grey", alpha=0.4,
                                label="obstacles" if k == 1 else None))
            ax.annotate(f"obstacle {k}", (o.x_m, o.y_m), fontsize=7, ha="center",
                        va="center", annotation_clip=True)
        if constraints.geofence is not None:
            ax.add_patch(Polygon(np.asarray(constraints.geofence), closed=True, fill=False,
                                 ls=":", color="grey", label="geofence"))
    # frame the flight, the tracks and the ellipse, not the (usually much larger) geofence
    pts = np.concatenate([uav.reshape(-1, 2), est, tru, ell_pts])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts.size:
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = 0.15 * float(max(np.max(hi - lo), 200.0))
        half = 0.5 * float(np.max(hi - lo)) + pad
        mid = 0.5 * (lo + hi)
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=7)


def _latlon_scale(ax: Any, frame: LocalFrame) -> None:
    """Longitude on the top axis and latitude on the right one: the local frame's linear
    approximation at the map's centre (exact to well under a metre over tens of km)."""
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    xm, ym = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    lat, lon, _ = frame.to_geodetic(np.array([xm, xm + 1.0, xm]), np.array([ym, ym, ym + 1.0]))
    dlon, dlat = float(lon[1] - lon[0]), float(lat[2] - lat[0])
    lon_c, lat_c = float(lon[0]), float(lat[0])
    top = ax.secondary_xaxis("top", functions=(lambda x: lon_c + (x - xm) * dlon,
                                               lambda v: xm + (v - lon_c) / dlon))
    right = ax.secondary_yaxis("right", functions=(lambda y: lat_c + (y - ym) * dlat,
                                                   lambda v: ym + (v - lat_c) / dlat))
    top.set_xlabel("longitude (deg)", fontsize=8)
    right.set_ylabel("latitude (deg)", fontsize=8)
    for a in (top, right):
        a.tick_params(labelsize=7)
    top.xaxis.get_major_formatter().set_useOffset(False)
    right.yaxis.get_major_formatter().set_useOffset(False)
