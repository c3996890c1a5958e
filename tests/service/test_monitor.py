"""The safety monitor (docs/contracts.md §3.6, §5.4) and the closing RTL's choice of drones, as
unit tests of their seams: link events in, safety events and summary fields out."""

from __future__ import annotations

import json

import numpy as np

from gcs_loc.guidance import return_all_to_launch
from gcs_loc.link.base import LinkEvent
from gcs_loc.service.monitor import EVENT_KINDS, SafetyMonitor


def _monitor(said: list[str]) -> SafetyMonitor:
    return SafetyMonitor([1, 2, 3], 30.0, said.append)


def test_link_events_become_safety_events_on_screen_and_release_the_drone() -> None:
    said: list[str] = []
    mon = _monitor(said)
    evs = mon.link_events([
        LinkEvent(2, "mode_change", 1.0, "vehicle 2 changed to mode 9 without a command"),
        LinkEvent(3, "foreign_command", 1.0, "COMMAND_LONG 21 from system 200/190"),
        LinkEvent(1, "regained", 1.0),
        LinkEvent(1, "duplicate", 1.0, "vehicle 1 heard from 127.0.0.1:9"),
    ], t_s=125.5)
    assert [(e.sysid, e.kind) for e in evs] == [(2, "mode_change"), (3, "foreign_command"),
                                                (1, "duplicate_sysid")]
    assert mon.released == {1, 2} and mon.duplicated == {1}
    assert len(said) == 3 and "mode 9" in said[0] and said[0].startswith("SAFETY mode_change")
    assert mon.status("completed") == "completed_with_events"
    assert mon.status("failed") == "failed" and mon.status("aborted") == "aborted"
    fields = json.loads(json.dumps(mon.summary_fields()))
    assert fields["safety_events"][0] == {"t_s": 125.5, "sysid": 2, "kind": "mode_change",
                                          "text": "vehicle 2 changed to mode 9 without a command"}
    assert fields["separation_violations"] == 0
    assert all(e["kind"] in EVENT_KINDS for e in fields["safety_events"])


def test_every_drone_lost_is_a_stalled_link() -> None:
    said: list[str] = []
    mon = _monitor(said)
    mon.link_events([LinkEvent(1, "lost", 0.0, "vehicle 1 silent for 3 s")], 10.0)
    mon.link_events([LinkEvent(1, "regained", 0.0), LinkEvent(2, "lost", 0.0),
                     LinkEvent(3, "lost", 0.0)], 11.0)
    assert [e.kind for e in mon.events] == ["link_lost", "link_lost", "link_lost"]
    evs = mon.link_events([LinkEvent(1, "lost", 0.0)], 12.0)
    assert [(e.sysid, e.kind) for e in evs] == [(1, "link_lost"), (None, "link_stalled")]
    assert mon.released == set()  # a silent drone is held by the runner, not given up


def test_nothing_happened_is_completed() -> None:
    mon = _monitor([])
    mon.positions(np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0]]), [100.0] * 3, 5.0)
    assert mon.status("completed") == "completed"
    assert mon.summary_fields() == {"safety_events": [], "separation_violations": 0}


def test_separation_below_the_limit_counts_each_sample_and_reports_each_new_pair() -> None:
    said: list[str] = []
    mon = _monitor(said)
    alt = np.array([100.0, 100.0, 100.0])
    far = np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0]])
    near = np.array([[0.0, 0.0], [20.0, 0.0], [0.0, 100.0]])
    assert mon.positions(far, alt, 1.0) == 0
    assert mon.positions(near, alt, 2.0) == 1
    assert mon.positions(near, alt, 2.5) == 0  # the same second: not a new sample
    assert mon.positions(near, alt, 3.0) == 1  # the same pair still close: counted, not re-said
    assert mon.positions(far, alt, 4.0) == 0
    # 3-D: 20 m apart horizontally, 40 m vertically is 44.7 m: fine; on the ground: not flying
    assert mon.positions(near, np.array([100.0, 140.0, 100.0]), 5.0) == 0
    assert mon.positions(near, np.array([0.5, 0.5, 0.5]), 6.0) == 0
    assert mon.positions(np.array([[0.0, 0.0], [np.nan, np.nan], [0.0, 10.0]]), alt, 7.0) == 1
    assert mon.separation_violations == 3
    seps = [e for e in mon.events if e.kind == "separation"]
    assert [(e.t_s, e.sysid) for e in seps] == [(2.0, 1), (7.0, 1)]
    assert "vehicles 1 and 2 are 20.0 m apart (limit 30 m)" == seps[0].text


class _Link:
    """A link seam: what return_all_to_launch reads (state, engaged_sysids) and sends (rtl)."""

    def __init__(self, engaged: list[int], armed: dict[int, bool]):
        self.engaged_sysids = engaged
        self.armed = armed
        self.rtl_sent: list[int] = []

    def state(self, sysid: int):
        from types import SimpleNamespace

        return SimpleNamespace(heard=True, lost=False, armed=self.armed[sysid])

    def rtl(self, sysid: int) -> None:
        self.rtl_sent.append(sysid)


def test_the_closing_rtl_goes_to_every_drone_we_took_charge_of_whatever_it_says() -> None:
    # 1 and 2 were armed by us: both report "disarmed" (a replayed heartbeat); 3 was never
    # commanded and is on the ground; 4 was never commanded but is armed (flying)
    link = _Link([1, 2], {1: False, 2: False, 3: False, 4: True})
    said: list[str] = []
    assert return_all_to_launch(link, [1, 2, 3, 4], said.append) == []
    assert link.rtl_sent == [1, 2, 4]

