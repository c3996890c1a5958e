"""Cost of the RF channel in sitl_sim: the ``realistic`` preset against the channel off, same run.

1. Compute cost, in process: a :class:`SwarmWorld` of 20 vehicles, all flying GUIDED legs and
   streaming telemetry to a GCS sink (as ``bench_sitl``), stepped as fast as possible, the
   channel off and ``preset: realistic`` alternating repeat by repeat. Reported: CPU ms per
   simulated second (median over the repeats) of each, the speedup one core could sustain, and
   the ratio realistic / off (goal <= 1.5), at the RSS rates given.
2. Real time: the threaded runner with the realistic preset at speedup 100 (and the channel off
   beside it), the sim/wall ratio achieved (sustained when >= 95 % of the target).

Run: ``.venv/bin/python -m benchmarks channel`` or ``.venv/bin/python benchmarks/bench_channel.py``
(``--quick`` for a smoke run).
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

from benchmarks.bench_sitl import _fly_all, sustained_ratio, world_of  # noqa: E402
from benchmarks.common import write_result  # noqa: E402
from sitl_sim import RfConfig, Scenario, SwarmConfig, VehicleConfig  # noqa: E402

CHANNELS = {"off": {}, "realistic": {"preset": "realistic"}}


def _cfg(m: int, speedup: float, channel: str, rss_rate_hz: float) -> SwarmConfig:
    scen = Scenario.from_dict({"emitter_start": {"x_m": 2000.0, "y_m": 1500.0},
                               "segments": [{"mode": "cv", "duration_s": 3600.0}],
                               "channel": CHANNELS[channel]})
    return SwarmConfig(vehicles=[VehicleConfig(sysid=i + 1, start_x_m=10.0 * i) for i in range(m)],
                       scenario=scen, rf=RfConfig(rate_hz=rss_rate_hz), speedup=speedup,
                       base_port=0, seed=1)


def compute_costs(m: int, rss_rate_hz: float, sim_s: float, repeats: int,
                  sink: socket.socket) -> dict[str, float]:
    """Median CPU ms per simulated second of each channel; the repeats alternate the two."""
    worlds = {k: world_of(_cfg(m, 100.0, k, rss_rate_hz), sink) for k in CHANNELS}
    out: dict[str, list[float]] = {k: [] for k in CHANNELS}
    try:
        for w, _ in worlds.values():
            _fly_all(w)
        for _ in range(repeats):
            for k, (w, _) in worlds.items():
                steps = int(round(sim_s / w.dt_s))
                c0 = time.process_time()
                for _ in range(steps):
                    w.step()
                out[k].append((time.process_time() - c0) / sim_s * 1000.0)
    finally:
        for w, socks in worlds.values():
            for s in socks:
                s.close()
            w.close()
    return {k: float(np.median(v)) for k, v in out.items()}


def realtime_ratio(m: int, speedup: float, channel: str, wall_s: float, sink: socket.socket) -> float:
    """Sim/wall ratio the threaded runner achieves with this channel (GCS sink connected)."""
    return sustained_ratio(_cfg(m, speedup, channel, 1.0), wall_s, sink)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs, fewer repeats")
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--speedup", type=float, default=100.0)
    a = ap.parse_args(argv)
    repeats = a.repeats or (3 if a.quick else 7)
    sim_s = 10.0 if a.quick else 30.0
    rates = [1.0, 10.0]
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    rows, rt = [], []
    try:
        print(f"### Compute cost ({a.vehicles} vehicles flying and streaming, in process, "
              f"median of {repeats})\n")
        print("| RSS rate | channel off: CPU ms / sim s | realistic: CPU ms / sim s | "
              "ratio (goal <= 1.5) | max speedup one core, realistic |")
        print("|---:|---:|---:|---:|---:|")
        for hz in rates:
            c = compute_costs(a.vehicles, hz, sim_s, repeats, sink)
            row = {"rss_rate_hz": hz, "off_cpu_ms_per_sim_s": c["off"],
                   "realistic_cpu_ms_per_sim_s": c["realistic"],
                   "ratio": c["realistic"] / c["off"],
                   "max_speedup_one_core_realistic": 1000.0 / c["realistic"]}
            rows.append(row)
            print(f"| {hz:g} Hz | {c['off']:.2f} | {c['realistic']:.2f} | {row['ratio']:.3f} | "
                  f"{row['max_speedup_one_core_realistic']:.0f} |", flush=True)
        print(f"\n### Real time (threaded runner, {a.vehicles} vehicles, UDP to a GCS sink)\n")
        print("| channel | target speedup | achieved sim/wall | sustained (>= 95 %) |")
        print("|---|---:|---:|:---:|")
        for k in CHANNELS:
            ratio = realtime_ratio(a.vehicles, a.speedup, k, 1.0 if a.quick else 3.0, sink)
            ok = ratio >= 0.95 * a.speedup
            rt.append({"channel": k, "speedup": a.speedup, "achieved": ratio, "sustained": ok})
            print(f"| {k} | {a.speedup:g} | {ratio:.1f} | {'yes' if ok else 'no'} |", flush=True)
    finally:
        sink.close()
    path = write_result("channel", {"vehicles": a.vehicles, "compute": rows, "realtime": rt,
                                    "sim_s": sim_s, "repeats": repeats})
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
