"""A tiny MAVLink "vehicle" for the link tests: one UDP socket, the pymavlink codec, one thread.

It behaves like ArduPilot SITL's ``udpin`` side by default (it listens and learns the ground
station's address from the first packet) or, with ``target=``, sends to a GCS that listens
(``udpin:`` on the hub side). It can host several system ids on the one socket, streams
HEARTBEAT, GLOBAL_POSITION_INT, NAMED_VALUE_FLOAT "RSS" and SYS_STATUS, answers COMMAND_LONG
with COMMAND_ACK per a policy (result, a list of results, or None for silence), applies mode and
arming changes, and echoes SET_POSITION_TARGET_GLOBAL_INT as POSITION_TARGET_GLOBAL_INT. Its
clock (``time_boot_ms``) can run faster than the wall clock (``time_scale``).
"""

from __future__ import annotations

import os
import selectors
import socket
import threading
import time
import tty
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav2

LAT0_DEG = 47.397742
LON0_DEG = 8.545594
HOME_AMSL_M = 488.0


@dataclass
class PeerVehicle:
    sysid: int
    codec: Any
    armed: bool = False
    custom_mode: int = 0
    heartbeat: bool = True
    rel_alt_m: float = 0.0
    rss_k: int = 0
    acks: dict[int, Any] = field(default_factory=dict)


def _codec(sysid: int, compid: int, key: bytes | None, sign: bool, link_id: int = 0) -> Any:
    mav = mav2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = link_id
        mav.signing.sign_outgoing = sign
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return mav


class FakeVehiclePeer:
    """See the module docstring. Thread-safe accessors: :meth:`received_of`, :meth:`send_from`."""

    def __init__(
        self,
        sysids: tuple[int, ...] = (1,),
        target: tuple[str, int] | None = None,
        signing_key: bytes | None = None,
        sign: bool = True,
        period_s: float = 0.05,
        time_scale: float = 1.0,
        ack_policy: dict[int, Any] | None = None,
        echo_frame: int | None = None,
        rss_name: str = "RSS",
        tcp: bool = False,
        pty: bool = False,
    ):
        self.tcp = tcp
        self.pty_master: int | None = None
        self.device = ""
        if pty:  # a pseudo-terminal: the hub opens the slave side as a serial device
            self.pty_master, self._pty_slave = os.openpty()
            tty.setraw(self._pty_slave)  # a serial line has no echo or line editing
            os.set_blocking(self.pty_master, False)
            self.device = os.ttyname(self._pty_slave)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM if tcp else socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        if tcp:
            self.sock.listen(4)
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.conn: socket.socket | None = None
        self.accepted = 0
        self.gcs_addr = target
        self.key = signing_key
        self.sign = sign
        self.period_s = period_s
        self.time_scale = time_scale
        self.echo_frame = echo_frame
        self.rss_name = rss_name
        self.vehicles = {
            s: PeerVehicle(s, _codec(s, 1, signing_key, sign), acks=dict(ack_policy or {}))
            for s in sysids
        }
        self.rx = _codec(0, 0, signing_key, False)
        self.lock = threading.Lock()
        self.received: list[tuple[float, Any]] = []
        self.first_datagram: bytes | None = None
        self.bad = 0
        self.t0 = time.monotonic()
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._thread = threading.Thread(target=self._run, daemon=True)

    # ------------------------------------------------------------------ lifecycle

    def __enter__(self) -> FakeVehiclePeer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._wake_w.send(b"x")
        self._thread.join(5.0)
        self.drop_tcp()
        self.sock.close()
        if self.pty_master is not None:
            os.close(self.pty_master)
            os.close(self._pty_slave)
        self._wake_r.close()
        self._wake_w.close()

    # ------------------------------------------------------------------ helpers for tests

    def time_boot_ms(self) -> int:
        return int((time.monotonic() - self.t0) * 1000 * self.time_scale)

    def received_of(self, mtype: str) -> list[Any]:
        with self.lock:
            return [m for _, m in self.received if m.get_type() == mtype]

    def set_heartbeat(self, sysid: int, on: bool) -> None:
        with self.lock:
            self.vehicles[sysid].heartbeat = on

    def send_from(
        self, msg: Any, sysid: int, compid: int, sign: bool | None = None, mavlink1: bool = False
    ) -> None:
        """Send ``msg`` as (sysid, compid), e.g. a foreign vehicle or a companion."""
        codec = _codec(sysid, compid, self.key, self.sign if sign is None else sign)
        self._send_raw(msg.pack(codec, force_mavlink1=mavlink1))

    def send_bytes(self, buf: bytes) -> None:
        """Send raw bytes (garbage, truncated frames) as one datagram."""
        self._send_raw(buf)

    def drop_tcp(self) -> None:
        """Close the accepted TCP connection (the hub must dial again)."""
        with self.lock:
            conn, self.conn = self.conn, None
        if conn is not None:
            conn.close()

    def _send_raw(self, buf: bytes) -> None:
        if self.pty_master is not None:
            if self.first_datagram is None:  # like udpin: talk once the GCS has spoken
                return
            try:
                os.write(self.pty_master, buf)
            except OSError:
                pass
            return
        if self.tcp:
            with self.lock:
                conn = self.conn
            if conn is not None:
                try:
                    conn.sendall(buf)
                except OSError:
                    pass
            return
        if self.gcs_addr is not None:
            try:
                self.sock.sendto(buf, self.gcs_addr)
            except OSError:
                pass

    def _send(self, v: PeerVehicle, msg: Any) -> None:
        buf = msg.pack(v.codec)
        v.codec.seq = (v.codec.seq + 1) % 256
        self._send_raw(buf)

    # ------------------------------------------------------------------ vehicle loop

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.sock, selectors.EVENT_READ, "sock")
        sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        if self.pty_master is not None:
            sel.register(self.pty_master, selectors.EVENT_READ, "pty")
        next_tick = time.monotonic()
        try:
            while not self._stop.is_set():
                timeout = max(0.0, next_tick - time.monotonic())
                for key, _ in sel.select(timeout):
                    if key.data == "wake":
                        return
                    if key.data == "pty":
                        try:
                            self._parse(os.read(self.pty_master, 4096))
                        except BlockingIOError:
                            pass
                    elif key.data == "conn":
                        self._read_tcp(sel, key.fileobj)
                    elif self.tcp:
                        conn, _ = self.sock.accept()
                        conn.setblocking(False)
                        self.drop_tcp()
                        with self.lock:
                            self.conn = conn
                            self.accepted += 1
                        sel.register(conn, selectors.EVENT_READ, "conn")
                    else:
                        self._read()
                if time.monotonic() >= next_tick:
                    next_tick += self.period_s
                    self._tick()
        finally:
            sel.close()

    def _read_tcp(self, sel: Any, conn: Any) -> None:
        try:
            data = conn.recv(65535)
        except OSError:
            data = b""
        if not data:
            sel.unregister(conn)
            if conn is self.conn:
                self.drop_tcp()
            return
        self._parse(data)

    def _read(self) -> None:
        try:
            data, addr = self.sock.recvfrom(65535)
        except OSError:
            return
        if self.gcs_addr is None:
            self.gcs_addr = addr
        self._parse(data)

    def _parse(self, data: bytes) -> None:
        if self.first_datagram is None:
            self.first_datagram = data
        for m in self.rx.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                self.bad += 1
                continue
            with self.lock:
                self.received.append((time.time(), m))
            self._handle(m)

    def _tick(self) -> None:
        t_ms = self.time_boot_ms()
        for v in self.vehicles.values():
            with self.lock:
                hb = v.heartbeat
            if hb:
                base = 1 | (128 if v.armed else 0)
                self._send(v, mav2.MAVLink_heartbeat_message(2, 3, base, v.custom_mode, 4, 3))
            lat = int((LAT0_DEG + 1e-5 * v.sysid) * 1e7)
            lon = int((LON0_DEG + 1e-7 * t_ms / 1000.0) * 1e7)
            alt_mm = int((HOME_AMSL_M + v.rel_alt_m) * 1000)
            self._send(
                v,
                mav2.MAVLink_global_position_int_message(
                    t_ms, lat, lon, alt_mm, int(v.rel_alt_m * 1000), 150, -250, 10, 9000
                ),
            )
            v.rss_k += 1
            rss = -40.0 - 0.5 * (v.rss_k % 20) - v.sysid
            self._send(v, mav2.MAVLink_named_value_float_message(t_ms, self.rss_name.encode(), rss))
            self._send(
                v,
                mav2.MAVLink_sys_status_message(0, 0, 0, 500, 12400, 1500, 87, 0, 0, 0, 0, 0, 0),
            )

    def _handle(self, m: Any) -> None:
        mtype = m.get_type()
        if mtype == "COMMAND_LONG":
            v = self.vehicles.get(m.target_system)
            if v is None:
                return
            policy = v.acks.get(m.command, 0)
            results = policy if isinstance(policy, list) else [policy]
            if results and results[0] is None:
                return
            for res in results:
                if res == 0 and m.command == 176:
                    v.custom_mode = int(m.param2)
                elif res == 0 and m.command == 400:
                    v.armed = m.param1 == 1
                elif res == 0 and m.command == 22:
                    v.rel_alt_m = m.param7
                self._send(
                    v,
                    mav2.MAVLink_command_ack_message(m.command, res, 0, 0, m.get_srcSystem(),
                                                     m.get_srcComponent()),
                )
        elif mtype == "SET_POSITION_TARGET_GLOBAL_INT":
            v = self.vehicles.get(m.target_system)
            if v is None:
                return
            frame = m.coordinate_frame if self.echo_frame is None else self.echo_frame
            alt = m.alt + (HOME_AMSL_M if frame in (0, 5) else 0.0)
            self._send(
                v,
                mav2.MAVLink_position_target_global_int_message(
                    self.time_boot_ms(), frame, m.type_mask, m.lat_int, m.lon_int, alt,
                    m.vx, m.vy, m.vz, 0, 0, 0, 0, 0,
                ),
            )
