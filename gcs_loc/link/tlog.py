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

import mmap
import os
import struct
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

from gcs_loc.errors import LogError, OutputError
from gcs_loc.link.codec import make_codec, mavlink2

__all__ = ["TlogWriter", "TlogRecord", "read_tlog", "tlog_timestamp"]

_TS = struct.Struct(">Q")
_V1 = 0xFE
_V2 = 0xFD
_MIN_FRAME = 8  # a MAVLink 1 frame with an empty payload
# How far into a file the first valid record must appear for it to count as a tlog.
_PROBE_BYTES = 1 << 16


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


class _Scanner:
    """Record-by-record walk over a byte buffer with resynchronisation."""

    def __init__(self, buf: Any):
        self.buf = buf
        self.n = len(buf)
        self.codec = make_codec(0, 0)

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

    def verified(self, pos: int) -> bool:
        """A record at ``pos`` whose frame is of a known message and passes CRC."""
        res = self.decode(pos)
        return (
            res is not None
            and res[2]
            and not isinstance(res[1], mavlink2.MAVLink_unknown)
        )

    def resync(self, pos: int) -> int:
        """Smallest ``q > pos`` where a verified record starts, or ``n`` if none."""
        buf, n = self.buf, self.n
        q = pos + 1
        while q + 8 + _MIN_FRAME <= n:
            i1 = buf.find(b"\xfe", q + 8)
            i2 = buf.find(b"\xfd", q + 8)
            cands = [i for i in (i1, i2) if i >= 0]
            if not cands:
                return n
            q = min(cands) - 8
            if self.verified(q):
                return q
            q += 1
        return n


def _timestamp_at(buf: Any, pos: int) -> tuple[float, int]:
    raw = _TS.unpack_from(buf, pos)[0]
    return (raw & ~3) * 1e-6, raw & 3


def read_tlog(path: str | os.PathLike[str]) -> Iterator[TlogRecord]:
    """Read a ``.tlog`` record by record, robustly.

    The file is checked before the first record is returned: it must exist, be non-empty and
    contain a verified MAVLink record within its first 64 KiB.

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
        The file is missing, unreadable, empty, or not a MAVLink telemetry log.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        if p.is_dir():
            raise LogError(f"{p} is a directory, not a telemetry log")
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
    first = 0 if scanner.verified(0) else scanner.resync(0)
    if first >= min(scanner.n, _PROBE_BYTES):
        buf.close()
        raise LogError(
            f"{p} is not a MAVLink telemetry log (no timestamped MAVLink frame in its first "
            f"{min(size, _PROBE_BYTES)} bytes)"
        )
    return _records(scanner, first)


def _records(scanner: _Scanner, first: int) -> Iterator[TlogRecord]:
    buf, n = scanner.buf, scanner.n
    last_t = 0.0
    try:
        if first > 0:
            last_t = _timestamp_at(buf, first)[0]
            yield TlogRecord(last_t, None, True, 0, bytes(buf[0:first]))
        pos = first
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
    finally:
        buf.close()
