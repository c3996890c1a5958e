"""The experiment interface: named, versioned definitions, run tasks and their seeds.

An experiment is a set of *methods* compared over ``runs`` independent Monte Carlo runs. Each
``(method, run index)`` is one :class:`RunTask`; its randomness comes only from
:func:`seed_sequence` of ``(experiment, method, run index)``, so a run gives the same numbers on any
engine, worker or machine. A run returns a JSON-able record (a plain ``dict``); the experiment turns
the records of all runs into its outputs (:meth:`Experiment.aggregate`).
"""

from __future__ import annotations

import hashlib
import json
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ExperimentOptions", "RunTask", "Experiment", "seed_sequence", "repo_root",
           "SEED_SPLITS"]

#: the seed splits (docs/RESULTS.md "Seeds"): ``dev`` for development and tuning (every
#: experiment run before the split existed used it), ``heldout`` for the published tables only
SEED_SPLITS = ("dev", "heldout")


def repo_root() -> Path:
    """The source tree's root (where ``missions/`` lives)."""
    return Path(__file__).resolve().parents[2]


def _stable_u32(text: str) -> int:
    """A platform-independent 32-bit hash of ``text`` (not Python's salted ``hash``)."""
    return int.from_bytes(hashlib.sha256(text.encode("utf-8")).digest()[:4], "little")


def seed_sequence(experiment: str, method: str, index: int, split: str = "dev"
                  ) -> np.random.SeedSequence:
    """The one source of randomness of run ``index`` of ``method`` in ``experiment``.

    Parameters
    ----------
    experiment, method : str
    index : int
        Run index, >= 0.
    split : str
        ``dev`` (development and tuning: ``SeedSequence([h(experiment), h(method), index])``)
        or ``heldout`` (the published tables: the entropy starts with ``h("heldout")`` and has
        four words, so no held-back run shares its seeds with a development run).

    Returns
    -------
    numpy.random.SeedSequence
        Spawn children from it for independent streams (RSS noise, predictor, planner, ...).
    """
    if split not in SEED_SPLITS:
        raise ValueError(f"seed split must be one of {SEED_SPLITS}, got {split!r}")
    words = [_stable_u32(experiment), _stable_u32(method), int(index)]
    if split == "heldout":
        words.insert(0, _stable_u32("heldout"))
    return np.random.SeedSequence(words)


@dataclass(frozen=True)
class ExperimentOptions:
    """What a run may be told besides its seed (picklable; part of a run's fingerprint).

    Attributes
    ----------
    mission : str or None
        Mission file of the mission-based experiments (default ``missions/paper.yaml``).
    ticks : int or None
        Fly only this many planning ticks (tests: 5); ``None``: the mission's duration.
    particles, iterations : int or None
        Override the planner's swarm size and iterations (tests); ``None``: the mission's.
    weights : str or None
        Weights file of the ``nn`` predictor; ``None``: the shipped weights.
    windows : int or None
        Held-out windows per run of fig10/fig11; ``None``: the definition's default.
    seeds : str
        Seed split, ``dev`` (default: development and tuning) or ``heldout`` (the published
        tables, ``make results``); see :func:`seed_sequence`.
    """

    mission: str | None = None
    ticks: int | None = None
    particles: int | None = None
    iterations: int | None = None
    weights: str | None = None
    windows: int | None = None
    seeds: str = "dev"

    def as_dict(self) -> dict[str, Any]:
        """The options as a dict; the default ``seeds: dev`` is left out, so runs stored before
        the split existed keep their fingerprints."""
        d = asdict(self)
        if d["seeds"] == "dev":
            del d["seeds"]
        return d


@dataclass(frozen=True)
class RunTask:
    """One run: which experiment (and version), method, run index and options.

    ``seed_experiment`` names the experiment whose seeds the run uses (``tables`` reuses the runs
    of ``fig13`` and ``fig14``); by default the experiment itself. With ``common_seeds`` run i of
    every method gets the same seeds (common random numbers: the same emitter path, noise and
    start), so methods can be compared run by run.
    """

    experiment: str
    version: int
    method: str
    index: int
    options: ExperimentOptions = field(default_factory=ExperimentOptions)
    seed_experiment: str | None = None
    common_seeds: bool = False

    @property
    def seeds(self) -> np.random.SeedSequence:
        key = "common" if self.common_seeds else self.method
        return seed_sequence(self.seed_experiment or self.experiment, key, self.index,
                             self.options.seeds)

    def fingerprint(self) -> str:
        """What makes two runs the same run (a finished one is reused only on a match).

        The weights file enters by its content, so retrained weights are never mixed with old
        results.
        """
        opts = self.options.as_dict()
        w = opts.get("weights")
        if w is not None and Path(w).is_file():
            opts["weights"] = hashlib.sha256(Path(w).read_bytes()).hexdigest()[:16]
        key = {"experiment": self.seed_experiment or self.experiment, "version": self.version,
               "method": self.method, "index": self.index, "options": opts}
        if self.common_seeds:
            key["common_seeds"] = True
        return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


class Experiment(ABC):
    """A named, versioned comparison of methods over Monte Carlo runs.

    Subclasses set :attr:`name`, :attr:`version` (bump it whenever the protocol changes: stored
    runs of another version are not reused), :attr:`methods`, :attr:`default_runs` and
    :attr:`title`, and implement :meth:`run` and :meth:`aggregate`.
    """

    name: str = ""
    version: int = 1
    title: str = ""
    methods: tuple[str, ...] = ()
    default_runs: int = 30
    #: run i of every method shares its seeds (paired comparisons)
    common_random_numbers: bool = False

    def tasks(self, runs: int, options: ExperimentOptions) -> list[RunTask]:
        """Every run of every method, run-major (an interrupted experiment leaves every method
        with about as many finished runs)."""
        return [RunTask(self.name, self.version, m, i, options, self.seed_source(m),
                        self.common_random_numbers)
                for i in range(runs) for m in self.methods]

    def preflight(self, options: ExperimentOptions) -> None:
        """Fail fast, before any run starts, on what would make every run fail (weights, mission).

        The default checks nothing; definitions override it.
        """
        return None

    def seed_source(self, method: str) -> str | None:
        """Experiment whose seeds (and stored runs) ``method`` shares; ``None``: this one."""
        return None

    @abstractmethod
    def run(self, task: RunTask) -> dict[str, Any]:
        """One run; a JSON-able record (lists, floats, ints, strings; NaN allowed)."""

    @abstractmethod
    def aggregate(
        self, records: dict[str, list[dict[str, Any]]], out_dir: Path, options: ExperimentOptions
    ) -> dict[str, Any]:
        """Write the CSVs, plots and markdown table; return the ``summary.json`` object."""
