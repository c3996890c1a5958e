"""The numeric tick in a process of its own, away from the link's MAVLink parsing.

In one interpreter the link's reader threads (parsing every MAVLink frame in Python) and the
planner share the GIL, which made a tick's planning about twice as slow in flight as alone
(``benchmarks/bench_inloop.py`` measures both in one invocation). :class:`ProcessTickSolver`
builds the mission's :class:`gcs_loc.service.tick.TickSolver` in a spawned child process (its
own interpreter, numba and torch), warms it up there, and answers :meth:`solve` over a pipe:
the same inputs give the same solutions as an in-process solver (tested), only the wall time
differs.

The child ignores SIGINT, SIGTERM and SIGHUP (they reach a whole process group or cgroup; the
parent decides when the mission ends) and exits when its pipe closes, so a parent that dies does not leave it behind.
It is *spawned* (a fresh interpreter, never a fork of a process with the link's threads), so a
script that calls :func:`gcs_loc.service.session.fly_mission` or ``sim_mission`` must guard its
top level with ``if __name__ == "__main__":``, as for any spawned multiprocessing child (the
``gcs-loc`` command and the benchmarks do).
"""

from __future__ import annotations

import multiprocessing
import pickle
import signal
import threading
import traceback
from multiprocessing.connection import Connection
from typing import Any

from gcs_loc.errors import GcsLocError
from gcs_loc.mission import Mission
from gcs_loc.service.tick import TickInput, TickSolution

__all__ = ["ProcessTickSolver", "WorkerError"]


class WorkerError(GcsLocError):
    """The tick worker process failed (the message carries its traceback's last line)."""


def _serve(conn: Connection, mission: Mission, seed: int | None, warm: bool) -> None:
    """The child: build the solver, say ready, answer one request after the other."""
    # Ctrl-C and stop signals reach a whole process group / cgroup: the parent ends the flight
    # (and this child, by closing the pipe), never the signal
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    import numpy as np

    from gcs_loc.assembly import build_solver

    try:
        rng = np.random.default_rng(mission.planner.seed if seed is None else seed)
        solver = build_solver(mission, rng=rng, warm=warm)
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(("error", _portable(exc)))
        return
    conn.send(("ready", None))
    while True:
        try:
            inp = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if inp is None:
            return
        try:
            conn.send(("ok", solver.solve(inp)))
        except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises it
            conn.send(("error", _portable(exc)))


def _portable(exc: BaseException) -> GcsLocError:
    """``exc`` itself when it is one of ours and survives pickling (a bad weights file stays a
    ``WeightsError``, exit 2), else a :class:`WorkerError` with its last traceback line."""
    if isinstance(exc, GcsLocError):
        try:
            pickle.loads(pickle.dumps(exc))
            return exc
        except Exception:  # noqa: BLE001 - not picklable: described instead
            pass
    last = traceback.format_exception_only(type(exc), exc)[-1].strip()
    return WorkerError(f"the tick worker failed: {last}")


class ProcessTickSolver:
    """A :class:`gcs_loc.service.tick.TickSolver` in a child process.

    Parameters
    ----------
    mission : Mission
        Built into a solver in the child by :func:`gcs_loc.assembly.build_solver`.
    seed : int, optional
        The ground station's generator seed (default ``mission.planner.seed``).
    warm : bool
        Warm the predictor and planner up in the child before it reports ready.

    Notes
    -----
    The child starts at once; :meth:`wait_ready` (or the first :meth:`solve`) waits for it.
    One request at a time (a lock serialises callers). :meth:`close` ends the child; the
    object is also a context manager.
    """

    def __init__(self, mission: Mission, seed: int | None = None, warm: bool = True) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_serve, args=(child, mission, seed, warm),
                                 name="gcs-loc-tick", daemon=True)
        self._proc.start()
        child.close()
        self._lock = threading.Lock()
        self._ready = False

    def wait_ready(self, timeout_s: float = 120.0) -> None:
        """Block until the child has built (and warmed) its solver.

        Raises
        ------
        GcsLocError
            What the child failed with when building it (e.g. ``WeightsError``), or
            :class:`WorkerError`: it died, or took longer than ``timeout_s``.
        """
        with self._lock:
            self._wait_ready_locked(timeout_s)

    def _wait_ready_locked(self, timeout_s: float) -> None:
        if self._ready:
            return
        if not self._conn.poll(timeout_s):
            raise WorkerError(f"the tick worker was not ready within {timeout_s:.0f} s")
        kind, payload = self._recv()
        if kind != "ready":
            raise payload
        self._ready = True

    def _recv(self) -> tuple[str, Any]:
        try:
            return self._conn.recv()
        except (EOFError, OSError) as exc:
            raise WorkerError(f"the tick worker died (exit code {self._proc.exitcode})") from exc

    def solve(self, inp: TickInput) -> TickSolution:
        """One tick in the child (blocks; the GIL is free while it waits)."""
        with self._lock:
            self._wait_ready_locked(120.0)
            try:
                self._conn.send(inp)
            except (BrokenPipeError, OSError) as exc:
                raise WorkerError(
                    f"the tick worker died (exit code {self._proc.exitcode})") from exc
            kind, payload = self._recv()
        if kind != "ok":
            raise payload
        return payload

    def close(self) -> None:
        """End the child (idempotent)."""
        if self._proc.is_alive():
            try:
                self._conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            self._proc.join(5.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(5.0)
        self._conn.close()

    def __enter__(self) -> ProcessTickSolver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
