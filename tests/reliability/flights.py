"""Small fast missions (from missions/quick.yaml), the checks every faulted flight must pass,
and the SITL's truth and a flight on its own thread for the tests that fly in this process."""

from __future__ import annotations

import contextlib
import dataclasses
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]


def small_mission(tmp_path: Path, duration_s: float = 300.0, **over: Any) -> Path:
    """missions/quick.yaml, ``duration_s`` long with a small planner budget, written to tmp_path."""
    d = yaml.safe_load((ROOT / "missions" / "quick.yaml").read_text())
    d["duration_s"] = duration_s
    d["planner"].update(particles=16, iterations=12, groups=2, samples=16)
    d.update(over)
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


def constraint_problems(summary: dict[str, Any], constraints: Any) -> list[str]:
    """What the flown positions (summary figures) violated; empty when every constraint held."""
    s, c = summary, constraints
    out = []
    if s["min_separation_m"] is None or s["min_separation_m"] < c.min_separation_m:
        out.append(f"separation {s['min_separation_m']} < {c.min_separation_m}")
    if s["max_speed_mps"] is None or s["max_speed_mps"] > c.vmax_mps * 1.05:
        out.append(f"speed {s['max_speed_mps']} > {c.vmax_mps}")
    if s["obstacle_violations"] != 0:
        out.append(f"{s['obstacle_violations']} obstacle violations")
    if s["geofence_violations"] != 0:
        out.append(f"{s['geofence_violations']} geofence violations")
    return out


def fault_cases() -> dict[str, tuple[dict[int, Any], float]]:
    """name -> (faults by sysid, speedup) of the in-flight fault scenarios."""
    from sitl_sim import FaultConfig

    every = range(1, 6)
    return {
        "baseline": ({}, 30.0),
        # sim time counts from the swarm's start (take-off included); 150 s of sim time =
        # 5 ticks = 5 wall seconds at 30x: longer than the hub's 3 s loss timeout
        "one_silent_5_ticks": ({3: FaultConfig(silent_from_s=150.0, silent_to_s=300.0)}, 30.0),
        "loss_30pct_all": ({s: FaultConfig(loss_pct=30.0) for s in every}, 30.0),
        "latency_500ms_all": ({s: FaultConfig(latency_s=0.5) for s in every}, 30.0),
        "gps_glitch": ({2: FaultConfig(gps_glitch_at_s=200.0, gps_glitch_offset_m=(50.0, 0.0),
                                       gps_glitch_duration_s=10.0)}, 30.0),
        "rss_outliers_10pct_20db": (
            {s: FaultConfig(rss_outlier_fraction=0.1, rss_outlier_db=20.0) for s in every}, 30.0),
    }


class SwarmTruth:
    """``start_swarm`` for :func:`gcs_loc.service.session.sim_mission`: the swarm in this
    process, so that the test reads the SITL's own state — in flight (``swarm``, while the
    service runs) and of each vehicle at the moment the service let go of it, before the swarm
    stops (``at_exit``).

    Parameters
    ----------
    truth_csv : Path, optional
        Where the swarm writes its truth log (``SwarmConfig.truth_csv``).
    """

    def __init__(self, truth_csv: Path | None = None) -> None:
        self.swarm: Any = None
        self.at_exit: list[Any] = []
        self.truth_csv = truth_csv

    @contextlib.contextmanager
    def __call__(self, cfg: Any) -> Iterator[Any]:
        from sitl_sim import start_swarm

        if self.truth_csv is not None:
            cfg = dataclasses.replace(cfg, truth_csv=self.truth_csv)
        with start_swarm(cfg) as swarm:
            self.swarm = swarm
            yield swarm
            self.at_exit = [swarm.vehicle(i) for i in range(len(cfg.vehicles))]

    def not_down(self, homes_m: dict[int, tuple[float, float]] | None = None,
                 home_tol_m: float = 15.0) -> list[str]:
        """What the truth at exit shows wrong: each vehicle still armed or above 0.2 m, and
        with ``homes_m`` (sysid -> east/north m) each one more than ``home_tol_m`` from its
        home. Empty when every vehicle is down (and home)."""
        out = []
        for v in self.at_exit:
            if v.armed or v.pos_m[2] > 0.2:
                out.append(f"sysid {v.sysid}: armed {v.armed} at {v.pos_m[2]:.2f} m")
            if homes_m is not None:
                off_m = float(np.linalg.norm(np.asarray(v.pos_m[:2]) - homes_m[v.sysid]))
                if off_m >= home_tol_m:
                    out.append(f"sysid {v.sysid}: {off_m:.1f} m from home at {v.pos_m}")
        return out


class FlightThread:
    """A flight (``fly()``, a :func:`gcs_loc.service.session.sim_mission` call) on its own
    thread while the test plays the operator or another station.

    ``start()`` starts it; ``join(timeout_s)`` waits; ``outcome()`` is what ``fly`` returned,
    or raises what it raised (or an ``AssertionError`` when it has not ended).
    """

    def __init__(self, fly: Callable[[], Any], name: str = "flight") -> None:
        self._fly = fly
        self._box: dict[str, Any] = {}
        self.thread = threading.Thread(target=self._run, name=name)

    def _run(self) -> None:
        try:
            self._box["result"] = self._fly()
        except BaseException as exc:  # noqa: BLE001 - re-raised by outcome()
            self._box["error"] = exc

    def start(self) -> FlightThread:
        self.thread.start()
        return self

    def is_alive(self) -> bool:
        return self.thread.is_alive()

    def join(self, timeout_s: float = 300.0) -> None:
        self.thread.join(timeout=timeout_s)

    def outcome(self) -> Any:
        if "error" in self._box:
            raise self._box["error"]
        if "result" not in self._box:
            raise AssertionError(f"the flight (thread {self.thread.name}) has not ended")
        return self._box["result"]
