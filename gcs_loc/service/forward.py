"""The emitter estimate on the ``--forward`` endpoints (docs/contracts.md §4.8): every tick,
right after its ``track.csv`` row, one ``ADSB_VEHICLE`` with callsign ``EMITTER`` at the
estimate, as QGroundControl and MAVProxy draw ADS-B traffic on their maps. The frames
themselves are the link layer's (:class:`gcs_loc.link.forward.Forwarder`); this view wraps the
operator's and only turns the tick's estimate into degrees, course and speed.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from gcs_loc.geo import LocalFrame
from gcs_loc.service.cot import _course_deg

__all__ = ["ForwardView"]


class _Estimates(Protocol):
    def send_estimate(self, lat_deg: float, lon_deg: float, alt_amsl_m: float,
                      course_deg: float, speed_mps: float) -> bool: ...


class ForwardView:
    """A live view that also sends each tick's estimate to the forward endpoints.

    Parameters
    ----------
    inner : LiveView
        Gets every ``say``, ``tick`` and ``close`` as before.
    forwarder : object
        ``send_estimate(lat_deg, lon_deg, alt_amsl_m, course_deg, speed_mps) -> bool``
        (:class:`gcs_loc.link.forward.Forwarder`, closed by its owner, not here).
    frame : LocalFrame
        The mission's local frame; the estimate's altitude is its origin's (m AMSL).

    Notes
    -----
    A tick without an estimate sends nothing. A send that fails is said once on the view and
    never stops the run.
    """

    def __init__(self, inner: Any, forwarder: _Estimates, frame: LocalFrame) -> None:
        self.inner = inner
        self.forwarder = forwarder
        self.frame = frame
        self.failures = 0

    def say(self, text: str) -> None:
        self.inner.say(text)

    def tick(self, info: dict[str, Any]) -> None:
        self.inner.tick(info)
        est = np.asarray(info.get("est_m", (math.nan, math.nan)), dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(est)):
            return
        lat, lon, _ = self.frame.to_geodetic(est[0], est[1], 0.0)
        vel = np.asarray(info.get("est_vel_mps", (math.nan, math.nan)),
                         dtype=np.float64).reshape(2)
        course, speed = math.nan, math.nan
        if np.all(np.isfinite(vel)):
            course, speed = _course_deg(vel[0], vel[1]), float(np.hypot(vel[0], vel[1]))
        if not self.forwarder.send_estimate(float(lat), float(lon), self.frame.alt0_m, course,
                                            speed):
            self.failures += 1
            if self.failures == 1:
                self.inner.say("--forward: the estimate could not be sent to every endpoint; "
                               "the run goes on")

    def close(self) -> None:
        self.inner.close()
