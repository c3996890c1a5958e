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

import csv
import socket
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import TimedView, paired_benchmark  # noqa: E402
from gcs_loc.cli.run import _with_forward  # noqa: E402
from gcs_loc.link.forward import Forwarder  # noqa: E402
from gcs_loc.mission import load_mission  # noqa: E402
from gcs_loc.service.live import NullView  # noqa: E402
from gcs_loc.service.runner import RunnerSettings  # noqa: E402
from gcs_loc.service.session import sim_mission  # noqa: E402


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
    view = TimedView(inner)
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
    names = {False: "without --forward", True: "with --forward (2 endpoints, 1 dead)"}
    return paired_benchmark(
        "forward", argv, feature="--forward", default_pairs=3, names=names, fly=_flight,
        labels={k: f"{v}: " for k, v in names.items()},
        tail=lambda r: (f"{r['frames_forwarded']} frames forwarded, "
                        f"{r['station_received']} received"))


if __name__ == "__main__":
    sys.exit(main())
