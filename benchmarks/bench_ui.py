"""The live map's cost to the tick (issue 19): ``sim`` with ``--ui`` and a client on its
event stream, against the same flight without, alternated in one process.

Each run flies ``missions/quick.yaml`` (10 ticks of 30 s, its own planner budget) against the
SITL swarm (in its own process) with the numeric tick on a thread of this process
(``solver_process=False``: the map's server shares the GIL with the planner, the worst case).
Per run: the median of the ticks' ``plan_ms`` (``track.csv``: the planner's wall time), and the
wall time of the live view's ``tick`` call on the runner's thread (the map's snapshot). Runs
alternate with/without so that machine load drifts hit both alike; the table gives the
medians over runs and their ratio.

Run: ``.venv/bin/python -m benchmarks ui [--pairs N]``.
"""

from __future__ import annotations

import argparse
import csv
import http.client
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
from gcs_loc.mission import load_mission  # noqa: E402
from gcs_loc.service.commands import CommandQueue  # noqa: E402
from gcs_loc.service.live import NullView  # noqa: E402
from gcs_loc.service.runner import RunnerSettings  # noqa: E402
from gcs_loc.service.session import sim_mission  # noqa: E402
from gcs_loc.service.ui import UiServer, UiState, UiView, static_of_mission  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


class _TimedView:
    """Times the inner view's ``tick`` (the runner's thread waits for it)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.tick_s: list[float] = []

    def say(self, text: str) -> None:
        self.inner.say(text)

    def tick(self, info: dict[str, Any]) -> None:
        t0 = time.perf_counter()
        self.inner.tick(info)
        self.tick_s.append(time.perf_counter() - t0)

    def close(self) -> None:
        self.inner.close()


def _client(port: int, stop: threading.Event, seen: list[int]) -> None:
    """An SSE client that reads every update (as the page does)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    conn.request("GET", "/api/stream")
    r = conn.getresponse()
    while not stop.is_set():
        try:
            line = r.readline()
        except OSError:  # a quiet stream (the pre-flight): the client gives up its read
            break
        if not line:
            break
        if line.startswith(b"event: tick"):
            seen[0] += 1
    conn.close()


def _flight(mission_path: Path, ui: bool, speedup: float, seed: int) -> dict[str, float]:
    mission = load_mission(mission_path)
    inner: Any = NullView()
    commands = server = None
    stop = threading.Event()
    seen = [0]
    reader = None
    if ui:
        state = UiState(static_of_mission(mission))
        commands = CommandQueue()
        server = UiServer("127.0.0.1", 0, state, commands).start()
        inner = UiView(NullView(), state, mission)
        reader = threading.Thread(target=_client, args=(server.port, stop, seen), daemon=True)
        reader.start()
    view = _TimedView(inner)
    try:
        with tempfile.TemporaryDirectory() as d:
            result = sim_mission(mission, Path(d), speedup, seed, view,
                                 settings=RunnerSettings(solver_process=False),
                                 commands=commands)
            with open(Path(d) / "track.csv", newline="") as fh:
                plan = [float(r["plan_ms"]) for r in csv.DictReader(fh) if r["plan_ms"]]
    finally:
        stop.set()
        if server is not None:
            server.state.finish({"status": "benchmark over"})
            server.stop()
        if reader is not None:
            reader.join(timeout=5)
    return {"status": result.status, "plan_ms_median": float(np.median(plan)),
            "view_tick_ms_median": float(np.median(view.tick_s) * 1e3),
            "ticks": len(view.tick_s), "client_ticks": seen[0]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_ui")
    ap.add_argument("--pairs", type=int, default=4, help="runs with and without --ui, each")
    ap.add_argument("--speedup", type=float, default=30.0)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "quick.yaml"
        m = yaml.safe_load((ROOT / "missions" / "quick.yaml").read_text())
        path.write_text(yaml.safe_dump(m))
        runs: dict[str, list[dict[str, float]]] = {"without --ui": [], "with --ui + client": []}
        _flight(path, False, args.speedup, 1)  # warm-up (imports, numba, the first swarm)
        for k in range(args.pairs):
            order = (False, True) if k % 2 == 0 else (True, False)
            for ui in order:
                r = _flight(path, ui, args.speedup, 1 + k)
                runs["with --ui + client" if ui else "without --ui"].append(r)
                print(f"  pair {k + 1}: {'ui' if ui else 'no ui'} plan {r['plan_ms_median']:.1f}"
                      f" ms, view.tick {r['view_tick_ms_median']:.2f} ms, {r['ticks']} ticks, "
                      f"client saw {r['client_ticks']}", flush=True)
    res = {name: {"plan_ms_median": float(np.median([r["plan_ms_median"] for r in rs])),
                  "view_tick_ms_median": float(np.median([r["view_tick_ms_median"]
                                                           for r in rs])),
                  "runs": rs}
           for name, rs in runs.items()}
    base = res["without --ui"]["plan_ms_median"]
    # each pair flew one after the other: its ratio sees the same machine load
    pair_ratio = float(np.median([u["plan_ms_median"] / n["plan_ms_median"] for u, n in
                                  zip(runs["with --ui + client"], runs["without --ui"],
                                      strict=True)]))
    print("\n| quick mission, numeric tick in-process | plan ms (median of runs) | ratio | "
          "view.tick ms |")
    print("|---|---|---|---|")
    for name, r in res.items():
        print(f"| {name} | {r['plan_ms_median']:.1f} | {r['plan_ms_median'] / base:.3f} | "
              f"{r['view_tick_ms_median']:.2f} |")
    print(f"\nmedian of the pairs' ratios (with / without): {pair_ratio:.3f}")
    out = {"results": res, "pairs": args.pairs, "speedup": args.speedup,
           "ratio": res["with --ui + client"]["plan_ms_median"] / base,
           "pair_ratio_median": pair_ratio}
    path = write_result("ui", out)
    print(f"\nresults: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
