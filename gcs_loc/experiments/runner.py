"""``run_experiment``: tasks → stored runs (resume) → engine → outputs and ``summary.json``."""

from __future__ import annotations

import fnmatch
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs_loc.errors import InputError
from gcs_loc.experiments.base import ExperimentOptions, RunTask
from gcs_loc.experiments.engines import build_engine
from gcs_loc.experiments.report import finite_or_none, write_json
from gcs_loc.experiments.store import RunStore

__all__ = ["ExperimentReport", "run_experiment", "default_out", "select_methods"]


def default_out(name: str) -> Path:
    """``runs/experiments/<name>/``."""
    return Path("runs") / "experiments" / name


@dataclass
class ExperimentReport:
    """What a call did: the summary, where the outputs are, how many runs were computed."""

    summary: dict[str, Any]
    out_dir: Path
    computed: int
    reused: int
    files: list[Path] = field(default_factory=list)


def _normalised(record: dict[str, Any]) -> dict[str, Any]:
    """The record as it reads back from its file (NaN → None), so fresh and resumed runs give
    byte-identical outputs."""
    return json.loads(json.dumps(finite_or_none(record), allow_nan=False))


def select_methods(names: Sequence[str], patterns: str, experiment: str) -> set[str]:
    """The methods of ``names`` matching any comma-separated ``fnmatch`` pattern.

    Raises
    ------
    InputError
        An empty pattern list, or a pattern that matches none of ``names`` (exit 2).
    """
    pats = [p.strip() for p in patterns.split(",") if p.strip()]
    if not pats:
        raise InputError(f"--methods {patterns!r}: give one or more patterns")
    chosen: set[str] = set()
    for p in pats:
        hit = {n for n in names if fnmatch.fnmatchcase(n, p)}
        if not hit:
            shown = ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")
            raise InputError(f"--methods {p!r}: no method of experiment {experiment} matches "
                             f"(its methods: {shown})")
        chosen |= hit
    return chosen


def run_experiment(
    name: str,
    runs: int | None = None,
    out_dir: Path | None = None,
    engine: str = "local",
    workers: int | None = None,
    address: str | None = None,
    options: ExperimentOptions = ExperimentOptions(),
    progress: bool = True,
    methods: str | None = None,
) -> ExperimentReport:
    """Run (or resume) experiment ``name`` and write its outputs.

    Parameters
    ----------
    name : str
        ``fig10`` | ``fig11`` | ``fig13`` | ``fig14`` | ``tables``.
    runs : int, optional
        Monte Carlo runs per method (default: the definition's).
    out_dir : Path, optional
        Default ``runs/experiments/<name>/``. Runs another experiment shares (``tables`` reuses
        ``fig13`` and ``fig14``) are looked up in the sibling folder ``<out_dir>/../<that name>``.
    engine, workers, address
        See :mod:`gcs_loc.experiments.engines`.
    options : ExperimentOptions
    progress : bool
        Show a rich progress bar on stderr.
    methods : str, optional
        Comma-separated shell patterns (``fnmatch``): run only the methods matching one
        (``--methods 'single/*'``); the outputs then cover those. A pattern matching no method
        is an :class:`InputError` (exit 2), naming the experiment's methods.

    Returns
    -------
    ExperimentReport
    """
    from gcs_loc.experiments.definitions import get_experiment

    exp = get_experiment(name)
    n_runs = int(runs) if runs is not None else exp.default_runs
    out = Path(out_dir) if out_dir is not None else default_out(exp.name)
    eng = build_engine(engine, workers, address)
    exp.preflight(options)
    store = RunStore(out)
    tasks = exp.tasks(n_runs, options)
    if methods is not None:
        chosen = select_methods(exp.methods, methods, exp.name)
        tasks = [t for t in tasks if t.method in chosen]
    records: dict[RunTask, dict[str, Any]] = {}
    todo: list[RunTask] = []
    reused = 0
    for t in tasks:
        fp = t.fingerprint()
        rec = store.load(t, fp)
        if rec is None and t.seed_experiment is not None:
            rec = RunStore(out.parent / t.seed_experiment).load(t, fp)
            if rec is not None:
                store.save(t, rec, fp)
        if rec is None:
            todo.append(t)
        else:
            records[t] = rec
            reused += 1

    bar = None
    if progress and todo:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        bar = Progress(TextColumn(f"{exp.name} [{eng.name}]"), BarColumn(), MofNCompleteColumn(),
                       TimeElapsedColumn(), TimeRemainingColumn(),
                       console=Console(file=sys.stderr))
        bar.start()
        job = bar.add_task(exp.name, total=len(todo))

    def on_done(task: RunTask, rec: dict[str, Any]) -> None:
        rec = _normalised(rec)
        store.save(task, rec)
        records[task] = rec
        if bar is not None:
            bar.advance(job)

    try:
        eng.run(todo, on_done)
    finally:
        if bar is not None:
            bar.stop()
    chosen_methods = {t.method for t in tasks}
    by_method = {m: [records[t] for t in tasks if t.method == m] for m in exp.methods
                 if m in chosen_methods}
    out.mkdir(parents=True, exist_ok=True)
    summary = exp.aggregate(by_method, out, options)
    from gcs_loc.experiments.publish import provenance

    summary = {"experiment": exp.name, "version": exp.version, "runs": n_runs,
               "seeds": options.seeds, **summary, "provenance": provenance()}
    write_json(out / "summary.json", summary)
    files = sorted(p for p in out.iterdir() if p.is_file())
    return ExperimentReport(finite_or_none(summary), out, len(todo), reused, files)
