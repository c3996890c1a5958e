"""The paper's method against every baseline of issue 18, on paired runs (``gcs-loc experiment
baselines``; ``make results`` runs it on the held-back seeds).

Every run flies the experiment's mission (default ``missions/paper.yaml``) in lockstep through the
one tick core; each method only changes the mission's ``predictor.method``, ``planner.kind`` and
``estimator.method`` (so every method is also a mission a user can fly):

============== ============ ============ ==================================================
method         predictor    planner      estimator
============== ============ ============ ==================================================
ours           nn           mpc (HPSO)   the mission's (particle filter)
imm            imm          mpc          the mission's — IMM-driven MPC
mpc-cv         cv           mpc          the mission's — MPC + constant-velocity prediction
mpc-last-fix   last-fix     mpc          the mission's — MPC without prediction
ring           last-fix     ring         the mission's — no prediction, no optimisation
ml-kalman      nn           mpc          ml-kalman — the earlier ML fix + CV Kalman
imm-ekf        imm          mpc          ml-imm — the paper's IMM-EKF localiser and predictor
============== ============ ============ ==================================================

Common random numbers: run i of every method sees the same emitter path, RSS noise and start.
Statistics (:mod:`gcs_loc.experiments.stats`): medians with percentile-bootstrap intervals, the
paired ratio of medians ``ours / method`` with a bootstrap interval over run indices, the
Wilcoxon signed-rank p of the per-run differences, lost-run rates (final error > ``LOST_M``)
with Wilson intervals, CEP50/CEP95 of the final errors over runs, and the time after which the
error stays below 100 m.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from gcs_loc.experiments.base import Experiment, ExperimentOptions, RunTask
from gcs_loc.experiments.definitions.estimators import LOST_M, _ci
from gcs_loc.experiments.definitions.missions import load_experiment_mission
from gcs_loc.experiments.records import (
    accuracy_summary,
    column,
    common_runs,
    finished_runs,
    paired_comparison,
)
from gcs_loc.experiments.report import plot_bands, write_csv, write_markdown
from gcs_loc.experiments.stats import (
    paired_median_diff_ci,
)

__all__ = ["BaselineComparison", "METHODS", "PAIRS", "LABELS", "CONVERGED_M", "time_below_s",
           "mission_for"]

#: method -> (predictor.method, planner.kind, estimator.method or None: the mission's)
METHODS: dict[str, tuple[str, str, str | None]] = {
    "ours": ("nn", "mpc", None),
    "imm": ("imm", "mpc", None),
    "mpc-cv": ("cv", "mpc", None),
    "mpc-last-fix": ("last-fix", "mpc", None),
    "ring": ("last-fix", "ring", None),
    "ml-kalman": ("nn", "mpc", "ml-kalman"),
    "imm-ekf": ("imm", "mpc", "ml-imm"),
}

LABELS = {
    "ours": "ours: CNN+RNN + HPSO MPC, particle filter",
    "imm": "IMM predictor + MPC",
    "mpc-cv": "CV predictor + MPC",
    "mpc-last-fix": "last fix (no prediction) + MPC",
    "ring": "static ring (no prediction, no optimisation)",
    "ml-kalman": "CNN+RNN + MPC, ML fix + CV Kalman",
    "imm-ekf": "IMM-EKF localiser + IMM + MPC (paper's comparator)",
}

#: paired comparisons (a, b): ratio a / b; ours against every baseline, then what prediction
#: adds without ours' networks (CV vs none) and what optimisation adds without prediction
PAIRS: tuple[tuple[str, str], ...] = (
    *(("ours", m) for m in METHODS if m != "ours"),
    ("mpc-cv", "mpc-last-fix"), ("mpc-last-fix", "ring"))

#: "converged": the error stays below this from some tick on (m)
CONVERGED_M = 100.0


def mission_for(options: ExperimentOptions, method: str):
    """The experiment's mission with ``method``'s predictor, planner kind and estimator."""
    predictor, kind, estimator = METHODS[method]
    mission = load_experiment_mission(options)
    upd: dict[str, Any] = {
        "predictor": mission.predictor.model_copy(update={"method": predictor}),
        "planner": mission.planner.model_copy(update={"kind": kind}),
    }
    if estimator is not None:
        upd["estimator"] = mission.estimator.model_copy(update={"method": estimator})
    return mission.model_copy(update=upd)


def time_below_s(t_s: np.ndarray, err_m: np.ndarray, level_m: float = CONVERGED_M) -> float:
    """Time (s) of the first tick from which every error is below ``level_m``; NaN when the last
    tick's error is not (never converged). Ticks without an estimate count as above."""
    e = np.where(np.isfinite(err_m), err_m, np.inf)
    above = np.flatnonzero(~(e < level_m))
    if e.size == 0 or above.size and above[-1] == e.size - 1:
        return math.nan
    return float(t_s[above[-1] + 1] if above.size else t_s[0])


class BaselineComparison(Experiment):
    """The method against the baselines on paired runs (module docstring)."""

    name = "baselines"
    version = 1
    title = "The method against the baselines (paired runs)"
    methods = tuple(METHODS)
    default_runs = 30
    common_random_numbers = True

    def preflight(self, options: ExperimentOptions) -> None:
        from gcs_loc.prediction import build_predictor

        for m in self.methods:
            build_predictor(mission_for(options, m).predictor)  # weights: fail before any run

    def run(self, task: RunTask) -> dict[str, Any]:
        from gcs_loc.experiments.lockstep import fly_or_fail

        rec = fly_or_fail(mission_for(task.options, task.method), task)
        if "failed" in rec:
            return rec
        err = np.asarray(rec["err_m"], dtype=np.float64)
        t_s = np.asarray(rec["t_s"], dtype=np.float64)
        return {
            "method": task.method, "index": task.index,
            "rmse_m": rec["rmse_m"], "final_error_m": rec["final_error_m"],
            "time_below_100m_s": time_below_s(t_s, err),
            "min_separation_m": rec["min_separation_m"],
            "time_per_point_s": rec["time_per_point_s"],
            "est_ms_median": float(np.median(rec["est_ms"])),
            "predict_ms_median": float(np.nanmedian(rec["predict_ms"]))
            if np.any(np.isfinite(rec["predict_ms"])) else math.nan,
            "plan_ms_median": float(np.nanmedian(rec["plan_ms"]))
            if np.any(np.isfinite(rec["plan_ms"])) else math.nan,
            "holds": rec["holds"], "err_m": err.tolist(), "t_s": t_s.tolist(),
        }

    # -- outputs ---------------------------------------------------------------------------
    def aggregate(self, records: dict[str, list[dict[str, Any]]], out_dir: Path,
                  options: ExperimentOptions) -> dict[str, Any]:
        out_dir = Path(out_dir)
        rng = np.random.default_rng(20261221)
        ok = finished_runs(records)

        def col(m: str, key: str) -> np.ndarray:
            return column(ok.get(m, []), key)

        methods: dict[str, Any] = {}
        for m in self.methods:
            if m not in ok:
                continue
            fin = col(m, "final_error_m")
            tb = col(m, "time_below_100m_s")
            conv = np.isfinite(tb)
            methods[m] = {
                **accuracy_summary(ok[m], len(records.get(m, [])), rng, LOST_M),
                "cep50_m": float(np.percentile(fin, 50)) if fin.size else math.nan,
                "cep95_m": float(np.percentile(fin, 95)) if fin.size else math.nan,
                "converged_runs": int(conv.sum()),
                "time_below_100m_median_s": float(np.median(tb[conv])) if conv.any()
                else math.nan,
                "min_separation_min_m": float(np.nanmin(col(m, "min_separation_m")))
                if np.any(np.isfinite(col(m, "min_separation_m"))) else math.nan,
                "time_per_point_median_s": float(np.nanmedian(col(m, "time_per_point_s")))
                if np.any(np.isfinite(col(m, "time_per_point_s"))) else math.nan,
            }
        paired: dict[str, Any] = {}
        for a, b in PAIRS:
            for key in ("rmse_m", "final_error_m"):
                got = paired_comparison(ok, a, b, key, rng)
                if got is None:
                    continue
                x, y = common_runs(ok[a], ok[b], key)
                paired[f"{a}/{b} {key}"] = {
                    **got, "median_diff_m": paired_median_diff_ci(x, y, rng),
                    "first_better_runs": int(np.count_nonzero(x < y))}
        self._write(ok, methods, paired, out_dir)
        return {"methods": methods, "paired": paired, "lost_m": LOST_M,
                "converged_m": CONVERGED_M}

    def _write(self, ok, methods, paired, out_dir: Path) -> None:
        rows = []
        for m, s in methods.items():
            r, f, lost = s["rmse_median_m"], s["final_error_median_m"], s["lost"]
            tb = s["time_below_100m_median_s"]
            rows.append([
                f"`{m}`: {LABELS[m]}", str(s["n"]), f"{r[0]:.1f} {_ci(r[1], r[2], 1)}",
                f"{f[0]:.1f} {_ci(f[1], f[2], 1)}", f"{s['cep50_m']:.1f} / {s['cep95_m']:.1f}",
                f"{lost[0]}/{s['n']} {_ci(lost[1], lost[2], 2)}",
                (f"{tb / 60.0:.1f} ({s['converged_runs']}/{s['n']})" if math.isfinite(tb)
                 else f"— (0/{s['n']})"),
                f"{s['min_separation_min_m']:.1f}", f"{1e3 * s['time_per_point_median_s']:.0f}"])
        notes = ["Medians with 95 % percentile-bootstrap intervals over runs; CEP50/95: the 50th "
                 "and 95th percentile of the runs' final errors; lost: final error > "
                 f"{LOST_M:.0f} m, Wilson 95 % interval; below {CONVERGED_M:.0f} m: median time "
                 "(min) after which the error stays below it, over the runs that get there (how "
                 "many in brackets); ms / tick: estimation + prediction + planning, median."]
        prow = []
        for k, v in paired.items():
            ratio, diff = v["median_ratio"], v["median_diff_m"]
            p = v["wilcoxon_p"]
            pair, key = k.split(" ")
            prow.append([f"{pair.replace('/', ' vs ')}: {key}", str(v["n"]),
                         f"{ratio[0]:.3f} {_ci(ratio[1], ratio[2], 3)}",
                         f"{diff[0]:.1f} {_ci(diff[1], diff[2], 1)}",
                         f"{p:.3g}" if math.isfinite(p) else "—",
                         f"{v['first_better_runs']}/{v['n']}"])
        write_markdown(out_dir / "table.md", self.title, [
            "method", "runs", "RMSE median (m)", "final error median (m)", "CEP50 / CEP95 (m)",
            "lost", "below 100 m after (min)", "min separation (m)", "ms / tick"], rows, notes)
        write_markdown(out_dir / "paired.md", "Paired comparisons (same runs): a vs b", [
            "a vs b: figure", "pairs", "median ratio a / b", "median paired difference a − b (m)",
            "Wilcoxon p", "a better"], prow,
            ["Ratio < 1 and difference < 0: a is better. Intervals: bootstrap over run "
             "indices (pairs kept together); p: two-sided Wilcoxon signed-rank test of the "
             "per-run differences."])
        write_csv(out_dir / "runs.csv", ["method", "run", "rmse_m", "final_error_m",
                                         "time_below_100m_s", "min_separation_m",
                                         "time_per_point_s"],
                  [[m, r["index"], *(math.nan if r[k] is None else r[k] for k in (
                      "rmse_m", "final_error_m", "time_below_100m_s", "min_separation_m",
                      "time_per_point_s"))]
                   for m in ok for r in ok[m]])
        series = {}
        t_min = None
        for m, recs in ok.items():
            if not recs:
                continue
            t = max(len(r["err_m"]) for r in recs)
            err = np.full((len(recs), t), np.nan)
            for i, r in enumerate(recs):
                err[i, : len(r["err_m"])] = np.asarray(r["err_m"], dtype=np.float64)
            if t_min is None or len(t_min) < t:
                t_min = np.asarray(max(recs, key=lambda r: len(r["t_s"]))["t_s"]) / 60.0
            with np.errstate(all="ignore"):
                q = np.nanpercentile(err, [50, 25, 75], axis=0)
            series[m] = (q[0], q[1], q[2])
        if series and t_min is not None and t_min.size:
            n = max(len(v) for v in ok.values())
            plot_bands(out_dir / "error_over_time_median.png", t_min,
                       {k: tuple(a[: t_min.size] for a in v) for k, v in series.items()},
                       "time (min)", "localisation error (m)",
                       f"{self.title}: median over {n} runs, interquartile band", logy=True)
