"""LinkHub: the MAVLink I/O edge of the service — connections, reader threads, heartbeat,
commands with acknowledgement, guided setpoints and the telemetry log.

Threads: one reader per distinct connection string, blocked in a selector on the port and a
wake-up socket (no timeouts, no polling), and one timer thread that sends the 1 Hz GCS
HEARTBEAT and marks silent vehicles lost (``threading.Event.wait`` until the next deadline).
Callers (the service's tick loop) use the public methods from any thread; blocking calls wait
on the registry's ``threading.Condition``.

Every frame sent and every good frame received is written to the tlog with its wall-clock time,
the exact bytes on the wire (signature included).

Trust (docs/contracts.md §3.7): a mission sysid's frames update its state only when they come on
the connection it is configured on, and from the address it talks from there (a ``udpout``
vehicle's own address; on a ``udpin`` connection the first address it was heard from, until it is
lost), and, with signing, signed for the link id it signs with there. Anything else is a second
source: refused, counted (``messages_refused``) and reported as a ``duplicate`` event. With signing, the receiving codecs of all connections share one table of
signed streams, so a signed frame replayed onto another connection is refused as a replay.
Commands for our vehicles seen on the link (COMMAND_LONG/INT, SET_MODE, SET_POSITION_TARGET_*,
and a vehicle's COMMAND_ACK to another station) are reported as ``foreign_command`` events.
"""

from __future__ import annotations

import math
import os
import selectors
import socket
import threading
import time
from collections import deque
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from gcs_loc.errors import OutputError, VehicleError, VehicleTimeout
from gcs_loc.link.base import (
    AUTOPILOT_COMPID,
    GCS_COMPID,
    GCS_SYSID,
    MAV_AUTOPILOT_INVALID,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_GET_HOME_POSITION,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GCS,
    SETPOINT_TYPE_MASK,
    LinkEvent,
    PositionSample,
    RssSample,
    VehicleSpec,
    VehicleState,
    copter_mode_name,
)
from gcs_loc.link.codec import (
    SIGNATURE_REASON,
    SigningStreams,
    make_codec,
    mavlink2,
    signing_timestamp_now,
)
from gcs_loc.link.commands import CommandLongSender
from gcs_loc.link.ports import Address, Port, open_port
from gcs_loc.link.registry import VehicleRegistry
from gcs_loc.link.tlog import TlogWriter

__all__ = ["LinkHub"]

_EARTH_RADIUS_M = 6378137.0
# Reader: at most this many reads per wake-up before looking at the stop flag again.
_READ_BURST = 64
_TCP_RECONNECT_S = 1.0
# Messages by which a station commands a vehicle (reported when another station sends them).
COMMANDING = frozenset({
    "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_GLOBAL_INT",
    "SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET", "MANUAL_CONTROL",
    "RC_CHANNELS_OVERRIDE", "MISSION_COUNT", "MISSION_SET_CURRENT",
})
COPTER_RTL = 6
COPTER_LAND = 9


class _Connection:
    """One port, its receive and send codecs, and its reader thread."""

    def __init__(self, index: int, port: Port, signing_key: bytes | None,
                 streams: SigningStreams | None = None):
        self.index = index
        self.port = port
        self.link_id = index
        self.rx = make_codec(GCS_SYSID, GCS_COMPID, signing_key, link_id=index, sign_outgoing=False,
                             streams=streams)
        self.tx = make_codec(GCS_SYSID, GCS_COMPID, signing_key, link_id=index, sign_outgoing=True)
        self.tx_lock = threading.Lock()
        self.addr_by_sysid: dict[int, Address] = {}
        # the signing link id each vehicle signs with on this connection (first heard)
        self.link_id_by_sysid: dict[int, int] = {}
        self.thread: threading.Thread | None = None


class LinkHub:
    """MAVLink links to the mission's vehicles.

    Parameters
    ----------
    vehicles : sequence of VehicleSpec
        The mission's drones (unique sysids). Drones naming the same connection string share one
        connection, demultiplexed by system id.
    tlog_path : Path, optional
        Where to write ``telemetry.tlog`` (every frame in and out); None writes none.
    signing_key : bytes of length 32, optional
        Sign everything sent and accept only correctly signed frames from vehicles.
    rss_name : str
        NAMED_VALUE_FLOAT name of the RSS samples (dBm).
    lost_after_s : float
        Heartbeat silence after which a vehicle is lost, seconds.
    heartbeat_hz : float
        Rate of the GCS HEARTBEAT to every link.
    command_resend_s : float
        Seconds between resends of an unacknowledged COMMAND_LONG.
    command_tries : int
        Sends of a COMMAND_LONG before :class:`~gcs_loc.errors.VehicleTimeout`.
    mode_confirm_s : float
        After an accepted mode change, how long to wait for a heartbeat in the new mode.
    tlog_fsync : bool
        ``os.fsync`` the tlog on every :meth:`flush_tlog`.
    rss_range_dbm : (float, float)
        RSS outside this range is rejected on arrival (the plausibility gate,
        docs/contracts.md §3.3; counted as ``rejected_rss_out_of_range``).
    forwarder : gcs_loc.link.forward.Forwarder, optional
        ``--forward``: every good frame received (not refused as a second source) is passed to
        its ``forward(bytes)``; while the hub runs, what its forwarded side sends may be
        relayed to the vehicles through :meth:`relay_frame` (owned by the caller).

    Examples
    --------
    >>> hub = LinkHub([VehicleSpec(1, "udpout:127.0.0.1:14550")])   # doctest: +SKIP
    >>> with hub:                                                      # doctest: +SKIP
    ...     hub.wait_ready(10.0)
    ...     hub.set_mode(1, 4); hub.arm(1); hub.takeoff(1, 20.0)
    """

    def __init__(
        self,
        vehicles: Sequence[VehicleSpec],
        tlog_path: str | os.PathLike[str] | None = None,
        signing_key: bytes | None = None,
        rss_name: str = "RSS",
        lost_after_s: float = 3.0,
        heartbeat_hz: float = 1.0,
        command_resend_s: float = 0.5,
        command_tries: int = 4,
        mode_confirm_s: float = 3.0,
        tlog_fsync: bool = False,
        rss_range_dbm: tuple[float, float] = (-math.inf, math.inf),
        forwarder: Any = None,
    ):
        specs = list(vehicles)
        if not specs:
            raise ValueError("LinkHub needs at least one vehicle")
        sysids = [s.sysid for s in specs]
        if len(set(sysids)) != len(sysids):
            raise ValueError(f"vehicle sysids must be unique, got {sysids}")
        if signing_key is not None and len(bytes(signing_key)) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(bytes(signing_key))}")
        if heartbeat_hz <= 0 or lost_after_s <= 0:
            raise ValueError("heartbeat_hz and lost_after_s must be > 0")
        self.specs = specs
        self.tlog_path = Path(tlog_path) if tlog_path is not None else None
        self._key = bytes(signing_key) if signing_key is not None else None
        self._hb_period_s = 1.0 / heartbeat_hz
        self.mode_confirm_s = float(mode_confirm_s)
        self._tlog_fsync = tlog_fsync
        self.forwarder = forwarder
        self.registry = VehicleRegistry(sysids, rss_name=rss_name, lost_after_s=lost_after_s,
                                        rss_range_dbm=rss_range_dbm)
        self.registry.on_alive = self._kick_timer
        self._enc = mavlink2.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self._commands = CommandLongSender(
            self.registry,
            self._send_to,
            self._enc.command_long_encode,
            resend_s=command_resend_s,
            tries=command_tries,
        )
        self._strings = list(dict.fromkeys(s.connection for s in specs))
        self._conns: list[_Connection] = []
        self._conn_of: dict[int, _Connection] = {}
        self._tlog: TlogWriter | None = None
        self._stop = threading.Event()
        self._timer_wake = threading.Event()
        self._timer: threading.Thread | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._t0_mono_s = time.monotonic()
        self._started = False
        # the last problems the reader threads met (a frame that broke a handler, a dead port)
        self.reader_errors: deque[str] = deque(maxlen=100)
        # the first failure to write the tlog (a full disk): logging stops, the link goes on,
        # and flush_tlog raises it (docs/contracts.md §5.2)
        self.tlog_error: OutputError | None = None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> LinkHub:
        """Open every connection and the tlog, start the threads, send the first heartbeat.

        Raises
        ------
        VehicleError
            A connection cannot be opened (nothing stays open).
        OutputError
            The tlog cannot be created.
        """
        if self._started:
            return self
        try:
            if self.tlog_path is not None:
                self._tlog = TlogWriter(self.tlog_path, fsync=self._tlog_fsync)
            # one replay table for every connection (docs/contracts.md §3.7)
            streams = SigningStreams(signing_timestamp_now()) if self._key is not None else None
            for i, conn_str in enumerate(self._strings):
                self._conns.append(_Connection(i, open_port(conn_str), self._key, streams))
            by_str = {c.port.connection: c for c in self._conns}
            self._conn_of = {s.sysid: by_str[s.connection] for s in self.specs}
            self._wake_r, self._wake_w = socket.socketpair()
            self._wake_r.setblocking(False)
        except BaseException:
            self._close_resources()
            raise
        self._started = True
        self._t0_mono_s = time.monotonic()
        if self.forwarder is not None:
            self.forwarder.relay_to = self.relay_frame
        # A udpout peer (ArduPilot SITL's udpin) learns our address from our first packet.
        self._send_heartbeats()
        for c in self._conns:
            c.thread = threading.Thread(
                target=self._reader, args=(c,), name=f"link-reader-{c.index}", daemon=True
            )
            c.thread.start()
        self._timer = threading.Thread(target=self._timer_loop, name="link-timer", daemon=True)
        self._timer.start()
        return self

    def close(self) -> None:
        """Stop the threads, close the connections and the tlog (idempotent)."""
        if not self._started:
            self._close_resources()
            return
        self._started = False
        if self.forwarder is not None:
            self.forwarder.relay_to = None
        self._stop.set()
        self.registry.close()
        self._timer_wake.set()
        if self._wake_w is not None:
            try:
                self._wake_w.send(b"x")
            except OSError:
                pass
        threads = [c.thread for c in self._conns] + [self._timer]
        for t in threads:
            if t is not None and t is not threading.current_thread():
                t.join(timeout=5.0)
        self._close_resources()

    def _close_resources(self) -> None:
        for c in self._conns:
            try:
                c.port.close()
            except OSError:
                pass
        self._conns = []
        for s in (self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        self._wake_r = self._wake_w = None
        if self._tlog is not None:
            tlog, self._tlog = self._tlog, None
            try:
                tlog.close()
            except OSError as exc:
                self._tlog_failed(exc)

    def __enter__(self) -> LinkHub:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ threads

    def _reader(self, conn: _Connection) -> None:
        sel = selectors.DefaultSelector()
        assert self._wake_r is not None
        sel.register(self._wake_r, selectors.EVENT_READ, None)
        sel.register(conn.port.fileno(), selectors.EVENT_READ, conn)
        try:
            while not self._stop.is_set():
                for key, _ in sel.select():
                    if key.data is None:
                        return
                    if not self._read_burst(conn):
                        # stream closed by the peer: dial again until it answers or we stop
                        sel.unregister(conn.port.fileno())
                        if not self._redial(conn):
                            return
                        sel.register(conn.port.fileno(), selectors.EVENT_READ, conn)
        except OSError as exc:
            if not self._stop.is_set():
                self.reader_errors.append(f"{conn.port.connection}: {exc}")
        finally:
            sel.close()

    def _redial(self, conn: _Connection) -> bool:
        while not self._stop.wait(_TCP_RECONNECT_S):
            try:
                conn.port.reconnect()
            except VehicleError:
                continue
            conn.rx.buf = bytearray()
            conn.rx.buf_index = 0
            self._send_heartbeat(conn)
            return True
        return False

    def _read_burst(self, conn: _Connection) -> bool:
        """Read and dispatch what is waiting; False when a stream was closed by the peer."""
        for _ in range(_READ_BURST):
            got = conn.port.read()
            if got is None:
                return True
            data, addr = got
            if not data:
                if conn.port.stream:
                    return False
                continue
            t_unix = time.time()
            msgs = conn.rx.parse_buffer(data) or []
            for m in msgs:
                try:
                    self._dispatch(conn, m, t_unix, addr)
                except Exception as exc:  # noqa: BLE001 - one odd frame must not kill the link
                    self.registry.count("reader_errors")
                    self.reader_errors.append(f"{type(exc).__name__}: {exc}")
        return True

    def _dispatch(self, conn: _Connection, m: Any, t_unix: float, addr: Address | None) -> None:
        if m.get_type() == "BAD_DATA":
            self.registry.count("messages_bad")
            if str(getattr(m, "reason", "")).startswith(SIGNATURE_REASON):
                self.registry.count("messages_unsigned")
            return
        self._log(m.get_msgbuf(), t_unix, conn.link_id)
        self._watch_commands(m, t_unix)
        sysid = m.get_srcSystem()
        if self.registry.has(sysid) and m.get_srcComponent() == AUTOPILOT_COMPID:
            why = self._second_source(conn, sysid, addr) or self._other_signing_link(conn, sysid, m)
            if why is not None:
                self.registry.refuse(sysid, f"vehicle {sysid} heard {why}: refused", t_unix,
                                     key=why)
                return
        if self.forwarder is not None:
            self.forwarder.forward(m.get_msgbuf())
        self.registry.ingest(m, t_unix)

    def _second_source(self, conn: _Connection, sysid: int, addr: Address | None) -> str | None:
        """Why a frame of mission vehicle ``sysid`` is not from the vehicle on its own link; None
        when it is (the first address heard on a ``udpin`` link registers the vehicle there)."""
        own = self._conn_of[sysid]
        if own is not conn:
            return f"on {conn.port.connection}, not on its own link {own.port.connection}"
        if addr is None:
            return None
        fixed = conn.port.peer_address
        if fixed is not None:
            return None if addr == fixed else f"from {addr[0]}:{addr[1]}, not {fixed[0]}:{fixed[1]}"
        known = conn.addr_by_sysid.get(sysid)
        if known is None or (known != addr and self.registry.state(sysid).lost):
            conn.addr_by_sysid[sysid] = addr  # first heard, or the old source fell silent
            return None
        if known != addr:
            return f"from {addr[0]}:{addr[1]} while it talks from {known[0]}:{known[1]}"
        return None

    def _other_signing_link(self, conn: _Connection, sysid: int, m: Any) -> str | None:
        """With signing: why a frame of ``sysid`` was signed for another link than the one the
        vehicle signs for on this connection (first heard; a new one once it was lost)."""
        if self._key is None:
            return None
        buf = m.get_msgbuf()
        if len(buf) < 13 or buf[0] != 0xFD or not buf[2] & 0x01:
            return None
        link_id = int(buf[-13])
        known = conn.link_id_by_sysid.get(sysid)
        if known is None or (known != link_id and self.registry.state(sysid).lost):
            conn.link_id_by_sysid[sysid] = link_id
            return None
        if known != link_id:
            return f"signed for link {link_id}, while it signs for link {known} here"
        return None

    def _watch_commands(self, m: Any, t_unix: float) -> None:
        """Report another station commanding a mission vehicle (we never hear our own)."""
        mtype = m.get_type()
        src = f"{m.get_srcSystem()}/{m.get_srcComponent()}"
        if mtype in COMMANDING:
            target = int(getattr(m, "target_system", 0))
            what = mtype
            if mtype.startswith("COMMAND_"):
                what = f"{mtype} {m.command}"
            targets = [target] if self.registry.has(target) else (
                self.registry.sysids if target == 0 else [])
            for s in targets:
                if s == m.get_srcSystem():
                    continue  # the vehicle's own companion computer
                self.registry.report(s, "foreign_command",
                                     f"{what} from system {src} for vehicle {s}, not sent by "
                                     "this station", t_unix, key=f"{what} {src}")
        elif mtype == "COMMAND_ACK" and self.registry.has(m.get_srcSystem()):
            target = int(getattr(m, "target_system", 0))
            if target not in (0, GCS_SYSID):
                s = m.get_srcSystem()
                self.registry.report(s, "foreign_command",
                                     f"vehicle {s} answered command {m.command} of system "
                                     f"{target}", t_unix, key=f"ack {m.command} {target}")

    def _kick_timer(self) -> None:
        self._timer_wake.set()

    def _timer_loop(self) -> None:
        next_hb = time.monotonic() + self._hb_period_s  # start() sent the first one
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self._send_heartbeats()
                next_hb += self._hb_period_s
                if next_hb <= now:  # fell behind (suspended process): do not burst
                    next_hb = now + self._hb_period_s
            next_lost = self.registry.check_lost()
            wait_s = min(next_hb, next_lost) - time.monotonic()
            self._timer_wake.wait(max(0.0, wait_s))
            self._timer_wake.clear()

    # ------------------------------------------------------------------ sending

    def _write(self, conn: _Connection, msg: Any, addr: Address | None) -> None:
        with conn.tx_lock:
            buf = msg.pack(conn.tx)
            conn.tx.seq = (conn.tx.seq + 1) % 256
            conn.port.write(buf, addr)
            self._log(buf, time.time(), conn.link_id)
        self.registry.count("messages_tx")

    def _log(self, buf: bytes | bytearray, t_unix: float, link_id: int) -> None:
        """Append a frame to the tlog. A failure (a full disk) is kept in ``tlog_error`` and
        stops logging; it never stops a frame from being sent or taken in."""
        tlog = self._tlog
        if tlog is None or self.tlog_error is not None:
            return
        try:
            tlog.write(buf, t_unix, link_id)
        except (OSError, OutputError) as exc:
            self._tlog_failed(exc)

    def _tlog_failed(self, exc: BaseException) -> None:
        if self.tlog_error is None:
            self.tlog_error = exc if isinstance(exc, OutputError) else OutputError(
                f"cannot write telemetry log {self.tlog_path}: "
                f"{getattr(exc, 'strerror', None) or exc}")

    def relay_frame(self, buf: bytes, target_system: int) -> bool:
        """Send a frame from a forwarded station (``--forward-commands``) to the vehicles, byte
        for byte: to ``target_system``'s connection and address, or with target 0 (or none) to
        every connection; logged in the tlog. Whether it was sent (False: a target outside the
        mission, the hub not running, or the port refused it)."""
        if not self._started:
            return False
        dests: list[tuple[_Connection, Address | None]]
        if target_system == 0:
            dests = [(c, None) for c in list(self._conns)]
        elif self.registry.has(target_system):
            conn = self._conn_of[target_system]
            dests = [(conn, conn.addr_by_sysid.get(target_system))]
        else:
            return False
        try:
            for conn, addr in dests:
                with conn.tx_lock:
                    conn.port.write(buf, addr)
                    self._log(buf, time.time(), conn.link_id)
        except OSError as exc:
            self.reader_errors.append(f"relaying a forwarded frame: {exc}")
            return False
        self.registry.count("messages_relayed")
        return True

    def _send_to(self, sysid: int, msg: Any) -> None:
        conn = self._conn(sysid)
        self._write(conn, msg, conn.addr_by_sysid.get(sysid))

    def _conn(self, sysid: int) -> _Connection:
        if not self._started:
            raise VehicleError("the link hub is not started (use it as a context manager)")
        try:
            return self._conn_of[sysid]
        except KeyError:
            raise VehicleError(f"vehicle {sysid} is not in the mission") from None

    def _heartbeat_msg(self) -> Any:
        return mavlink2.MAVLink_heartbeat_message(
            MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3
        )

    def _send_heartbeat(self, conn: _Connection) -> None:
        try:
            self._write(conn, self._heartbeat_msg(), None)
        except OSError as exc:
            self.reader_errors.append(f"heartbeat on {conn.port.connection}: {exc}")

    def _send_heartbeats(self) -> None:
        for c in list(self._conns):
            self._send_heartbeat(c)

    # ------------------------------------------------------------------ public API

    @property
    def sysids(self) -> list[int]:
        """The mission's system ids."""
        return self.registry.sysids

    @property
    def counters(self) -> dict[str, int]:
        """``messages_rx``, ``messages_bad``, ``messages_foreign`` and diagnostics.

        ``messages_rx`` counts every good frame received (foreign ones included),
        ``messages_bad`` BAD_DATA (CRC, framing, refused signatures), ``messages_foreign`` frames
        from system ids outside the mission, ``messages_ignored`` frames of mission sysids from
        other components or with MAV_AUTOPILOT_INVALID heartbeats, ``messages_unsigned`` frames
        refused by signing, ``messages_tx`` frames sent, ``commands_sent`` / ``command_resends``
        COMMAND_LONG sends, ``setpoints_sent`` SET_POSITION_TARGET_GLOBAL_INT sends.
        """
        return self.registry.snapshot_counters()

    def wait_ready(self, timeout_s: float) -> None:
        """Block until every vehicle has sent a HEARTBEAT and a GLOBAL_POSITION_INT.

        Raises
        ------
        VehicleTimeout
            Naming the silent sysids (also as the exception's ``sysids`` list).
        """
        self.registry.wait_ready(timeout_s)

    def state(self, sysid: int) -> VehicleState:
        """Snapshot of one vehicle (see :class:`VehicleState`)."""
        return self.registry.state(sysid)

    def states(self) -> dict[int, VehicleState]:
        """Snapshots of every vehicle, by sysid."""
        return {s: self.registry.state(s) for s in self.registry.sysids}

    def drain_rss(self) -> list[RssSample]:
        """RSS samples received since the last call, in arrival order."""
        return self.registry.drain_rss()

    def drain_positions(self) -> list[PositionSample]:
        """GLOBAL_POSITION_INT samples received since the last call, in arrival order."""
        return self.registry.drain_positions()

    def drain_events(self) -> list[LinkEvent]:
        """The :class:`LinkEvent` values (lost, regained, duplicate, foreign_command,
        mode_change, disarmed) since the last call."""
        return self.registry.drain_events()

    @property
    def engaged_sysids(self) -> list[int]:
        """The vehicles this station took charge of (a mode, arming or take-off accepted): the
        closing RTL goes to each of them whatever their heartbeats say."""
        return self.registry.engaged_sysids()

    def wait_vehicle_time_or_event(self, t_boot_s: float, timeout_s: float,
                                   seen_seq: int) -> tuple[float, int]:
        """Block until vehicle time reaches ``t_boot_s`` s, an event newer than ``seen_seq``
        arrives (a vehicle lost, a duplicate...), or ``timeout_s`` wall seconds; (the newest live
        vehicle time in s, -inf when none is alive; the event sequence number)."""
        return self.registry.wait_vehicle_time_or_event(t_boot_s, timeout_s, seen_seq)

    def wait_vehicle_time(self, t_boot_s: float, timeout_s: float) -> float:
        """Block until a live vehicle's clock reaches ``t_boot_s`` seconds; its reading (s).

        Raises
        ------
        VehicleTimeout
            Not reached within ``timeout_s`` wall seconds.
        """
        return self.registry.wait_vehicle_time(t_boot_s, timeout_s)

    def wait_state(self, sysid: int, predicate: Any, timeout_s: float, what: str) -> VehicleState:
        """Block until ``predicate(state)`` holds for ``sysid``; the state then.

        Raises
        ------
        VehicleTimeout
            ``"vehicle N did not <what> within T s"``.
        """
        if not self.registry.wait_state(predicate, sysid, timeout_s):
            raise VehicleTimeout(f"vehicle sysid {sysid} did not {what} within {timeout_s:g} s")
        return self.registry.state(sysid)

    def flush_tlog(self) -> None:
        """Flush the telemetry log (call once per tick).

        Raises
        ------
        OutputError
            The log could not be written, now or since an earlier write (``tlog_error``).
        """
        if self.tlog_error is None and self._tlog is not None:
            try:
                self._tlog.flush()
            except OutputError as exc:
                self._tlog_failed(exc)
        if self.tlog_error is not None:
            raise self.tlog_error

    def command_long(self, sysid: int, command: int, params: Iterable[float] = (), name: str = "") -> int:
        """Send a COMMAND_LONG until acknowledged (see :class:`CommandLongSender`)."""
        self._conn(sysid)
        return self._commands.run(sysid, command, tuple(params), name=name)

    def set_mode(self, sysid: int, custom_mode: int) -> None:
        """Change flight mode (ArduCopter GUIDED = 4) and wait for a heartbeat in that mode.

        Raises
        ------
        CommandRejected, VehicleTimeout
        """
        self.registry.expect_mode(sysid, custom_mode, done=False)
        self.command_long(
            sysid, MAV_CMD_DO_SET_MODE, (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)
        )
        self.registry.expect_mode(sysid, custom_mode, done=True)
        if not self.registry.wait_mode(sysid, int(custom_mode), self.mode_confirm_s):
            now = self.registry.state(sysid).custom_mode
            raise VehicleTimeout(
                f"vehicle sysid {sysid} accepted mode {copter_mode_name(custom_mode)} but its "
                f"heartbeat still reports {copter_mode_name(now)} after "
                f"{self.mode_confirm_s:g} s"
            )

    def arm(self, sysid: int) -> None:
        """Arm the motors (MAV_CMD_COMPONENT_ARM_DISARM, param1 = 1)."""
        self.command_long(sysid, MAV_CMD_COMPONENT_ARM_DISARM, (1,), name="arming")
        self.registry.expect_armed(sysid, True)

    def disarm(self, sysid: int, force: bool = False) -> None:
        """Disarm (``force`` uses ArduPilot's magic 21196 to disarm in flight)."""
        self.registry.expect_armed(sysid, False)
        self.command_long(
            sysid, MAV_CMD_COMPONENT_ARM_DISARM, (0, 21196 if force else 0), name="disarming"
        )

    def takeoff(self, sysid: int, alt_m: float) -> None:
        """Take off to ``alt_m`` metres above home (MAV_CMD_NAV_TAKEOFF, param7)."""
        self.command_long(sysid, MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, float(alt_m)))

    def rtl(self, sysid: int) -> None:
        """Return to launch (MAV_CMD_NAV_RETURN_TO_LAUNCH); it may then land and disarm."""
        self.registry.expect_mode(sysid, COPTER_RTL, done=False, also=(COPTER_LAND,))
        self.registry.expect_armed(sysid, False)
        self.command_long(sysid, MAV_CMD_NAV_RETURN_TO_LAUNCH)
        self.registry.expect_mode(sysid, COPTER_RTL, done=True, also=(COPTER_LAND,))

    def request_home(self, sysid: int) -> None:
        """Ask for HOME_POSITION (MAV_CMD_GET_HOME_POSITION); a vehicle without a home refuses
        (ArduPilot answers FAILED), raising :class:`CommandRejected`."""
        self.command_long(sysid, MAV_CMD_GET_HOME_POSITION, name="home position request")

    def land(self, sysid: int) -> None:
        """Land here (MAV_CMD_NAV_LAND); it then disarms."""
        self.registry.expect_mode(sysid, COPTER_LAND, done=False)
        self.registry.expect_armed(sysid, False)
        self.command_long(sysid, MAV_CMD_NAV_LAND)
        self.registry.expect_mode(sysid, COPTER_LAND, done=True)

    def set_speed_limit(self, sysid: int, speed_mps: float) -> None:
        """Cap the autopilot's horizontal speed (MAV_CMD_DO_CHANGE_SPEED: param1 = 1 ground
        speed, param2 = m/s, param3 = -1 throttle unchanged). ArduCopter applies it to its
        position controller in GUIDED, so no setpoint, however far (a GPS glitch moves the
        vehicle's own estimate), is flown faster than this."""
        self.command_long(sysid, MAV_CMD_DO_CHANGE_SPEED, (1, float(speed_mps), -1))

    def set_message_interval(self, sysid: int, message_id: int, rate_hz: float) -> None:
        """Ask for ``message_id`` at ``rate_hz`` (MAV_CMD_SET_MESSAGE_INTERVAL)."""
        interval_us = 1e6 / rate_hz if rate_hz > 0 else -1.0
        self.command_long(sysid, MAV_CMD_SET_MESSAGE_INTERVAL, (message_id, interval_us))

    def send_position_target(
        self,
        sysid: int,
        lat_deg: float,
        lon_deg: float,
        rel_alt_m: float,
        vn_mps: float = 0.0,
        ve_mps: float = 0.0,
        vd_mps: float = 0.0,
    ) -> None:
        """Send a guided setpoint: SET_POSITION_TARGET_GLOBAL_INT, frame GLOBAL_RELATIVE_ALT_INT,
        position (deg, m above home) plus velocity feed-forward (m/s, NED); not acknowledged —
        check :meth:`echo_matches`.
        """
        for name, val in (("lat_deg", lat_deg), ("lon_deg", lon_deg), ("rel_alt_m", rel_alt_m)):
            if not math.isfinite(val):
                raise ValueError(f"setpoint {name} must be finite, got {val}")
        conn = self._conn(sysid)
        t_ms = int((time.monotonic() - self._t0_mono_s) * 1000) & 0xFFFFFFFF
        msg = self._enc.set_position_target_global_int_encode(
            t_ms,
            sysid,
            AUTOPILOT_COMPID,
            MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            SETPOINT_TYPE_MASK,
            int(round(lat_deg * 1e7)),
            int(round(lon_deg * 1e7)),
            float(rel_alt_m),
            float(vn_mps),
            float(ve_mps),
            float(vd_mps),
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )
        self._write(conn, msg, conn.addr_by_sysid.get(sysid))
        self.registry.count("setpoints_sent")

    def wait_echo(
        self,
        sysid: int,
        lat_deg: float,
        lon_deg: float,
        rel_alt_m: float,
        timeout_s: float,
        tol_m: float = 1.0,
    ) -> bool:
        """Block (on the registry's Condition) until :meth:`echo_matches` holds or the timeout
        passes; whether it matched."""
        return self.registry.wait_for(
            lambda: self._echo_ok(sysid, lat_deg, lon_deg, rel_alt_m, tol_m, locked=True),
            timeout_s,
        )

    def echo_matches(
        self, sysid: int, lat_deg: float, lon_deg: float, rel_alt_m: float, tol_m: float = 1.0
    ) -> bool:
        """Whether the vehicle's last POSITION_TARGET_GLOBAL_INT is within ``tol_m`` of the given
        target, horizontally and vertically. An echo in an AMSL frame (GLOBAL, GLOBAL_INT) is
        converted with the vehicle's home altitude (from GLOBAL_POSITION_INT). False before any
        echo.
        """
        return self._echo_ok(sysid, lat_deg, lon_deg, rel_alt_m, tol_m, locked=False)

    def _echo_ok(
        self,
        sysid: int,
        lat_deg: float,
        lon_deg: float,
        rel_alt_m: float,
        tol_m: float,
        locked: bool,
    ) -> bool:
        echo, home_amsl_m = self.registry.echo(sysid, locked=locked)
        if echo is None:
            return False
        if echo.frame in (0, 5):
            if not math.isfinite(home_amsl_m):
                return False
            echo_rel_m = echo.alt_m - home_amsl_m
        else:
            echo_rel_m = echo.alt_m
        dn = math.radians(echo.lat_deg - lat_deg) * _EARTH_RADIUS_M
        de = math.radians(echo.lon_deg - lon_deg) * _EARTH_RADIUS_M * math.cos(math.radians(lat_deg))
        return math.hypot(dn, de) <= tol_m and abs(echo_rel_m - rel_alt_m) <= tol_m
