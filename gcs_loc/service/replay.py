"""``gcs-loc replay``: rerun estimation (and optionally planning) on a recorded tlog.

Any tlog is read to its end (ours or a real ground station's). The drones are the system ids
whose autopilot sent RSS as ``NAMED_VALUE_FLOAT`` of the mission's name; ticks are cut on their
vehicle time exactly as a live run cuts them (a tick closes once some drone's clock has passed
its end plus the same grace), so replaying a sim run's log reproduces the live estimates.
"""

from __future__ import annotations

import math
import re
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs_loc.errors import GcsLocError, LogError
from gcs_loc.estimation import (
    ConstantVelocityKalmanTracker,
    EstimationPipeline,
    InterpolatingRssIngest,
    MaximumLikelihoodLocaliser,
)
from gcs_loc.geo import LocalFrame
from gcs_loc.link.base import GCS_SYSID, PositionSample, RssSample
from gcs_loc.mission import Emitter, Mission, Origin, Vehicle
from gcs_loc.service.live import NullView
from gcs_loc.service.metrics import SummaryAccumulator
from gcs_loc.service.outputs import RunOutputs, TrackRow
from gcs_loc.service.runner import LAG_LIMIT_S, RunnerSettings, model_of

__all__ = ["LogContent", "read_log", "replay_log", "default_mission"]

DEFAULT_ALTITUDE_M = 100.0


@dataclass
class LogContent:
    """What a tlog holds for estimation: samples in record order, and counts.

    Attributes
    ----------
    events : list of (kind, sample)
        ``("rss", RssSample)`` and ``("pos", PositionSample)`` in the order recorded.
    rss_sysids : list of int
        System ids that sent RSS, sorted.
    records, bad : int
        Records read, and bad ones (CRC failures, garbage, a truncated tail).
    by_sysid : dict
        Messages per source system id.
    """

    events: list[tuple[str, Any]]
    rss_sysids: list[int]
    records: int
    bad: int
    by_sysid: dict[int, int]
    first_position: PositionSample | None = None
    first_alt_amsl_m: float = math.nan


def read_log(path: Path, rss_name: str = "RSS") -> LogContent:
    """Read a tlog to its end and keep the RSS and position samples of every drone.

    Raises
    ------
    LogError
        Unreadable, or not a tlog (from :func:`gcs_loc.link.tlog.read_tlog`).
    """
    from gcs_loc.link.tlog import read_tlog

    events: list[tuple[str, Any]] = []
    rss_ids: set[int] = set()
    by_sysid: dict[int, int] = {}
    records = bad = 0
    first: dict[int, tuple[PositionSample, float]] = {}
    for rec in read_tlog(path):
        records += 1
        m = rec.msg
        if rec.bad or m is None:
            bad += 1
            continue
        src = int(m.get_srcSystem())
        by_sysid[src] = by_sysid.get(src, 0) + 1
        if src in (0, GCS_SYSID):
            continue
        typ = m.get_type()
        if typ == "NAMED_VALUE_FLOAT":
            name = m.name.decode(errors="replace") if isinstance(m.name, bytes) else str(m.name)
            if name.rstrip("\x00").strip() != rss_name:
                continue
            if not math.isfinite(float(m.value)):
                continue
            rss_ids.add(src)
            events.append(("rss", RssSample(src, int(m.time_boot_ms), float(m.value))))
        elif typ == "GLOBAL_POSITION_INT":
            if m.lat == 0 and m.lon == 0:
                continue  # no GPS fix yet
            ps = PositionSample(src, int(m.time_boot_ms), m.lat * 1e-7, m.lon * 1e-7,
                                m.relative_alt * 1e-3, m.vx * 1e-2, m.vy * 1e-2)
            events.append(("pos", ps))
            if src not in first:
                first[src] = (ps, m.alt * 1e-3)
    content = LogContent(events, sorted(rss_ids), records, bad, by_sysid)
    for s in content.rss_sysids:
        if s in first:
            content.first_position, content.first_alt_amsl_m = first[s]
            break
    return content


def _safe_name(text: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "replay"
    return name[:64]


def default_mission(content: LogContent, log_path: Path, tick_s: float | None) -> Mission:
    """A mission for a log replayed without one: defaults, p0 estimated, origin = first fix."""
    fp = content.first_position
    if fp is None:
        raise LogError(
            f"{log_path} has RSS but no GLOBAL_POSITION_INT from the drones that sent it, "
            "so the samples cannot be placed"
        )
    origin = Origin(lat_deg=fp.lat_deg, lon_deg=fp.lon_deg,
                    alt_m=float(np.clip(content.first_alt_amsl_m - fp.relative_alt_m, -500, 1e4)))
    vehicles = [
        Vehicle(id=f"uav{s}", sysid=s, connection="replay", start_x_m=0.0, start_y_m=0.0,
                altitude_m=DEFAULT_ALTITUDE_M)
        for s in content.rss_sysids if s != GCS_SYSID
    ]
    planner: dict[str, Any] = {} if tick_s is None else {"tick_s": tick_s}
    return Mission(name=_safe_name(log_path.stem), origin=origin, vehicles=vehicles,
                   emitter=Emitter(p0_dbm="unknown"), planner=planner, duration_s=3600.0)


def replay_log(
    log_path: Path,
    mission: Mission | None,
    out_dir: Path,
    tick_s: float | None = None,
    plan: bool = False,
    view: Any = None,
    planning: tuple[Any, Any, Callable[..., Any]] | None = None,
    settings: RunnerSettings = RunnerSettings(),
) -> dict[str, Any]:
    """Rerun localisation and tracking on ``log_path``; write ``track.csv`` + ``summary.json``.

    Parameters
    ----------
    log_path : Path
    mission : Mission, optional
        Without one: default model with p0 estimated, origin at the first drone fix.
    out_dir : Path
    tick_s : float, optional
        Overrides the mission's tick.
    plan : bool
        Also run the planner offline each tick and write what it would have commanded to
        ``plan.csv``.
    view : live view, optional
    planning : (predictor, planner, SwarmState), optional
        Needed when ``plan``.
    settings : RunnerSettings
        The live run's grace (for identical tick cuts).

    Returns
    -------
    dict
        The summary written.

    Raises
    ------
    LogError
        Unreadable log, or no RSS from any drone (after reading it to the end).
    """
    view = view if view is not None else NullView()
    rss_name = mission.emitter.rss_name if mission is not None else "RSS"
    content = read_log(log_path, rss_name)
    if not content.rss_sysids:
        raise LogError(
            f"{log_path} carries no RSS: none of its {content.records} records is a "
            f"NAMED_VALUE_FLOAT named {rss_name!r} from a drone, so there is nothing to locate"
        )
    if mission is None:
        mission = default_mission(content, log_path, tick_s)
    tick = float(tick_s if tick_s is not None else mission.planner.tick_s)
    sysids = [v.sysid for v in mission.vehicles]
    if not set(sysids) & set(content.rss_sysids):
        raise LogError(
            f"{log_path}: RSS comes from system id(s) {content.rss_sysids}, none of them a "
            f"drone of mission {mission.name!r} ({sysids})"
        )
    frame = LocalFrame(mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m)
    model = model_of(mission)
    unknown = mission.emitter.unknown_p0
    ingest = InterpolatingRssIngest(frame, sysids)
    pipeline = EstimationPipeline(
        ingest, MaximumLikelihoodLocaliser(model, unknown), ConstantVelocityKalmanTracker(),
        model, unknown)
    acc = SummaryAccumulator(mission.constraints, len(sysids))
    outputs = RunOutputs(out_dir, len(sysids))
    altitude = np.array([v.altitude_m for v in mission.vehicles], dtype=np.float64)
    rng = np.random.default_rng(mission.planner.seed)
    window: deque = deque(maxlen=mission.predictor.window)
    plan_rows: list[list[Any]] = []
    last_track = None
    grace = settings.close_grace_s
    mine = set(sysids)

    rss_times = [s.time_boot_ms / 1000.0 for k, s in content.events if k == "rss" and
                 s.sysid in mine]
    t_start = math.floor(min(rss_times) / tick) * tick
    newest = -math.inf

    def close(t0: float) -> None:
        nonlocal last_track
        t1 = t0 + tick
        est = pipeline.step(t0, t1)
        grid = np.arange(t0, t1, 1.0)
        acc.add_flight(ingest.positions_at(grid),
                       np.concatenate([np.hypot(r[:, 4], r[:, 5])
                                       for r in ingest.reports_between(t0, t1)]))
        nan2 = np.full(2, np.nan)
        pos, vel = (est.track.pos_m, est.track.vel_mps) if est.track is not None else (nan2, nan2)
        crlb = pipeline.crlb_rmse_m(est.batch, pos) if est.track is not None else math.nan
        uav = ingest.positions_at(t1)[:, 0, :]
        mode, plan_ms = "", math.nan
        if est.track is not None:
            window.append((pos.copy(), est.track.pos_cov_m2.copy()))
            last_track = est.track
            if plan and planning is not None:
                mode, plan_ms = _offline_plan(planning, mission, window, uav, altitude, tick,
                                              rng, t1, plan_rows, view)
        acc.add_tick(math.nan, crlb, est.track is not None)
        if math.isfinite(plan_ms):
            acc.add_plan_ms(plan_ms)
        outputs.write_row(TrackRow(t1, pos.copy(), vel.copy(), nan2, crlb, mode, plan_ms,
                                   uav[:, :2]))
        view.tick({"tick": acc.ticks, "ticks": 0, "t_s": t1, "est_m": pos, "err_m": math.nan,
                   "plan_ms": plan_ms, "mode": mode, "drones": [], "crlb_rmse_m": crlb})

    # a live run closes a tick once every live drone has reported its end plus the grace (or
    # a drone lags by LAG_LIMIT_S more): the same rule here, with "live" = heard in the tick
    clock: dict[int, float] = {}
    heard: set[int] = set()
    for kind, s in content.events:
        if s.sysid not in mine:
            continue
        if kind == "rss":
            ingest.add_rss([s])
        else:
            ingest.add_positions([s])
        t_s = s.time_boot_ms / 1000.0
        clock[s.sysid] = max(clock.get(s.sysid, -math.inf), t_s)
        newest = max(newest, t_s)
        if t_s >= t_start - grace:
            heard.add(s.sysid)
        while True:
            t_close = t_start + tick + grace
            if newest < t_close:
                break
            if newest < t_close + LAG_LIMIT_S and any(clock[d] < t_close for d in heard):
                break
            close(t_start)
            t_start += tick
            heard = {d for d in heard if clock[d] >= t_start - grace}
    if newest >= t_start:
        close(t_start)  # the last, possibly partial, tick

    fin: dict[str, Any] = {"x_m": None, "y_m": None, "lat_deg": None, "lon_deg": None}
    if last_track is not None:
        x, y = (float(v) for v in last_track.pos_m)
        lat, lon, _ = frame.to_geodetic(x, y, 0.0)
        fin = {"x_m": x, "y_m": y, "lat_deg": float(lat), "lon_deg": float(lon)}
    foreign = sum(n for sid, n in content.by_sysid.items()
                  if sid not in mine and sid not in (0, GCS_SYSID))
    summary: dict[str, Any] = {
        "mission": mission.name, "ticks": acc.ticks, "duration_s": acc.ticks * tick,
        "vehicles": len(sysids), "vehicles_lost": 0,
    }
    summary.update(acc.figures())
    summary.update({
        "messages_rx": content.records - content.bad, "messages_bad": content.bad,
        "messages_foreign": foreign,
        "origin": {"lat_deg": mission.origin.lat_deg, "lon_deg": mission.origin.lon_deg,
                   "alt_m": mission.origin.alt_m},
        "final_estimate": fin, "status": "completed",
    })
    outputs.write_summary(summary)
    if plan:
        head = ["t_s"] + [f"uav{i + 1}_{c}" for i in range(len(sysids))
                          for c in ("cmd_x_m", "cmd_y_m")] + ["plan_ms", "feasible", "fallback"]
        outputs.write_extra_csv("plan.csv", head, plan_rows)
    try:
        outputs.write_report(mission.constraints, f"{mission.name} (replay)")
    except GcsLocError as exc:
        view.say(str(exc))
    outputs.close()
    view.close()
    return summary


def _offline_plan(planning, mission, window, uav, altitude, tick, rng, t_s, plan_rows, view):
    predictor, planner, swarm_state = planning
    known = np.all(np.isfinite(uav[:, :2]), axis=1)
    if not known.any():
        return "", math.nan
    pos = np.where(known[:, None], uav[:, :2], np.nanmean(uav[known, :2], axis=0))
    alt = np.where(known & np.isfinite(uav[:, 2]) & (uav[:, 2] > 1.0), uav[:, 2], altitude)
    fixes = np.array([w[0] for w in window])
    cov = np.array([w[1] for w in window])
    p = mission.planner
    mode = str(predictor.mode_of(fixes, tick, cov_m2=cov))
    samples = predictor.predict_samples(fixes, tick, p.horizon, p.samples, rng, cov_m2=cov)
    state = swarm_state(pos_m=pos, vel_mps=np.zeros_like(pos), alive=known, altitude_m=alt)
    t0 = time.perf_counter()
    try:
        result = planner.plan(state, samples, rng)
    except GcsLocError as exc:
        view.say(f"t = {t_s:.0f} s: no plan ({exc})")
        return mode, math.nan
    ms = (time.perf_counter() - t0) * 1e3
    plan_rows.append([t_s, *np.asarray(result.next_pos_m, float).ravel(), ms,
                      "yes" if result.feasible else "no", result.fallback or ""])
    return mode, ms
