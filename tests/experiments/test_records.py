"""The runs' records as the experiments aggregate them (``gcs_loc.experiments.records``)."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_loc.experiments.records import accuracy_summary, finished_runs, paired_comparison


def _runs(values: list[float | None], skip: tuple[int, ...] = ()) -> list[dict]:
    return [{"index": i, "rmse_m": v, "final_error_m": v} if i not in skip
            else {"index": i, "failed": "boom"} for i, v in enumerate(values)]


def test_methods_are_paired_run_by_run_on_the_runs_both_finished() -> None:
    a = _runs([10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0], skip=(1,))
    b = _runs([20.0, 20.0, 60.0, 80.0, 100.0, 120.0, 140.0, 150.0], skip=(7,))
    ok = finished_runs({"a": a, "b": b, "none": _runs([1.0], skip=(0,))})
    got = paired_comparison(ok, "a", "b", "rmse_m", np.random.default_rng(0))
    # runs 0 and 2-6 are common (1 failed in a, 7 in b): every ratio there is 0.5
    assert got["n"] == 6
    assert got["median_ratio"][0] == pytest.approx(0.5)
    assert got["median_ratio"][1] == pytest.approx(0.5)
    # a below b in all 6 pairs: the exact two-sided signed-rank p is 2 / 2^6
    assert got["wilcoxon_p"] == pytest.approx(2.0 / 64.0)
    assert paired_comparison(ok, "a", "none", "rmse_m", np.random.default_rng(0)) is None
    assert paired_comparison(ok, "a", "missing", "rmse_m", np.random.default_rng(0)) is None


def test_the_accuracy_summary_counts_lost_and_failed_runs() -> None:
    runs = _runs([10.0, 600.0, 30.0, 900.0], skip=(2,))
    ok = finished_runs({"m": runs})["m"]
    s = accuracy_summary(ok, len(runs), np.random.default_rng(1), 500.0)
    assert (s["n"], s["failed_runs"], s["lost"][0]) == (3, 1, 2)
    assert s["final_error_median_m"][0] == pytest.approx(600.0)
