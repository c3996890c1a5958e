"""Cursor-on-Target events of ``--cot URL`` (``docs/contracts.md`` §4.6): every tick, one
event for each drone (an air track) and one for the emitter estimate with its 95 % ellipse.

Plain CoT 2.0 XML (``<event>`` with ``<point>`` and ``<detail>``), one event per datagram; the
socket is the link layer's (:class:`gcs_loc.link.cot.CotUdpSender`). :class:`CotView` wraps the
operator's live view: it passes everything on and sends the tick's events beside it.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any, Protocol

import numpy as np

from gcs_loc.geo import LocalFrame
from gcs_loc.service.exports import error_ellipse

__all__ = ["CotPoint", "cot_event", "emitter_event", "drone_event", "CotView",
           "UNKNOWN_ERROR_M", "DRONE_TYPE", "EMITTER_TYPE"]

UNKNOWN_ERROR_M = 9999999.0  # CoT's "unknown" for ce / le
DRONE_TYPE = "a-f-A-M-H-Q"  # friendly, air, military, rotary wing, UAV
EMITTER_TYPE = "a-u-G"  # unknown affiliation, ground
MIN_STALE_S = 30.0


class _Sender(Protocol):
    def send(self, payload: bytes) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class CotPoint:
    """A CoT ``<point>``: WGS-84 degrees, height (m) and its circular / linear errors (m)."""

    lat_deg: float
    lon_deg: float
    hae_m: float
    ce_m: float = UNKNOWN_ERROR_M
    le_m: float = UNKNOWN_ERROR_M


def _stamp(t: datetime) -> str:
    return t.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.") + f"{t.microsecond // 1000:03d}Z"


def _num(v: float, digits: int = 7) -> str:
    return f"{v:.{digits}f}".rstrip("0").rstrip(".") if math.isfinite(v) else "0"


def cot_event(uid: str, type_: str, point: CotPoint, now: datetime, stale_s: float,
              how: str, detail: ET.Element | None = None) -> bytes:
    """One CoT 2.0 ``<event>`` as UTF-8 XML.

    Parameters
    ----------
    uid, type_, how : str
        The event's identity, its CoT type (``a-f-A-…``) and how the position was made
        (``m-g`` GPS, ``m-f`` fused).
    point : CotPoint
    now : datetime
        ``time`` and ``start`` (UTC).
    stale_s : float
        ``stale`` = ``now`` + this many seconds.
    detail : xml.etree.ElementTree.Element, optional
        The ``<detail>`` element (an empty one without).
    """
    ev = ET.Element("event", {
        "version": "2.0", "uid": uid, "type": type_, "how": how, "time": _stamp(now),
        "start": _stamp(now), "stale": _stamp(now + timedelta(seconds=float(stale_s))),
    })
    ET.SubElement(ev, "point", {
        "lat": _num(point.lat_deg), "lon": _num(point.lon_deg), "hae": _num(point.hae_m, 2),
        "ce": _num(point.ce_m, 2), "le": _num(point.le_m, 2),
    })
    ev.append(detail if detail is not None else ET.Element("detail"))
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(ev, encoding="utf-8",
                                                                      xml_declaration=False)


def _course_deg(ve_mps: float, vn_mps: float) -> float:
    return math.degrees(math.atan2(ve_mps, vn_mps)) % 360.0


def emitter_event(uid: str, callsign: str, pos_m: Any, vel_mps: Any, cov_m2: Any,
                  frame: LocalFrame, t_s: float, now: datetime, stale_s: float) -> bytes | None:
    """The emitter estimate: a ground point at the estimate with ``ce`` its 1-σ circle (the
    square root of the covariance's larger eigenvalue) and a ``<shape><ellipse>`` of its 95 %
    ellipse (``major``/``minor`` semi-axes in m, ``angle`` the major axis's bearing, degrees
    clockwise from north). None when there is no estimate.

    Parameters
    ----------
    pos_m, vel_mps : array_like, shape (2,)
        Estimate (local frame, m) and its velocity (m/s).
    cov_m2 : array_like, shape (2, 2)
        The estimate's covariance (NaN: unknown; no ellipse then).
    t_s : float
        Vehicle time of the tick, s (in the remarks).
    """
    pos = np.asarray(pos_m, dtype=np.float64).reshape(2)
    if not np.all(np.isfinite(pos)):
        return None
    lat, lon, _ = frame.to_geodetic(pos[0], pos[1], 0.0)
    ell = error_ellipse(cov_m2)
    ce = UNKNOWN_ERROR_M
    detail = ET.Element("detail")
    ET.SubElement(detail, "contact", {"callsign": callsign})
    vel = np.asarray(vel_mps, dtype=np.float64).reshape(2)
    if np.all(np.isfinite(vel)):
        ET.SubElement(detail, "track", {"course": _num(_course_deg(vel[0], vel[1]), 1),
                                        "speed": _num(float(np.hypot(*vel)), 2)})
    remarks = f"gcs-loc emitter estimate at vehicle time {t_s:.0f} s"
    if ell is not None:
        ce = float(np.sqrt(np.linalg.eigvalsh(np.asarray(cov_m2, np.float64))[1]))
        bearing = (90.0 - ell.orientation_deg) % 180.0
        shape = ET.SubElement(detail, "shape")
        ET.SubElement(shape, "ellipse", {"major": _num(ell.semi_major_m, 1),
                                         "minor": _num(ell.semi_minor_m, 1),
                                         "angle": _num(bearing, 1)})
        remarks += (f"; 95 % ellipse {ell.semi_major_m:.0f} m x {ell.semi_minor_m:.0f} m "
                    f"(semi-axes), major axis bearing {bearing:.0f} deg")
    ET.SubElement(detail, "remarks").text = remarks
    point = CotPoint(float(lat), float(lon), frame.alt0_m, ce, UNKNOWN_ERROR_M)
    return cot_event(uid, EMITTER_TYPE, point, now, stale_s, "m-f", detail)


def drone_event(uid: str, callsign: str, lat_deg: float, lon_deg: float, hae_m: float,
                ve_mps: float, vn_mps: float, remarks: str, now: datetime,
                stale_s: float) -> bytes | None:
    """A drone as a friendly rotary-wing UAV air track (``a-f-A-M-H-Q``), with its course and
    speed when known. None when its position is unknown."""
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
        return None
    detail = ET.Element("detail")
    ET.SubElement(detail, "contact", {"callsign": callsign})
    if math.isfinite(ve_mps) and math.isfinite(vn_mps):
        ET.SubElement(detail, "track", {"course": _num(_course_deg(ve_mps, vn_mps), 1),
                                        "speed": _num(math.hypot(ve_mps, vn_mps), 2)})
    ET.SubElement(detail, "remarks").text = remarks
    point = CotPoint(lat_deg, lon_deg, hae_m if math.isfinite(hae_m) else 0.0)
    return cot_event(uid, DRONE_TYPE, point, now, stale_s, "m-g", detail)


class CotView:
    """A live view that also sends each tick as CoT events (wraps the operator's view).

    Parameters
    ----------
    inner : LiveView
        Gets every ``say``, ``tick`` and ``close`` as before.
    sender : object
        ``send(bytes)``, ``close()`` (:class:`gcs_loc.link.cot.CotUdpSender`).
    frame : LocalFrame
        The mission's local frame.
    mission_name : str
        In the events' uids (``gcs-loc.<mission>.emitter``, ``gcs-loc.<mission>.<vehicle id>``).
    vehicles : sequence of (id, sysid, altitude_m)
        The mission's drones, in track order.
    tick_s : float
        The mission's tick (vehicle s): the first events' stale time is 3 ticks.
    now : callable, optional
        ``now() -> datetime`` (UTC wall clock; default :func:`datetime.now`).

    Notes
    -----
    ``stale`` is 3 times the wall time between the last two ticks (at least 30 s), so that
    the markers of an accelerated sim, a real-time flight and a fast replay all stay up between
    ticks and go stale soon after the run stops. A send that fails is said once and never stops
    the run.
    """

    def __init__(self, inner: Any, sender: _Sender, frame: LocalFrame, mission_name: str,
                 vehicles: Sequence[tuple[str, int, float]], tick_s: float,
                 now: Callable[[], datetime] | None = None) -> None:
        self.inner = inner
        self.sender = sender
        self.frame = frame
        self.prefix = f"gcs-loc.{mission_name}"
        self.vehicles = list(vehicles)
        self._now = now if now is not None else (lambda: datetime.now(UTC))
        self._stale_s = max(MIN_STALE_S, 3.0 * float(tick_s))
        self._last: datetime | None = None
        self.failures = 0

    def say(self, text: str) -> None:
        self.inner.say(text)

    def tick(self, info: dict[str, Any]) -> None:
        self.inner.tick(info)
        now = self._now()
        if self._last is not None:
            self._stale_s = max(MIN_STALE_S, 3.0 * (now - self._last).total_seconds())
        self._last = now
        for payload in self.events(info, now):
            try:
                self.sender.send(payload)
            except (OSError, ValueError) as exc:
                self.failures += 1
                if self.failures == 1:
                    self.inner.say(f"CoT: cannot send an event ({exc}); the run goes on")

    def events(self, info: dict[str, Any], now: datetime) -> list[bytes]:
        """The tick's events: the emitter's (if there is an estimate), then each drone's (if
        its position is known)."""
        out: list[bytes] = []
        nan2 = np.full(2, np.nan)
        em = emitter_event(f"{self.prefix}.emitter", "emitter", info.get("est_m", nan2),
                           info.get("est_vel_mps", nan2),
                           info.get("est_cov_m2", np.full((2, 2), np.nan)), self.frame,
                           float(info.get("t_s", math.nan)), now, self._stale_s)
        if em is not None:
            out.append(em)
        states = dict(info.get("drones", []))
        uav_m = np.asarray(info.get("uav_m", np.full((len(self.vehicles), 2), np.nan)),
                           dtype=np.float64).reshape(-1, 2)
        for i, (vid, sysid, altitude_m) in enumerate(self.vehicles):
            st = states.get(sysid)
            if st is not None and math.isfinite(st.lat_deg) and math.isfinite(st.lon_deg):
                lat, lon, hae = st.lat_deg, st.lon_deg, st.alt_amsl_m
                ve, vn = st.ve_mps, st.vn_mps
                remarks = (f"sysid {sysid}, {'armed' if st.armed else 'disarmed'}, "
                           f"{'link lost' if st.lost else 'link ok'}")
            elif i < len(uav_m) and np.all(np.isfinite(uav_m[i])):
                la, lo, _ = self.frame.to_geodetic(uav_m[i, 0], uav_m[i, 1], 0.0)
                lat, lon = float(la), float(lo)
                hae = self.frame.alt0_m + float(altitude_m)
                ve = vn = math.nan
                remarks = f"sysid {sysid}, position at the tick's end"
            else:
                continue
            ev = drone_event(f"{self.prefix}.{vid}", vid, lat, lon, hae, ve, vn, remarks,
                             now, self._stale_s)
            if ev is not None:
                out.append(ev)
        return out

    def close(self) -> None:
        try:
            self.inner.close()
        finally:
            self.sender.close()
