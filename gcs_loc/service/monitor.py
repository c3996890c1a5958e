"""In-flight safety monitoring: what the drones did that this station did not command.

The link (:class:`gcs_loc.link.LinkHub`) notices the events on its reader and timer threads
(``LinkEvent``: a drone lost, a second source for a sysid, another station's commands, a mode
change or disarm nobody here commanded). :class:`SafetyMonitor` turns them, and the separation
of the drones' reported positions, into :class:`SafetyEvent` values on vehicle time, says each
on screen, and keeps what ``summary.json`` reports (``safety_events``,
``separation_violations``; a run with any event ends ``completed_with_events``,
docs/contracts.md §3.7 and §5.4). The runner reads :attr:`SafetyMonitor.released`: the drones it
must stop commanding.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from gcs_loc.link.base import LinkEvent

__all__ = ["SafetyEvent", "SafetyMonitor", "EVENT_KINDS"]

# The link's event kind -> the safety event kind written to summary.json ("regained" is none).
_FROM_LINK = {
    "lost": "link_lost",
    "duplicate": "duplicate_sysid",
    "foreign_command": "foreign_command",
    "mode_change": "mode_change",
    "disarmed": "disarmed",
}
# Every kind a summary may hold.
EVENT_KINDS = (*_FROM_LINK.values(), "link_stalled", "separation")
# Kinds after which the drone is someone else's: this station stops commanding it.
_RELEASING = frozenset({"mode_change", "disarmed", "duplicate_sysid"})


@dataclass(frozen=True)
class SafetyEvent:
    """One thing that happened in flight that this station did not command.

    Attributes
    ----------
    t_s : float
        Vehicle time it was noticed, seconds (NaN before any vehicle time).
    sysid : int or None
        The drone (None for the whole swarm: a stalled link).
    kind : str
        One of :data:`EVENT_KINDS`.
    text : str
        One sentence.
    """

    t_s: float
    sysid: int | None
    kind: str
    text: str

    def as_dict(self) -> dict[str, Any]:
        """The ``summary.json`` form, ``{t_s, sysid, kind, text}`` (``t_s`` null if unknown)."""
        t = float(self.t_s)
        return {"t_s": round(t, 3) if np.isfinite(t) else None, "sysid": self.sysid,
                "kind": self.kind, "text": self.text}


class SafetyMonitor:
    """Collects the flight's safety events.

    Parameters
    ----------
    sysids : sequence of int
        The mission's drones, in mission order.
    min_separation_m : float
        The separation limit (the mission's ``constraints.min_separation_m``).
    say : callable
        Puts one sentence on screen.
    airborne_alt_m : float
        A drone higher than this above home counts as flying (drones waiting on the ground
        side by side are not a separation problem).
    """

    def __init__(self, sysids: Sequence[int], min_separation_m: float,
                 say: Callable[[str], None], airborne_alt_m: float = 2.0) -> None:
        self.sysids = [int(s) for s in sysids]
        self.min_separation_m = float(min_separation_m)
        self.say = say
        self.airborne_alt_m = float(airborne_alt_m)
        self.events: list[SafetyEvent] = []
        self.separation_violations = 0
        self.released: set[int] = set()
        self.duplicated: set[int] = set()
        self._lost: set[int] = set()
        self._close_pairs: set[tuple[int, int]] = set()
        self._last_sample_s = -np.inf

    def _add(self, t_s: float, sysid: int | None, kind: str, text: str) -> SafetyEvent:
        ev = SafetyEvent(float(t_s), sysid, kind, text)
        self.events.append(ev)
        who = f"vehicle {sysid}" if sysid is not None else "swarm"
        self.say(f"SAFETY {kind} ({who}): {text}")
        return ev

    def link_events(self, events: Iterable[LinkEvent], t_s: float) -> list[SafetyEvent]:
        """Take the link's events (noticed at vehicle time ``t_s``); the safety events made."""
        out = []
        for e in events:
            if e.kind == "regained":
                self._lost.discard(e.sysid)
                continue
            kind = _FROM_LINK.get(e.kind)
            if kind is None:
                continue
            out.append(self._add(t_s, e.sysid, kind, e.text or f"vehicle {e.sysid}: {e.kind}"))
            if kind == "link_lost":
                self._lost.add(e.sysid)
                if self._lost >= set(self.sysids):
                    out.append(self._add(t_s, None, "link_stalled",
                                         f"every drone is silent ({len(self.sysids)} lost)"))
            if kind in _RELEASING:
                self.released.add(e.sysid)
            if kind == "duplicate_sysid":
                self.duplicated.add(e.sysid)
        return out

    def positions(self, pos_m: ArrayLike, alt_m: ArrayLike, t_s: float,
                  period_s: float = 1.0) -> int:
        """Sample the drones' separation at vehicle time ``t_s`` (at most every ``period_s``).

        Parameters
        ----------
        pos_m : array_like, shape (M, 2)
            Reported east, north, local metres (NaN when unknown).
        alt_m : array_like, shape (M,)
            Reported altitude above home, metres.
        t_s : float
        period_s : float
            Vehicle seconds between samples (a sample counts once however often it is offered).

        Returns
        -------
        int
            Pairs closer than the limit in this sample (0 when it was not taken).
        """
        if not t_s >= self._last_sample_s + period_s:
            return 0
        self._last_sample_s = float(t_s)
        xy = np.asarray(pos_m, dtype=np.float64).reshape(-1, 2)
        alt = np.asarray(alt_m, dtype=np.float64).reshape(-1)
        p = np.column_stack([xy, alt])
        ok = np.all(np.isfinite(p), axis=1) & (alt > self.airborne_alt_m)
        d = np.linalg.norm(p[:, None] - p[None, :], axis=-1)
        close = (d < self.min_separation_m) & ok[:, None] & ok[None, :]
        i, j = np.nonzero(np.triu(close, 1))
        pairs = {(self.sysids[a], self.sysids[b]) for a, b in zip(i.tolist(), j.tolist(),
                                                                 strict=True)}
        if pairs:
            self.separation_violations += 1
        for a, b in sorted(pairs - self._close_pairs):
            k = (self.sysids.index(a), self.sysids.index(b))
            self._add(t_s, a, "separation",
                      f"vehicles {a} and {b} are {d[k]:.1f} m apart (limit "
                      f"{self.min_separation_m:g} m)")
        self._close_pairs = pairs
        return len(pairs)

    def status(self, status: str) -> str:
        """The run's final status: ``completed`` becomes ``completed_with_events`` when
        anything happened."""
        return "completed_with_events" if status == "completed" and self.events else status

    def summary_fields(self) -> dict[str, Any]:
        """``safety_events`` and ``separation_violations`` for ``summary.json``."""
        return {"safety_events": [e.as_dict() for e in self.events],
                "separation_violations": int(self.separation_violations)}
