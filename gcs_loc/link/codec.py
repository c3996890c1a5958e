"""The MAVLink 2 ``ardupilotmega`` codec, with signing that verifies before it trusts.

The dialect module is imported directly (``pymavlink.dialects.v20.ardupilotmega``), never through
``mavutil``'s global ``set_dialect``, so nothing here depends on the ``MAVLINK20`` environment
variable or on what another part of the process selected. The v2 codec parses MAVLink 1 frames
too.

pymavlink's ``check_signature`` stores a stream's timestamp *before* it verifies the signature,
so one forged packet with a far-future timestamp makes every later genuine packet of that
stream look replayed. :class:`VerifiedSigningMAVLink` checks the signature first.

MAVLink 2 signing keeps one timestamp per stream ``(link_id, sysid, compid)`` and requires it to
grow. pymavlink keeps those per codec, so a genuine signed frame captured on one connection and
replayed on another is the first of a "new stream" there and is accepted. The hub's receiving
codecs share one :class:`SigningStreams` table (as the MAVLink C library's ``signing_streams``),
so a frame replayed onto any other connection is as old as it is on its own and is refused
(docs/contracts.md §3.1).
"""

from __future__ import annotations

import hashlib
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = ["mavlink2", "VerifiedSigningMAVLink", "SigningStreams", "make_codec",
           "SIGNATURE_REASON"]

# BAD_DATA reason pymavlink gives a packet refused by signing.
SIGNATURE_REASON = "Invalid signature"
# A new signed stream may start at most this far (10 µs units: 60 s) behind our clock.
_NEW_STREAM_SLACK = 6000 * 1000


class SigningStreams:
    """The last timestamp of every signed stream ``(link_id, sysid, compid)`` heard on any of
    the connections sharing it, and the newest timestamp seen; thread-safe (one reader thread
    per connection).

    Parameters
    ----------
    timestamp : int
        Our clock at the start, 10 µs units since 2015-01-01 (a new stream may start at most
        60 s behind the newest timestamp).
    """

    def __init__(self, timestamp: int):
        self.lock = threading.Lock()
        self.last: dict[tuple[int, int, int], int] = {}
        self.timestamp = int(timestamp)

    def admit(self, stream: tuple[int, int, int], timestamp: int) -> bool:
        """Whether a correctly signed frame of ``stream`` with ``timestamp`` is fresh; if so it
        becomes the stream's last."""
        with self.lock:
            last = self.last.get(stream)
            if last is not None:
                if timestamp <= last:
                    return False
            elif timestamp + _NEW_STREAM_SLACK < self.timestamp:
                return False
            self.last[stream] = timestamp
            self.timestamp = max(self.timestamp, timestamp)
            return True


class VerifiedSigningMAVLink(mavlink2.MAVLink):
    """``MAVLink`` codec whose incoming-signature check verifies before updating state.

    ``streams`` (a :class:`SigningStreams`) holds the per-stream timestamps; codecs given the
    same one refuse a frame already accepted by any of them.
    """

    streams: SigningStreams | None = None

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        assert self.signing.secret_key is not None
        link_id = msgbuf[-13]
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        h = hashlib.new("sha256")
        h.update(self.signing.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        if self.streams is None:
            self.streams = SigningStreams(self.signing.timestamp)
        return self.streams.admit((link_id, srcSystem, srcComponent), timestamp)


def make_codec(
    src_system: int,
    src_component: int,
    signing_key: bytes | None = None,
    link_id: int = 0,
    sign_outgoing: bool = True,
    streams: SigningStreams | None = None,
) -> VerifiedSigningMAVLink:
    """A robust-parsing MAVLink 2 codec (no file attached: it only packs and parses).

    Parameters
    ----------
    src_system, src_component : int
        Our identity in packed frames.
    signing_key : bytes of length 32, optional
        With a key, incoming unsigned or badly signed frames become BAD_DATA and, when
        ``sign_outgoing``, every packed frame is signed with ``link_id``.
    link_id : int
        Signing link id (0..255), distinct per connection.
    sign_outgoing : bool
        Sign what this codec packs.
    streams : SigningStreams, optional
        The replay table to share with other receiving codecs (default: one of its own).
    """
    mav = VerifiedSigningMAVLink(None, srcSystem=src_system, srcComponent=src_component)
    mav.robust_parsing = True
    if signing_key is not None:
        key = bytes(signing_key)
        if len(key) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(key)}")
        mav.signing.secret_key = key
        mav.signing.link_id = int(link_id) & 0xFF
        mav.signing.sign_outgoing = bool(sign_outgoing)
        # pymavlink's convention: 10 µs units since 2015-01-01 (what setup_signing uses).
        mav.signing.timestamp = signing_timestamp_now()
        mav.streams = streams
    return mav


def signing_timestamp_now() -> int:
    """pymavlink's signing clock: 10 µs units since 2015-01-01 (what ``setup_signing`` uses)."""
    return int((time.time() - 1420070400) * 100 * 1000)
