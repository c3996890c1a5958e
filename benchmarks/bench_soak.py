"""Soak: a long 10-drone mission at high speedup (``gcs-loc sim``'s in-process path), watching
the service process for memory growth, tick overruns and growing queues.

Default: 30 min of sim time at speedup 300 with a 120 s tick (0.4 s of wall time per tick);
``--hours 6`` for the full soak (12 s of wall time per simulated hour at 300x, plus start-up). Per
tick it records the process's resident memory (``VmRSS`` from /proc/self/status), the wall time
between ticks against the tick's wall budget (``tick_s / speedup``: this also counts the swarm's
own slowness, since the swarm runs beside the service on the same cores), how late the tick's row
is on the vehicles' clock (``vehicle_lag_s``: more than a tick = the service did not keep up,
"late"), whether the tick got a plan, the hub registry's RSS / position queue lengths,
``samples_dropped`` and the thread count. The swarm runs in its own process (as ``gcs-loc sim``
does), so the memory figures are the service's alone.

Run: ``.venv/bin/python benchmarks/bench_soak.py [--hours H] [--speedup X] [--drones M]``.
Writes benchmarks/results/soak.json.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import write_result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def vm_rss_mb() -> float:
    """Resident memory of this process, MB (``VmRSS``)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def soak_mission(path: Path, drones: int, duration_s: float, tick_s: float) -> Path:
    d = yaml.safe_load((ROOT / "missions" / "quick.yaml").read_text())
    d["name"] = "soak"
    d["duration_s"] = duration_s
    d["planner"].update(particles=16, iterations=12, groups=2, samples=16, tick_s=tick_s)
    vs = []
    for i in range(drones):
        ang = 2 * np.pi * i / drones
        vs.append({"id": f"uav{i + 1}", "sysid": i + 1, "connection": "udpout:127.0.0.1:0",
                   "start_x_m": float(round(80 * np.cos(ang), 1)),
                   "start_y_m": float(round(80 * np.sin(ang), 1)), "altitude_m": 100})
    d["vehicles"] = vs
    # an emitter that circles (keeps inside the geofence for hours): constant turn
    d["scenario"] = {"emitter_start": {"x_m": 1200, "y_m": 900, "speed_mps": 1.0,
                                       "heading_deg": 120},
                     "segments": [{"mode": "ct", "duration_s": duration_s + 600,
                                   "turn_rate_dps": 0.05}]}
    path.write_text(yaml.safe_dump(d))
    return path


class SoakView:
    """A NullView-like view that samples the process and the hub at every tick."""

    def __init__(self, hubs: list[Any], budget_s: float):
        self.messages: list[str] = []
        self.samples: list[dict[str, float]] = []
        self.hubs = hubs
        self.budget_s = budget_s
        self._last = time.perf_counter()
        self._clock: Any = None

    def say(self, text: str) -> None:
        self.messages.append(text)

    def tick(self, info: dict[str, Any]) -> None:
        now = time.perf_counter()
        reg = self.hubs[0].registry if self.hubs else None
        if self._clock is None and self.hubs:
            from gcs_loc.service.clock import HubVehicleClock

            self._clock = HubVehicleClock(self.hubs[0], [d[0] for d in info["drones"]])
        # how late the tick's row (estimate + plan applied) is on the vehicles' clock: more
        # than a tick means the service did not keep up (the next tick had ended)
        lag = self._clock.now_s() - info["t_s"] if self._clock is not None else float("nan")
        self.samples.append({
            "tick": info["tick"], "t_s": info["t_s"], "wall_dt_s": now - self._last,
            "vehicle_lag_s": lag,
            "planned": float(np.isfinite(info["plan_ms"])) if info["plan_ms"] is not None else 0.0,
            "plan_ms": float(info["plan_ms"]) if info["plan_ms"] is not None else float("nan"),
            "rss_mb": vm_rss_mb(), "threads": threading.active_count(),
            "rss_queue": len(reg._rss) if reg else -1,
            "pos_queue": len(reg._positions) if reg else -1,
            "samples_dropped": reg.counters["samples_dropped"] if reg else -1,
        })
        self._last = now

    def close(self) -> None:
        return None


def main(argv: list[str] | None = None) -> int:
    import gcs_loc.link as link
    from gcs_loc.mission import CheckScope, load_mission
    from gcs_loc.service.session import sim_mission

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=0.5)
    ap.add_argument("--speedup", type=float, default=300.0)
    ap.add_argument("--drones", type=int, default=10)
    ap.add_argument("--tick-s", type=float, default=120.0,
                    help="planner tick, vehicle s (120: a 0.4 s wall budget at 300x)")
    args = ap.parse_args(argv)
    hubs: list[Any] = []
    real_hub = link.LinkHub

    class RecordedLinkHub(real_hub):  # type: ignore[misc, valid-type]
        def __init__(self, *a: Any, **k: Any) -> None:
            super().__init__(*a, **k)
            hubs.append(self)

    link.LinkHub = RecordedLinkHub
    try:
        with tempfile.TemporaryDirectory() as tmp:
            # a sim mission: its placeholder connections are replaced by the swarm's
            mission = load_mission(soak_mission(Path(tmp) / "soak.yaml", args.drones,
                                                args.hours * 3600.0, args.tick_s),
                                   CheckScope(links=False))
            budget = mission.planner.tick_s / args.speedup
            view = SoakView(hubs, budget)
            rss0 = vm_rss_mb()
            t0 = time.perf_counter()
            res = sim_mission(mission, Path(tmp) / "run", speedup=args.speedup, view=view)
            wall = time.perf_counter() - t0
            rss1 = vm_rss_mb()
    finally:
        link.LinkHub = real_hub
    s = res.summary
    smp = view.samples
    dts = np.array([x["wall_dt_s"] for x in smp[1:]]) if len(smp) > 1 else np.zeros(0)
    mem = np.array([x["rss_mb"] for x in smp])
    q = np.array([x["rss_queue"] + x["pos_queue"] for x in smp])
    lag = np.array([x["vehicle_lag_s"] for x in smp if np.isfinite(x["vehicle_lag_s"])])
    n = len(smp)
    third = max(n // 3, 1)
    out = {
        "args": vars(args), "status": res.status, "error": s.get("error"), "ticks": s["ticks"],
        "ticks_planned": int(sum(x["planned"] for x in smp)), "wall_s": wall,
        "tick_budget_s": budget,
        "tick_wall_median_s": float(np.median(dts)) if dts.size else None,
        "tick_wall_max_s": float(dts.max()) if dts.size else None,
        # wall jitter: gaps between successive rows longer than 1.5 budgets (the swarm's and the
        # service's scheduling on shared cores); the service's own overruns are "ticks_late"
        "wall_gaps_over_1p5_budget": int(np.count_nonzero(dts > 1.5 * budget)),
        "vehicle_lag_median_s": float(np.median(lag)) if lag.size else None,
        "vehicle_lag_max_s": float(lag.max()) if lag.size else None,
        "ticks_late": int(np.count_nonzero(lag > mission.planner.tick_s)),
        # achieved vehicle seconds per wall second between ticks (the swarm's real speedup)
        "sim_speed_ratio": (dts.size * mission.planner.tick_s / float(np.sum(dts))
                            if dts.size else None),
        "rss_mb_before": rss0, "rss_mb_first_tick": float(mem[0]) if n else None,
        "rss_mb_end": rss1,
        "rss_mb_growth_last_two_thirds": float(mem[-1] - mem[third - 1]) if n else None,
        "queue_max": int(q.max()) if n else None, "queue_end": int(q[-1]) if n else None,
        "samples_dropped": int(smp[-1]["samples_dropped"]) if n else None,
        "threads_first": smp[0]["threads"] if n else None,
        "threads_end": smp[-1]["threads"] if n else None,
        "vehicles_lost": s.get("vehicles_lost"), "messages_rx": s.get("messages_rx"),
        "messages_bad": s.get("messages_bad"), "rmse_m": s.get("rmse_m"),
        "min_separation_m": s.get("min_separation_m"), "max_speed_mps": s.get("max_speed_mps"),
        "geofence_violations": s.get("geofence_violations"),
        "obstacle_violations": s.get("obstacle_violations"),
        "samples": smp[:: max(n // 200, 1)],
    }
    print("| soak | value |\n|---|---|")
    for k in ("status", "ticks", "ticks_planned", "wall_s", "tick_budget_s", "tick_wall_median_s",
              "tick_wall_max_s", "wall_gaps_over_1p5_budget", "vehicle_lag_median_s", "vehicle_lag_max_s",
              "ticks_late", "sim_speed_ratio", "rss_mb_before", "rss_mb_first_tick",
              "rss_mb_end", "rss_mb_growth_last_two_thirds", "queue_max", "queue_end",
              "samples_dropped", "threads_first", "threads_end", "vehicles_lost",
              "messages_rx", "messages_bad", "min_separation_m", "max_speed_mps"):
        v = out[k]
        print(f"| {k} | {v:.3g} |" if isinstance(v, float) else f"| {k} | {v} |")
    path = write_result("soak", out)
    print(f"wrote {path}")
    return 0 if res.status in ("completed", "completed_with_events") else 1


if __name__ == "__main__":
    sys.exit(main())
