"""Every ending of a flight is one return-and-land sequence (issue 16): after ``sim_mission``
returns — mission completed, an exception mid-mission, a full disk during the final RTL — every
drone is on the ground and disarmed, judged by the SITL's own truth at the moment the service
is done, and ``summary.json`` says so (``vehicles_landed``, each drone's end state)."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import errno
import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from gcs_loc.link.tlog import TlogWriter, read_tlog
from gcs_loc.mission import load_mission
from gcs_loc.service.runner import RunnerSettings
from gcs_loc.service.session import sim_mission

from .flights import SwarmTruth, small_mission

pytestmark = pytest.mark.integration

SETTINGS = RunnerSettings(solver_process=False)


class _View:
    """Records what the service says; ``hook(text)`` runs on every sentence, ``on_tick(n)`` on
    every tick."""

    def __init__(self, hook=None, on_tick=None) -> None:
        self.said: list[str] = []
        self.hook, self.on_tick, self.ticks = hook, on_tick, 0

    def say(self, text: str) -> None:
        self.said.append(text)
        if self.hook is not None:
            self.hook(text)

    def tick(self, info: dict[str, Any]) -> None:
        self.ticks += 1
        if self.on_tick is not None:
            self.on_tick(self.ticks)

    def close(self) -> None:
        pass


def _assert_all_down(truth: SwarmTruth, n: int, said: list[str]) -> None:
    assert len(truth.at_exit) == n, said
    airborne = truth.not_down()
    assert airborne == [], ("\n".join(said), airborne)


def _summary(out: Path) -> dict[str, Any]:
    return json.loads((out / "summary.json").read_text())


def _fly(tmp_path: Path, view: _View, duration_s: float = 60.0) -> tuple[Any, SwarmTruth, Path, int]:
    mpath = small_mission(tmp_path, duration_s)
    mission = load_mission(mpath)
    truth = SwarmTruth()
    out = tmp_path / "run"
    result = sim_mission(mission, out, speedup=30.0, view=view, settings=SETTINGS,
                         start_swarm=truth)
    return result, truth, out, len(mission.vehicles)


def test_a_completed_mission_ends_with_every_drone_landed_and_disarmed(tmp_path: Path) -> None:
    view = _View()
    result, truth, out, n = _fly(tmp_path, view)
    assert result.status == "completed", view.said
    _assert_all_down(truth, n, view.said)
    s = _summary(out)
    assert s["status"] == "completed" and s["vehicles_landed"] == n
    ends = s["vehicle_end_states"]
    assert [e["sysid"] for e in ends] == list(range(1, n + 1))
    assert all(e["state"] == "landed" and e["rtl"] == "confirmed" and e["route"] == "guided"
               for e in ends), ends
    assert all(e["t_landed_s"] is not None for e in ends)
    assert list(s)[-2:] == ["vehicles_landed", "vehicle_end_states"]


def test_an_exception_mid_mission_still_lands_every_drone(tmp_path: Path) -> None:
    def boom(tick: int) -> None:
        if tick == 1:
            raise RuntimeError("injected failure after the first tick")

    view = _View(on_tick=boom)
    result, truth, out, n = _fly(tmp_path, view, duration_s=150.0)
    assert result.status == "failed" and isinstance(result.error, RuntimeError)
    _assert_all_down(truth, n, view.said)
    s = _summary(out)
    assert s["status"] == "failed" and "injected failure" in s["error"]
    assert s["vehicles_landed"] == n


def test_a_full_disk_during_the_final_rtl_is_recorded_after_every_drone_landed(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The tlog starts failing with ENOSPC the moment the return begins (its altitudes are
    said): every later frame sent or received (the climbs, the guided paths home, the LANDs,
    their telemetry) hits a full disk."""
    full = {"on": False, "writes_refused": 0}
    real_write = TlogWriter.write

    def write(self: TlogWriter, msgbuf: bytes, t_unix_s: float, link_id: int = 0) -> None:
        if full["on"]:
            full["writes_refused"] += 1
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write(self, msgbuf, t_unix_s, link_id)

    monkeypatch.setattr(TlogWriter, "write", write)

    def hook(text: str) -> None:
        if text.startswith("return altitudes:"):
            full["on"] = True

    view = _View(hook=hook)
    result, truth, out, n = _fly(tmp_path, view)
    assert full["on"] and full["writes_refused"] >= 1, view.said
    _assert_all_down(truth, n, view.said)
    assert result.status == "failed"
    s = _summary(out)
    assert s["status"] == "failed" and "telemetry log" in s["error"], s.get("error")
    assert s["vehicles_landed"] == n
    assert all(e["rtl"] == "confirmed" and e["route"] == "guided"
               for e in s["vehicle_end_states"]), (
        [(e["sysid"], e["rtl"], e["route"]) for e in s["vehicle_end_states"]],
        [t for t in view.said if "instead" in t])


def _return_min_separation_m(truth_csv: Path, sysids: list[int], t_from_s: float) -> float:
    """Smallest true 3-D distance between two airborne drones (above 1 m) from ``t_from_s``
    on, from the SITL's truth CSV."""
    with open(truth_csv, newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if float(r["t_s"]) >= t_from_s]
    p = np.array([[[float(r[f"uav{k}_{c}"]) for c in ("x_m", "y_m", "alt_m")] for k in sysids]
                  for r in rows])                                     # (T, M, 3)
    d = np.linalg.norm(p[:, :, None] - p[:, None, :], axis=-1)      # (T, M, M)
    up = p[:, :, 2] > 1.0
    both = up[:, :, None] & up[:, None, :]
    d[~both] = np.inf
    d[:, np.arange(len(sysids)), np.arange(len(sysids))] = np.inf
    return float(d.min())


# homes swapped across the origin (2 <-> 4, 3 <-> 5): the straight-line returns meet head-on
SWAPPED_HOMES = {2: 4, 4: 2, 3: 5, 5: 3}


class _SwappedHomes(SwarmTruth):
    """The swarm with each drone spawned (its home) at another drone's mission start."""

    @contextlib.contextmanager
    def __call__(self, cfg: Any) -> Iterator[Any]:
        by = {v.sysid: v for v in cfg.vehicles}
        vs = tuple(dataclasses.replace(v, start_x_m=by[SWAPPED_HOMES.get(v.sysid, v.sysid)].start_x_m,
                                       start_y_m=by[SWAPPED_HOMES.get(v.sysid, v.sysid)].start_y_m)
                   for v in cfg.vehicles)
        with super().__call__(dataclasses.replace(cfg, vehicles=vs)) as swarm:
            yield swarm


def _crossing_return(tmp_path: Path, seed: int, stagger_m: float) -> tuple[float, Any, _View]:
    """A one-tick flight whose returns cross; the true minimum separation of the return."""
    mpath = small_mission(tmp_path, 30.0)
    d = yaml.safe_load(mpath.read_text())
    d["safety"] = {"return_stagger_m": stagger_m}
    d["sim"]["rss_rate_hz"] = 5.0  # truth rows at 5 Hz
    mpath.write_text(yaml.safe_dump(d))
    mission = load_mission(mpath)
    truth = _SwappedHomes(tmp_path / "truth.csv")
    view = _View()
    out = tmp_path / "run"
    result = sim_mission(mission, out, speedup=30.0, seed=seed, view=view, settings=SETTINGS,
                         start_swarm=truth)
    # the swapped homes make the drones cross on their way out to their starts too: separation
    # events there are what the monitor must report (docs/contracts.md §3.7), nothing else
    kinds = {e["kind"] for e in result.summary.get("safety_events", [])}
    assert result.status in ("completed", "completed_with_events") and kinds <= {"separation"}, \
        view.said
    _assert_all_down(truth, len(mission.vehicles), view.said)
    assert _summary(out)["vehicles_landed"] == len(mission.vehicles)
    with open(out / "track.csv", newline="") as fh:
        t_end = float(list(csv.DictReader(fh))[-1]["t_s"])
    sep = _return_min_separation_m(truth.truth_csv, [v.sysid for v in mission.vehicles], t_end)
    return sep, mission, view


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_staggered_return_altitudes_keep_the_separation_by_the_truth_log(tmp_path: Path,
                                                                         seed: int) -> None:
    """``safety.return_stagger_m`` = the separation limit, homes placed so the returns cross:
    over the whole return (the truth CSV from the last tick on, 5 Hz) no two airborne drones
    come closer than the limit."""
    sep, mission, view = _crossing_return(tmp_path, seed, 30.0)
    assert any(t.startswith("return altitudes:") for t in view.said), view.said
    assert sep >= mission.constraints.min_separation_m, sep


def test_without_the_stagger_those_returns_collide(tmp_path: Path) -> None:
    """The control of the test above: the same flight returning at one altitude comes far
    inside the limit (so the staggered case measures something)."""
    sep, mission, _ = _crossing_return(tmp_path, 3, 0.0)
    assert sep < mission.constraints.min_separation_m / 2, sep


class _LowBattery(SwarmTruth):
    """The swarm with drone ``sysid``'s pack small, its low-battery failsafe (RTL) set."""

    def __init__(self, truth_csv: Path, sysid: int, battery_mah: float, low_mah: float) -> None:
        super().__init__(truth_csv)
        self.sysid, self.battery_mah, self.low_mah = sysid, battery_mah, low_mah

    @contextlib.contextmanager
    def __call__(self, cfg: Any) -> Iterator[Any]:
        vs = tuple(dataclasses.replace(v, battery_mah=self.battery_mah,
                                       battery_low_mah=self.low_mah)
                   if v.sysid == self.sysid else v for v in cfg.vehicles)
        with super().__call__(dataclasses.replace(cfg, vehicles=vs)) as swarm:
            yield swarm


@pytest.mark.parametrize(("low_mah", "return_pct", "said"), [
    (1500.0, 0.0, r"vehicle 2 returns home on its own \(mode RTL \(6\)\)"),
    (0.0, 75.0, r"vehicle 2: battery 7[0-4] % < 75 %: sending it home alone"),
], ids=["vehicle-failsafe", "mission-threshold"])
def test_a_low_battery_drone_returns_alone_while_the_others_fly_on(
        tmp_path: Path, low_mah: float, return_pct: float, said: str) -> None:
    """Drone 2's battery runs low mid-mission — its own failsafe (BATT_LOW_MAH: RTL), or the
    mission's ``safety.return_battery_pct`` (the service sends it RTL): it flies home and lands
    alone while the other four fly the mission (planned without it) to its end; then they all
    land. Judged by the truth CSV (altitudes, motion), the vehicles at exit and the tlog."""
    mpath = small_mission(tmp_path, 330.0)
    d = yaml.safe_load(mpath.read_text())
    d["safety"] = {"return_battery_pct": return_pct}
    mpath.write_text(yaml.safe_dump(d))
    mission = load_mission(mpath)
    # ~3.5 mAh per sim second in flight: 500 mAh (25 %) go ~140 s after take-off
    truth = _LowBattery(tmp_path / "truth.csv", 2, battery_mah=2000.0, low_mah=low_mah)
    view = _View()
    out = tmp_path / "run"
    result = sim_mission(mission, out, speedup=30.0, view=view, settings=SETTINGS,
                         start_swarm=truth)
    # a drone that goes home on its own changed mode without our command: reported
    # (docs/contracts.md §3.7), and only for that drone
    events = result.summary.get("safety_events", [])
    assert result.status in ("completed", "completed_with_events"), view.said
    assert {e["sysid"] for e in events if e["kind"] != "separation"} <= {2}, events
    n = len(mission.vehicles)
    _assert_all_down(truth, n, view.said)
    assert any(re.match(said, t) for t in view.said), view.said
    with open(out / "track.csv", newline="") as fh:
        track = list(csv.DictReader(fh))
    assert len(track) == mission.ticks
    t_end = float(track[-1]["t_s"])
    with open(truth.truth_csv, newline="") as fh:
        rows = [r for r in csv.DictReader(fh)]
    t = np.array([float(r["t_s"]) for r in rows])
    alt = {k: np.array([float(r[f"uav{k}_alt_m"]) for r in rows]) for k in range(1, n + 1)}
    xy = {k: np.array([[float(r[f"uav{k}_x_m"]), float(r[f"uav{k}_y_m"])] for r in rows])
          for k in range(1, n + 1)}
    t_start = float(track[0]["t_s"]) - mission.planner.tick_s
    flying = (t >= t_start) & (t <= t_end)
    # drone 2 was down (landed) well before the mission's end...
    down2 = flying & (alt[2] < 0.2)
    assert down2.any(), "drone 2 never landed during the mission"
    t_down2 = float(t[down2][0])
    assert t_down2 < t_end - mission.planner.tick_s, (t_down2, t_end)
    home2 = xy[2][0]
    assert np.hypot(*(xy[2][down2][0] - home2)) < 1.5   # at its home
    # ...while the others stayed up and kept flying the plan until the end (how far depends on
    # the plan: a swarm that has found the emitter moves little; the setpoints sent to them
    # after drone 2 went home are checked below)
    after = (t >= t_down2) & (t <= t_end)
    for k in (1, 3, 4, 5):
        assert alt[k][after].min() > 50.0, k
        path = np.sum(np.hypot(*np.diff(xy[k][after], axis=0).T))
        assert path > 5.0, (k, path)
    s = _summary(out)
    assert s["ticks"] == mission.ticks and s["vehicles_landed"] == n
    # the service stopped commanding drone 2 once it went home (the plan is for the other
    # four), and kept commanding them: setpoints in the tlog after drone 2's first RTL heartbeat
    sent: dict[int, int] = {k: 0 for k in range(1, n + 1)}
    home_bound = False
    for rec in read_tlog(out / "telemetry.tlog"):
        m = rec.msg
        if m is None:
            continue
        kind = m.get_type()
        if kind == "HEARTBEAT" and m.get_srcSystem() == 2 and m.custom_mode == 6:
            home_bound = True
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT" and home_bound:
            sent[m.target_system] += 1
    assert home_bound
    assert sent[2] <= 2, sent               # at most what was in flight as it was noticed
    assert all(sent[k] > 100 for k in (1, 3, 4, 5)), sent
