"""Finished runs, one JSON file each: ``<out>/runs/<method>/run-<index>.json``.

A file holds the run's fingerprint (:meth:`RunTask.fingerprint`) and record; a rerun skips the
tasks whose file exists with the same fingerprint, so an interrupted experiment resumes where it
stopped and a changed protocol (version, options, weights) is never mixed with old results.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from gcs_loc.experiments.base import RunTask
from gcs_loc.experiments.report import write_json

__all__ = ["RunStore"]


class RunStore:
    """The run files of one experiment's output folder.

    Parameters
    ----------
    out_dir : Path
        The experiment's ``--out``.
    """

    def __init__(self, out_dir: Path) -> None:
        self.root = Path(out_dir) / "runs"

    def path(self, task: RunTask) -> Path:
        return self.root / task.method / f"run-{task.index:05d}.json"

    def load(self, task: RunTask, fingerprint: str | None = None) -> dict[str, Any] | None:
        """The stored record of ``task`` when its fingerprint matches, else None."""
        p = self.path(task)
        if not p.is_file():
            return None
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None  # a torn or foreign file: the run is redone
        fp = fingerprint if fingerprint is not None else task.fingerprint()
        if not isinstance(data, dict) or data.get("fingerprint") != fp:
            return None
        rec = data.get("record")
        return rec if isinstance(rec, dict) else None

    def save(self, task: RunTask, record: dict[str, Any], fingerprint: str | None = None) -> Path:
        fp = fingerprint if fingerprint is not None else task.fingerprint()
        return write_json(self.path(task), {
            "fingerprint": fp, "experiment": task.seed_experiment or task.experiment,
            "version": task.version, "method": task.method, "index": task.index,
            "options": task.options.as_dict(), "record": record,
        })
