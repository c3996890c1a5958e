"""Link layer throughput: the tlog reader and the hub's receive path.

1. ``read_tlog`` over the real logs of ``shared/data/real-tlogs`` against pymavlink's mavutil
   tlog loop (``recv_match`` until None) in the same run: records per second, median of repeats.
2. LinkHub receive path over UDP loopback (a sender paced in bursts so the socket never drops)
   against the bare codec (``parse_buffer`` of the same datagrams, in process): frames per second.

Run: ``.venv/bin/python -m benchmarks link`` or ``.venv/bin/python benchmarks/bench_link.py``.
"""

from __future__ import annotations

import argparse
import socket
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import write_result  # noqa: E402
from gcs_loc.link import LinkHub, VehicleSpec  # noqa: E402
from gcs_loc.link.codec import make_codec, mavlink2  # noqa: E402
from gcs_loc.link.tlog import read_tlog  # noqa: E402

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real-tlogs"


def _read_ours(path: Path) -> int:
    return sum(1 for _ in read_tlog(path))


def _read_mavutil(path: Path) -> int:
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(path))
    n = 0
    while m.recv_match() is not None:
        n += 1
    m.close()
    return n


def _median_rate(fn, arg, repeats: int) -> tuple[float, int]:
    times, n = [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        n = fn(arg)
        times.append(time.perf_counter() - t0)
    return n / float(np.median(times)), n


def _datagrams(n_frames: int, per_datagram: int) -> list[bytes]:
    codec = make_codec(1, 1)
    out, buf = [], b""
    for k in range(n_frames):
        msg = mavlink2.MAVLink_global_position_int_message(k, 473977420, 85455940, 488000, 0, 1, 2, 3, 0)
        buf += msg.pack(codec)
        codec.seq = (codec.seq + 1) % 256
        if (k + 1) % per_datagram == 0:
            out.append(buf)
            buf = b""
    if buf:
        out.append(buf)
    return out


def _codec_rate(datagrams: list[bytes], n_frames: int) -> float:
    codec = make_codec(255, 190)
    t0 = time.perf_counter()
    got = sum(len(codec.parse_buffer(d) or []) for d in datagrams)
    dt = time.perf_counter() - t0
    assert got == n_frames
    return n_frames / dt


def _hub_rate(datagrams: list[bytes], n_frames: int, burst: int) -> float:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    hb = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(make_codec(1, 1))
    with LinkHub([VehicleSpec(1, f"udpin:127.0.0.1:{port}")]) as hub:
        sender.sendto(hb, ("127.0.0.1", port))
        hub.wait_state(1, lambda s: s.heard, 5.0, "hear the sender")
        base = hub.counters["messages_rx"]
        per = n_frames // len(datagrams)
        t0 = time.perf_counter()
        for i in range(0, len(datagrams), burst):
            chunk = datagrams[i : i + burst]
            for d in chunk:
                sender.sendto(d, ("127.0.0.1", port))
            want = base + min(n_frames, (i + len(chunk)) * per)
            hub.wait_state(1, lambda s, w=want: hub.counters["messages_rx"] >= w, 10.0, "keep up")
        dt = time.perf_counter() - t0
    sender.close()
    return n_frames / dt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_link")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--frames", type=int, default=20000)
    args = ap.parse_args(argv)
    rows, result = [], {"tlog": {}, "hub": {}}
    print("| what | ours (rec/s) | baseline (rec/s) | ratio | records |")
    print("|---|---:|---:|---:|---:|")
    for path in sorted(REAL.glob("*.tlog")):
        ours, n_ours = _median_rate(_read_ours, path, args.repeats)
        base, n_base = _median_rate(_read_mavutil, path, args.repeats)
        result["tlog"][path.name] = {
            "read_tlog_rec_per_s": ours, "mavutil_rec_per_s": base, "ratio": ours / base,
            "records": n_ours, "mavutil_messages": n_base,
        }
        rows.append(f"| read_tlog {path.name} vs mavutil | {ours:,.0f} | {base:,.0f} | "
                    f"{ours / base:.2f} | {n_ours} / {n_base} |")
        print(rows[-1], flush=True)
    dgrams = _datagrams(args.frames, 10)
    codec = float(np.median([_codec_rate(dgrams, args.frames) for _ in range(args.repeats)]))
    hub = float(np.median([_hub_rate(dgrams, args.frames, 100) for _ in range(args.repeats)]))
    result["hub"] = {"frames": args.frames, "hub_frames_per_s": hub, "codec_frames_per_s": codec,
                     "ratio": hub / codec}
    print(f"| LinkHub UDP receive vs bare codec parse | {hub:,.0f} | {codec:,.0f} | "
          f"{hub / codec:.2f} | {args.frames} |")
    path = write_result("link", result)
    print(f"\nwritten {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
