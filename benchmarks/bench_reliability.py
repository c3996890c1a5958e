"""Reliability: the small quick mission flown under each in-flight fault, RMSE against the
fault-free run measured in the same process (tests/reliability/flights.py has the cases), and
the ingest fuzz throughput (100,000 mutated frames through the parser/registry seam).

Run: ``.venv/bin/python -m benchmarks reliability`` or ``.venv/bin/python benchmarks/bench_reliability.py
[--seeds 7 8]``. Writes benchmarks/results/reliability.json.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.common import write_result  # noqa: E402
from gcs_loc.mission import load_mission  # noqa: E402
from gcs_loc.service.live import NullView  # noqa: E402
from gcs_loc.service.session import sim_mission  # noqa: E402
from tests.reliability.flights import constraint_problems, fault_cases, small_mission  # noqa: E402

# a run that completed, with or without safety events (docs/contracts.md §5.4)
COMPLETED = ("completed", "completed_with_events")


def fuzz_rate(n: int = 100_000) -> dict:
    from gcs_loc.link.codec import make_codec
    from gcs_loc.link.registry import VehicleRegistry
    from tests.reliability.frames import good_frames, mutate, nonsense_frames, real_frames

    rng = np.random.default_rng(1)
    sysids = [1, 2, 3, 4, 5]
    seeds = real_frames(2000) + good_frames(sysids) * 40 + nonsense_frames(rng, sysids, 800)
    frames = mutate(rng, seeds, n)
    rx, reg = make_codec(255, 190), VehicleRegistry(sysids)
    t0 = time.perf_counter()
    for f in frames:
        for m in rx.parse_buffer(f) or []:
            if m.get_type() == "BAD_DATA":
                reg.count("messages_bad")
            else:
                reg.ingest(m, 0.0)
    dt = time.perf_counter() - t0
    c = reg.snapshot_counters()
    return {"frames": n, "seconds": dt, "frames_per_s": n / dt,
            "messages_rx": c["messages_rx"], "messages_bad": c["messages_bad"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[7])
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        mission = load_mission(small_mission(Path(tmp)))
        from sitl_sim import FaultConfig

        cases = fault_cases()
        # beyond the CI cases: a 212 m glitch on every drone for 20 s (known to exceed vmax)
        cases["gps_glitch_212m_all_20s"] = (
            {s: FaultConfig(gps_glitch_at_s=200.0, gps_glitch_offset_m=(150.0, 150.0),
                            gps_glitch_duration_s=20.0) for s in range(1, 6)}, 30.0)
        for name, (faults, speedup) in cases.items():
            res = []
            for seed in args.seeds:
                t0 = time.perf_counter()
                r = sim_mission(mission, Path(tmp) / f"{name}-{seed}", speedup=speedup, seed=seed,
                                view=NullView(), faults=faults)
                s = r.summary
                res.append({"seed": seed, "status": r.status, "wall_s": time.perf_counter() - t0,
                            "rmse_m": s.get("rmse_m"), "final_error_m": s.get("final_error_m"),
                            "vehicles_lost": s.get("vehicles_lost"),
                            "max_speed_mps": s.get("max_speed_mps"),
                            "messages_bad": s.get("messages_bad"),
                            "violations": constraint_problems(s, mission.constraints)
                            if r.status in COMPLETED else [s.get("error")]})
            rows.append({"case": name, "runs": res,
                         "rmse_m": float(np.median([x["rmse_m"] or np.nan for x in res])),
                         "final_error_m": float(np.median([x["final_error_m"] or np.nan
                                                           for x in res]))})
    base = rows[0]
    for r in rows:
        r["rmse_ratio"] = r["rmse_m"] / base["rmse_m"]
    fz = fuzz_rate()
    print("| fault | completed | violations | rmse (m) | ×baseline | final error (m) | max speed (m/s) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        done = sum(x["status"] in COMPLETED for x in r["runs"])
        viol = sum(len(x["violations"]) for x in r["runs"])
        print(f"| {r['case']} | {done}/{len(r['runs'])} | {viol} | {r['rmse_m']:.0f} | "
              f"{r['rmse_ratio']:.2f} | {r['final_error_m']:.0f} | "
              f"{max(x['max_speed_mps'] or 0.0 for x in r['runs']):.1f} |")
    print(f"\nfuzz: {fz['frames']} mutated frames through parser+registry in {fz['seconds']:.1f} s "
          f"({fz['frames_per_s']:.0f}/s), {fz['messages_bad']} bad, {fz['messages_rx']} decoded")
    path = write_result("reliability", {"seeds": args.seeds, "faults": rows, "fuzz": fz})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
