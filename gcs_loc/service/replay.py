"""``gcs-loc replay``: rerun estimation (and optionally planning) on a recorded tlog.

Any tlog is read to its end (ours or a real ground station's). The drones are the system ids
whose autopilot sent RSS as ``NAMED_VALUE_FLOAT`` of the mission's name; ticks are cut on their
vehicle time exactly as a live run cuts them (a tick closes once some drone's clock has passed
its end plus the same grace), so replaying a sim run's log reproduces the live estimates.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from gcs_loc.assembly import build_core, build_solver, gate_of
from gcs_loc.errors import GcsLocError, InputError, LogError
from gcs_loc.estimation import InterpolatingRssIngest
from gcs_loc.geo import LocalFrame
from gcs_loc.link.base import GCS_SYSID, PositionSample, RssSample
from gcs_loc.mission import Constraints, Emitter, Estimator, Mission, Origin, Vehicle
from gcs_loc.planning import SwarmState
from gcs_loc.service.live import LiveView, NullView
from gcs_loc.service.outputs import RunOutputs, rejected_samples
from gcs_loc.service.runner import LAG_LIMIT_S, RunnerSettings
from gcs_loc.service.tick import TickInput

if TYPE_CHECKING:
    from gcs_loc.tools.calibration import SysidCalibration

__all__ = ["LogContent", "read_log", "replay_log", "default_mission", "assumptions", "read_truth"]

DEFAULT_ALTITUDE_M = 100.0
# The channel a replay without a mission assumes (docs/contracts.md §5.1): p0 is estimated;
# γ (around 2.5) and the scale of a range-independent σ (α = 0) are estimated too (typical real
# shadowed links), and each receiver's offset.
DEFAULT_GAMMA = 2.5
# Its prior sd: real links range from 2 (free space) to 4-5 (indoors, cluttered).
DEFAULT_GAMMA_SD = 1.0
DEFAULT_SIGMA_DB = 4.0
# Prior sd of each receiver's offset (dB): receivers are rarely calibrated.
DEFAULT_OFFSET_SD_DB = 6.0
# A static emitter (the particles of a moving model, even 5 % of them at 0.1 m/s, took the
# real indoor recordings' estimates from ~4 m to 20-35 m; a mission file can say otherwise).
DEFAULT_SPEED_SD_MPS = 0.1
DEFAULT_VMAX_MPS = 2.0
DEFAULT_ACCEL_SD_MPS2 = 0.0005
DEFAULT_STATIC_FRACTION = 1.0
# Metropolis-Hastings moves of its particles a tick, judged by every sample so far (a long
# static recording depletes a sequential filter; docs/estimation.md "Rejuvenation").
DEFAULT_MCMC_STEPS = 6
# Its region: the flown positions' box widened by this factor × its larger side, clipped.
REGION_MARGIN_FACTOR = 3.0
REGION_MARGIN_MIN_M = 100.0
REGION_MARGIN_MAX_M = 3000.0


# A drone's clock that jumps ahead by more than this (vehicle seconds) and then comes back is a
# spoofed or corrupted time: the samples of the jump are rejected (``clock_ahead``).
CLOCK_JUMP_S = 10.0
# A step back of more than this is a reboot (the registry's rule): the clock restarts.
REBOOT_STEP_S = 5.0
# Samples more than this many ticks after the newest one start a new segment of ticks (the
# tick grid restarts there), so a gap in the log never costs more than this many empty ticks.
SEGMENT_GAP_TICKS = 10
# A replay without a mission puts its origin at the first drone fix that lies within this
# distance of the median of the drones' first ORIGIN_FIXES fixes.
ORIGIN_FIXES = 20
ORIGIN_AGREE_M = 50_000.0
EARTH_RADIUS_M = 6_378_137.0


@dataclass
class LogContent:
    """What a tlog holds for estimation: samples in record order, and counts.

    Attributes
    ----------
    events : list of (kind, sample)
        ``("rss", RssSample)`` and ``("pos", PositionSample)`` in the order recorded, the
        rejected ones left out.
    rss_sysids : list of int
        System ids that sent RSS, sorted.
    records, bad : int
        Records read, and bad ones (CRC failures, garbage, a truncated tail).
    by_sysid : dict
        Messages per source system id.
    rejected : dict
        Samples the plausibility gates rejected, by reason (``clock_ahead``,
        ``rss_not_finite``, ``position_invalid``).
    """

    events: list[tuple[str, Any]]
    rss_sysids: list[int]
    records: int
    bad: int
    by_sysid: dict[int, int]
    first_position: PositionSample | None = None
    first_alt_amsl_m: float = math.nan
    rejected: dict[str, int] = field(default_factory=dict)


def clock_spikes(t_ms: NDArray[np.int64], jump_ms: float = CLOCK_JUMP_S * 1000.0,
                 reboot_ms: float = REBOOT_STEP_S * 1000.0) -> NDArray[np.bool_]:
    """(N,) which of one drone's clock readings (ms, shape (N,), record order) are a spike.

    The readings split into runs at every jump ahead of more than ``jump_ms`` and every step
    back of more than ``reboot_ms``. A run that jumps ahead of the clock accepted so far and is
    followed by a run that comes back below its start (by more than ``jump_ms``) without
    falling behind that clock by more than ``reboot_ms`` (which would be a reboot) is a spike:
    a time the drone's clock never had. A jump that stays (a gap in the log) is kept.
    """
    t = np.asarray(t_ms, dtype=np.float64)
    out = np.zeros(t.size, dtype=bool)
    if t.size < 2:
        return out
    d = np.diff(t)
    starts = np.concatenate([[0], np.flatnonzero((d > jump_ms) | (d < -reboot_ms)) + 1, [t.size]])
    clock = t[0]
    for a, b, c in zip(starts[:-2], starts[1:-1], starts[2:], strict=True):
        # the clock accepted so far includes run [a, b) unless it was a spike; run [b, c) is
        # judged by the run after it
        if not out[a]:
            clock = max(clock, float(np.max(t[a:b])))
        if t[b] > clock + jump_ms and c < t.size:
            nxt = t[c]
            if nxt < t[b] - jump_ms and nxt >= clock - reboot_ms:
                out[b:c] = True
    return out


def read_log(path: Path, rss_name: str = "RSS") -> LogContent:
    """Read a tlog to its end and keep the plausible RSS and position samples of every drone.

    Rejected (counted in ``rejected``, never kept): non-finite RSS, positions with an
    impossible lat/lon, and samples whose time is a spike of the drone's clock
    (:func:`clock_spikes`).

    Raises
    ------
    LogError
        Unreadable, or not a tlog (from :func:`gcs_loc.link.tlog.read_tlog`).
    """
    from gcs_loc.link.tlog import read_tlog

    events: list[tuple[str, Any]] = []
    by_sysid: dict[int, int] = {}
    records = bad = 0
    rejected = {"clock_ahead": 0, "rss_not_finite": 0, "position_invalid": 0}
    alt_amsl: dict[tuple[int, int], float] = {}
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
                rejected["rss_not_finite"] += 1
                continue
            events.append(("rss", RssSample(src, int(m.time_boot_ms), float(m.value))))
        elif typ == "GLOBAL_POSITION_INT":
            if m.lat == 0 and m.lon == 0:
                continue  # no GPS fix yet
            if not (abs(m.lat) <= 900_000_000 and abs(m.lon) <= 1_800_000_000):
                rejected["position_invalid"] += 1
                continue
            ps = PositionSample(src, int(m.time_boot_ms), m.lat * 1e-7, m.lon * 1e-7,
                                m.relative_alt * 1e-3, m.vx * 1e-2, m.vy * 1e-2)
            events.append(("pos", ps))
            alt_amsl.setdefault((src, ps.time_boot_ms), m.alt * 1e-3)
    events = _drop_clock_spikes(events, rejected)
    rss_ids = sorted({s.sysid for k, s in events if k == "rss"})
    content = LogContent(events, rss_ids, records, bad, by_sysid, rejected=rejected)
    fp = _first_agreeing_fix([s for k, s in events if k == "pos" and s.sysid in set(rss_ids)])
    if fp is not None:
        content.first_position = fp
        content.first_alt_amsl_m = alt_amsl[(fp.sysid, fp.time_boot_ms)]
    return content


def _first_agreeing_fix(fixes: list[PositionSample], n: int = ORIGIN_FIXES
                        ) -> PositionSample | None:
    """The first fix within ``ORIGIN_AGREE_M`` of the median of the first ``n`` (a lone
    corrupted first fix, e.g. at the pole, must not become a replay's origin)."""
    if not fixes:
        return None
    head = fixes[:n]
    lat = np.array([f.lat_deg for f in head])
    lon = np.array([f.lon_deg for f in head])
    lat0, lon0 = float(np.median(lat)), float(np.median(lon))
    north_m = np.radians(lat - lat0) * EARTH_RADIUS_M
    east_m = np.radians(lon - lon0) * EARTH_RADIUS_M * np.cos(np.radians(lat0))
    near = np.flatnonzero(np.hypot(north_m, east_m) <= ORIGIN_AGREE_M)
    return head[int(near[0])] if near.size else fixes[0]


def _drop_clock_spikes(events: list[tuple[str, Any]], rejected: dict[str, int]
                       ) -> list[tuple[str, Any]]:
    """``events`` without the samples whose time is a spike of their drone's clock."""
    by_drone: dict[int, list[int]] = {}
    for i, (_, s) in enumerate(events):
        by_drone.setdefault(s.sysid, []).append(i)
    drop = np.zeros(len(events), dtype=bool)
    for idx in by_drone.values():
        t_ms = np.fromiter((events[i][1].time_boot_ms for i in idx), dtype=np.int64,
                           count=len(idx))
        drop[np.asarray(idx)[clock_spikes(t_ms)]] = True
    rejected["clock_ahead"] += int(np.count_nonzero(drop))
    return [e for e, d in zip(events, drop.tolist(), strict=True) if not d]


def _safe_name(text: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "replay"
    return name[:64]


def _region_m(content: LogContent, frame: LocalFrame, sysids: set[int]) -> tuple[NDArray, float]:
    """The flown positions' bounding box ``[[xmin, ymin], [xmax, ymax]]`` (m, local frame)
    and the margin it is widened by (:data:`REGION_MARGIN_FACTOR` × its larger side, clipped
    to [:data:`REGION_MARGIN_MIN_M`, :data:`REGION_MARGIN_MAX_M`])."""
    ll = np.array([(s.lat_deg, s.lon_deg) for k, s in content.events
                   if k == "pos" and s.sysid in sysids], dtype=np.float64).reshape(-1, 2)
    xy = frame.to_local(ll[:, 0], ll[:, 1])[:, :2]
    # a stray far fix (the plausibility gate rejects it, docs/contracts.md §3.3.1) must not
    # stretch the region: only the positions within ORIGIN_AGREE_M of the origin count
    near = np.hypot(xy[:, 0], xy[:, 1]) <= ORIGIN_AGREE_M
    xy = xy[near] if near.any() else np.zeros((1, 2))
    box = np.array([xy.min(axis=0), xy.max(axis=0)])
    margin = float(np.clip(REGION_MARGIN_FACTOR * np.max(box[1] - box[0]),
                           REGION_MARGIN_MIN_M, REGION_MARGIN_MAX_M))
    return box, margin


def default_mission(content: LogContent, log_path: Path, tick_s: float | None) -> Mission:
    """A mission for a log replayed without one (``docs/contracts.md`` §5.1): the drones that
    sent RSS, origin at the first fix, the channel unknown (p0 estimated; γ, σ the defaults of
    :data:`DEFAULT_GAMMA`, :data:`DEFAULT_SIGMA_DB`, constant σ), and a geofence around the
    flown positions widened by a margin (:func:`_region_m`)."""
    fp = content.first_position
    if fp is None:
        raise LogError(
            f"{log_path} has RSS but no GLOBAL_POSITION_INT from the drones that sent it, "
            "so the samples cannot be placed"
        )
    try:
        origin = Origin(lat_deg=fp.lat_deg, lon_deg=fp.lon_deg,
                        alt_m=float(np.clip(content.first_alt_amsl_m - fp.relative_alt_m,
                                            -500, 1e4)))
        rss_ids = [s for s in content.rss_sysids if s != GCS_SYSID]
        box, margin = _region_m(content,
                                LocalFrame(origin.lat_deg, origin.lon_deg, origin.alt_m),
                                set(rss_ids))
        (x0, y0), (x1, y1) = box[0] - margin, box[1] + margin
        fence = [(float(x0), float(y0)), (float(x1), float(y0)), (float(x1), float(y1)),
                 (float(x0), float(y1))]
        vehicles = [
            Vehicle(id=f"uav{s}", sysid=s, connection="replay", start_x_m=0.0, start_y_m=0.0,
                    altitude_m=DEFAULT_ALTITUDE_M)
            for s in rss_ids
        ]
        planner: dict[str, Any] = {} if tick_s is None else {"tick_s": tick_s}
        return Mission(name=_safe_name(log_path.stem), origin=origin, vehicles=vehicles,
                       emitter=Emitter(p0_dbm="unknown", gamma=DEFAULT_GAMMA, alpha=0.0,
                                       sigma0_db=DEFAULT_SIGMA_DB),
                       planner=planner, constraints=Constraints(geofence=fence),
                       duration_s=3600.0,
                       estimator=Estimator(gamma="unknown", gamma_sd=DEFAULT_GAMMA_SD,
                                           sigma="unknown",
                                           receiver_offset_sd_db=DEFAULT_OFFSET_SD_DB,
                                           speed_sd_mps=DEFAULT_SPEED_SD_MPS,
                                           vmax_mps=DEFAULT_VMAX_MPS,
                                           accel_sd_mps2=DEFAULT_ACCEL_SD_MPS2,
                                           static_fraction=DEFAULT_STATIC_FRACTION,
                                           mcmc_steps=DEFAULT_MCMC_STEPS))
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"])
        raise LogError(
            f"{log_path}: the mission built from its first position fix (sysid {fp.sysid}, "
            f"time_boot_ms {fp.time_boot_ms}) is invalid: {where or exc.title}: {err['msg']}"
        ) from None


def _calibrated(content: LogContent, mission: Mission, cal: SysidCalibration
                ) -> tuple[LogContent, Mission]:
    """``content`` with each calibrated drone's offset taken off its RSS, and ``mission``
    with the calibration's channel priors."""
    events = [(k, s._replace(rss_dbm=s.rss_dbm - cal.offsets_db[s.sysid]))
              if k == "rss" and s.sysid in cal.offsets_db else (k, s)
              for k, s in content.events]
    est = mission.estimator.model_copy(update={
        "gamma": "unknown", "gamma_sd": max(cal.gamma_sd, 1e-3),
        "receiver_offset_sd_db": cal.offset_sd_db})
    em = mission.emitter.model_copy(update={"gamma": cal.gamma})
    return (dataclasses.replace(content, events=events),
            mission.model_copy(update={"estimator": est, "emitter": em}))


def _channel_assumptions(mission: Mission) -> list[str]:
    em, est = mission.emitter, mission.estimator
    if est.ml_fix:  # the ML fix assumes the channel, whichever tracker fuses it
        return [f"assumed: path-loss exponent gamma {em.gamma:g} (not estimated)",
                f"assumed: RSS noise {em.sigma0_db:g} dB at every range (alpha {em.alpha:g})"]
    g = (f"estimated (prior {em.gamma:g} ± {est.gamma_sd:g})" if est.gamma == "unknown"
         else "(not estimated)")
    sig = "scale estimated" if est.sigma == "unknown" else "(not estimated)"
    off = (f"each receiver's offset estimated (prior sd {est.receiver_offset_sd_db:g} dB)"
           if est.receiver_offset_sd_db > 0 else "receivers calibrated (no offsets)")
    return [f"assumed: path-loss exponent gamma {g}",
            f"assumed: RSS noise {em.sigma0_db:g} dB at every range (alpha {em.alpha:g}), {sig}",
            f"assumed: {off}"]


def assumptions(mission: Mission, content: LogContent) -> list[str]:
    """What a replay without a mission assumed (``mission`` is :func:`default_mission`'s for
    ``content``), one sentence per line, for the operator."""
    em = mission.emitter
    sysids = [v.sysid for v in mission.vehicles]
    frame = LocalFrame(mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m)
    box, margin = _region_m(content, frame, set(sysids))
    lo, hi = box[0] - margin, box[1] + margin
    return [
        f"assumed: the drones are the {len(sysids)} system id(s) that sent RSS {em.rss_name!r}: "
        f"{sysids}",
        f"assumed: origin at the first drone fix that agrees with the others, lat {mission.origin.lat_deg:.7f}, lon "
        f"{mission.origin.lon_deg:.7f}",
        f"assumed: p0 unknown, estimated (start guess {em.p0_guess_dbm:g} dBm)",
        *_channel_assumptions(mission),
        "assumed: the emitter is on the ground, each drone at the log's relative altitude",
        *(["assumed: the emitter does not move (give a mission to track a moving one)"]
          if mission.estimator.method == "particle"
          and mission.estimator.static_fraction >= 1.0 else []),
        f"assumed: region (geofence) x {lo[0]:.0f}..{hi[0]:.0f} m, y {lo[1]:.0f}..{hi[1]:.0f} m: "
        f"the flown positions widened by {margin:.0f} m",
        f"assumed: one tick every {mission.planner.tick_s:g} s",
    ]


def read_truth(path: Path) -> tuple[float, float]:
    """The static emitter's true (lat_deg, lon_deg) from ``path``: a JSON object with
    ``{"emitter": {"lat_deg": ..., "lon_deg": ...}}`` (the sidecar of ``gcs-loc convert-rss``).

    Raises
    ------
    InputError
        Unreadable, not JSON, or without a finite position in range.
    """
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        lat, lon = float(data["emitter"]["lat_deg"]), float(data["emitter"]["lon_deg"])
    except OSError as exc:
        raise InputError(f"truth file {path} cannot be read: {exc.strerror}") from exc
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"truth file {path} is not JSON: {exc}") from exc
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"truth file {path} has no emitter.lat_deg / emitter.lon_deg "
                         f"numbers ({type(exc).__name__}: {exc})") from exc
    if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
        raise InputError(f"truth file {path}: emitter position ({lat}, {lon}) is not a lat/lon")
    return lat, lon


def replay_log(
    log_path: Path,
    mission: Mission | None,
    out_dir: Path,
    tick_s: float | None = None,
    plan: bool = False,
    view: LiveView | None = None,
    planning: tuple[Any, Any] | None = None,
    settings: RunnerSettings = RunnerSettings(),
    truth_deg: tuple[float, float] | None = None,
    calibration: SysidCalibration | None = None,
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
    planning : (predictor, planner), optional
        Needed when ``plan``.
    settings : RunnerSettings
        The live run's grace (for identical tick cuts).
    truth_deg : (lat_deg, lon_deg), optional
        A static emitter's true position: ``true_*``/``err_m`` in ``track.csv`` and
        ``rmse_m``/``final_error_m`` in ``summary.json`` are then filled.
    calibration : SysidCalibration, optional
        Receivers calibrated on other recordings (:mod:`gcs_loc.tools.calibration`): each
        drone's offset is subtracted from its RSS, and the file's γ (± its sd) and the offsets'
        remaining sd become the estimator's priors.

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
    given = mission is not None
    if mission is None:
        mission = default_mission(content, log_path, tick_s)
    if calibration is not None:
        content, mission = _calibrated(content, mission, calibration)
    if not given:
        for line in assumptions(mission, content):
            view.say(line)
    if calibration is not None:
        cal_ids = sorted(set(calibration.offsets_db) & set(content.rss_sysids))
        view.say(f"assumed: receivers calibrated: offsets of system id(s) {cal_ids} subtracted "
                 f"from their RSS, gamma prior {calibration.gamma:.2f} ± "
                 f"{calibration.gamma_sd:.2f}, remaining offset sd "
                 f"{calibration.offset_sd_db:.1f} dB")
    tick = float(tick_s if tick_s is not None else mission.planner.tick_s)
    sysids = [v.sysid for v in mission.vehicles]
    if not set(sysids) & set(content.rss_sysids):
        raise LogError(
            f"{log_path}: RSS comes from system id(s) {content.rss_sysids}, none of them a "
            f"drone of mission {mission.name!r} ({sysids})"
        )
    frame = LocalFrame(mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m)
    true_m = None if truth_deg is None else frame.to_local(*truth_deg)[:2]
    ingest = InterpolatingRssIngest(frame, sysids, gate=gate_of(mission))
    if tick != mission.planner.tick_s:
        mission = mission.model_copy(
            update={"planner": mission.planner.model_copy(update={"tick_s": tick})})
    # without planning, the solver estimates only (it never calls a predictor or planner)
    solver = build_solver(mission, stages=planning if plan and planning is not None
                          else (None, None))
    core = build_core(mission, solver, settings)
    outputs = RunOutputs(out_dir, len(sysids))
    altitude = np.array([v.altitude_m for v in mission.vehicles], dtype=np.float64)
    plan_rows: list[list[Any]] = []
    grace = settings.close_grace_s
    mine = set(sysids)

    rss_times = [s.time_boot_ms / 1000.0 for k, s in content.events if k == "rss" and
                 s.sysid in mine]
    t_start = math.floor(min(rss_times) / tick) * tick
    newest = -math.inf

    def close(t0: float) -> None:
        t1 = t0 + tick
        batch = ingest.close_tick(t0, t1)
        grid = np.arange(t0, t1, 1.0)
        core.add_flight(ingest.positions_at(grid),
                        np.concatenate([np.hypot(r[:, 4], r[:, 5])
                                        for r in ingest.reports_between(t0, t1)]))
        uav = ingest.positions_at(t1)[:, 0, :]
        state = _offline_state(uav, altitude) if plan and planning is not None else None
        sol = core.solve(TickInput(batch, plan=state is not None, state=state))
        if sol.result is not None:
            plan_rows.append([t1, *np.asarray(sol.result.next_pos_m, float).ravel(),
                              sol.plan_ms, "yes" if sol.result.feasible else "no",
                              sol.result.fallback or ""])
        elif sol.planned and sol.est.track is not None and sol.why is not None:
            view.say(f"t = {t1:.0f} s: {sol.why}")
        row = core.record(sol, true_m, uav[:, :2])
        outputs.write_row(row)
        view.tick({"tick": core.acc.ticks, "ticks": None, "t_s": t1, "est_m": row.est_m,
                   "err_m": row.err_m, "plan_ms": row.plan_ms, "mode": row.mode, "drones": [],
                   "crlb_rmse_m": row.crlb_rmse_m, "est_vel_mps": row.est_vel_mps,
                   "est_cov_m2": row.est_cov_m2, "uav_m": row.uav_m,
                   # --plan: the plan over the horizon and the predicted emitter path
                   "plan_m": sol.result.trajectory_m if sol.result is not None else None,
                   "predicted_m": sol.predicted_m, "predicted_cov_m2": sol.predicted_cov_m2})

    # a live run closes a tick once every live drone has reported its end plus the grace (or
    # a drone lags by LAG_LIMIT_S more): the same rule here, with "live" = heard in the tick
    clock: dict[int, float] = {}
    heard: set[int] = set()
    gap_s = SEGMENT_GAP_TICKS * tick
    for kind, s in content.events:
        if s.sysid not in mine:
            continue
        t_s = s.time_boot_ms / 1000.0
        if t_s > max(newest, t_start) + gap_s:
            # a jump in vehicle time (a gap in the log): the ticks restart there, so the
            # number of ticks stays bounded by the samples present
            if newest >= t_start:
                close(t_start)
            view.say(f"vehicle time jumps from {max(newest, t_start):.0f} s to {t_s:.0f} s: "
                     "a new segment of ticks starts")
            t_start = math.floor(t_s / tick) * tick
            heard = set()
        if kind == "rss":
            ingest.add_rss([s])
        else:
            ingest.add_positions([s])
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

    foreign = sum(n for sid, n in content.by_sysid.items()
                  if sid not in mine and sid not in (0, GCS_SYSID))
    summary = core.summary("completed", mission=mission.name, frame=frame, vehicles_lost=0,
                           counters={"messages_rx": content.records - content.bad,
                                     "messages_bad": content.bad, "messages_foreign": foreign},
                           rejected=rejected_samples(content.rejected, ingest.counters.rejected()))
    if any(summary["rejected_samples"].values()):
        view.say("implausible samples kept from the estimate: " + ", ".join(
            f"{n} {why.replace('_', ' ')}" for why, n in summary["rejected_samples"].items() if n))
    outputs.write_summary(summary)
    if plan:
        head = ["t_s"] + [f"uav{i + 1}_{c}" for i in range(len(sysids))
                          for c in ("cmd_x_m", "cmd_y_m")] + ["plan_ms", "feasible", "fallback"]
        outputs.write_extra_csv("plan.csv", head, plan_rows)
    try:
        outputs.write_final(mission, f"{mission.name} (replay)")
    except GcsLocError as exc:
        view.say(str(exc))
    outputs.close()
    view.close()
    return summary


def _offline_state(uav: NDArray, altitude_m: NDArray) -> SwarmState | None:
    """The swarm as the log shows it at a tick's end, for an offline plan: unknown drones at
    the known ones' mean, altitudes from the log where it has them (None: nobody is known)."""
    known = np.all(np.isfinite(uav[:, :2]), axis=1)
    if not known.any():
        return None
    pos = np.where(known[:, None], uav[:, :2], np.nanmean(uav[known, :2], axis=0))
    alt = np.where(known & np.isfinite(uav[:, 2]) & (uav[:, 2] > 1.0), uav[:, 2], altitude_m)
    return SwarmState(pos_m=pos, vel_mps=np.zeros_like(pos), alive=known, altitude_m=alt)
