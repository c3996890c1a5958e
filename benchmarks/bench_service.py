"""Mission service: the per-tick estimation cost, and (optionally) a whole paper mission.

1. One tick of estimation at the paper's size (5 drones x 60 RSS samples, 10 Hz positions):
   ingest (time alignment, batch cut) and the pipeline (localise + track), with the global
   likelihood search every tick (baseline) against the default (global every 4th tick, the
   local mode next to the track in between). Median per tick over repeats of a 12-tick run.
2. ``--paper``: ``gcs-loc sim missions/paper.yaml --speedup 120`` end to end, wall seconds
   (the issue's budget is 45 s), with the fraction of ticks that got a plan.

Run: ``.venv/bin/python -m benchmarks service`` or ``.venv/bin/python benchmarks/bench_service.py``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import write_result  # noqa: E402
from gcs_loc.estimation import (  # noqa: E402
    ConstantVelocityKalmanTracker,
    EstimationPipeline,
    InterpolatingRssIngest,
    MaximumLikelihoodLocaliser,
)
from gcs_loc.geo import LocalFrame  # noqa: E402
from gcs_loc.link.base import PositionSample, RssSample  # noqa: E402
from gcs_loc.rss import LogDistanceRssModel  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FRAME = LocalFrame(47.397742, 8.545594, 488.0)
MODEL = LogDistanceRssModel(30.0, 2.5, 1.0, 0.13)
TICK_S = 60.0
M = 5


def _flight(rng: np.random.Generator, ticks: int):
    """Positions (10 Hz) and RSS (1 Hz) of 5 drones spreading out from the origin while the
    emitter moves at 1.5 m/s from (2000, 1500)."""
    t = np.arange(0.0, ticks * TICK_S, 0.1)
    heading = np.linspace(0, 2 * np.pi, M, endpoint=False)
    r = 50.0 + 2.0 * t[:, None]
    x = r * np.cos(heading)[None]
    y = r * np.sin(heading)[None]
    lat, lon, _ = FRAME.to_geodetic(x, y, 0.0)
    pos = [PositionSample(i + 1, int(round(tt * 1000)), float(lat[k, i]), float(lon[k, i]),
                          100.0, 2.0 * np.sin(heading[i]), 2.0 * np.cos(heading[i]))
           for k, tt in enumerate(t) for i in range(M)]
    t_rss = np.arange(0.5, ticks * TICK_S, 1.0)
    k = np.searchsorted(t, t_rss)
    uav = np.stack([x[k], y[k], np.full_like(x[k], 100.0)], axis=-1)  # (T, M, 3)
    target = np.array([2000.0, 1500.0]) + 1.5 * t_rss[:, None] * np.array([0.6, 0.8])
    rss = MODEL.simulate(uav, target, rng)  # (T, M)
    samples = [RssSample(i + 1, int(round(tt * 1000)), float(rss[j, i]))
               for j, tt in enumerate(t_rss) for i in range(M)]
    return pos, samples


def _run(pos, rss, ticks: int, global_every: int) -> tuple[float, float]:
    """Seconds per tick spent in the ingest and in the pipeline."""
    ing = InterpolatingRssIngest(FRAME, list(range(1, M + 1)))
    pipe = EstimationPipeline(ing, MaximumLikelihoodLocaliser(MODEL),
                              ConstantVelocityKalmanTracker(), MODEL, global_every=global_every)
    per_tick_pos = len(pos) // ticks
    per_tick_rss = len(rss) // ticks
    t_ing = t_est = 0.0
    for k in range(ticks):
        t0 = time.perf_counter()
        ing.add_positions(pos[k * per_tick_pos:(k + 1) * per_tick_pos])
        ing.add_rss(rss[k * per_tick_rss:(k + 1) * per_tick_rss])
        batch = ing.close_tick(k * TICK_S, (k + 1) * TICK_S)
        t1 = time.perf_counter()
        pipe.estimate(batch)
        t_est += time.perf_counter() - t1
        t_ing += t1 - t0
    return t_ing / ticks, t_est / ticks


def _paper() -> dict:
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        rc = subprocess.call([str(ROOT / ".venv" / "bin" / "gcs-loc"), "sim",
                              str(ROOT / "missions" / "paper.yaml"), "--speedup", "120",
                              "--quiet", "--out", d])
        wall = time.perf_counter() - t0
        s = json.loads((Path(d) / "summary.json").read_text())
        rows = (Path(d) / "track.csv").read_text().splitlines()[1:]
        planned = sum(1 for r in rows if r.split(",")[10] != "")
    return {"rc": rc, "wall_s": wall, "ticks": s["ticks"], "planned_fraction": planned / len(rows),
            "final_error_m": s["final_error_m"], "rmse_m": s["rmse_m"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_service")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ticks", type=int, default=12)
    ap.add_argument("--paper", action="store_true", help="also fly the paper mission (~45 s)")
    args = ap.parse_args(argv)
    pos, rss = _flight(np.random.default_rng(0), args.ticks)
    res = {}
    for name, every in (("global every tick (baseline)", 1), ("global every 4th (default)", 4)):
        runs = np.array([_run(pos, rss, args.ticks, every) for _ in range(args.repeats)])
        res[name] = {"ingest_ms": float(np.median(runs[:, 0]) * 1e3),
                     "estimate_ms": float(np.median(runs[:, 1]) * 1e3)}
    base = res["global every tick (baseline)"]["estimate_ms"]
    print("| per tick (paper size: 300 RSS, 3000 positions) | ingest ms | estimate ms | ratio |")
    print("|---|---|---|---|")
    for name, r in res.items():
        print(f"| {name} | {r['ingest_ms']:.1f} | {r['estimate_ms']:.1f} | "
              f"{r['estimate_ms'] / base:.2f} |")
    out = {"estimation": res, "repeats": args.repeats, "ticks": args.ticks}
    if args.paper:
        p = _paper()
        out["paper"] = p
        print(f"\npaper mission at 120x: {p['wall_s']:.1f} s wall (budget 45 s), "
              f"{p['planned_fraction']:.0%} of ticks planned, final error "
              f"{p['final_error_m']:.0f} m")
    path = write_result("service", out)
    print(f"\nresults: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
