"""The records of an experiment's runs, as the definitions' ``aggregate`` reads them.

A run's record is a JSON-able dict with ``index`` (the run) and, for a crashed run, ``failed``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_loc.experiments.stats import median_ci, paired_median_ratio_ci, wilcoxon_p, wilson_ci

__all__ = ["finished_runs", "column", "common_runs", "accuracy_summary", "paired_comparison"]

Record = Mapping[str, Any]


def finished_runs(records: Mapping[str, Sequence[Record]]) -> dict[str, list[Record]]:
    """Each method's runs that did not crash, in run order."""
    return {m: sorted((r for r in recs if "failed" not in r), key=lambda r: r["index"])
            for m, recs in records.items()}


def column(runs: Sequence[Record], key: str) -> NDArray[np.float64]:
    """``key`` of every run (R,), NaN where a record holds None (a NaN read back from JSON)."""
    return np.array([np.nan if r[key] is None else r[key] for r in runs], dtype=np.float64)


def common_runs(a: Sequence[Record], b: Sequence[Record], key: str
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``key`` of the runs both methods finished, paired by run index (n,), (n,)."""
    ia = {r["index"]: r for r in a}
    ib = {r["index"]: r for r in b}
    common = sorted(set(ia) & set(ib))
    return column([ia[i] for i in common], key), column([ib[i] for i in common], key)


def accuracy_summary(runs: Sequence[Record], n_records: int, rng: np.random.Generator,
                     lost_m: float) -> dict[str, Any]:
    """The accuracy rows every localisation experiment reports for one method.

    ``runs`` are its finished runs (each with ``rmse_m`` and ``final_error_m``), ``n_records``
    how many it started. Returns ``n``, ``failed_runs``, ``rmse_median_m`` and
    ``final_error_median_m`` (medians with bootstrap 95 % intervals, drawn from ``rng`` in that
    order) and ``lost`` (runs whose final error is over ``lost_m``, with a Wilson 95 % interval).
    """
    fin = column(runs, "final_error_m")
    lost = int(np.count_nonzero(fin > lost_m))
    return {
        "n": len(runs),
        "failed_runs": n_records - len(runs),
        "rmse_median_m": median_ci(column(runs, "rmse_m"), rng),
        "final_error_median_m": median_ci(fin, rng),
        "lost": [lost, *wilson_ci(lost, fin.size)[1:]],
    }


def paired_comparison(ok: Mapping[str, Sequence[Record]], a: str, b: str, key: str,
                      rng: np.random.Generator) -> dict[str, Any] | None:
    """Method ``a`` against ``b`` on ``key``, run by run (common random numbers): ``n`` paired
    runs, ``median_ratio`` (the median of a/b with its bootstrap 95 % interval, from ``rng``)
    and ``wilcoxon_p``; None when either has no finished run."""
    if not ok.get(a) or not ok.get(b):
        return None
    x, y = common_runs(ok[a], ok[b], key)
    return {"n": len(x), "median_ratio": paired_median_ratio_ci(x, y, rng),
            "wilcoxon_p": wilcoxon_p(x, y)}
