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

import csv
import http.client
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import TimedView, paired_benchmark  # noqa: E402
from gcs_loc.mission import load_mission  # noqa: E402
from gcs_loc.service.commands import CommandQueue  # noqa: E402
from gcs_loc.service.live import NullView  # noqa: E402
from gcs_loc.service.runner import RunnerSettings  # noqa: E402
from gcs_loc.service.session import sim_mission  # noqa: E402
from gcs_loc.service.ui import UiServer, UiState, UiView, static_of_mission  # noqa: E402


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
    view = TimedView(inner)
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
    names = {False: "without --ui", True: "with --ui + client"}

    def ratio(res: dict[str, dict[str, Any]]) -> dict[str, float]:
        return {"ratio": res[names[True]]["plan_ms_median"] / res[names[False]]["plan_ms_median"]}

    return paired_benchmark(
        "ui", argv, feature="--ui", default_pairs=4, names=names, fly=_flight,
        labels={False: "no ui ", True: "ui "}, tail=lambda r: f"client saw {r['client_ticks']}",
        view_digits=2, extra=ratio)


if __name__ == "__main__":
    sys.exit(main())
