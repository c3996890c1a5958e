"""The operator's commands from the live map (``--ui``, docs/contracts.md §4.7): a thread-safe
queue that the map's server fills and the mission runner drains where it pumps the link.

The server thread only puts commands in; every effect (RTL, holding, the abort) happens on the
runner's thread, between two setpoint streams, so the commands never race the tick loop.
"""

from __future__ import annotations

import itertools
import queue
import threading
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

__all__ = ["COMMANDS", "OperatorCommand", "CommandQueue", "OperatorAbort"]

#: what the operator may ask for; ``return`` needs a sysid, the others take none
COMMANDS = ("abort", "hold", "resume", "return")


class OperatorAbort(KeyboardInterrupt):
    """The operator pressed Abort on the map: the flight ends as with Ctrl-C (every drone
    returns and lands, ``status`` ``aborted``, exit code 130)."""


@dataclass(frozen=True)
class OperatorCommand:
    """One command as the operator gave it.

    Attributes
    ----------
    id : int
        Its number in this run, from 1.
    command : str
        One of :data:`COMMANDS`.
    sysid : int or None
        The drone of ``return``; None for the swarm.
    wall_utc : str
        When it was given (ISO 8601, UTC).
    source : str
        Who gave it (the client's address).
    """

    id: int
    command: str
    sysid: int | None
    wall_utc: str
    source: str = ""


class CommandQueue:
    """Commands in (any thread), out on the runner's thread, and the log of what became of each.

    ``put`` never blocks; ``drain`` returns what came since the last drain without waiting.
    """

    def __init__(self) -> None:
        self._q: queue.SimpleQueue[OperatorCommand] = queue.SimpleQueue()
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._log: list[dict[str, Any]] = []

    def put(self, command: str, sysid: int | None = None, source: str = "") -> OperatorCommand:
        """Queue a command (checked by the caller against :data:`COMMANDS`)."""
        with self._lock:
            n = next(self._ids)
        cmd = OperatorCommand(n, command, sysid,
                              datetime.now(UTC).isoformat(timespec="milliseconds"), source)
        self._q.put(cmd)
        return cmd

    def drain(self) -> list[OperatorCommand]:
        """Every queued command, oldest first (empty when none), without waiting."""
        out = []
        while True:
            try:
                out.append(self._q.get_nowait())
            except queue.Empty:
                return out

    def record(self, cmd: OperatorCommand, t_s: float, result: str) -> dict[str, Any]:
        """Log what the runner made of ``cmd`` at vehicle time ``t_s`` (``summary.json``'s
        ``operator_commands`` entry)."""
        entry = {"id": cmd.id, "command": cmd.command, "sysid": cmd.sysid,
                 "wall_utc": cmd.wall_utc, "t_s": float(t_s), "source": cmd.source,
                 "result": result}
        with self._lock:
            self._log.append(entry)
        return entry

    def log(self) -> list[dict[str, Any]]:
        """A copy of the entries so far, in the order they were carried out."""
        with self._lock:
            return [dict(e) for e in self._log]
