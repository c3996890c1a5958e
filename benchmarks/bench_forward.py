"""``--forward``'s cost to the tick (issue 19 item 4): ``sim`` forwarding every drone's traffic
and the estimate to two endpoints (a station that reads everything, and a dead port nobody
listens on), against the same flight without, alternated in one process.

Each run flies ``missions/quick.yaml`` (10 ticks of 30 s) against the SITL swarm (in its own
process) with the numeric tick on a thread of this process (``solver_process=False``: the
forwarding runs on the link's reader threads, which share the GIL with the planner, the worst
case). Per run: the median of the ticks' ``plan_ms`` (``track.csv``), the wall time of the
view's ``tick`` call (with ``--forward``: packing and sending the ``ADSB_VEHICLE``), and the
frames forwarded. The table gives medians over runs and the median of the pairs' ratios.

Run: ``.venv/bin/python -m benchmarks forward [--pairs N]``.
"""

from __future__ import annotations

import argparse
import csv
import socket
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

import numpy as np
import yaml

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.bench_ui import _TimedView  # noqa: E402
from benchmarks.common import write_result  # noqa: E402
from gcs_loc.cli.run import _with_forward  # noqa: E402
from gcs_loc.link.forward import Forwarder  # noqa: E402
from gcs_loc.mission import load_mission  # noqa: E402
from gcs_loc.service.live import NullView  # noqa: E402
from gcs_loc.service.runner import RunnerSettings  # noqa: E402
from gcs_loc.service.session import sim_mission  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _station(stop: threading.Event, got: list[int]) -> int:
    """A UDP socket on loopback that reads every datagram (a ground station); its port."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)

    def run() -> None:
        while not stop.is_set():
            try:
                sock.recv(65536)
                got[0] += 1
            except TimeoutError:
                continue
        sock.close()

    threading.Thread(target=run, daemon=True).start()
    return int(sock.getsockname()[1])


def _dead_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _flight(mission_path: Path, forward: bool, speedup: float, seed: int) -> dict[str, Any]:
    mission = load_mission(mission_path)
    stop = threading.Event()
    got = [0]
    fwd = None
    inner: Any = NullView()
    if forward:
        fwd = Forwarder([f"udpout:127.0.0.1:{_station(stop, got)}",
                         f"udpout:127.0.0.1:{_dead_port()}"],
                        estimate_sysids=[v.sysid for v in mission.vehicles])
        inner = _with_forward(inner, fwd, mission)
    view = _TimedView(inner)
    try:
        with tempfile.TemporaryDirectory() as d:
            result = sim_mission(mission, Path(d), speedup, seed, view,
                                 settings=RunnerSettings(solver_process=False), forwarder=fwd)
            with open(Path(d) / "track.csv", newline="") as fh:
                plan = [float(r["plan_ms"]) for r in csv.DictReader(fh) if r["plan_ms"]]
    finally:
        stop.set()
        if fwd is not None:
            fwd.close()
    s = fwd.summary() if fwd is not None else {}
    return {"status": result.status, "plan_ms_median": float(np.median(plan)),
            "view_tick_ms_median": float(np.median(view.tick_s) * 1e3),
            "ticks": len(view.tick_s), "frames_forwarded": s.get("frames_forwarded", 0),
            "station_received": got[0], "send_errors": s.get("send_errors", 0)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_forward")
    ap.add_argument("--pairs", type=int, default=3, help="runs with and without --forward, each")
    ap.add_argument("--speedup", type=float, default=30.0)
    args = ap.parse_args(argv)
    names = {False: "without --forward", True: "with --forward (2 endpoints, 1 dead)"}
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "quick.yaml"
        path.write_text(yaml.safe_dump(yaml.safe_load((ROOT / "missions" / "quick.yaml")
                                                      .read_text())))
        runs: dict[str, list[dict[str, Any]]] = {n: [] for n in names.values()}
        _flight(path, False, args.speedup, 1)  # warm-up (imports, numba, the first swarm)
        for k in range(args.pairs):
            for fw in ((False, True) if k % 2 == 0 else (True, False)):
                r = _flight(path, fw, args.speedup, 1 + k)
                runs[names[fw]].append(r)
                print(f"  pair {k + 1}: {names[fw]}: plan {r['plan_ms_median']:.1f} ms, "
                      f"view.tick {r['view_tick_ms_median']:.3f} ms, {r['ticks']} ticks, "
                      f"{r['frames_forwarded']} frames forwarded, {r['station_received']} "
                      f"received", flush=True)
    res = {name: {"plan_ms_median": float(np.median([r["plan_ms_median"] for r in rs])),
                  "view_tick_ms_median": float(np.median([r["view_tick_ms_median"]
                                                           for r in rs])),
                  "runs": rs}
           for name, rs in runs.items()}
    base = res[names[False]]["plan_ms_median"]
    pair_ratio = float(np.median([f["plan_ms_median"] / n["plan_ms_median"] for f, n in
                                  zip(runs[names[True]], runs[names[False]], strict=True)]))
    print("\n| quick mission, numeric tick in-process | plan ms (median of runs) | ratio | "
          "view.tick ms |")
    print("|---|---|---|---|")
    for name, r in res.items():
        print(f"| {name} | {r['plan_ms_median']:.1f} | {r['plan_ms_median'] / base:.3f} | "
              f"{r['view_tick_ms_median']:.3f} |")
    print(f"\nmedian of the pairs' ratios (with / without): {pair_ratio:.3f}")
    path = write_result("forward", {"results": res, "pairs": args.pairs,
                                    "speedup": args.speedup, "pair_ratio_median": pair_ratio})
    print(f"\nresults: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
