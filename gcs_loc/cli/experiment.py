"""``gcs-loc experiment NAME [--runs N] [--out DIR] [--engine local|ray] [--workers N]
[--address A] [--seeds dev|heldout] [--mission FILE] [--methods PATTERNS]``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gcs_loc.errors import InputError
from gcs_loc.experiments.base import ExperimentOptions
from gcs_loc.experiments.runner import run_experiment

__all__ = ["cmd_experiment"]


def _mission(args: argparse.Namespace) -> str | None:
    """``--mission FILE`` as an absolute path (a run's fingerprint holds it), or None.

    Raises
    ------
    InputError
        The file does not exist (exit 2).
    """
    path = getattr(args, "mission", None)
    if path is None:
        return None
    if not Path(path).is_file():
        raise InputError(f"--mission {path}: no such file")
    return str(Path(path).resolve())


def cmd_experiment(args: argparse.Namespace) -> int:
    """Run (or resume) one experiment; print where its outputs are and its table."""
    report = run_experiment(
        args.name, runs=args.runs, out_dir=args.out, engine=args.engine,
        workers=getattr(args, "workers", None), address=getattr(args, "address", None),
        options=ExperimentOptions(seeds=getattr(args, "seeds", "dev"), mission=_mission(args)),
        progress=sys.stderr.isatty(), methods=getattr(args, "methods", None),
    )
    table = report.out_dir / "table.md"
    if table.is_file():
        print(table.read_text(encoding="utf-8"))
    print(f"{report.summary['experiment']}: {report.summary['runs']} runs per method "
          f"({report.computed} computed, {report.reused} reused); outputs in {report.out_dir}")
    return 0
