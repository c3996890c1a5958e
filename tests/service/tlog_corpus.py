"""Corrupted telemetry logs for the replay tests, made by a seeded numpy generator.

Seeds: a small synthetic swarm log (three drones circling an emitter, RSS at 1 Hz, what our sim
writes), the head of each real log in ``shared/data/real-tlogs/`` and, where a test flew one, our
own sim's ``telemetry.tlog``. Mutations: truncation, bit flips, junk runs (random bytes or fake
MAVLink 2 headers), a block cut out, and valid-CRC frames carrying nonsense (a ``time_boot_ms``
near 2^32, ±1e30 or NaN RSS, impossible lat/lon) spliced in at record boundaries.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gcs_loc.geo import LocalFrame
from gcs_loc.link.codec import mavlink2
from gcs_loc.link.tlog import TlogWriter, tlog_timestamp
from gcs_loc.rss import LogDistanceRssModel

REAL_TLOGS = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real-tlogs"
FRAME = LocalFrame(46.5, 7.2, 600.0)
EMITTER_M = np.array([300.0, 200.0])
T_WALL0 = 1.7e9


def _enc(sysid: int) -> mavlink2.MAVLink:
    return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)


def swarm_records(duration_s: float = 120.0, drones: int = 3, seed: int = 0
                  ) -> list[tuple[float, bytes]]:
    """(wall time, frame) records of ``drones`` drones circling 400 m about the origin at 80 m
    for ``duration_s`` vehicle seconds: positions at 2 Hz, RSS at 1 Hz, heartbeats."""
    rng = np.random.default_rng(seed)
    model = LogDistanceRssModel(30.0, 2.5, 1.0, 0.13)
    encs = [_enc(s) for s in range(1, drones + 1)]
    out: list[tuple[float, bytes]] = []
    for k in range(int(duration_s * 2)):
        t_s = 10.0 + 0.5 * k
        for i, enc in enumerate(encs):
            ang = 2 * math.pi * (t_s / 200.0 + i / drones)
            x, y = 400 * math.cos(ang), 400 * math.sin(ang)
            lat, lon, _ = FRAME.to_geodetic(x, y, 0.0)
            t_w = T_WALL0 + t_s + 0.01 * i
            out.append((t_w, enc.global_position_int_encode(
                int(t_s * 1000), int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
                680_000, 80_000, 0, 0, 0, 0).pack(enc)))
            if k % 2 == 0:
                rss = float(model.simulate(np.array([[x, y, 80.0]]), EMITTER_M, rng)[0])
                out.append((t_w + 0.001, enc.named_value_float_encode(
                    int(t_s * 1000) + 1, b"RSS", rss).pack(enc)))
                out.append((t_w + 0.002, enc.heartbeat_encode(2, 3, 0x81, 4, 4).pack(enc)))
    return out


def write_records(path: Path, records: list[tuple[float, bytes]]) -> Path:
    with TlogWriter(path) as w:
        for t_w, frame in records:
            w.write(frame, t_w)
    return path


def swarm_log(path: Path, duration_s: float = 120.0, seed: int = 0) -> Path:
    """A clean small swarm log (:func:`swarm_records`) written to ``path``."""
    return write_records(path, swarm_records(duration_s, seed=seed))


def nonsense_frame(rng: np.random.Generator, t_ms: int) -> bytes:
    """One valid-CRC frame of drone 1..3 whose content is nonsense for a drone."""
    enc = _enc(int(rng.integers(1, 4)))
    kind = int(rng.integers(0, 4))
    if kind == 0:  # the clock jumps to near 2^32
        t_bad = int(rng.integers(2**32 - 10_000, 2**32))
        return enc.global_position_int_encode(t_bad, 465000000, 72000000, 680000, 80000,
                                              0, 0, 0, 0).pack(enc)
    if kind == 1:  # RSS of ±1e30, ±inf or NaN
        value = float(rng.choice([1e30, -1e30, math.inf, -math.inf, math.nan, 3.0e38]))
        return enc.named_value_float_encode(t_ms, b"RSS", value).pack(enc)
    if kind == 2:  # an impossible lat/lon
        lat = int(rng.choice([2**31 - 1, -(2**31), 900000001]))
        lon = int(rng.choice([2**31 - 1, -(2**31), 1800000001]))
        return enc.global_position_int_encode(t_ms, lat, lon, 0, 0, 0, 0, 0, 0).pack(enc)
    # a position 20,000 km away on the other side of the Earth (a plausible lat/lon)
    return enc.global_position_int_encode(t_ms, -465000000, -1728000000, 0, 0, 0, 0, 0,
                                          0).pack(enc)


def fake_v2_headers(rng: np.random.Generator, size: int) -> bytes:
    """At least ``size`` bytes of timestamped fake MAVLink 2 frames: known message ids, random
    payload, random checksums (the junk that made resynchronisation quadratic); vectorised, in
    blocks of 256 frames of one payload length."""
    ids = np.array(sorted(k for k in mavlink2.mavlink_map if k < 65536), dtype=np.int64)
    parts, total, k = [], 0, 0
    t0_us = int(T_WALL0 * 1e6)
    while total < size:
        plen, n = int(rng.integers(0, 16)), 256
        rec = np.zeros((n, 20 + plen), dtype=np.uint8)
        ts = (t0_us + 1000 * np.arange(k, k + n, dtype=np.int64)) & ~3
        rec[:, :8] = ts.astype(">u8").view(np.uint8).reshape(n, 8)
        mid = ids[rng.integers(0, ids.size, size=n)]
        rec[:, 8], rec[:, 9], rec[:, 13], rec[:, 14] = 0xFD, plen, 1, 1
        rec[:, 15], rec[:, 16] = mid & 0xFF, mid >> 8
        rec[:, 18:] = rng.integers(0, 256, size=(n, plen + 2), dtype=np.uint8)
        parts.append(rec.tobytes())
        total += rec.size
        k += n
    return b"".join(parts)


def record_bounds(data: bytes) -> list[int]:
    """Byte offsets where the records of a clean log start (and its end)."""
    bounds, pos = [], 0
    while pos + 10 < len(data):
        bounds.append(pos)
        at = pos + 8
        flen = data[at + 1] + (8 if data[at] == 0xFE else 12 + (13 if data[at + 2] & 1 else 0))
        pos = at + flen
    bounds.append(len(data))
    return bounds


OPS = ("truncate", "bit_flips", "random_junk", "fake_headers", "cut_block", "nonsense",
       "clock_jump", "head_only")


def corrupt(rng: np.random.Generator, clean: bytes, op: str) -> bytes:
    """A corrupted copy of the clean log ``clean`` by mutation ``op`` (one of :data:`OPS`)."""
    b = bytearray(clean)
    n = len(b)
    if op == "truncate":
        return bytes(b[: int(rng.integers(1, n))])
    if op == "bit_flips":
        for k in rng.integers(0, n, size=int(rng.integers(1, 200))).tolist():
            b[k] ^= 1 << int(rng.integers(0, 8))
        return bytes(b)
    if op == "random_junk":
        k = int(rng.integers(0, n))
        return bytes(b[:k]) + rng.bytes(int(rng.integers(1, 20_000))) + bytes(b[k:])
    if op == "fake_headers":
        k = int(rng.integers(0, n))
        return bytes(b[:k]) + fake_v2_headers(rng, int(rng.integers(100, 20_000))) + bytes(b[k:])
    if op == "cut_block":
        k = int(rng.integers(0, n))
        return bytes(b[:k]) + bytes(b[k + int(rng.integers(1, 5000)):])
    if op == "head_only":  # a record boundary kept, the rest lost, plus half a record
        return bytes(b[: int(rng.integers(16, min(n, 400)))])
    bounds = record_bounds(clean)
    out = bytearray()
    cuts = set(rng.choice(len(bounds) - 1, size=min(len(bounds) - 1, int(rng.integers(1, 30))),
                          replace=False).tolist())
    for j in range(len(bounds) - 1):
        rec = clean[bounds[j]: bounds[j + 1]]
        out += rec
        if j in cuts:
            t_w = int.from_bytes(rec[:8], "big") * 1e-6
            t_ms = int(rng.integers(0, 200_000))
            if op == "clock_jump":
                enc = _enc(int(rng.integers(1, 4)))
                frame = enc.named_value_float_encode(int(rng.integers(2**32 - 10_000, 2**32)),
                                                     b"RSS", -60.0).pack(enc)
            else:
                frame = nonsense_frame(rng, t_ms)
            out += tlog_timestamp(t_w) + frame
    return bytes(out)


def seeds(tmp: Path, sim_tlog: Path | None = None) -> list[bytes]:
    """The clean logs the corpus mutates: the synthetic swarm log, the first 64 KiB of each real
    log (where present), and a sim run's log (if given, its first 256 KiB)."""
    out = [swarm_log(tmp / "swarm.tlog").read_bytes()]
    for name in ("ardusub_qgc_small.tlog", "dronekit_flight.tlog"):
        p = REAL_TLOGS / name
        if p.exists():
            with open(p, "rb") as f:
                out.append(f.read(1 << 16))
    if sim_tlog is not None:
        with open(sim_tlog, "rb") as f:
            out.append(f.read(1 << 18))
    return out
