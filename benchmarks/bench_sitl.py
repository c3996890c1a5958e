"""SITL swarm capacity: how many vehicles at what speedup one core sustains.

1. Compute cost, in process: a :class:`SwarmWorld` whose vehicles are all flying GUIDED legs and
   all stream telemetry to a GCS (a bound UDP socket that never reads: the kernel drops what
   overflows, as a slow GCS would), stepped as fast as possible. Reported: CPU milliseconds per
   simulated second (median of repeats), the speedup one core could sustain (1000 / that), and
   the cost relative to the one-vehicle baseline of the same run. The status-message cap
   (``status_rate_cap_hz``) depends on the speedup, so the cost is measured at speedup 60.
2. Real time, end to end: the threaded runner at a ladder of speedups with the same GCS sink,
   reporting the sim/wall ratio achieved (sustained when >= 95 % of the target).

Run: ``.venv/bin/python -m benchmarks sitl`` or ``.venv/bin/python benchmarks/bench_sitl.py``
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

from benchmarks.common import write_result  # noqa: E402
from sitl_sim import SwarmConfig, VehicleConfig  # noqa: E402
from sitl_sim.runner import RealtimeSwarmRunner, SwarmWorld  # noqa: E402


def _cfg(m: int, speedup: float) -> SwarmConfig:
    return SwarmConfig(vehicles=[VehicleConfig(sysid=i + 1, start_x_m=10.0 * i) for i in range(m)],
                       speedup=speedup, base_port=0, seed=1)


def _fly_all(world: SwarmWorld) -> None:
    """Arm every vehicle, take off, and give it a guided leg (so the physics does real work)."""
    for ap in world.autopilots:
        ap.set_mode(4)
        ap.arm()
        ap.takeoff(30.0)
    for _ in range(150):
        world.step()
    for i, ap in enumerate(world.autopilots):
        ap.position_target(np.array([500.0 + 7 * i, 400.0, 40.0]), (2.0, 1.0, 0.0), 0x0DC0)


def world_of(cfg: SwarmConfig, sink: socket.socket) -> tuple[SwarmWorld, list[socket.socket]]:
    """A stepped (not threaded) world of ``cfg`` whose vehicles all stream to ``sink``."""
    socks = []
    for _ in cfg.vehicles:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks.append(s)
    w = SwarmWorld(cfg, socks)
    for ep in w.endpoints:
        ep.gcs_addr = sink.getsockname()
    return w, socks


def compute_cost(m: int, sim_s: float, repeats: int, sink: socket.socket) -> dict:
    """CPU ms per simulated second for m flying, streaming vehicles (speedup 60 caps)."""
    w, socks = world_of(_cfg(m, 60.0), sink)
    try:
        _fly_all(w)
        steps = int(round(sim_s / w.dt_s))
        out = []
        tx0 = sum(ep.counters["tx_packets"] for ep in w.endpoints)
        for _ in range(repeats):
            c0 = time.process_time()
            for _ in range(steps):
                w.step()
            out.append((time.process_time() - c0) / sim_s * 1000.0)
        tx = sum(ep.counters["tx_packets"] for ep in w.endpoints) - tx0
    finally:
        for s in socks:
            s.close()
    ms = float(np.median(out))
    return {"vehicles": m, "cpu_ms_per_sim_s": ms, "max_speedup_one_core": 1000.0 / ms,
            "msgs_per_sim_s": tx / (sim_s * repeats)}


def sustained_ratio(cfg: SwarmConfig, wall_s: float, sink: socket.socket) -> float:
    """Sim/wall ratio the threaded runner achieves on ``cfg`` (GCS sink connected to every
    vehicle, every vehicle flying a guided leg)."""
    r = RealtimeSwarmRunner(cfg)
    for ep in r.world.endpoints:
        ep.gcs_addr = sink.getsockname()
    _fly_all(r.world)
    r.start()
    try:
        time.sleep(0.3)                                  # benchmark pacing, not a poll
        w0, s0 = time.monotonic(), r.world.t_s
        time.sleep(wall_s)
        return (r.world.t_s - s0) / (time.monotonic() - w0)
    finally:
        r.stop()


def realtime_ratio(m: int, speedup: float, wall_s: float, sink: socket.socket) -> float:
    """Sim/wall ratio the threaded runner achieves with m vehicles."""
    return sustained_ratio(_cfg(m, speedup), wall_s, sink)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer sizes, shorter runs")
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    sizes = [1, 5, 20] if a.quick else [1, 5, 10, 20, 50, 100]
    sim_s = 10.0 if a.quick else 30.0
    ladder = [30, 60, 120, 240, 480] if not a.quick else [60, 120]
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    try:
        rows = [compute_cost(m, sim_s, a.repeats, sink) for m in sizes]
        base = rows[0]["cpu_ms_per_sim_s"]
        print("### Compute cost (in process, all vehicles flying and streaming; speedup-60 caps)\n")
        print("| vehicles | CPU ms / sim s (median) | max speedup, one core | msgs / sim s |"
              " cost vs 1 vehicle |")
        print("|---:|---:|---:|---:|---:|")
        for r in rows:
            r["cost_vs_one_vehicle"] = r["cpu_ms_per_sim_s"] / base
            print(f"| {r['vehicles']} | {r['cpu_ms_per_sim_s']:.2f} | "
                  f"{r['max_speedup_one_core']:.0f} | {r['msgs_per_sim_s']:.0f} | "
                  f"{r['cost_vs_one_vehicle']:.1f}x |")
        rt = []
        print("\n### Real time (threaded runner, UDP to a GCS sink)\n")
        print("| vehicles | target speedup | achieved sim/wall | sustained (>= 95 %) |")
        print("|---:|---:|---:|:---:|")
        for m in ([5, 20] if a.quick else [5, 20, 50]):
            for s in ladder:
                ratio = realtime_ratio(m, float(s), 1.0 if a.quick else 1.5, sink)
                ok = ratio >= 0.95 * s
                rt.append({"vehicles": m, "speedup": s, "achieved": ratio, "sustained": ok})
                print(f"| {m} | {s} | {ratio:.1f} | {'yes' if ok else 'no'} |", flush=True)
                if not ok:
                    break
    finally:
        sink.close()
    path = write_result("sitl", {"compute": rows, "realtime": rt, "sim_s": sim_s,
                                 "repeats": a.repeats})
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
