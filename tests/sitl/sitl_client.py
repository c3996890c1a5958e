"""A minimal MAVLink ground station for the SITL tests: its own UDP socket + pymavlink's codec.

It blocks on the socket with a timeout (no sleeps, no mavutil polling) and sends a GCS heartbeat
at most every 0.5 s wall while it waits, unless ``heartbeats`` is switched off.
"""

from __future__ import annotations

import socket
import time

from pymavlink.dialects.v20 import ardupilotmega as mav2


class MavTestClient:
    """GCS talking to one vehicle at ``127.0.0.1:port`` (the vehicle learns our address)."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 190, key: bytes | None = None,
                 target: int = 1):
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.mav = mav2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.target = target
        self.heartbeats = True
        self._last_hb = 0.0
        self.received: list = []

    def close(self) -> None:
        self.sock.close()

    def __enter__(self):
        self.heartbeat()
        return self

    def __exit__(self, *exc):
        self.close()

    # -- sending -----------------------------------------------------------------------------------
    def send(self, msg) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(buf, self.addr)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def heartbeat(self) -> None:
        self._last_hb = time.monotonic()
        self.send(self.mav.heartbeat_encode(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def command_long(self, cmd: int, *params: float, confirmation: int = 0) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(self.target, 1, cmd, confirmation, *p))

    def command_int(self, cmd: int, frame: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0):
        self.send(self.mav.command_int_encode(self.target, 1, frame, cmd, 0, 0, p1, p2, p3, p4,
                                              x, y, z))

    # -- receiving ---------------------------------------------------------------------------------
    def recv(self, timeout_s: float) -> list:
        """Messages from one datagram (empty list on timeout)."""
        if self.heartbeats and time.monotonic() - self._last_hb > 0.5:
            self.heartbeat()
        self.sock.settimeout(max(1e-3, min(timeout_s, 0.5)))
        try:
            data, _ = self.sock.recvfrom(65535)
        except TimeoutError:
            return []
        msgs = [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        return msgs

    def wait(self, type_: str | tuple[str, ...], cond=None, timeout_s: float = 5.0):
        """First message of ``type_`` satisfying ``cond``; AssertionError after ``timeout_s``."""
        types = (type_,) if isinstance(type_, str) else type_
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            for m in self.recv(left):
                if m.get_type() in types and (cond is None or cond(m)):
                    return m
        raise AssertionError(f"no {types} within {timeout_s} s")

    def collect(self, type_: str | tuple[str, ...], duration_s: float) -> list:
        """Every message of ``type_`` (one or several types) received during ``duration_s``."""
        types = (type_,) if isinstance(type_, str) else type_
        out = []
        end = time.monotonic() + duration_s
        while (left := end - time.monotonic()) > 0:
            out += [m for m in self.recv(left) if m.get_type() in types]
        return out

    def ack(self, cmd: int, timeout_s: float = 3.0) -> int:
        return self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout_s).result

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0) -> int:
        """COMMAND_LONG and its COMMAND_ACK result."""
        self.command_long(cmd, *params)
        return self.ack(cmd, timeout_s)

    def set_mode(self, mode: int) -> int:
        return self.command(mav2.MAV_CMD_DO_SET_MODE, mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def arm_takeoff(self, alt_m: float) -> None:
        assert self.set_mode(4) == mav2.MAV_RESULT_ACCEPTED
        assert self.command(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav2.MAV_RESULT_ACCEPTED
        assert self.command(mav2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == 0

    def wait_altitude(self, alt_m: float, tol_m: float = 0.5, timeout_s: float = 10.0):
        return self.wait("GLOBAL_POSITION_INT",
                         lambda m: abs(m.relative_alt / 1000.0 - alt_m) < tol_m, timeout_s)
