"""One vehicle's MAVLink 2 link: framing, signing, addressing and counters (no socket I/O).

It uses pymavlink's ``ardupilotmega`` codec only (``parse_buffer``, ``*_encode`` and ``pack``).
Malformed or unknown frames are counted, never raised. With a signing key, unsigned / wrongly
signed / replayed packets are dropped and counted, and everything sent is signed.

The GCS address is that of the latest sender of an accepted packet (ArduPilot ``udpin``); nothing
is sent before the first one.
"""

from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl_sim.signing import SignatureVerifier, signing_timestamp_now

__all__ = ["MavlinkLink"]

_REJECTED = ("rx_unsigned", "rx_bad_signature", "rx_replayed")


class MavlinkLink:
    """Decode what the GCS sends and send what the vehicle says.

    Parameters
    ----------
    sysid : int
    signing_key : bytes or None
    transmit : callable(bytes)
        Sends one datagram to the GCS (through the fault layer).
    """

    def __init__(self, sysid: int, signing_key: bytes | None, transmit: Callable[[bytes], None]):
        self.sysid = sysid
        self.transmit = transmit
        self.tx = mav2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.rx = mav2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.rx.robust_parsing = True
        self.verifier = SignatureVerifier(signing_key) if signing_key else None
        if signing_key:
            self.tx.signing.secret_key = signing_key
            self.tx.signing.sign_outgoing = True
            self.tx.signing.link_id = 0
            self.tx.signing.timestamp = signing_timestamp_now()
        self.gcs_addr: tuple[str, int] | None = None
        self.counters = dict(rx_packets=0, rx_bad=0, rx_unknown=0, rx_foreign=0,
                             rx_unsigned=0, rx_bad_signature=0, rx_replayed=0, tx_packets=0,
                             commands=0)

    def decode(self, data: bytes) -> list:
        """The frames of one datagram (none, and the parser reset, if it is broken)."""
        try:
            return self.rx.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - a broken frame must never stop the endpoint
            self.counters["rx_bad"] += 1
            self.rx.buf = bytearray()
            self.rx.buf_index = 0
            self.rx.expected_length = mav2.HEADER_LEN_V1 + 2
            return []

    def accept(self, m, addr: tuple[str, int]) -> bool:
        """True when frame ``m`` from ``addr`` is for this vehicle and (with a key) correctly
        signed and fresh; then ``addr`` becomes the GCS address. Every outcome is counted."""
        t = m.get_type()
        if t == "BAD_DATA":
            self.counters["rx_bad"] += 1
            return False
        if self.verifier is not None:
            v = self.verifier
            before = (v.unsigned, v.bad_signature, v.replayed)
            if not v.accept(m.get_msgbuf()):
                after = (v.unsigned, v.bad_signature, v.replayed)
                key = _REJECTED[[a != b for a, b in zip(before, after, strict=True)].index(True)]
                self.counters[key] += 1
                return False
            self.tx.signing.timestamp = max(self.tx.signing.timestamp, v.timestamp)
        if t.startswith("UNKNOWN"):
            self.counters["rx_unknown"] += 1
            return False
        self.counters["rx_packets"] += 1
        tgt = getattr(m, "target_system", 0)
        if tgt not in (0, self.sysid):
            self.counters["rx_foreign"] += 1
            return False
        comp = getattr(m, "target_component", 0)
        if comp not in (0, 1):
            self.counters["rx_foreign"] += 1
            return False
        self.gcs_addr = addr
        return True

    def send(self, msg) -> None:
        """Pack and transmit ``msg`` (only once a GCS is known)."""
        if self.gcs_addr is None:
            return
        if self.verifier is not None:
            self.tx.signing.timestamp = max(self.tx.signing.timestamp, signing_timestamp_now())
        buf = msg.pack(self.tx)
        self.tx.seq = (self.tx.seq + 1) % 256
        self.counters["tx_packets"] += 1
        self.transmit(buf)
