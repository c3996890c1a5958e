"""Issue 17: one run has no confidence interval, and tables say so instead of printing one."""

from __future__ import annotations

import math

import numpy as np

from gcs_loc.experiments.report import band, ci_text, mean_ci95, plot_bands


def test_one_run_has_no_interval():
    mean, lo, hi = mean_ci95([12.5])
    assert mean == 12.5 and math.isnan(lo) and math.isnan(hi)
    assert ci_text(lo, hi) == "— (1 run)"


def test_two_runs_have_one():
    mean, lo, hi = mean_ci95([10.0, 14.0])
    assert mean == 12.0 and lo < 10.0 and hi > 14.0
    assert ci_text(lo, hi) == f"[{lo:.1f}, {hi:.1f}]"


def test_a_one_run_band_plots_without_a_band(tmp_path):
    mean, lo, hi = band(np.array([[1.0, 2.0, 3.0]]))
    assert np.all(np.isnan(lo)) and np.all(np.isnan(hi)) and np.allclose(mean, [1, 2, 3])
    path = plot_bands(tmp_path / "b.png", np.arange(3.0), {"m": (mean, lo, hi)}, "x", "y", "t")
    assert path.stat().st_size > 0
