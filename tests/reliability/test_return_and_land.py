"""Every ending of a flight is one return-and-land sequence (issue 16): after ``sim_mission``
returns — mission completed, an exception mid-mission, a full disk during the final RTL — every
drone is on the ground and disarmed, judged by the SITL's own truth at the moment the service
is done, and ``summary.json`` says so (``vehicles_landed``, each drone's end state)."""

from __future__ import annotations

import contextlib
import errno
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from gcs_loc.link.tlog import TlogWriter
from gcs_loc.mission import load_mission
from gcs_loc.service.runner import RunnerSettings
from gcs_loc.service.session import sim_mission

from .flights import small_mission

pytestmark = pytest.mark.integration

SETTINGS = RunnerSettings(solver_process=False)


class _Truth:
    """``start_swarm`` for :func:`sim_mission`: the swarm in this process, and each vehicle's
    true state at the moment the service let go of it (before the swarm stops)."""

    def __init__(self) -> None:
        self.at_exit: list[Any] = []

    @contextlib.contextmanager
    def __call__(self, cfg: Any) -> Iterator[Any]:
        from sitl_sim import start_swarm

        with start_swarm(cfg) as swarm:
            yield swarm
            self.at_exit = [swarm.vehicle(i) for i in range(len(cfg.vehicles))]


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


def _assert_all_down(truth: _Truth, n: int, said: list[str]) -> None:
    assert len(truth.at_exit) == n, said
    airborne = [(v.sysid, v.pos_m[2], v.armed) for v in truth.at_exit
                if v.armed or v.pos_m[2] > 0.2]
    assert airborne == [], ("\n".join(said), airborne)


def _summary(out: Path) -> dict[str, Any]:
    return json.loads((out / "summary.json").read_text())


def _fly(tmp_path: Path, view: _View, duration_s: float = 60.0) -> tuple[Any, _Truth, Path, int]:
    mpath = small_mission(tmp_path, duration_s)
    mission = load_mission(mpath)
    truth = _Truth()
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
    assert all(e["state"] == "landed" and e["rtl"] == "confirmed" for e in ends), ends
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
    """The tlog starts failing with ENOSPC the moment the first RTL is confirmed: every later
    frame sent or received (the other drones' RTLs, their telemetry) hits a full disk."""
    full = {"on": False, "writes_refused": 0}
    real_write = TlogWriter.write

    def write(self: TlogWriter, msgbuf: bytes, t_unix_s: float, link_id: int = 0) -> None:
        if full["on"]:
            full["writes_refused"] += 1
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write(self, msgbuf, t_unix_s, link_id)

    monkeypatch.setattr(TlogWriter, "write", write)

    def hook(text: str) -> None:
        if text.endswith("RTL confirmed"):
            full["on"] = True

    view = _View(hook=hook)
    result, truth, out, n = _fly(tmp_path, view)
    assert full["on"] and full["writes_refused"] >= 1, view.said
    _assert_all_down(truth, n, view.said)
    assert result.status == "failed"
    s = _summary(out)
    assert s["status"] == "failed" and "telemetry log" in s["error"], s.get("error")
    assert s["vehicles_landed"] == n
    assert all(e["rtl"] == "confirmed" for e in s["vehicle_end_states"])
