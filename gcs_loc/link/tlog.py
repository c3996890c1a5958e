"""Telemetry logs (``.tlog``): a thread-safe writer and a robust reader.

Format (the de-facto standard of MAVProxy, QGroundControl and Mission Planner): a sequence of
records, each an 8-byte big-endian unsigned integer — microseconds since the Unix epoch, whose
two low bits carry a link id — followed by one raw MAVLink 1 or 2 frame, exactly the bytes on the
wire. There is no file header.

The reader tolerates what real ground stations produce: frames failing CRC against today's
dialect (BAD_DATA), MAVLink 1 and 2 mixed, messages unknown to the dialect, a truncated final
record, timestamps stepping back, and stretches of garbage (it resynchronises on the next record
whose frame passes CRC).
"""

from __future__ import annotations

import binascii
import bisect
import mmap
import os
import stat
import struct
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from gcs_loc.errors import LogError, OutputError
from gcs_loc.link.codec import make_codec, mavlink2

__all__ = ["TlogWriter", "TlogRecord", "read_tlog", "tlog_timestamp"]

_TS = struct.Struct(">Q")
_V1 = 0xFE
_V2 = 0xFD
_MIN_FRAME = 8  # a MAVLink 1 frame with an empty payload
# How far into a file the first valid record must appear for it to count as a tlog.
_PROBE_BYTES = 1 << 16
# Resynchronisation looks for candidate records a window of this many bytes at a time.
_WINDOW = 1 << 20
_TEN_YEARS_US = int(10 * 365.25 * 86400 * 1e6)


def tlog_timestamp(t_unix_s: float, link_id: int = 0) -> bytes:
    """The 8-byte record prefix for wall time ``t_unix_s`` (s) and a 2-bit ``link_id``."""
    usec = int(round(t_unix_s * 1e6))
    return _TS.pack((usec & ~3) | (int(link_id) & 3))


class TlogWriter:
    """Append MAVLink frames to a ``.tlog`` file; safe to call from several threads.

    Parameters
    ----------
    path : str or Path
        The file, created or truncated.
    fsync : bool
        When true, :meth:`flush` also forces the data to disk (``os.fsync``).

    Raises
    ------
    OutputError
        The file cannot be created.
    """

    def __init__(self, path: str | os.PathLike[str], fsync: bool = False):
        self.path = Path(path)
        self._fsync = bool(fsync)
        self._lock = threading.Lock()
        self.records_written = 0
        try:
            self._file: Any = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise OutputError(f"cannot create telemetry log {self.path}: {exc.strerror}") from exc

    def write(self, msgbuf: bytes | bytearray, t_unix_s: float, link_id: int = 0) -> None:
        """Append one record: the timestamp and the raw frame ``msgbuf``."""
        record = tlog_timestamp(t_unix_s, link_id) + bytes(msgbuf)
        with self._lock:
            if self._file is None:
                raise OutputError(f"telemetry log {self.path} is already closed")
            self._file.write(record)
            self.records_written += 1

    def flush(self) -> None:
        """Push buffered records to the operating system (and to disk with ``fsync``)."""
        with self._lock:
            if self._file is None:
                return
            try:
                self._file.flush()
                if self._fsync:
                    os.fsync(self._file.fileno())
            except OSError as exc:
                raise OutputError(f"cannot write telemetry log {self.path}: {exc.strerror}") from exc

    def close(self) -> None:
        """Flush and close; further writes raise :class:`OutputError`."""
        with self._lock:
            if self._file is None:
                return
            f, self._file = self._file, None
        try:
            f.flush()
            if self._fsync:
                os.fsync(f.fileno())
        finally:
            f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TlogRecord(NamedTuple):
    """One record of a tlog.

    Attributes
    ----------
    t_unix_s : float
        The record's timestamp, seconds since the Unix epoch (link-id bits cleared). For a bad
        stretch of bytes with no readable timestamp, the last good record's time.
    msg : pymavlink message or None
        The decoded message (``UNKNOWN_<id>`` for ids outside the dialect); None when bad.
    bad : bool
        True for a frame failing CRC or a stretch of unparsable bytes.
    link_id : int
        The timestamp's two low bits.
    raw : bytes
        The frame without its timestamp; for a bad stretch, all the bytes skipped (timestamps
        included).
    """

    t_unix_s: float
    msg: Any
    bad: bool
    link_id: int
    raw: bytes


def _frame_len(buf: Any, at: int, n: int) -> int:
    """Length of the frame starting at ``at`` from its header, or 0 if not a frame start."""
    if at + 3 > n:
        return 0
    magic = buf[at]
    if magic == _V1:
        return buf[at + 1] + 8
    if magic == _V2:
        flags = buf[at + 2]
        if flags & ~1:
            return 0
        return buf[at + 1] + 12 + (13 if flags & 1 else 0)
    return 0


def _dialect_tables() -> tuple[NDArray[np.bool_], NDArray[np.bool_], dict[int, int]]:
    """(known MAVLink 1 ids (256,), known MAVLink 2 ids below 2^16 (65536,), crc_extra by id)."""
    extra = {int(k): int(v.crc_extra) for k, v in mavlink2.mavlink_map.items()}
    known_v1 = np.zeros(256, dtype=bool)
    known_v2 = np.zeros(1 << 16, dtype=bool)
    for k in extra:
        if k < 256:
            known_v1[k] = True
        if k < (1 << 16):
            known_v2[k] = True
    return known_v1, known_v2, extra


_KNOWN_V1, _KNOWN_V2, _CRC_EXTRA = _dialect_tables()
# CRC-16/MCRF4XX (MAVLink's X.25 checksum) through binascii's C CRC-CCITT: the reflected CRC of
# some bytes is the bit-reversed unreflected CRC of the bit-reversed bytes (init 0xFFFF either way)
_REVERSE_BITS = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _x25_crc(data: bytes) -> int:
    """MAVLink's frame checksum of ``data`` (pymavlink's ``x25crc``), in C speed."""
    crc = binascii.crc_hqx(data.translate(_REVERSE_BITS), 0xFFFF)
    return int(f"{crc:016b}"[::-1], 2)


class _Scanner:
    """Record-by-record walk over a byte buffer with resynchronisation.

    Resynchronising costs time linear in the bytes skipped: candidate record starts (a magic
    byte with a known message id behind it and, once the first record fixed the log's epoch, a
    timestamp within ten years of it) are found a window at a time with numpy, and only those
    are checksummed (in C) before the one that passes is decoded.
    """

    def __init__(self, buf: Any):
        self.buf = buf
        self.n = len(buf)
        self.codec = make_codec(0, 0)
        self._ts_hi16: tuple[int, int] | None = None
        self._cands: list[int] = []
        self._cand_at = 0
        self._win = (0, 0)  # record starts [from, to) whose candidates are in _cands

    def set_epoch(self, raw_ts: int) -> None:
        """Accept only timestamps within ten years of ``raw_ts`` (µs) when resynchronising."""
        lo, hi = max(raw_ts - _TEN_YEARS_US, 0), min(raw_ts + _TEN_YEARS_US, (1 << 64) - 1)
        self._ts_hi16 = (lo >> 48, hi >> 48)
        self._win = (0, 0)

    def decode(self, pos: int) -> tuple[int, Any, bool] | None:
        """Try the record at ``pos``: (end, message or None, crc_ok), or None if not a record."""
        start = pos + 8
        flen = _frame_len(self.buf, start, self.n)
        if flen < _MIN_FRAME or start + flen > self.n:
            return None
        frame = bytearray(self.buf[start : start + flen])
        try:
            msg = self.codec.decode(frame)
        except mavlink2.MAVError:
            return start + flen, None, False
        except Exception:  # noqa: BLE001 - a corrupted payload can break a field unpacker
            return start + flen, None, False
        return start + flen, msg, True

    def _checksum_ok(self, pos: int) -> bool:
        """The frame at ``pos + 8`` is of a known message and its checksum matches (no decode)."""
        buf, at, n = self.buf, pos + 8, self.n
        if at + 6 > n:
            return False
        magic, mlen = buf[at], buf[at + 1]
        if magic == _V1:
            msgid, end = buf[at + 5], at + 6 + mlen
        elif magic == _V2 and at + 10 <= n and not buf[at + 2] & ~1:
            msgid, end = buf[at + 7] | buf[at + 8] << 8 | buf[at + 9] << 16, at + 10 + mlen
        else:
            return False
        extra = _CRC_EXTRA.get(msgid)
        if extra is None or end + 2 > n:
            return False
        return _x25_crc(buf[at + 1 : end] + bytes((extra,))) == buf[end] | buf[end + 1] << 8

    def verified(self, pos: int) -> bool:
        """A record at ``pos`` whose frame is of a known message and passes CRC."""
        if not self._checksum_ok(pos):
            return False
        res = self.decode(pos)
        return (
            res is not None
            and res[2]
            and not isinstance(res[1], mavlink2.MAVLink_unknown)
        )

    def _candidates(self, q0: int, q1: int) -> list[int]:
        """Record starts in ``[q0, q1)`` worth checksumming (vectorised header test)."""
        span = q1 - q0
        raw = self.buf[q0 : min(self.n, q1 + 18)]
        c = np.zeros(span + 18, dtype=np.uint8)
        c[: len(raw)] = np.frombuffer(raw, dtype=np.uint8)
        magic = c[8 : 8 + span]
        msgid16 = c[15 : 15 + span].astype(np.intp) | (c[16 : 16 + span].astype(np.intp) << 8)
        v2 = (magic == _V2) & ((c[10 : 10 + span] & 0xFE) == 0) & (c[17 : 17 + span] == 0)
        v2 &= _KNOWN_V2[msgid16]
        v1 = (magic == _V1) & _KNOWN_V1[c[13 : 13 + span]]
        mask = v1 | v2
        if self._ts_hi16 is not None:
            hi16 = (c[0:span].astype(np.intp) << 8) | c[1 : 1 + span]
            mask &= (hi16 >= self._ts_hi16[0]) & (hi16 <= self._ts_hi16[1])
        return (np.flatnonzero(mask) + q0).tolist()

    def resync(self, pos: int, limit: int | None = None) -> int:
        """Smallest ``q > pos`` (and below ``limit``, default the end) where a verified record
        starts; ``limit`` if none."""
        end = self.n if limit is None else min(limit, self.n)
        q = pos + 1
        while q < end:
            w0, w1 = self._win
            if not w0 <= q < w1:
                w0, w1 = q, min(q + _WINDOW, self.n)
                self._cands, self._win = self._candidates(w0, w1), (w0, w1)
            cands = self._cands
            for cand in cands[bisect.bisect_left(cands, q):]:
                if cand >= end:
                    return end
                if self.verified(cand):
                    return cand
            q = w1
        return end


def _timestamp_at(buf: Any, pos: int) -> tuple[float, int]:
    raw = _TS.unpack_from(buf, pos)[0]
    return (raw & ~3) * 1e-6, raw & 3


def read_tlog(path: str | os.PathLike[str]) -> Iterator[TlogRecord]:
    """Read a ``.tlog`` record by record, robustly.

    The file is checked before the first record is returned: it must exist, be a non-empty
    regular file and contain a verified MAVLink record within its first 64 KiB (only that head
    is searched). Reading takes time linear in the file's size, whatever it holds.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    iterator of TlogRecord
        Good records carry the decoded message; frames failing CRC and stretches of garbage come
        as ``bad=True`` records (one per frame or stretch); a truncated final record is one bad
        record.

    Raises
    ------
    LogError
        The file is missing, unreadable, empty, not a regular file or not a MAVLink telemetry
        log; or it cannot be read on (the sentence names the byte offset).
    """
    p = Path(path)
    try:
        st = p.stat()
        if stat.S_ISDIR(st.st_mode):
            raise LogError(f"{p} is a directory, not a telemetry log")
        if not stat.S_ISREG(st.st_mode):
            raise LogError(f"{p} is not a regular file (a device, FIFO or socket), so it cannot "
                           "be read as a telemetry log")
        size = st.st_size
        f = open(p, "rb")  # noqa: SIM115 - closed once mapped
    except FileNotFoundError as exc:
        raise LogError(f"telemetry log {p} does not exist") from exc
    except PermissionError as exc:
        raise LogError(f"telemetry log {p} cannot be read (permission denied)") from exc
    except OSError as exc:
        raise LogError(f"telemetry log {p} cannot be read: {exc.strerror}") from exc
    if size == 0:
        f.close()
        raise LogError(f"telemetry log {p} is empty")
    try:
        buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError) as exc:
        raise LogError(f"telemetry log {p} cannot be mapped for reading: {exc}") from exc
    finally:
        f.close()
    scanner = _Scanner(buf)
    probe = min(scanner.n, _PROBE_BYTES)
    first = 0 if scanner.verified(0) else scanner.resync(0, limit=probe)
    if first >= probe:
        buf.close()
        raise LogError(
            f"{p} is not a MAVLink telemetry log (no timestamped MAVLink frame in bytes 0 to "
            f"{probe - 1})"
        )
    scanner.set_epoch(_TS.unpack_from(buf, first)[0])
    return _records(scanner, first, p)


def _records(scanner: _Scanner, first: int, path: Path) -> Iterator[TlogRecord]:
    buf, n = scanner.buf, scanner.n
    last_t = 0.0
    pos = first
    try:
        if first > 0:
            last_t = _timestamp_at(buf, first)[0]
            yield TlogRecord(last_t, None, True, 0, bytes(buf[0:first]))
        while pos < n:
            res = scanner.decode(pos)
            if res is not None:
                end, msg, ok = res
                if ok or end == n or scanner.verified(end):
                    t_s, link = _timestamp_at(buf, pos)
                    last_t = t_s
                    yield TlogRecord(t_s, msg if ok else None, not ok, link, bytes(buf[pos + 8 : end]))
                    pos = end
                    continue
            nxt = scanner.resync(pos)
            yield TlogRecord(last_t, None, True, 0, bytes(buf[pos:nxt]))
            pos = nxt
    except (OSError, ValueError) as exc:  # an I/O error under the mapping, a closed map
        raise LogError(f"telemetry log {path} cannot be read at byte {pos}: {exc}") from exc
    finally:
        buf.close()
