"""The mission microservice: MISSION_* upload, download, clear, set-current, guided items.

Upload: MISSION_COUNT starts a transfer; the vehicle asks for each item with MISSION_REQUEST_INT
(resent after 0.5 s wall time, at most 10 times: :meth:`Mission.transfer_tick`) and answers the
last one with MISSION_ACK. Only mission type 0 (the flight plan) is stored; item 0 is home on
download (ArduPilot). A MISSION_ITEM(_INT) with ``current=2`` is a GUIDED go-to.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl_sim.autopilot import ACCEPTED, AUTO, DENIED, LOITER, MissionItem
from sitl_sim.services.base import AMSL_FRAMES, MISSION_FRAMES, Handlers, World
from sitl_sim.services.telemetry import MISSION_CURRENT, Telemetry

__all__ = ["Mission", "MAX_ITEMS"]

MAX_ITEMS = 700


class Mission:
    """The mission protocol of one vehicle, built on its telemetry (home, MISSION_CURRENT).

    Attributes
    ----------
    upload : dict or None
        The upload in progress: count, items so far, the GCS (sysid, compid), last request's
        wall time, retries.
    """

    def __init__(self, world: World, telemetry: Telemetry):
        self.w = world
        self.telemetry = telemetry
        self.upload: dict | None = None

    def handlers(self) -> Handlers:
        return {
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_CLEAR_ALL": self._on_mission_clear,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "MISSION_ACK": lambda m: None,
        }

    def on_item_reached(self, data: dict) -> None:
        """Autopilot event ``mission_item_reached`` (``seq``)."""
        self.w.send(self.w.tx.mission_item_reached_encode(int(data["seq"])))

    def _mack(self, m, result: int, mission_type: int = 0) -> None:
        self.w.send(self.w.tx.mission_ack_encode(m.get_srcSystem(), m.get_srcComponent(), result,
                                                 mission_type))

    # -- upload ------------------------------------------------------------------------------------
    def _on_mission_count(self, m) -> None:
        mt = getattr(m, "mission_type", 0)
        if mt != 0:
            self._mack(m, mav2.MAV_MISSION_UNSUPPORTED, mt)
            return
        if m.count == 0:
            self.w.ap.mission = []
            self._mack(m, mav2.MAV_MISSION_ACCEPTED)
            return
        if m.count > MAX_ITEMS:
            self._mack(m, mav2.MAV_MISSION_NO_SPACE)
            return
        self.upload = dict(count=int(m.count), items=[], src=(m.get_srcSystem(), m.get_srcComponent()),
                           last_wall=self.w.wall_now(), retries=0)
        self.w.transfer_started()
        self._request_next()

    def _request_next(self) -> None:
        u = self.upload
        if u is None:
            return
        self.w.send(self.w.tx.mission_request_int_encode(u["src"][0], u["src"][1], len(u["items"]), 0))
        u["last_wall"] = self.w.wall_now()

    def transfer_tick(self, wall_s: float) -> bool:
        """Resend the pending MISSION_REQUEST_INT after 0.5 s; False when nothing is pending."""
        u = self.upload
        if u is None:
            return False
        if wall_s - u["last_wall"] >= 0.5:
            u["retries"] += 1
            if u["retries"] > 10:
                self.upload = None
                return False
            self._request_next()
        return True

    def _guided_item(self, m) -> None:
        """MISSION_ITEM(_INT) with current=2: a GUIDED go-to (MAVProxy's ``guided`` command)."""
        if m.get_type() == "MISSION_ITEM_INT":
            lat, lon = m.x / 1e7, m.y / 1e7
        else:
            lat, lon = float(m.x), float(m.y)
        ok = (m.frame in MISSION_FRAMES and math.isfinite(lat) and math.isfinite(lon)
              and math.isfinite(m.z) and -90 <= lat <= 90 and -180 <= lon <= 180)
        result = DENIED
        if ok:
            fr = self.w.frame
            up = m.z - fr.alt0_m if m.frame in AMSL_FRAMES else float(m.z)
            x, y, _ = fr.to_local(lat, lon, fr.alt0_m)
            result = self.w.ap.reposition(x, y, up, change_mode=False)
        self._mack(m, mav2.MAV_MISSION_ACCEPTED if result == ACCEPTED else mav2.MAV_MISSION_ERROR)

    def _on_mission_item(self, m) -> None:
        if m.current == 2 and getattr(m, "mission_type", 0) == 0:
            self._guided_item(m)
            return
        u = self.upload
        if getattr(m, "mission_type", 0) != 0 or u is None:
            return
        if m.seq != len(u["items"]):
            self._request_next()
            return
        if m.frame not in MISSION_FRAMES:
            self.upload = None
            self._mack(m, mav2.MAV_MISSION_UNSUPPORTED_FRAME)
            return
        if m.get_type() == "MISSION_ITEM_INT":
            x, y = int(m.x), int(m.y)
        else:
            x, y = int(round(m.x * 1e7)), int(round(m.y * 1e7))
        u["items"].append(MissionItem(int(m.seq), int(m.frame), int(m.command), int(m.current),
                                      int(m.autocontinue), float(m.param1), float(m.param2),
                                      float(m.param3), float(m.param4), x, y, float(m.z)))
        u["retries"] = 0
        if len(u["items"]) == u["count"]:
            self.w.ap.mission = u["items"]
            self.w.ap.mission_seq = 1 if len(u["items"]) > 1 else 0
            self.upload = None
            self._mack(m, mav2.MAV_MISSION_ACCEPTED)
        else:
            self._request_next()

    # -- download, clear, set current -------------------------------------------------------------
    def _on_mission_request_list(self, m) -> None:
        mt = getattr(m, "mission_type", 0)
        n = len(self.w.ap.mission) if mt == 0 else 0
        self.w.send(self.w.tx.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(), n, mt))

    def _item_for_download(self, seq: int) -> MissionItem:
        it = self.w.ap.mission[seq]
        if seq == 0:                    # ArduPilot: item 0 is always home
            lat, lon, alt = self.telemetry.home_geodetic()
            return MissionItem(0, 0, 16, 0, 1, 0, 0, 0, 0, int(round(lat * 1e7)),
                               int(round(lon * 1e7)), alt)
        return it

    def _on_mission_request(self, m) -> None:
        mt = getattr(m, "mission_type", 0)
        ap = self.w.ap
        if mt != 0 or not 0 <= m.seq < len(ap.mission):
            self._mack(m, mav2.MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        it = self._item_for_download(int(m.seq))
        cur = 1 if it.seq == ap.mission_seq else 0
        src, comp = m.get_srcSystem(), m.get_srcComponent()
        tx = self.w.tx
        if m.get_type() == "MISSION_REQUEST_INT":
            msg = tx.mission_item_int_encode(src, comp, it.seq, it.frame, it.command, cur,
                                             it.autocontinue, it.param1, it.param2, it.param3,
                                             it.param4, it.x, it.y, it.z, 0)
        else:
            msg = tx.mission_item_encode(src, comp, it.seq, it.frame, it.command, cur,
                                         it.autocontinue, it.param1, it.param2, it.param3,
                                         it.param4, it.x / 1e7, it.y / 1e7, it.z, 0)
        self.w.send(msg)

    def _on_mission_clear(self, m) -> None:
        mt = getattr(m, "mission_type", 0)
        ap = self.w.ap
        if mt == 0:
            ap.mission = []
            ap.mission_seq = 0
            if ap.mode == AUTO and ap.in_air:
                ap.set_mode(LOITER)
        self._mack(m, mav2.MAV_MISSION_ACCEPTED, mt)

    def _on_mission_set_current(self, m) -> None:
        ap = self.w.ap
        if not 0 <= m.seq < len(ap.mission):
            return
        ap.mission_seq = max(1, int(m.seq))
        if ap.mode == AUTO and ap.armed:
            ap._start_item()
        self.telemetry.emit(MISSION_CURRENT)
