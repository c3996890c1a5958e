"""The swarm in a child process: its own interpreter, its own GIL, like a real SITL.

::

    with start_swarm_process(cfg) as swarm:
        swarm.ports                  # as Swarm.ports
        swarm.emitter_truth(t_s)     # a pure function of the scenario, computed here
        swarm.stats                  # the child's runner statistics as of its last report

Why: ``gcs-loc sim`` runs the ground station and the swarm on one machine. In one process they
share a GIL, and at high speedups (10 vehicles at 300x: ~18,000 telemetry frames per wall second)
the swarm's physics, the station's parsing and its estimation starve each other; UDP frames are
then dropped by the kernel before they are read (heartbeats lost, acks missed). A child process
gives each side a core. The child:

* is a fresh ``python -m sitl_sim._child`` (no inherited threads or locks, and no re-import of
  the caller's ``__main__``, which ``multiprocessing``'s spawn would do), reading its pickled
  configuration on stdin and reporting on stdout, one JSON line per event;
* ignores SIGINT, so that Ctrl-C in a terminal (sent to the whole process group) reaches only the
  ground station, which then commands RTL and needs the vehicles alive to confirm it;
* exits when told to, and also when its parent disappears (its stdin reaches EOF), so a
  ``kill -9`` of the station does not leave a swarm running.
"""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import threading
from typing import Any, BinaryIO

from sitl_sim.config import SwarmConfig
from sitl_sim.errors import SitlRuntimeError
from sitl_sim.swarm import StopsOnExit

__all__ = ["SwarmProcess", "start_swarm_process"]

#: seconds between the child's checks of its swarm
_POLL_S = 0.5


def _send(out: BinaryIO, kind: str, payload: Any) -> None:
    out.write((json.dumps([kind, payload]) + "\n").encode())
    out.flush()


def child_main() -> int:  # pragma: no cover - runs in the child (``python -m sitl_sim._child``)
    """Child process: read the pickled config on stdin, run the swarm until stdin says stop or
    reaches EOF (the parent is gone); report on stdout, one JSON line per event."""
    # Ctrl-C and stop signals reach the whole process group / cgroup: the ground station must
    # still be able to command and confirm its drones' return, so only stdin's EOF ends us
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    from sitl_sim.swarm import Swarm

    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    n = int.from_bytes(stdin.read(8), "big")
    cfg = pickle.loads(stdin.read(n))
    try:
        swarm = Swarm(cfg).start()
    except BaseException as exc:  # noqa: BLE001 - reported to the parent
        _send(stdout, "error", f"{type(exc).__name__}: {exc}")
        return 1
    _send(stdout, "ports", list(swarm.ports))
    told = threading.Event()
    reason = ["stopped"]

    def watch_stdin() -> None:
        if not stdin.readline():
            reason[0] = "parent gone"
        told.set()

    threading.Thread(target=watch_stdin, daemon=True).start()
    while not told.wait(_POLL_S) and swarm.running:
        pass
    try:
        swarm.stop()
    except SitlRuntimeError as exc:
        _send(stdout, "error", str(exc))
        return 1
    try:
        _send(stdout, "stopped", [reason[0], swarm.stats])
    except (BrokenPipeError, OSError):
        pass
    return 0


class SwarmProcess(StopsOnExit):
    """A swarm running in a child process (see :func:`start_swarm_process`).

    Parameters
    ----------
    cfg : SwarmConfig
        Must be picklable (it is: dataclasses of numbers, strings, paths and bytes).
    start_timeout_s : float
        Wall seconds to wait for the child to bind its ports.
    nice : int
        Niceness added to the child (0: none; see :func:`start_swarm_process`).
    """

    def __init__(self, cfg: SwarmConfig, start_timeout_s: float = 60.0, nice: int = 0):
        self.cfg = cfg
        self._nice = int(nice)
        self._scenario = cfg.effective_scenario
        self._start_timeout_s = float(start_timeout_s)
        self._proc: subprocess.Popen[bytes] | None = None
        self._reader: threading.Thread | None = None
        self._lines: list[bytes] = []
        self._got = threading.Condition()
        self.ports: list[int] = []
        self.stats: dict[str, int] = {}
        #: why the child ended, from its last report: "stopped" (told to) or "parent gone"
        self.end_reason: str | None = None
        self._stopped = False

    @property
    def sysids(self) -> list[int]:
        return [v.sysid for v in self.cfg.vehicles]

    @property
    def pid(self) -> int | None:
        """The child's process id (None before start)."""
        return self._proc.pid if self._proc is not None else None

    def _read_lines(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        for line in self._proc.stdout:
            with self._got:
                self._lines.append(line)
                self._got.notify_all()
        with self._got:
            self._lines.append(b"")  # EOF
            self._got.notify_all()

    def _next(self, timeout_s: float) -> tuple[str, Any] | None:
        """The child's next report; None on timeout or EOF."""
        with self._got:
            if not self._got.wait_for(lambda: bool(self._lines), timeout_s):
                return None
            line = self._lines.pop(0)
        if not line:
            return None
        kind, payload = json.loads(line)
        return str(kind), payload

    def start(self) -> SwarmProcess:
        """Start the child and wait for its ports.

        Raises
        ------
        SitlRuntimeError
            The child failed to start its swarm (e.g. a port is taken) or did not answer.
        """
        blob = pickle.dumps(self.cfg)
        env = dict(os.environ)
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH")
                                    else "")
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_sim._child"], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, env=env, start_new_session=False)
        if self._nice > 0:
            # lowering one's own child's priority needs no privilege
            os.setpriority(os.PRIO_PROCESS, self._proc.pid, self._nice)
        assert self._proc.stdin is not None
        self._proc.stdin.write(len(blob).to_bytes(8, "big") + blob)
        self._proc.stdin.flush()
        self._reader = threading.Thread(target=self._read_lines, name="sitl-swarm-reports",
                                        daemon=True)
        self._reader.start()
        report = self._next(self._start_timeout_s)
        if report is None or report[0] != "ports":
            self._kill()
            why = (report[1] if report is not None else
                   f"no answer within {self._start_timeout_s:g} s (exit code {self._proc.returncode})")
            raise SitlRuntimeError(f"the swarm process failed to start: {why}")
        self.ports = [int(p) for p in report[1]]
        return self

    def emitter_truth(self, t_s: float) -> tuple[float, float]:
        """(x_m, y_m) of the emitter at sim time ``t_s`` — a pure function of the scenario."""
        return self._scenario.emitter_truth(t_s)

    @property
    def running(self) -> bool:
        return not self._stopped and self._proc is not None and self._proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the child's swarm and wait for it; re-raise a failure of its loop.

        Raises
        ------
        SitlRuntimeError
            The swarm loop failed in the child, or the child died without reporting.
        """
        if self._stopped or self._proc is None:
            return
        self._stopped = True
        assert self._proc.stdin is not None
        try:
            self._proc.stdin.write(b"stop\n")
            self._proc.stdin.close()
        except (BrokenPipeError, OSError, ValueError):  # the child is gone, or stdin closed
            pass
        report = self._next(timeout_s)
        try:
            self._proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self._kill()
        self._close_pipes()
        if report is None:
            raise SitlRuntimeError(
                f"the swarm process ended without a report (exit code {self._proc.returncode})")
        kind, payload = report
        if kind == "error":
            raise SitlRuntimeError(f"the swarm loop failed: {payload}")
        self.end_reason = str(payload[0])
        self.stats = {str(k): int(v) for k, v in dict(payload[1]).items()}

    def _kill(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait(5.0)
        self._close_pipes()

    def _close_pipes(self) -> None:
        if self._reader is not None:
            self._reader.join(5.0)
        if self._proc is not None:
            for f in (self._proc.stdin, self._proc.stdout):
                if f is not None:
                    try:
                        f.close()
                    except OSError:
                        pass


def start_swarm_process(cfg: SwarmConfig, start_timeout_s: float = 60.0,
                        nice: int = 0) -> SwarmProcess:
    """Run the swarm of ``cfg`` in a child process; use it in ``with`` to stop it on exit.

    Parameters
    ----------
    cfg : SwarmConfig
    start_timeout_s : float
        Wall seconds to wait for the child to bind its ports.
    nice : int
        Niceness added to the child. ``gcs-loc sim`` gives the simulated autopilots (which in
        a real flight run on their own hardware) a lower priority than the ground station, so
        that on a small machine the planner is not slowed by the simulator; the swarm catches
        up after the planner's bursts (it re-bases its clock only beyond 0.5 s behind).

    Returns
    -------
    SwarmProcess
        Started; a context manager that stops it.
    """
    return SwarmProcess(cfg, start_timeout_s, nice).start()
