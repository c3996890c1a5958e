"""Small system services: TIMESYNC, the MAVFTP refusal, and the autopilot's STATUSTEXT.

TIMESYNC requests (``tc1 == 0``) are answered with the wall clock (``time.monotonic_ns``). The
vehicle offers no MAVFTP: every FILE_TRANSFER_PROTOCOL request is answered with a NAK
``UnknownCommand``, so that clients (MAVSDK, QGroundControl) fall back to the other protocols.
"""

from __future__ import annotations

import time

from sitl_sim.services.base import Handlers, World, statustext

__all__ = ["System"]

_FTP_NAK = 129
_FTP_UNKNOWN_COMMAND = 7


class System:
    """TIMESYNC, MAVFTP and STATUSTEXT of one vehicle."""

    def __init__(self, world: World):
        self.w = world

    def handlers(self) -> Handlers:
        return {"TIMESYNC": self._on_timesync, "FILE_TRANSFER_PROTOCOL": self._on_ftp}

    def on_statustext(self, data: dict) -> None:
        """Autopilot event ``statustext`` (``text``), sent at severity INFO."""
        statustext(self.w, str(data["text"]))

    def _on_timesync(self, m) -> None:
        if m.tc1 == 0:
            self.w.send(self.w.tx.timesync_encode(int(time.monotonic_ns()), m.ts1))

    def _on_ftp(self, m) -> None:
        payload = bytes(m.payload)
        nak = bytearray(251)
        nak[0:2] = payload[0:2]
        nak[2] = payload[2]
        nak[3] = _FTP_NAK
        nak[4] = 1                      # size
        nak[5] = payload[3]             # req_opcode
        nak[12] = _FTP_UNKNOWN_COMMAND  # we offer no MAVFTP
        seq = (payload[0] | payload[1] << 8) + 1
        nak[0:2] = (seq & 0xFFFF).to_bytes(2, "little")
        self.w.send(self.w.tx.file_transfer_protocol_encode(0, m.get_srcSystem(),
                                                            m.get_srcComponent(), list(nak)))
