"""``--forward CONN``: the vehicles' MAVLink traffic passed on to other ground stations, like
mavlink-router or MAVProxy's ``--out`` (docs/contracts.md §4.8).

:class:`Forwarder` owns the forward endpoints (UDP ports in pymavlink syntax), sends them every
good frame the hub receives from the vehicles' links, byte for byte (a signed frame keeps its
signature), and, once a tick, the emitter estimate as an ``ADSB_VEHICLE`` (:meth:`send_estimate`).
Sends are non-blocking datagrams: a full buffer or an endpoint nobody listens on drops the
frame, never waits. One reader thread takes what the forwarded side sends (which also teaches a
``udpin`` endpoint where its peers are): it is dropped and counted, unless the forwarder was
made with ``commands=True`` (``--forward-commands``), when the hub relays it to the vehicles.

Why ``ADSB_VEHICLE`` from a vehicle's system id: QGroundControl's ``Vehicle`` drops every
message whose system id is not its own (``Vehicle::_mavlinkMessageReceived``), and hands
``ADSB_VEHICLE`` to its ``ADSBVehicleManager``, which draws it on the fly view's map with its
callsign. So the estimate goes out as onboard ADS-B receivers report traffic: from every mission
drone's system id, component ``MAV_COMP_ID_ADSB`` (156), one frame each. Every drone, not one:
MAVProxy passes a message to its ``adsb`` module (which is not multi-vehicle) only when it
comes from its target system, which is the first vehicle it heard (any of the drones); from
that one it counts the estimate as traffic (``adsb status``), ``status ADSB_VEHICLE`` prints
it, and its map draws it. QGroundControl keys ADS-B traffic by ICAO address, so the copies are
one icon.
"""

from __future__ import annotations

import math
import selectors
import socket
import threading
from collections.abc import Callable, Sequence
from typing import Any

from gcs_loc.errors import InputError, VehicleError
from gcs_loc.link.codec import make_codec, mavlink2
from gcs_loc.link.hub import COMMANDING
from gcs_loc.link.ports import Port, open_port

__all__ = ["Forwarder", "check_forward_connection", "EMITTER_CALLSIGN", "EMITTER_ICAO",
           "ADSB_COMPID", "COMMANDING_MESSAGES"]

EMITTER_CALLSIGN = "EMITTER"
# An ICAO 24-bit address in the block no state is allocated (0x000001-0x003FFF), so that no
# real aircraft is ever confused with the estimate; MAVProxy draws this block as a drone icon.
EMITTER_ICAO = 0x0003E7
ADSB_COMPID = 156  # MAV_COMP_ID_ADSB
ADSB_FLAGS = 1 | 2 | 4 | 8 | 16  # VALID_COORDS, _ALTITUDE, _HEADING, _VELOCITY, _CALLSIGN
ADSB_ALTITUDE_TYPE_GEOMETRIC = 1
ADSB_EMITTER_TYPE_NO_INFO = 0
# Messages by which a station commands a vehicle or changes what it stores (counted apart among
# the frames dropped from the forwarded side).
COMMANDING_MESSAGES = COMMANDING | {"MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL",
                                    "PARAM_SET", "FENCE_POINT", "RALLY_POINT"}
_KINDS = ("udpin", "udp", "udpout")

Relay = Callable[[bytes, int], bool]


def check_forward_connection(conn: str) -> str:
    """``conn`` if it is a forward endpoint this service opens (``udpin:HOST:PORT``, ``udp:``,
    ``udpout:HOST:PORT``).

    Raises
    ------
    InputError
        Anything else, naming ``--forward`` and the string (exit 2).
    """
    kind, sep, rest = conn.partition(":")
    host, sep2, port = rest.rpartition(":")
    if (not sep or kind.lower() not in _KINDS or not sep2 or not port.isdigit()
            or not 0 < int(port) < 65536):
        raise InputError(f"--forward {conn!r}: expected udpout:HOST:PORT, udpin:HOST:PORT or "
                         "udp:HOST:PORT (pymavlink syntax; UDP only)")
    if kind.lower() == "udpout" and (not host or int(port) == 0):
        raise InputError(f"--forward {conn!r}: udpout needs a host and a port")
    return conn


class Forwarder:
    """The forward endpoints of a run.

    Parameters
    ----------
    connections : sequence of str
        ``udpout:HOST:PORT`` (send there), ``udpin:HOST:PORT`` / ``udp:`` (listen there and send
        to every peer heard from), as pymavlink's; at least one.
    commands : bool
        Relay what the forwarded side sends to the vehicles (``--forward-commands``); False
        drops and counts it.
    estimate_sysids : sequence of int
        The system ids the ``ADSB_VEHICLE`` estimate is sent from (every mission drone's), one
        frame each, each with its own sequence numbers.
    signing_key : bytes of length 32, optional
        Sign the estimate (the mission's key); forwarded frames are never re-signed.

    Raises
    ------
    InputError
        A connection string is not one of those, or cannot be opened (exit 2), naming
        ``--forward``.
    """

    def __init__(self, connections: Sequence[str], commands: bool = False,
                 estimate_sysids: Sequence[int] = (1,),
                 signing_key: bytes | None = None) -> None:
        if not connections:
            raise ValueError("Forwarder needs at least one connection")
        self.connections = [check_forward_connection(c) for c in connections]
        self.commands = bool(commands)
        self._ports: list[Port] = []
        try:
            for c in self.connections:
                self._ports.append(open_port(c))
        except VehicleError as exc:
            self._close_ports()
            raise InputError(f"--forward: {exc}") from None
        if not estimate_sysids:
            raise ValueError("Forwarder needs at least one estimate system id")
        # the estimate's codecs, one per system id; a keyless one only parses what the
        # forwarded side sends
        self._tx = [make_codec(int(sysid), ADSB_COMPID, signing_key, link_id=250)
                    for sysid in estimate_sysids]
        self._tx_lock = threading.Lock()
        self._rx = make_codec(0, 0)
        self._lock = threading.Lock()
        self._counts = {"frames_forwarded": 0, "estimates_sent": 0, "send_errors": 0,
                        "frames_received": 0, "frames_relayed": 0, "frames_dropped": 0,
                        "commands_dropped": 0}
        self.relay_to: Relay | None = None  # the hub's, while it runs
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._thread = threading.Thread(target=self._reader, name="forward-reader", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ sending
    def _count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self._counts[key] += n

    def _send(self, buf: bytes) -> bool:
        ok = True
        for p in self._ports:
            try:
                p.write(buf)  # non-blocking; a soft error (nobody there, full buffer) drops it
            except OSError:
                ok = False
        if not ok:
            self._count("send_errors")
        return ok

    def forward(self, buf: bytes | bytearray) -> None:
        """Send one received frame, as it came (called by the hub's reader threads)."""
        self._send(bytes(buf))
        self._count("frames_forwarded")

    def send_estimate(self, lat_deg: float, lon_deg: float, alt_amsl_m: float,
                      course_deg: float, speed_mps: float) -> bool:
        """Send the emitter estimate as ``ADSB_VEHICLE`` (callsign ``EMITTER``), once from each
        estimate system id; whether it went out (False: no finite position, or the network
        refused a frame). ``estimates_sent`` counts calls that went out, not frames.

        Parameters
        ----------
        lat_deg, lon_deg : float
            WGS-84, degrees.
        alt_amsl_m : float
            Altitude above mean sea level, m (the mission origin's: the emitter is on the ground).
        course_deg, speed_mps : float
            The estimate's course (degrees clockwise from north) and ground speed (m/s); NaN:
            unknown (sent as 0, heading and velocity flagged invalid).
        """
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
            return False
        flags = ADSB_FLAGS
        if not (math.isfinite(course_deg) and math.isfinite(speed_mps)):
            course_deg, speed_mps = 0.0, 0.0
            flags &= ~(4 | 8)
        alt_mm = int(round(alt_amsl_m * 1000.0)) if math.isfinite(alt_amsl_m) else 0
        msg = mavlink2.MAVLink_adsb_vehicle_message(
            EMITTER_ICAO, int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)),
            ADSB_ALTITUDE_TYPE_GEOMETRIC, alt_mm, int(round(course_deg * 100.0)) % 36000,
            min(int(round(speed_mps * 100.0)), 65535), 0, EMITTER_CALLSIGN.encode(),
            ADSB_EMITTER_TYPE_NO_INFO, 0, flags, 0)
        ok = True
        with self._tx_lock:
            for codec in self._tx:
                buf = msg.pack(codec)
                codec.seq = (codec.seq + 1) % 256
                ok = self._send(buf) and ok
        if ok:
            self._count("estimates_sent")
        return ok

    # ------------------------------------------------------------------ the forwarded side
    def _reader(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._wake_r, selectors.EVENT_READ, None)
        for p in self._ports:
            sel.register(p.fileno(), selectors.EVENT_READ, p)
        try:
            while not self._stop.is_set():
                for key, _ in sel.select():
                    if key.data is None:
                        return
                    got = key.data.read()
                    if got is not None and got[0]:
                        self._take(got[0])
        except (OSError, ValueError):
            pass  # a port closed under us at the end
        finally:
            sel.close()

    def _take(self, data: bytes) -> None:
        """Frames from the forwarded side: relayed to the vehicles, or dropped and counted."""
        for m in self._rx.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                continue
            self._count("frames_received")
            relay = self.relay_to
            target = int(getattr(m, "target_system", 0) or 0)
            if self.commands and relay is not None and relay(bytes(m.get_msgbuf()), target):
                self._count("frames_relayed")
                continue
            self._count("frames_dropped")
            if m.get_type() in COMMANDING_MESSAGES:
                self._count("commands_dropped")

    # ------------------------------------------------------------------ the end
    def summary(self) -> dict[str, Any]:
        """``summary.json`` ``forward`` (docs/contracts.md §5.4): the endpoints, whether
        commands were relayed, and the counters."""
        with self._lock:
            counts = dict(self._counts)
        return {"endpoints": list(self.connections), "commands_relayed": self.commands,
                **counts}

    def _close_ports(self) -> None:
        for p in self._ports:
            try:
                p.close()
            except OSError:
                pass
        self._ports = []

    def close(self) -> None:
        """Stop the reader and close the endpoints (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self.relay_to = None
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        self._thread.join(timeout=5.0)
        self._close_ports()
        self._wake_r.close()
        self._wake_w.close()
