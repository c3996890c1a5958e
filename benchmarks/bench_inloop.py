"""In-loop planning speed (issue 13, item 5): the planner in flight against the planner alone.

One invocation measures, on the same machine one after the other:

1. *isolated*: the paper mission's planner (``missions/paper.yaml``: M=5 H=5 K=64 N=60 T=100,
   HPSO, serial kernel) ticking closed-loop against a moving emitter in this process, nothing
   else running — the median wall ms per ``plan()`` over ``--ticks`` ticks (after warm-up);
2. *in flight*: ``gcs-loc sim missions/paper.yaml --speedup 120`` end to end (the swarm in its
   own process, real UDP MAVLink on loopback), with the numeric tick in a worker process
   (``RunnerSettings.solver_process``, the default) and, for comparison, on a thread of the
   service's own interpreter, which it shares with the link's MAVLink parsing; each with the
   swarm's process at the default lower priority (``sim_swarm_nice``) and at equal priority —
   the summary's ``plan_ms_median`` (every planned tick of the mission) and the wall seconds.

Goal: in-flight ``plan_ms_median`` ≤ 1.25 × isolated, and the paper mission ≤ 45 s wall.

Run: ``.venv/bin/python -m benchmarks inloop`` (about 2 min; ``--runs N`` flights per variant,
medians over them).
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("NUMBA_NUM_THREADS", "2")

import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.bench_planner import _closed_loop  # noqa: E402
from benchmarks.common import machine, write_result  # noqa: E402
from gcs_loc.mission import load_mission  # noqa: E402
from gcs_loc.service.live import NullView  # noqa: E402
from gcs_loc.service.runner import RunnerSettings  # noqa: E402
from gcs_loc.service.session import sim_mission  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "paper.yaml"
GOAL_RATIO = 1.25
GOAL_WALL_S = 45.0


def isolated_ms(ticks: int) -> float:
    """Median wall ms of the paper planner's ``plan()``, closed loop, in this process."""
    mission = load_mission(MISSION)
    _closed_loop(mission, 3, np.random.default_rng(1))  # JIT and caches
    times, _ = _closed_loop(mission, ticks, np.random.default_rng(2))
    return float(np.median(times) * 1e3)


def in_flight(solver_process: bool, nice: int, speedup: float) -> dict:
    """One paper mission over UDP against the SITL swarm."""
    mission = load_mission(MISSION)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        result = sim_mission(mission, Path(out), speedup=speedup, view=NullView(),
                             settings=RunnerSettings(solver_process=solver_process,
                                                     sim_swarm_nice=nice))
        wall = time.perf_counter() - t0
    s = result.summary
    return {"status": result.status, "wall_s": wall, "plan_ms_median": s["plan_ms_median"],
            "plan_ms_p95": s["plan_ms_p95"], "ticks": s["ticks"],
            "final_error_m": s["final_error_m"], "rmse_m": s["rmse_m"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1, help="flights per variant")
    ap.add_argument("--ticks", type=int, default=40, help="isolated planner ticks")
    ap.add_argument("--speedup", type=float, default=120.0)
    ap.add_argument("--no-thread", action="store_true",
                    help="skip the in-process (thread) variant")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    iso_before = isolated_ms(args.ticks)
    nice = RunnerSettings().sim_swarm_nice
    variants = [(f"process, swarm nice {nice} (default)", True, nice)]
    if not args.no_thread:
        variants += [("process, swarm nice 0", True, 0),
                     (f"thread, swarm nice {nice}", False, nice), ("thread, swarm nice 0", False, 0)]
    flights: dict[str, list[dict]] = {name: [] for name, _, _ in variants}
    for _ in range(args.runs):
        for name, proc, nv in variants:
            flights[name].append(in_flight(proc, nv, args.speedup))
    iso_after = isolated_ms(args.ticks)
    iso = float(np.median([iso_before, iso_after]))
    rows = []
    print(f"### in-loop planning, {MISSION.name} at {args.speedup:g}x "
          f"(load {load0:.2f} -> {os.getloadavg()[0]:.2f})\n")
    print(f"isolated planner tick: {iso_before:.1f} ms before, {iso_after:.1f} ms after the "
          f"flights (median of {args.ticks} ticks each)\n")
    print("| numeric tick | plan_ms median (runs) | x isolated | p95 ms | wall s | status |")
    print("|---|---|---|---|---|---|")
    for name, _, _ in variants:
        fl = flights[name]
        med = float(np.median([f["plan_ms_median"] for f in fl]))
        wall = float(np.median([f["wall_s"] for f in fl]))
        rows.append({"variant": name, "plan_ms_median": med, "ratio": med / iso,
                     "wall_s": wall, "runs": fl})
        each = ", ".join(f"{f['plan_ms_median']:.1f}" for f in fl)
        print(f"| {name} | {med:.1f} ({each}) "
              f"| {med / iso:.2f} | {np.median([f['plan_ms_p95'] for f in fl]):.1f} "
              f"| {wall:.1f} | {', '.join(f['status'] for f in fl)} |")
    best = rows[0]
    ok = best["ratio"] <= GOAL_RATIO and best["wall_s"] <= GOAL_WALL_S
    print(f"\ngoal (process): ratio {best['ratio']:.2f} <= {GOAL_RATIO} and wall "
          f"{best['wall_s']:.1f} s <= {GOAL_WALL_S:g} s: {'met' if ok else 'NOT met'}")
    write_result("inloop", {"machine": machine(), "isolated_ms": iso,
                            "isolated_before_ms": iso_before, "isolated_after_ms": iso_after,
                            "speedup": args.speedup, "variants": rows, "goal_met": ok})
    return 0


if __name__ == "__main__":
    sys.exit(main())
