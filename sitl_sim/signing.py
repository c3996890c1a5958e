"""MAVLink 2 signing checked by hand, avoiding pymavlink's stored-timestamp pitfall.

pymavlink's ``MAVLink.check_signature`` stores a stream's timestamp *before* it checks the
signature, so a single forged packet with a far-future timestamp makes every later genuine packet
of that (link, system, component) stream look like a replay. :class:`SignatureVerifier` checks the
signature first and only then updates the stream's timestamp.
"""

from __future__ import annotations

import hashlib
import struct
import time

__all__ = ["SignatureVerifier", "signing_timestamp_now", "SIGNATURE_LEN"]

SIGNATURE_LEN = 13
_EPOCH_2015_S = 1420070400.0
_ONE_MINUTE = 60 * 100_000          # timestamp units are 10 µs
_IFLAG_SIGNED = 0x01


def signing_timestamp_now() -> int:
    """Current signing timestamp: 10 µs units since 2015-01-01 00:00:00 UTC."""
    return int((time.time() - _EPOCH_2015_S) * 100_000)


class SignatureVerifier:
    """Accept only packets correctly signed with ``key`` and not replayed.

    Parameters
    ----------
    key : bytes
        The 32-byte secret.

    Attributes
    ----------
    unsigned, bad_signature, replayed : int
        Counts of the packets rejected for each reason.
    """

    def __init__(self, key: bytes):
        if len(key) != 32:
            raise ValueError("signing key must be 32 bytes")
        self.key = bytes(key)
        self.streams: dict[tuple[int, int, int], int] = {}
        self.timestamp = signing_timestamp_now()
        self.unsigned = 0
        self.bad_signature = 0
        self.replayed = 0

    def accept(self, msgbuf: bytes | bytearray) -> bool:
        """True when ``msgbuf`` (one whole MAVLink frame) is signed with the key and fresh."""
        if len(msgbuf) < 10 + SIGNATURE_LEN + 2 or msgbuf[0] != 0xFD or not msgbuf[2] & _IFLAG_SIGNED:
            self.unsigned += 1
            return False
        sig = hashlib.sha256(self.key + bytes(msgbuf[:-6])).digest()[:6]
        if sig != bytes(msgbuf[-6:]):
            self.bad_signature += 1
            return False
        link_id = msgbuf[-13]
        lo, hi = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        ts = lo + (hi << 32)
        stream = (link_id, msgbuf[5], msgbuf[6])
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                self.replayed += 1
                return False
        elif ts + _ONE_MINUTE < self.timestamp:
            self.replayed += 1
            return False
        self.streams[stream] = ts
        self.timestamp = max(self.timestamp, ts)
        return True
