"""A seeded, numpy-driven MAVLink frame mutator for the ingest fuzz tests.

Seeds are real frames (from the logs in ``shared/data/real-tlogs/``) and frames our own codec packs
for the mission's vehicles; mutations are bit flips, truncation, lying length bytes, random bytes,
splices, and valid-CRC frames carrying nonsense values (NaN/inf RSS, out-of-range lat/lon, huge or
backward ``time_boot_ms``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gcs_loc.link.codec import mavlink2

REAL_TLOGS = Path("/work/shared/data/real-tlogs")
NAN = float("nan")
INF = float("inf")


def packer(sysid: int, compid: int = 1) -> mavlink2.MAVLink:
    """An unsigned codec that packs frames as vehicle ``sysid``."""
    return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def real_frames(limit: int = 3000) -> list[bytes]:
    """Up to ``limit`` good frames from the real logs (empty when the logs are absent)."""
    from gcs_loc.link.tlog import read_tlog

    out: list[bytes] = []
    for name in ("ardusub_qgc_small.tlog", "dronekit_flight.tlog"):
        path = REAL_TLOGS / name
        if not path.exists():
            continue
        got = 0
        for rec in read_tlog(path):
            if rec.msg is not None and not rec.bad:
                out.append(bytes(rec.msg.get_msgbuf()))
                got += 1
            if got >= limit // 2:
                break
    return out


def good_frames(sysids: list[int], t0_ms: int = 1000) -> list[bytes]:
    """Sane heartbeat, position and RSS frames of every vehicle (what a healthy drone sends)."""
    out = []
    for s in sysids:
        p = packer(s)
        out.append(p.heartbeat_encode(2, 3, 0x81, 4, 4).pack(p))
        out.append(p.global_position_int_encode(t0_ms, 473977420 + 1000 * s, 85455940, 588000,
                                                100000, 0, 0, 0, 0).pack(p))
        out.append(p.named_value_float_encode(t0_ms, b"RSS", -60.0 - s).pack(p))
    return out


def nonsense_frames(rng: np.random.Generator, sysids: list[int], n: int) -> list[bytes]:
    """``n`` frames with valid CRC whose fields are nonsense for a drone."""
    rss_values = np.array([NAN, INF, -INF, 1e38, -1e38, 3.4e38, 0.0, -1e-45])
    lat_values = np.array([2**31 - 1, -(2**31), 900000001, -900000001, 0, 1])
    lon_values = np.array([2**31 - 1, -(2**31), 1800000001, -1800000001, 0, 1])
    t_values = np.array([0, 1, 2**32 - 1, 2**31, 5, 10**9], dtype=np.int64)
    out = []
    for _ in range(n):
        s = int(rng.choice(sysids))
        p = packer(s, int(rng.choice([1, 1, 1, 0, 194])))
        t_ms = int(rng.choice(t_values)) if rng.random() < 0.6 else int(rng.integers(0, 2**32))
        kind = int(rng.integers(0, 4))
        if kind == 0:
            val = float(rng.choice(rss_values))
            out.append(p.named_value_float_encode(t_ms, b"RSS", val).pack(p))
        elif kind == 1:
            out.append(p.global_position_int_encode(
                t_ms, int(rng.choice(lat_values)), int(rng.choice(lon_values)),
                int(rng.integers(-(2**31), 2**31)), int(rng.integers(-(2**31), 2**31)),
                int(rng.integers(-32768, 32768)), int(rng.integers(-32768, 32768)),
                int(rng.integers(-32768, 32768)), int(rng.integers(0, 65536))).pack(p))
        elif kind == 2:
            out.append(p.heartbeat_encode(int(rng.integers(0, 256)), int(rng.integers(0, 256)),
                                          int(rng.integers(0, 256)), int(rng.integers(0, 2**32)),
                                          int(rng.integers(0, 256))).pack(p))
        else:
            out.append(p.command_ack_encode(int(rng.integers(0, 65536)), int(rng.integers(0, 256)),
                                            int(rng.integers(0, 256)), int(rng.integers(-2**31, 2**31)),
                                            int(rng.integers(0, 256)), int(rng.integers(0, 256))
                                            ).pack(p))
    return out


def mutate(rng: np.random.Generator, seeds: list[bytes], n: int) -> list[bytes]:
    """``n`` mutated frames drawn from ``seeds``."""
    out: list[bytes] = []
    idx = rng.integers(0, len(seeds), size=n)
    ops = rng.integers(0, 7, size=n)
    for i, op in zip(idx.tolist(), ops.tolist(), strict=True):
        b = bytearray(seeds[i])
        if op == 0:  # bit flips
            for _ in range(int(rng.integers(1, 4))):
                k = int(rng.integers(0, len(b)))
                b[k] ^= 1 << int(rng.integers(0, 8))
        elif op == 1:  # truncation
            b = b[: int(rng.integers(0, len(b)))]
        elif op == 2 and len(b) > 1:  # the length byte lies
            b[1] = int(rng.integers(0, 256))
        elif op == 3:  # random bytes, sometimes after a valid magic
            junk = rng.integers(0, 256, size=int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
            b = bytearray((b"\xfd" if rng.random() < 0.5 else b"") + junk)
        elif op == 4:  # splice two frames at random points
            other = seeds[int(rng.integers(0, len(seeds)))]
            b = b[: int(rng.integers(0, len(b) + 1))] + other[int(rng.integers(0, len(other))):]
        elif op == 5:  # byte overwrite of the payload
            if len(b) > 10:
                k = int(rng.integers(10, len(b)))
                b[k] = int(rng.integers(0, 256))
        # op 6: unchanged (a good frame among the bad ones)
        out.append(bytes(b))
    return out
