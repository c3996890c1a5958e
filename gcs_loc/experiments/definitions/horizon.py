"""Fig. 11: prediction error per horizon step, CNN+RNN vs the single RNN (IMM-EKF and CV as
references).

Per run, ``windows`` held-out windows of :func:`gcs_loc.prediction.data.generate_windows` (shared
by all methods through the seed of ``("fig11", "data", run)``; the generator's default noise mix,
mode switches included) are predicted ``HORIZON`` ticks ahead; the RMSE of the point prediction
(mixture mean) per step and the 90 % sample-ellipse coverage are recorded.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from gcs_loc.experiments.base import Experiment, ExperimentOptions, RunTask, seed_sequence
from gcs_loc.experiments.definitions.predictors import PREDICTOR_LABELS, build_named_predictor
from gcs_loc.experiments.report import (
    band,
    ci_text,
    mean_ci95,
    plot_bands,
    write_csv,
    write_markdown,
)

__all__ = ["Fig11PredictionError", "HORIZON"]

HORIZON = 10
WINDOW = 6
DEFAULT_WINDOWS = 3000
SAMPLES = 64


def _subset(data, idx: np.ndarray):
    from dataclasses import fields

    return type(data)(*[getattr(data, f.name)[idx] for f in fields(data)])


def robust_score(name: str, pred, data, rng: np.random.Generator,
                 chunks: int = 8) -> tuple[np.ndarray, np.ndarray, int]:
    """RMSE (H,) and 90 % coverage (H,) over the windows the predictor can predict, and how
    many it cannot (a :class:`numpy.linalg.LinAlgError` inside the predictor: those windows are
    isolated by bisection, counted and left out, so one bad window does not end the run)."""
    from gcs_loc.prediction.evaluation import evaluate_predictor

    se = np.zeros(HORIZON)
    inside = np.zeros(HORIZON)
    ok_n = 0
    failed = 0
    stack = [a for a in np.array_split(np.arange(len(data)), chunks) if a.size]
    while stack:
        idx = stack.pop(0)
        try:
            s = evaluate_predictor(name, pred, _subset(data, idx), HORIZON, SAMPLES, rng,
                                   with_modes=False)
        except np.linalg.LinAlgError:
            if idx.size == 1:
                failed += 1
            else:
                stack[:0] = [idx[: idx.size // 2], idx[idx.size // 2:]]
            continue
        se += np.asarray(s.rmse_m) ** 2 * idx.size
        inside += np.asarray(s.coverage90) * idx.size
        ok_n += idx.size
    if ok_n == 0:
        return np.full(HORIZON, np.nan), np.full(HORIZON, np.nan), failed
    return np.sqrt(se / ok_n), inside / ok_n, failed


class Fig11PredictionError(Experiment):
    """Fig. 11 (see module doc)."""

    name = "fig11"
    version = 2
    title = "Fig. 11 prediction error per horizon step"
    methods = ("cnn_rnn", "rnn", "imm", "cv")
    default_runs = 30

    def preflight(self, options: ExperimentOptions) -> None:
        for m in self.methods:
            build_named_predictor(m, options, WINDOW)

    def run(self, task: RunTask) -> dict[str, Any]:
        from gcs_loc.prediction.data import generate_windows

        data_rng = np.random.default_rng(seed_sequence(task.experiment, "data", task.index))
        n = int(task.options.windows or DEFAULT_WINDOWS)
        data = generate_windows(n, data_rng, window=WINDOW, horizon=HORIZON)
        pred = build_named_predictor(task.method, task.options, WINDOW)
        t0 = time.perf_counter()
        rmse, cov90, failed = robust_score(task.method, pred, data,
                                           np.random.default_rng(task.seeds))
        dt = time.perf_counter() - t0
        return {"method": task.method, "index": task.index,
                "rmse_per_step_m": rmse.tolist(), "coverage90": cov90.tolist(),
                "failed_windows": int(failed), "time_per_point_s": float(dt / n)}

    def aggregate(self, records, out_dir: Path, options: ExperimentOptions) -> dict[str, Any]:
        out_dir = Path(out_dir)
        steps = np.arange(1, HORIZON + 1)
        methods: dict[str, Any] = {}
        series = {}
        header, cols = ["step"], [steps]
        run_rows = []
        for m, recs in records.items():
            r = np.array([x["rmse_per_step_m"] for x in recs], dtype=np.float64)  # (N, H)
            mean, lo, hi = band(r)
            per_run = r.mean(axis=1)
            tot = mean_ci95(per_run)
            last = mean_ci95(r[:, -1])
            cov = np.mean([x["coverage90"] for x in recs], axis=0)
            methods[m] = {
                "rmse_per_step_m": mean.tolist(),
                "rmse_per_step_ci95_m": np.column_stack([lo, hi]).tolist(),
                "rmse_mean_m": tot[0], "rmse_ci95_m": [tot[1], tot[2]],
                "final_error_mean_m": last[0],
                "coverage90_per_step": cov.tolist(),
                "failed_windows": int(sum(x.get("failed_windows", 0) for x in recs)),
                "time_per_point_s": mean_ci95([x["time_per_point_s"] for x in recs])[0],
                "n": len(recs),
            }
            series[PREDICTOR_LABELS[m]] = (mean, lo, hi)
            header += [f"{m}_rmse_m", f"{m}_ci95_lo_m", f"{m}_ci95_hi_m", f"{m}_coverage90"]
            cols += [mean, lo, hi, cov]
            run_rows += [[m, x["index"], *x["rmse_per_step_m"]] for x in recs]
        write_csv(out_dir / "rmse_per_step.csv", header, np.column_stack(cols).tolist())
        write_csv(out_dir / "runs.csv", ["method", "run", *[f"step{k}_rmse_m" for k in steps]],
                  run_rows)
        n = len(next(iter(records.values())))
        plot_bands(out_dir / "rmse_per_step.png", steps, series, "horizon step (ticks)",
                   "prediction RMSE (m)", f"{self.title}: {n} runs, 95 % band")
        rows = []
        for m, s in methods.items():
            rows.append([PREDICTOR_LABELS[m], *[f"{v:.1f}" for v in s["rmse_per_step_m"]],
                         f"{s['rmse_mean_m']:.1f} {ci_text(*s['rmse_ci95_m'])}"])
        write_markdown(out_dir / "table.md", f"{self.title} ({n} runs per method)",
                       ["method", *[f"step {k}" for k in steps], "mean (95 % CI)"], rows,
                       ["RMSE (m) of the point prediction on held-out windows (30-60 s ticks).",
                        "Windows a predictor raised LinAlgError on (left out): " + ", ".join(
                            f"{PREDICTOR_LABELS[m]} {s['failed_windows']}"
                            for m, s in methods.items()) + "."])
        return {"methods": methods}
