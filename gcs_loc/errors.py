"""The gcs-loc error hierarchy.

Every failure the project reports is one of these; code raises, it never returns ``None`` or
``False`` for failure. The command line maps each family to an exit code
(``docs/contracts.md`` §4.2) and prints ``str(error)``, one sentence, unless ``--debug`` is given.

::

    GcsLocError                      exit 1  base of everything below
    ├── InputError                   exit 2  bad input from a user or a file
    │   ├── MissionError                     mission file invalid (carries every problem)
    │   ├── LogError                         a telemetry log is unreadable or carries no RSS
    │   └── WeightsError                     network weights missing, corrupt or incompatible
    ├── VehicleError                 exit 3  a drone could not be reached or refused
    │   ├── VehicleTimeout                   no heartbeat / position / ack in time
    │   └── CommandRejected                  COMMAND_ACK other than ACCEPTED
    ├── EstimationError              exit 1  localisation cannot produce a fix
    ├── PlanningError                exit 1  the planner got input it cannot use
    └── OutputError                  exit 1  the output folder cannot be written
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = [
    "GcsLocError",
    "InputError",
    "MissionError",
    "LogError",
    "WeightsError",
    "VehicleError",
    "VehicleTimeout",
    "CommandRejected",
    "EstimationError",
    "PlanningError",
    "OutputError",
    "exit_code_for",
]


class GcsLocError(Exception):
    """Base of all gcs-loc errors. ``exit_code`` is what the command line exits with."""

    exit_code: int = 1


class InputError(GcsLocError):
    """Bad input: a mission file, a command-line argument, a log, a weights file."""

    exit_code = 2


class MissionError(InputError):
    """A mission file failed validation.

    Parameters
    ----------
    path
        The file (or ``"<string>"``).
    problems
        ``(key_path, message)`` pairs, e.g. ``("planner.particles", "must be > 0")``.
    """

    def __init__(self, path: str, problems: Sequence[tuple[str, str]]):
        self.path = path
        # one line each, whatever the file held: control characters shown escaped
        self.problems = [(_printable(k), _printable(m)) for k, m in problems]
        first = self.problems[0] if self.problems else ("", "invalid")
        more = (f" (and {len(self.problems) - 1} more: gcs-loc validate lists them)"
                if len(self.problems) > 1 else "")
        loc = f"{first[0]}: " if first[0] else ""
        super().__init__(f"{path}: {loc}{first[1]}{more}")

    def lines(self) -> list[str]:
        """Every problem as ``file: key.path: message``."""
        return [f"{self.path}: {k}: {m}" if k else f"{self.path}: {m}" for k, m in self.problems]


def _printable(text: str) -> str:
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))


class LogError(InputError):
    """A telemetry log cannot be used (unreadable, empty, or without RSS)."""


class WeightsError(InputError):
    """A weights file is missing, corrupt, or of another architecture or version."""


class VehicleError(GcsLocError):
    """A drone could not be reached or refused what it was asked."""

    exit_code = 3


class VehicleTimeout(VehicleError):
    """Nothing heard in time (heartbeat, position, acknowledgement, altitude)."""


class CommandRejected(VehicleError):
    """A command was answered by a COMMAND_ACK other than ACCEPTED.

    Parameters
    ----------
    result
        The ``MAV_RESULT`` value.
    command
        The ``MAV_CMD`` id.
    sysid
        The vehicle's system id.
    """

    def __init__(self, result: int, command: int, sysid: int | None = None, name: str = ""):
        self.result = int(result)
        self.command = int(command)
        self.sysid = sysid
        who = f"vehicle sysid {sysid} " if sysid is not None else ""
        what = name or f"command {command}"
        super().__init__(f"{who}rejected {what} (MAV_RESULT {result})")


class PreflightRefused(VehicleError):
    """The pre-flight refused to arm: a drone failed a check (GPS fix, EKF, battery, home,
    geofence, distance from its start; the sentence names it), or the operator declined."""


class EstimationError(GcsLocError):
    """Localisation cannot produce a fix from what it was given."""


class PlanningError(GcsLocError):
    """The planner was given input it cannot plan with."""


class OutputError(GcsLocError):
    """The output folder cannot be created or written."""


def exit_code_for(error: BaseException) -> int:
    """The documented exit code for ``error`` (1 for anything not a :class:`GcsLocError`)."""
    if isinstance(error, GcsLocError):
        return error.exit_code
    return 1
