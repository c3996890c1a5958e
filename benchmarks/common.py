"""Shared helpers for the benchmark scripts: repeat timing, paired flights and result files."""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

RESULTS = Path(__file__).parent / "results"
QUICK_MISSION = Path(__file__).resolve().parents[1] / "missions" / "quick.yaml"


def time_repeats(fn: Callable[[], object], repeats: int, inner: int = 1) -> np.ndarray:
    """Wall time (s) of ``inner`` calls of ``fn``, ``repeats`` times, after one warm-up call."""
    fn()
    out = np.empty(repeats)
    for r in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        out[r] = (time.perf_counter() - t0) / inner
    return out


def machine() -> dict:
    return {
        "python": platform.python_version(),
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "loadavg_1m": os.getloadavg()[0],
    }


def write_result(name: str, data: dict) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps({"machine": machine(), **data}, indent=2) + "\n")
    return path


class TimedView:
    """A live view that times the inner view's ``tick`` (the runner's thread waits for it).

    ``tick_s`` holds the wall time of every ``tick`` call, s.
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.tick_s: list[float] = []

    def say(self, text: str) -> None:
        self.inner.say(text)

    def tick(self, info: dict[str, Any]) -> None:
        t0 = time.perf_counter()
        self.inner.tick(info)
        self.tick_s.append(time.perf_counter() - t0)

    def close(self) -> None:
        self.inner.close()


def paired_flights(
    fly: Callable[[Path, bool, int], dict[str, Any]],
    pairs: int,
    names: Mapping[bool, str],
    describe: Callable[[bool, dict[str, Any]], str],
    view_digits: int = 3,
    mission: Path = QUICK_MISSION,
) -> tuple[dict[str, dict[str, Any]], float]:
    """Flights with and without a feature, alternated in pairs, and their table.

    A copy of ``mission`` is flown once without the feature (warm-up: imports, numba, the first
    swarm), then ``pairs`` pairs, the order alternating (without first in even pairs) so that
    machine load drifts hit both alike; pair ``k`` (from 0) flies seed ``1 + k`` both times.
    Each flight's line and then the table (medians over runs, ratio to the runs without) and the
    median of the pairs' ratios are printed.

    Parameters
    ----------
    fly : callable
        ``fly(mission_path, feature_on, seed)``: one flight's record, with at least
        ``plan_ms_median`` and ``view_tick_ms_median`` (ms).
    pairs : int
        Pairs flown.
    names : mapping
        ``{False: name without, True: name with}``: the table's rows and the result keys.
    describe : callable
        ``describe(feature_on, record)``: the flight's progress line after ``pair k:``.
    view_digits : int
        Decimals of the table's view-tick column.
    mission : Path
        The mission flown (default ``missions/quick.yaml``).

    Returns
    -------
    results : dict
        Per name (without first): ``plan_ms_median`` and ``view_tick_ms_median`` (medians over
        its runs, ms) and ``runs`` (the records, in flight order).
    pair_ratio : float
        Median over pairs of ``plan_ms_median`` with / without (each pair flew one after the
        other, so its ratio sees the same machine load).
    """
    runs: dict[str, list[dict[str, Any]]] = {names[False]: [], names[True]: []}
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / mission.name
        path.write_text(yaml.safe_dump(yaml.safe_load(mission.read_text())))
        fly(path, False, 1)  # warm-up
        for k in range(pairs):
            for on in ((False, True) if k % 2 == 0 else (True, False)):
                r = fly(path, on, 1 + k)
                runs[names[on]].append(r)
                print(f"  pair {k + 1}: {describe(on, r)}", flush=True)
    res = {name: {"plan_ms_median": float(np.median([r["plan_ms_median"] for r in rs])),
                  "view_tick_ms_median": float(np.median([r["view_tick_ms_median"]
                                                           for r in rs])),
                  "runs": rs}
           for name, rs in runs.items()}
    base = res[names[False]]["plan_ms_median"]
    pair_ratio, lo, hi, p = pair_statistics(runs[names[True]], runs[names[False]])
    print("\n| quick mission, numeric tick in-process | plan ms (median of runs) | ratio | "
          "view.tick ms |")
    print("|---|---|---|---|")
    for name, r in res.items():
        print(f"| {name} | {r['plan_ms_median']:.1f} | {r['plan_ms_median'] / base:.3f} | "
              f"{r['view_tick_ms_median']:.{view_digits}f} |")
    print(f"\nmedian of the pairs' ratios (with / without): {pair_ratio:.3f} "
          f"(bootstrap 95 % [{lo:.2f}, {hi:.2f}]; Wilcoxon signed-rank p = {p:.2f})")
    return res, pair_ratio


def pair_statistics(with_runs: list[dict[str, Any]], without_runs: list[dict[str, Any]]
                    ) -> tuple[float, float, float, float]:
    """The pairs' ``plan_ms_median`` ratios (with / without, pair k = the k-th run of each):
    their median, its bootstrap 95 % interval (4000 resamples, ``default_rng(1)``) and the
    Wilcoxon signed-rank p of with against without. Reads the ``runs`` of a saved
    ``results/<name>.json`` as well."""
    from gcs_loc.experiments.stats import median_ci, wilcoxon_p

    w = np.array([r["plan_ms_median"] for r in with_runs], dtype=np.float64)
    n = np.array([r["plan_ms_median"] for r in without_runs], dtype=np.float64)
    med, lo, hi = median_ci(w / n, np.random.default_rng(1))
    return float(med), float(lo), float(hi), float(wilcoxon_p(w, n))


def paired_benchmark(
    name: str,
    argv: list[str] | None,
    *,
    feature: str,
    default_pairs: int,
    names: Mapping[bool, str],
    fly: Callable[[Path, bool, float, int], dict[str, Any]],
    labels: Mapping[bool, str],
    tail: Callable[[dict[str, Any]], str],
    view_digits: int = 3,
    extra: Callable[[dict[str, dict[str, Any]]], dict[str, Any]] | None = None,
) -> int:
    """A feature's cost to the tick: :func:`paired_flights` from the command line.

    Options ``--pairs`` (default ``default_pairs``) and ``--speedup`` (default 30). Writes
    ``results/<name>.json``: ``results`` and ``pair_ratio_median`` of :func:`paired_flights`,
    ``pairs``, ``speedup`` and, before the ratio, what ``extra(results)`` adds.

    Parameters
    ----------
    name : str
        The benchmark (``bench_<name>``, ``results/<name>.json``).
    argv : list of str or None
        The command line (None: ``sys.argv``).
    feature : str
        The feature in ``--pairs``'s help (``--ui``).
    default_pairs : int
        Pairs flown without ``--pairs``.
    names : mapping
        ``{False: name without, True: name with}`` (:func:`paired_flights`).
    fly : callable
        ``fly(mission_path, feature_on, speedup, seed)``: one flight's record, with
        ``plan_ms_median``, ``view_tick_ms_median`` (ms) and ``ticks``.
    labels : mapping
        ``{False: ..., True: ...}``: what a flight's progress line starts with.
    tail : callable
        ``tail(record)``: the end of a flight's progress line (the feature's own counts).
    view_digits : int
        Decimals of the view-tick figures.
    extra : callable, optional
        More result keys from the results.

    Returns
    -------
    int
        The exit status (0).
    """
    ap = argparse.ArgumentParser(prog=f"bench_{name}")
    ap.add_argument("--pairs", type=int, default=default_pairs,
                    help=f"runs with and without {feature}, each")
    ap.add_argument("--speedup", type=float, default=30.0)
    args = ap.parse_args(argv)

    def describe(on: bool, r: dict[str, Any]) -> str:
        return (f"{labels[on]}plan {r['plan_ms_median']:.1f} ms, "
                f"view.tick {r['view_tick_ms_median']:.{view_digits}f} ms, {r['ticks']} ticks, "
                f"{tail(r)}")

    res, pair_ratio = paired_flights(
        lambda path, on, seed: fly(path, on, args.speedup, seed), args.pairs, names, describe,
        view_digits)
    out = {"results": res, "pairs": args.pairs, "speedup": args.speedup,
           **(extra(res) if extra is not None else {}), "pair_ratio_median": pair_ratio}
    path = write_result(name, out)
    print(f"\nresults: {path}")
    return 0
