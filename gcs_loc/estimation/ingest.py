"""Time alignment of RSS samples to the receiving drone's position, in per-tick batches.

Each drone reports ``NAMED_VALUE_FLOAT`` RSS samples and ``GLOBAL_POSITION_INT`` fixes, both
stamped with its ``time_boot_ms``. A sample is placed where its drone was at that instant by
linear interpolation between the neighbouring position reports (local East-North frame, relative
altitude), or by a short extrapolation with the reported velocity when it lies at most
``max_gap_s`` beyond the newest (or before the oldest) report. Duplicates (same sysid and
``time_boot_ms``) and stale samples (belonging to a tick already closed, e.g. late packets or a
clock that stepped back) are dropped and counted. Batches are cut on vehicle time, so replaying a
log cuts exactly the batches a live run cut.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_loc.estimation.base import TickBatch
from gcs_loc.geo import LocalFrame

__all__ = ["InterpolatingRssIngest", "IngestCounters", "PlausibilityGate"]


@dataclass(frozen=True)
class PlausibilityGate:
    """What a sample on the wire must look like to reach the estimate (docs/contracts.md §3.3).

    Attributes
    ----------
    rss_min_dbm, rss_max_dbm : float
        RSS outside ``[rss_min_dbm, rss_max_dbm]`` dBm (or not finite) is rejected.
    region_center_m : (float, float)
        Centre of the mission's region, local East-North frame, m.
    region_radius_m : float
        A position fix farther than this from the centre (m), or with an impossible or
        non-finite lat/lon, is rejected.
    """

    rss_min_dbm: float = -200.0
    rss_max_dbm: float = 50.0
    region_center_m: tuple[float, float] = (0.0, 0.0)
    region_radius_m: float = np.inf

    def rss_ok(self, rss_dbm: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(N,) whether each RSS value (dBm, shape (N,)) is plausible."""
        r = np.asarray(rss_dbm, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r >= self.rss_min_dbm) & (r <= self.rss_max_dbm)

    def latlon_ok(self, lat_deg: NDArray[np.float64], lon_deg: NDArray[np.float64]
                  ) -> NDArray[np.bool_]:
        """(N,) whether each lat/lon (deg, shape (N,)) is a place on Earth."""
        lat = np.asarray(lat_deg, dtype=np.float64)
        lon = np.asarray(lon_deg, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            return np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90.0) & (
                np.abs(lon) <= 180.0)

    def in_region(self, xy_m: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(N,) whether each local position (m, shape (N, 2+)) lies inside the region."""
        xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, np.shape(xy_m)[-1])[:, :2]
        d = np.hypot(xy[:, 0] - self.region_center_m[0], xy[:, 1] - self.region_center_m[1])
        with np.errstate(invalid="ignore"):
            return np.isfinite(d) & (d <= self.region_radius_m)


@dataclass
class IngestCounters:
    """What the ingest dropped, by reason (counts of samples)."""

    rss_accepted: int = 0
    rss_duplicate: int = 0
    rss_stale: int = 0
    rss_unaligned: int = 0
    rss_foreign: int = 0
    position_duplicate: int = 0
    rss_out_of_range: int = 0
    position_invalid: int = 0
    position_out_of_region: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)

    def rejected(self) -> dict[str, int]:
        """The samples the plausibility gate rejected, by reason."""
        return {"rss_out_of_range": self.rss_out_of_range,
                "position_invalid": self.position_invalid,
                "position_out_of_region": self.position_out_of_region}


class _DroneTrack:
    """Position history of one drone: time (s), east, north, altitude (m), ve, vn (m/s)."""

    __slots__ = ("rows", "times", "_cache")

    def __init__(self) -> None:
        self.rows: list[tuple[float, float, float, float, float, float]] = []
        self.times: set[float] = set()
        self._cache: NDArray[np.float64] | None = None

    def add(self, row: tuple[float, float, float, float, float, float]) -> bool:
        if row[0] in self.times:
            return False
        self.times.add(row[0])
        self.rows.append(row)
        self._cache = None
        return True

    def array(self) -> NDArray[np.float64]:
        """(K, 6) rows sorted by time."""
        if self._cache is None:
            a = np.asarray(self.rows, dtype=np.float64).reshape(-1, 6)
            self._cache = a[np.argsort(a[:, 0], kind="stable")]
        return self._cache

    def prune_before(self, t_s: float) -> None:
        """Drop reports older than ``t_s`` but keep the newest one before it (an anchor)."""
        a = self.array()
        if a.shape[0] < 2:
            return
        keep_from = max(int(np.searchsorted(a[:, 0], t_s, side="right")) - 1, 0)
        if keep_from == 0:
            return
        a = a[keep_from:]
        self.rows = [tuple(r) for r in a.tolist()]  # type: ignore[misc]
        self.times = set(a[:, 0].tolist())
        self._cache = a

    def at(self, t_s: NDArray[np.float64], max_gap_s: float) -> NDArray[np.float64]:
        """(T, 3) east, north, altitude at times ``t_s``; NaN rows where no report is near.

        Inside the history: linear interpolation unless the bracketing reports are more than
        ``2 max_gap_s`` apart. Outside: extrapolation with the nearest report's velocity up to
        ``max_gap_s`` away.
        """
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        out = np.full((t.size, 3), np.nan)
        a = self.array()
        if a.shape[0] == 0 or t.size == 0:
            return out
        tt = a[:, 0]
        for k in range(3):
            out[:, k] = np.interp(t, tt, a[:, 1 + k])
        idx = np.searchsorted(tt, t, side="right")  # first report after t
        inside = (idx > 0) & (idx < tt.size)
        gap = np.where(inside, tt[np.minimum(idx, tt.size - 1)] - tt[np.maximum(idx - 1, 0)], 0.0)
        exact = np.isin(t, tt)
        out[inside & (gap > 2.0 * max_gap_s) & ~exact] = np.nan
        for side, ref in ((idx == 0, 0), (idx == tt.size, tt.size - 1)):
            dt = t - tt[ref]
            ok = side & (np.abs(dt) <= max_gap_s)
            out[side & ~ok & ~exact] = np.nan
            if np.any(ok & ~exact):
                sel = ok & ~exact
                out[sel, 0] = a[ref, 1] + a[ref, 4] * dt[sel]
                out[sel, 1] = a[ref, 2] + a[ref, 5] * dt[sel]
                out[sel, 2] = a[ref, 3]
        return out


class InterpolatingRssIngest:
    """Collects RSS and position reports of a set of drones and cuts aligned per-tick batches.

    Parameters
    ----------
    frame : LocalFrame
        The mission's local East-North frame.
    sysids : sequence of int
        The drones of the mission; reports from any other system id are counted and ignored.
    max_gap_s : float
        How far (vehicle seconds) a sample may lie beyond its drone's reports to be extrapolated;
        reports more than twice this apart are not interpolated across.
    keep_s : float
        How much position history before the last closed tick is kept (for metrics and late
        samples), seconds.
    gate : PlausibilityGate
        Samples it rejects are counted (``counters.rejected()``) and never reach a batch.
    """

    def __init__(
        self,
        frame: LocalFrame,
        sysids: Sequence[int],
        max_gap_s: float = 2.0,
        keep_s: float = 10.0,
        gate: PlausibilityGate = PlausibilityGate(),
    ) -> None:
        self.gate = gate
        self.frame = frame
        self.sysids = [int(s) for s in sysids]
        self.max_gap_s = float(max_gap_s)
        self.keep_s = float(keep_s)
        self.counters = IngestCounters()
        self._tracks = {s: _DroneTrack() for s in self.sysids}
        self._pending: dict[int, dict[int, float]] = {s: {} for s in self.sysids}
        self._closed_until_s = -np.inf

    @property
    def closed_until_s(self) -> float:
        """End of the last closed tick (vehicle seconds); samples before it are stale."""
        return float(self._closed_until_s)

    # -- input ------------------------------------------------------------------------------
    def add_positions(self, samples: Iterable[Any]) -> int:
        """Add ``PositionSample``-like reports (sysid, time_boot_ms, lat_deg, lon_deg,
        relative_alt_m, vn_mps, ve_mps). Returns how many were new."""
        rows = [s for s in samples if int(s.sysid) in self._tracks]
        if not rows:
            return 0
        lat = np.array([s.lat_deg for s in rows], dtype=np.float64)
        lon = np.array([s.lon_deg for s in rows], dtype=np.float64)
        rest = np.array([[s.relative_alt_m, s.ve_mps, s.vn_mps] for s in rows], dtype=np.float64)
        valid = self.gate.latlon_ok(lat, lon) & np.all(np.isfinite(rest), axis=1)
        self.counters.position_invalid += int(np.count_nonzero(~valid))
        enu = np.full((len(rows), 3), np.nan)
        if np.any(valid):
            enu[valid] = self.frame.to_local(lat[valid], lon[valid]).reshape(-1, 3)
        inside = valid & self.gate.in_region(enu)
        self.counters.position_out_of_region += int(np.count_nonzero(valid & ~inside))
        added = 0
        for s, (x, y, _), ok in zip(rows, enu, inside.tolist(), strict=True):
            if not ok:
                continue
            row = (
                int(s.time_boot_ms) / 1000.0, float(x), float(y), float(s.relative_alt_m),
                float(s.ve_mps), float(s.vn_mps),
            )
            if self._tracks[int(s.sysid)].add(row):
                added += 1
            else:
                self.counters.position_duplicate += 1
        return added

    def add_rss(self, samples: Iterable[Any]) -> int:
        """Add ``RssSample``-like samples (sysid, time_boot_ms, rss_dbm). Returns how many were
        kept (not duplicate, not stale, not foreign, finite)."""
        kept = 0
        for s in samples:
            sysid = int(s.sysid)
            pend = self._pending.get(sysid)
            if pend is None:
                self.counters.rss_foreign += 1
                continue
            t_ms = int(s.time_boot_ms)
            value = float(s.rss_dbm)
            if t_ms / 1000.0 < self._closed_until_s:
                self.counters.rss_stale += 1
                continue
            if t_ms in pend:
                self.counters.rss_duplicate += 1
                continue
            if not np.isfinite(value):
                self.counters.rss_unaligned += 1
                continue
            if not (self.gate.rss_min_dbm <= value <= self.gate.rss_max_dbm):
                self.counters.rss_out_of_range += 1
                continue
            pend[t_ms] = value
            kept += 1
        return kept

    # -- output -----------------------------------------------------------------------------
    def close_tick(self, t_start_s: float, t_end_s: float) -> TickBatch:
        """Cut the batch of samples with ``t_start_s <= t < t_end_s`` and close that interval.

        Samples before ``t_start_s`` still pending are stale (counted, dropped); samples at or
        after ``t_end_s`` stay for the next tick.
        """
        sys_l: list[NDArray] = []
        t_l: list[NDArray] = []
        r_l: list[NDArray] = []
        u_l: list[NDArray] = []
        for sysid in self.sysids:
            pend = self._pending[sysid]
            if not pend:
                continue
            keys = np.fromiter(pend.keys(), dtype=np.int64, count=len(pend))
            t_s = keys / 1000.0
            in_tick = (t_s >= t_start_s) & (t_s < t_end_s)
            old = t_s < t_start_s
            self.counters.rss_stale += int(np.count_nonzero(old))
            done = keys[in_tick | old]
            if np.any(in_tick):
                order = np.argsort(keys[in_tick])
                k_in = keys[in_tick][order]
                vals = np.array([pend[int(k)] for k in k_in], dtype=np.float64)
                pos = self._tracks[sysid].at(k_in / 1000.0, self.max_gap_s)
                ok = np.all(np.isfinite(pos), axis=1)
                self.counters.rss_unaligned += int(np.count_nonzero(~ok))
                self.counters.rss_accepted += int(np.count_nonzero(ok))
                sys_l.append(np.full(int(ok.sum()), sysid, dtype=np.int64))
                t_l.append(k_in[ok] / 1000.0)
                r_l.append(vals[ok])
                u_l.append(pos[ok])
            for k in done.tolist():
                del pend[k]
        self._closed_until_s = max(self._closed_until_s, float(t_end_s))
        for tr in self._tracks.values():
            tr.prune_before(float(t_end_s) - self.keep_s)
        if sys_l:
            sysid_a = np.concatenate(sys_l)
            t_a = np.concatenate(t_l)
            order = np.lexsort((sysid_a, t_a))
            return TickBatch(
                float(t_start_s), float(t_end_s), sysid_a[order], t_a[order],
                np.concatenate(r_l)[order], np.concatenate(u_l)[order],
            )
        return TickBatch(
            float(t_start_s), float(t_end_s), np.zeros(0, np.int64), np.zeros(0),
            np.zeros(0), np.zeros((0, 3)),
        )

    def positions_at(self, t_s: float | NDArray) -> NDArray[np.float64]:
        """(M, T, 3) every mission drone's east, north, altitude at vehicle times ``t_s``
        (mission order; NaN where unknown)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        return np.stack([self._tracks[s].at(t, self.max_gap_s) for s in self.sysids])

    def reports_between(
        self, t0_s: float, t1_s: float
    ) -> list[NDArray[np.float64]]:
        """Per mission drone, the (K, 6) reports (t, x, y, alt, ve, vn) with ``t0 <= t < t1``."""
        out = []
        for s in self.sysids:
            a = self._tracks[s].array()
            out.append(a[(a[:, 0] >= t0_s) & (a[:, 0] < t1_s)])
        return out

    def latest_time_s(self) -> float:
        """The newest position report time of any drone (vehicle seconds), -inf if none."""
        best = -np.inf
        for tr in self._tracks.values():
            a = tr.array()
            if a.shape[0]:
                best = max(best, float(a[-1, 0]))
        return float(best)

    def earliest_rss_time_s(self) -> float:
        """The oldest pending RSS sample time (vehicle seconds), +inf if none."""
        best = np.inf
        for pend in self._pending.values():
            if pend:
                best = min(best, min(pend) / 1000.0)
        return float(best)
