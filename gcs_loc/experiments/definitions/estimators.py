"""The estimator comparison (issue 14's goals): the particle filter against the ml-kalman
baseline, on paired runs.

Every run flies the experiment's mission (default ``missions/paper.yaml``) in lockstep with the
same predictor and planner (the mission's: CNN+RNN + time-period HPSO on the paper mission);
only the estimator differs (and, for ``particle-posterior``, the planner's objective):

* ``particle``: the Rao-Blackwellised particle filter with the mission's channel;
* ``ml-kalman``: the per-tick ML fix + constant-velocity Kalman tracker;
* ``particle-unknown``: the particle filter with p0 and γ unknown (p0 prior ±20 dB around the
  mission's guess, γ ± 0.5 around the mission's value);
* ``particle-posterior``: the particle filter, and the planner on the posterior objective
  (``planner.objective: posterior``: the CRLB of the information gathered so far plus the
  plan's, instead of the paper's per-step A-criterion; the mission's ``prior_decay``) — the
  comparison of the two objectives.

Common random numbers: run i of every method sees the same emitter path, RSS noise and start,
so the comparison is run by run (paired bootstrap intervals, Wilcoxon signed-rank p).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gcs_loc.experiments.base import Experiment, ExperimentOptions, RunTask
from gcs_loc.experiments.definitions.missions import load_experiment_mission
from gcs_loc.experiments.records import accuracy_summary, column, finished_runs, paired_comparison
from gcs_loc.experiments.report import write_csv, write_markdown
from gcs_loc.experiments.stats import (
    MIN_RUNS_FOR_CI,
)

__all__ = ["EstimatorComparison", "LOST_M"]

#: a run whose final error exceeds this (m) has lost the emitter
LOST_M = 500.0

LABELS = {"particle": "particle filter", "ml-kalman": "ML fix + Kalman (baseline)",
          "particle-unknown": "particle filter, p0 and γ unknown",
          "particle-posterior": "particle filter, planner on the posterior objective"}


def _finite_mean(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


def _ci(lo: float, hi: float, digits: int) -> str:
    """``[lo, hi]``, or ``(no interval)`` with fewer runs than intervals need."""
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return f"(no interval below {MIN_RUNS_FOR_CI} runs)"
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]"


def mission_for(options: ExperimentOptions, method: str):
    """The experiment's mission with ``method``'s estimator."""
    mission = load_experiment_mission(options)
    est, em = mission.estimator, mission.emitter
    if method == "ml-kalman":
        return mission.model_copy(update={"estimator": est.model_copy(
            update={"method": "ml-kalman"})})
    if method == "particle":
        return mission.model_copy(update={"estimator": est.model_copy(
            update={"method": "particle"})})
    if method == "particle-posterior":
        return mission.model_copy(update={
            "estimator": est.model_copy(update={"method": "particle"}),
            "planner": mission.planner.model_copy(update={"objective": "posterior"})})
    if method == "particle-unknown":
        guess = em.p0_for_model_dbm
        return mission.model_copy(update={
            "emitter": em.model_copy(update={"p0_dbm": "unknown", "p0_guess_dbm": guess}),
            "estimator": est.model_copy(update={"method": "particle", "gamma": "unknown"})})
    raise ValueError(f"unknown method {method!r}")


class EstimatorComparison(Experiment):
    """Estimators on paired lockstep runs (module docstring)."""

    name = "estimators"
    version = 1
    title = "Estimators: particle filter vs ML fix + Kalman"
    methods = ("particle", "ml-kalman", "particle-unknown", "particle-posterior")
    default_runs = 30
    common_random_numbers = True

    def preflight(self, options: ExperimentOptions) -> None:
        for m in self.methods:
            mission_for(options, m)

    def run(self, task: RunTask) -> dict[str, Any]:
        from gcs_loc.experiments.lockstep import fly_or_fail

        rec = fly_or_fail(mission_for(task.options, task.method), task)
        if "failed" in rec:
            return rec
        err = np.asarray(rec["err_m"], dtype=np.float64)
        nees = np.asarray(rec["nees"], dtype=np.float64)[5:]
        nees = nees[np.isfinite(nees) | np.isinf(nees)]
        return {
            "method": task.method, "index": task.index,
            "rmse_m": rec["rmse_m"], "final_error_m": rec["final_error_m"],
            "last_error_m": float(err[-1]) if err.size else float("nan"),
            "cover95": float(np.mean(nees <= 5.991)) if nees.size else float("nan"),
            "est_ms_median": float(np.median(rec["est_ms"])),
            "min_separation_m": rec["min_separation_m"], "err_m": err.tolist(),
            "t_s": rec["t_s"],
        }

    def aggregate(self, records: dict[str, list[dict[str, Any]]], out_dir: Path,
                  options: ExperimentOptions) -> dict[str, Any]:
        out_dir = Path(out_dir)
        rng = np.random.default_rng(20261220)
        ok = finished_runs(records)

        def col(m: str, key: str) -> np.ndarray:
            return column(ok.get(m, []), key)

        methods: dict[str, Any] = {}
        for m in self.methods:
            if m not in ok:
                continue
            methods[m] = {
                **accuracy_summary(ok[m], len(records.get(m, [])), rng, LOST_M),
                "cover95_mean": _finite_mean(col(m, "cover95")),
                "est_ms_median": float(np.median(col(m, "est_ms_median"))),
            }
        paired: dict[str, Any] = {}

        def pair(a: str, b: str, key: str) -> None:
            got = paired_comparison(ok, a, b, key, rng)
            if got is not None:
                paired[f"{a}/{b} {key}"] = got

        for key in ("rmse_m", "final_error_m"):
            pair("particle", "ml-kalman", key)
            pair("particle-unknown", "particle", key)
            pair("particle-posterior", "particle", key)
        rows = []
        for m, s in methods.items():
            r, f, lost = s["rmse_median_m"], s["final_error_median_m"], s["lost"]
            rows.append([LABELS.get(m, m), str(s["n"]), f"{r[0]:.1f} {_ci(r[1], r[2], 1)}",
                         f"{f[0]:.1f} {_ci(f[1], f[2], 1)}",
                         f"{lost[0]}/{s['n']} {_ci(lost[1], lost[2], 2)}",
                         f"{s['cover95_mean']:.3f}" if np.isfinite(s["cover95_mean"])
                         else "— (no tick after the fifth)", f"{s['est_ms_median']:.1f}"])
        notes = [f"{k}: median ratio {v['median_ratio'][0]:.3f} "
                 f"{_ci(v['median_ratio'][1], v['median_ratio'][2], 3)}, Wilcoxon p = "
                 f"{v['wilcoxon_p']:.3g} ({v['n']} paired runs)" for k, v in paired.items()]
        notes.append("Medians with 95 % percentile-bootstrap intervals; lost: final error "
                     f"> {LOST_M:.0f} m, Wilson 95 % interval; cover: fraction of ticks after "
                     "the fifth whose truth lies in the 95 % ellipse, mean over runs; est ms: "
                     "estimation wall ms per tick, median.")
        write_markdown(out_dir / "table.md", f"{self.title}", [
            "estimator", "runs", "RMSE median (m)", "final error median (m)", "lost",
            "95 % ellipse cover", "est ms"], rows, notes)
        write_csv(out_dir / "runs.csv", ["method", "run", "rmse_m", "final_error_m",
                                         "last_error_m", "cover95", "est_ms_median"],
                  [[m, r["index"], r["rmse_m"], r["final_error_m"], r["last_error_m"],
                    r["cover95"], r["est_ms_median"]] for m in ok for r in ok[m]])
        return {"methods": methods, "paired": paired}
