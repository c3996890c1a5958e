"""Full-loop experiments on the paper mission: Fig. 13 (pipelines), Fig. 14 (optimisers), Tables 2–3.

Every run flies ``missions/paper.yaml`` (or ``ExperimentOptions.mission``) in lockstep
(:func:`gcs_loc.experiments.lockstep.fly_lockstep`) with one method's predictor and planner:

* ``fig13``: ``ours`` (CNN+RNN predictor + time-period hierarchical PSO), ``imm`` (IMM-EKF
  predictor + the same planner: IMM-driven planning), ``static`` (no prediction, fly to the ideal
  static geometry around the current estimate: :mod:`gcs_loc.experiments.baselines`);
* ``fig14``: the CNN+RNN predictor with each optimiser ``hpso`` (ours), ``pso``, ``ipso`` ([31]),
  ``hpso8020`` ([32]);
* ``tables``: the timing of Tables 2–3 (and errors) from the runs of ``fig13`` and ``fig14``, with
  the same seeds (their stored runs are reused when present).

Every method runs the same estimator (the mission's: the particle filter by default since
protocol 3, the ML fix per tick + CV Kalman tracker before), so the comparison isolates
prediction and planning.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gcs_loc.errors import InputError
from gcs_loc.experiments.base import Experiment, ExperimentOptions, RunTask, repo_root
from gcs_loc.experiments.report import (
    band,
    ci_text,
    mean_ci95,
    plot_bands,
    write_csv,
    write_markdown,
)

__all__ = ["MissionExperiment", "Fig13Pipelines", "Fig14Optimisers", "TablesTiming",
           "MISSION_PROTOCOL", "METHODS", "load_experiment_mission"]

#: version shared by fig13, fig14 and tables (their runs are interchangeable): bump on change
#: (3: the default estimator is the particle filter)
MISSION_PROTOCOL = 3

#: a run whose final error (mean of the last 10 ticks) exceeds this has lost the emitter
DIVERGED_M = 1000.0

#: method -> (predictor, optimiser or None, planner kind)
METHODS: dict[str, tuple[str, str | None, str]] = {
    "ours": ("nn", "hpso", "mpc"),
    "imm": ("imm", "hpso", "mpc"),
    "static": ("static", None, "static"),
    "hpso": ("nn", "hpso", "mpc"),
    "pso": ("nn", "pso", "mpc"),
    "ipso": ("nn", "ipso", "mpc"),
    "hpso8020": ("nn", "hpso8020", "mpc"),
}

LABELS = {
    "ours": "ours (CNN+RNN + HPSO)", "imm": "IMM-EKF + HPSO", "static": "static geometry [30]",
    "hpso": "time-period HPSO (ours)", "pso": "PSO", "ipso": "IPSO [31]",
    "hpso8020": "HPSO 80/20 [32]",
}


def load_experiment_mission(options: ExperimentOptions, method: str | None = None):
    """The mission of a run: the file, then the options' and the method's overrides."""
    from gcs_loc.errors import MissionError
    from gcs_loc.mission import load_mission

    path = Path(options.mission) if options.mission else repo_root() / "missions" / "paper.yaml"
    try:
        mission = load_mission(path)
    except MissionError as exc:
        raise InputError(f"experiment mission {path}: {exc}") from exc
    p = mission.planner
    upd: dict[str, Any] = {}
    if options.particles is not None:
        upd["particles"] = int(options.particles)
        upd["groups"] = min(p.groups, int(options.particles))
    if options.iterations is not None:
        upd["iterations"] = int(options.iterations)
    pred_upd: dict[str, Any] = {}
    if options.weights is not None:
        pred_upd["weights"] = str(options.weights)
    if method is not None:
        predictor, optimiser, _ = METHODS[method]
        if optimiser is not None:
            upd["optimizer"] = optimiser
        if predictor != "static":
            pred_upd["method"] = predictor
    return mission.model_copy(update={
        "planner": p.model_copy(update=upd),
        "predictor": mission.predictor.model_copy(update=pred_upd),
    })


def build_method(mission, method: str) -> tuple[Any, Any]:
    """(predictor, planner) of ``method`` for ``mission`` (already carrying its overrides)."""
    _, _, kind = METHODS[method]
    if kind == "static":
        from gcs_loc.experiments.baselines import (
            CurrentEstimatePredictor,
            StaticGeometryPlanner,
            ideal_radius_m,
        )

        alt = float(np.mean([v.altitude_m for v in mission.vehicles]))
        planner = StaticGeometryPlanner(mission.constraints, mission.planner.tick_s,
                                        mission.planner.horizon,
                                        ideal_radius_m(alt, mission.emitter.alpha))
        return CurrentEstimatePredictor(), planner
    from gcs_loc.assembly import build_planner
    from gcs_loc.prediction import build_predictor

    return build_predictor(mission.predictor), build_planner(mission)


class MissionExperiment(Experiment):
    """A comparison of methods flown over the whole mission (see module doc)."""

    version = MISSION_PROTOCOL
    default_runs = 30
    ylabel = "localisation error (m)"

    def preflight(self, options: ExperimentOptions) -> None:
        for m in self.methods:
            mission = load_experiment_mission(options, m)
            build_method(mission, m)  # weights, optimiser names: fail before any run

    def run(self, task: RunTask) -> dict[str, Any]:
        from gcs_loc.experiments.lockstep import fly_or_fail

        mission = load_experiment_mission(task.options, task.method)
        stages = build_method(mission, task.method)
        rec = fly_or_fail(mission, task, lambda: stages)
        if "failed" in rec:
            return rec
        rec["method"] = task.method
        rec["index"] = task.index
        return rec

    # -- outputs ---------------------------------------------------------------------------
    def _errors(self, records: list[dict[str, Any]]) -> np.ndarray:
        t = max((len(r["err_m"]) for r in records), default=0)
        out = np.full((len(records), t), np.nan)
        for i, r in enumerate(records):
            e = np.asarray(r["err_m"], dtype=np.float64)
            out[i, : e.size] = e
        return out

    def method_summary(self, recs: list[dict[str, Any]]) -> dict[str, Any]:
        def col(key: str) -> np.ndarray:
            return np.array([r.get(key) for r in recs], dtype=np.float64)

        rmse, rlo, rhi = mean_ci95(col("rmse_m"))
        fin, flo, fhi = mean_ci95(col("final_error_m"))
        fe = col("final_error_m")
        fe_ok = fe[np.isfinite(fe)]
        tpp = mean_ci95(col("time_per_point_s"))
        tot = mean_ci95(col("total_time_s"))
        return {
            "rmse_mean_m": rmse, "rmse_ci95_m": [rlo, rhi],
            "final_error_mean_m": fin, "final_error_ci95_m": [flo, fhi],
            "rmse_median_m": _median(col("rmse_m")),
            "final_error_median_m": _median(fe),
            "final_error_iqr_m": [_pct(fe, 25), _pct(fe, 75)],
            "diverged_runs": int(np.count_nonzero(fe_ok > DIVERGED_M)),
            "time_per_point_s": tpp[0], "time_per_point_ci95_s": [tpp[1], tpp[2]],
            "total_time_mean_s": tot[0], "total_time_ci95_s": [tot[1], tot[2]],
            "crlb_rmse_mean_m": mean_ci95(col("crlb_rmse_m_mean"))[0],
            "holds_mean": mean_ci95(col("holds"))[0],
            "min_separation_min_m": float(np.nanmin(col("min_separation_m")))
            if np.any(np.isfinite(col("min_separation_m"))) else float("nan"),
            "n": len(recs),
        }

    def aggregate(self, records, out_dir: Path, options: ExperimentOptions) -> dict[str, Any]:
        ok = {m: [r for r in recs if "failed" not in r] for m, recs in records.items()}
        methods = {}
        for m, recs in records.items():
            bad = [r for r in recs if "failed" in r]
            methods[m] = self.method_summary(ok[m])
            methods[m]["failed_runs"] = len(bad)
            if bad:
                methods[m]["failure"] = bad[0]["failed"]
        self.write_outputs(ok, methods, out_dir, options)
        return {"methods": methods}

    def write_outputs(self, records, methods, out_dir: Path, options: ExperimentOptions) -> None:
        out_dir = Path(out_dir)
        first = max(records.values(), key=len)
        t_min = np.asarray(first[0]["t_s"], dtype=np.float64) / 60.0 if first else np.zeros(0)
        series = {}
        header = ["t_min"]
        cols = [t_min]
        for m, recs in records.items():
            err = np.full((len(recs), t_min.size), np.nan)
            e = self._errors(recs)[:, : t_min.size]
            err[:, : e.shape[1]] = e
            mean, lo, hi = band(err) if recs else (np.full(t_min.size, np.nan),) * 3
            series[LABELS.get(m, m)] = (mean, lo, hi)
            header += [f"{m}_mean_m", f"{m}_ci95_lo_m", f"{m}_ci95_hi_m"]
            cols += [mean, lo, hi]
        write_csv(out_dir / "error_over_time.csv", header, np.column_stack(cols).tolist())
        mission = load_experiment_mission(options)
        marks = []
        if mission.scenario is not None:
            acc = 0.0
            for seg in mission.scenario.segments[:-1]:
                acc += seg.duration_s
                marks.append(acc / 60.0)
        n = len(first)
        plot_bands(out_dir / "error_over_time.png", t_min, series, "time (min)", self.ylabel,
                   f"{self.title}: mean over {n} runs, 95 % band", logy=True, marks=marks)
        med = {}
        for m, recs in records.items():
            err = np.full((len(recs), t_min.size), np.nan)
            e = self._errors(recs)[:, : t_min.size]
            err[:, : e.shape[1]] = e
            if recs and t_min.size:
                q = np.nanpercentile(err, [50, 25, 75], axis=0)
                med[LABELS.get(m, m)] = (q[0], q[1], q[2])
        if med:
            plot_bands(out_dir / "error_over_time_median.png", t_min, med, "time (min)",
                       self.ylabel, f"{self.title}: median over {n} runs, interquartile band",
                       logy=True, marks=marks)
        run_rows = []
        for m, recs in records.items():
            for r in recs:
                run_rows.append([m, r.get("index"), r.get("rmse_m"), r.get("final_error_m"),
                                 r.get("crlb_rmse_m_mean"), r.get("time_per_point_s"),
                                 r.get("total_time_s"), r.get("holds"),
                                 r.get("min_separation_m"), r.get("max_speed_mps")])
        write_csv(out_dir / "runs.csv",
                  ["method", "run", "rmse_m", "final_error_m", "crlb_rmse_m", "time_per_point_s",
                   "total_time_s", "holds", "min_separation_m", "max_speed_mps"],
                  [[_f(v) for v in row] for row in run_rows])
        rows = []
        for m, s in methods.items():
            rows.append([LABELS.get(m, m), f"{s['rmse_mean_m']:.1f}",
                         ci_text(*s["rmse_ci95_m"]),
                         f"{s['rmse_median_m']:.1f}",
                         f"{s['final_error_mean_m']:.1f}",
                         ci_text(*s["final_error_ci95_m"]),
                         f"{s['final_error_median_m']:.1f}",
                         f"{s['diverged_runs']}/{s['n']}",
                         f"{s['crlb_rmse_mean_m']:.1f}", f"{s['time_per_point_s']:.3f}",
                         f"{s['total_time_mean_s']:.1f}"])
        write_markdown(out_dir / "table.md", f"{self.title} ({n} runs per method)",
                       ["method", "RMSE (m)", "95 % CI", "median", "final error (m)", "95 % CI",
                        "median", f"lost (> {DIVERGED_M:.0f} m)", "CRLB (m)", "s / point",
                        "total s"], rows,
                       ["RMSE: over the ticks after the first fix, per run, then the mean over "
                        "runs; final error: mean of the last 10 ticks; CRLB: sqrt(trace) of the "
                        "flown geometry; time: estimation + prediction + planning per tick."])


def _median(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else float("nan")


def _pct(x: np.ndarray, q: float) -> float:
    x = x[np.isfinite(x)]
    return float(np.percentile(x, q)) if x.size else float("nan")


def _f(v: Any) -> Any:
    return float("nan") if v is None else v


class Fig13Pipelines(MissionExperiment):
    """Fig. 13: our pipeline vs IMM-driven planning vs the static-geometry baseline."""

    name = "fig13"
    title = "Fig. 13 localisation error: pipelines"
    methods = ("ours", "imm", "static")


class Fig14Optimisers(MissionExperiment):
    """Fig. 14: the four optimisers inside the full loop (CNN+RNN predictor)."""

    name = "fig14"
    title = "Fig. 14 localisation error: optimisers"
    methods = ("hpso", "pso", "ipso", "hpso8020")


#: the paper's Tables 2 and 3 (seconds, MATLAB on an i7-10750H)
PAPER_TABLES = {
    "table2": {"ours": (163.26, 2.71), "imm": (205.81, 3.43), "static": (732.42, 12.21)},
    "table3": {"ours": (163.26, 2.71), "ipso": (116.46, 1.94), "hpso8020": (164.47, 2.71)},
}


class TablesTiming(MissionExperiment):
    """Tables 2–3: total and per-point time of each pipeline and optimiser (and their errors)."""

    name = "tables"
    title = "Tables 2-3 time consumption"
    methods = ("ours", "imm", "static", "pso", "ipso", "hpso8020")

    def seed_source(self, method: str) -> str | None:
        return "fig13" if method in Fig13Pipelines.methods else "fig14"

    def write_outputs(self, records, methods, out_dir: Path, options: ExperimentOptions) -> None:
        out_dir = Path(out_dir)
        n = max(len(r) for r in records.values())
        rows = []
        for table, cols in (("table2", ("ours", "imm", "static")),
                            ("table3", ("ours", "ipso", "hpso8020", "pso"))):
            for m in cols:
                s = methods[m]
                paper = PAPER_TABLES[table].get(m)
                rows.append([table, m, s["total_time_mean_s"], s["total_time_ci95_s"][0],
                             s["total_time_ci95_s"][1], s["time_per_point_s"],
                             s["time_per_point_ci95_s"][0], s["time_per_point_ci95_s"][1],
                             s["rmse_mean_m"], s["final_error_mean_m"],
                             paper[0] if paper else float("nan"),
                             paper[1] if paper else float("nan")])
        write_csv(out_dir / "tables.csv",
                  ["table", "method", "total_time_mean_s", "total_ci95_lo_s", "total_ci95_hi_s",
                   "time_per_point_s", "per_point_ci95_lo_s", "per_point_ci95_hi_s",
                   "rmse_mean_m", "final_error_mean_m", "paper_total_s", "paper_per_point_s"],
                  rows)
        md = []
        for r in rows:
            paper = "—" if not np.isfinite(r[10]) else f"{r[10]:.2f} / {r[11]:.2f}"
            md.append([r[0].replace("table", "Table "), LABELS.get(r[1], r[1]),
                       f"{r[2]:.2f} [{r[3]:.2f}, {r[4]:.2f}]",
                       f"{r[5]:.4f} [{r[6]:.4f}, {r[7]:.4f}]", f"{r[8]:.1f}", paper])
        write_markdown(out_dir / "table.md", f"Tables 2-3: time consumption ({n} runs per method)",
                       ["table", "method", "total time (s), 95 % CI", "time per point (s), 95 % CI",
                        "RMSE (m)", "paper total / per point (s)"], md,
                       ["Times: wall seconds of estimation + prediction + planning per tick on "
                        "one core of this machine (Python/numba); the paper's are MATLAB on an "
                        "i7-10750H, so only ratios between methods compare."])
        series = {}
        for m, recs in records.items():
            if not recs:
                continue
            t = max(len(r["plan_ms"]) for r in recs)
            per = np.full((len(recs), t), np.nan)
            for i, r in enumerate(recs):
                est = np.asarray(r["est_ms"], dtype=np.float64)
                pre = np.nan_to_num(np.asarray(r["predict_ms"], dtype=np.float64))
                pl = np.asarray(r["plan_ms"], dtype=np.float64)
                per[i, : pl.size] = (est + pre + pl) / 1e3
            series[LABELS.get(m, m)] = band(per)
        t_min = np.asarray(max(records.values(), key=len)[0]["t_s"], dtype=np.float64) / 60.0
        plot_bands(out_dir / "time_per_point.png", t_min, series, "time (min)",
                   "time per point (s)", f"Tables 2-3: time per point, mean over {n} runs, 95 % band",
                   logy=True)
