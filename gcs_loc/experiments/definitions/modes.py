"""Fig. 10: motion-mode recognition, CNN vs IMM-EKF.

Per run (data shared by both methods through the seed of ``("fig10", "data", run)``):

* **trajectory** — the paper's 60-minute CV → CT → CA emitter (``missions/paper.yaml`` scenario)
  sampled once per tick (60 s), with white Gaussian fix noise of ``TRAJ_NOISE_M`` per axis (the
  paper's §6.1 data are tracks "with standard Gaussian white noise"); every window of the last
  ``W = 6`` fixes is classified and compared with the mode of its last interval; the count of
  wrong decisions is the paper's "CNN has three errors and IMM-EKF has six";
* **many** — ``windows`` held-out windows of :func:`gcs_loc.prediction.data.generate_windows`
  (random CV/CA/CT tracks, mode switches, the generator's default noise mix): the accuracy.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from gcs_loc.experiments.base import Experiment, ExperimentOptions, RunTask, seed_sequence
from gcs_loc.experiments.definitions.missions import load_experiment_mission
from gcs_loc.experiments.definitions.predictors import PREDICTOR_LABELS, build_named_predictor
from gcs_loc.experiments.report import (
    band,
    ci_text,
    mean_ci95,
    plot_bands,
    write_csv,
    write_markdown,
)

__all__ = ["Fig10ModeRecognition", "TRAJ_NOISE_M"]

TRAJ_NOISE_M = 10.0
WINDOW = 6
DEFAULT_WINDOWS = 3000
MODES = ("cv", "ca", "ct")


def paper_trajectory(options: ExperimentOptions) -> tuple[np.ndarray, np.ndarray, float]:
    """True positions (T, 2) at every tick, the mode index of the interval ending at each tick
    (T,) (the first entry repeats the second), and the tick (s)."""
    from sitl_sim import Scenario

    mission = load_experiment_mission(options)
    scen = Scenario.from_dict(mission.scenario.model_dump(exclude_defaults=True))
    dt = float(mission.planner.tick_s)
    n = mission.ticks if options.ticks is None else int(options.ticks) + WINDOW - 1
    t = np.arange(n + 1) * dt
    pos, _, _ = scen.state(t)
    mid = np.maximum(t - 0.5 * dt, 0.0)
    seg = [scen.mode_at(float(x)) for x in mid]
    mode = np.array([MODES.index(s) for s in seg], dtype=np.int64)
    return pos, mode, dt


class Fig10ModeRecognition(Experiment):
    """Fig. 10 (see module doc)."""

    name = "fig10"
    version = 1
    title = "Fig. 10 mode recognition"
    methods = ("cnn", "imm")
    default_runs = 30

    def preflight(self, options: ExperimentOptions) -> None:
        for m in self.methods:
            build_named_predictor(m, options, WINDOW)

    def run(self, task: RunTask) -> dict[str, Any]:
        from gcs_loc.prediction.data import generate_windows

        data_rng = np.random.default_rng(seed_sequence(task.experiment, "data", task.index))
        pred = build_named_predictor(task.method, task.options, WINDOW)
        truth, mode, dt = paper_trajectory(task.options)
        fixes = truth + data_rng.normal(0.0, TRAJ_NOISE_M, truth.shape)
        idx = np.arange(WINDOW - 1, truth.shape[0])
        win = np.stack([fixes[i - WINDOW + 1: i + 1] for i in idx])
        t0 = time.perf_counter()
        decided = np.asarray(pred.modes_batch(win, dt))
        t_traj = time.perf_counter() - t0
        true_traj = np.asarray(MODES)[mode[idx]]
        correct = decided == true_traj
        n = task.options.windows or DEFAULT_WINDOWS
        many = generate_windows(int(n), data_rng, window=WINDOW, horizon=1)
        t0 = time.perf_counter()
        d_many = np.asarray(pred.modes_batch(many.fixes_m, many.dt_s))
        t_many = time.perf_counter() - t0
        d_idx = np.array([MODES.index(str(s)) for s in d_many], dtype=np.int64)
        conf = np.zeros((3, 3), dtype=np.int64)
        np.add.at(conf, (many.mode, d_idx), 1)
        return {
            "method": task.method, "index": task.index,
            "traj_t_min": (idx * dt / 60.0).tolist(),
            "traj_true": true_traj.tolist(), "traj_decided": decided.tolist(),
            "traj_correct": correct.astype(int).tolist(),
            "traj_errors": int(np.count_nonzero(~correct)),
            "accuracy": float(np.mean(d_idx == many.mode)),
            "confusion": conf.tolist(),
            "time_per_point_s": float((t_traj + t_many) / (len(idx) + len(many))),
        }

    def aggregate(self, records, out_dir: Path, options: ExperimentOptions) -> dict[str, Any]:
        out_dir = Path(out_dir)
        methods: dict[str, Any] = {}
        series = {}
        first = next(iter(records.values()))[0]
        t_min = np.asarray(first["traj_t_min"], dtype=np.float64)
        header, cols = ["t_min", "true_mode"], [t_min, np.asarray(first["traj_true"])]
        run_rows = []
        for m, recs in records.items():
            acc = mean_ci95([r["accuracy"] for r in recs])
            errs = mean_ci95([r["traj_errors"] for r in recs])
            tacc = mean_ci95([np.mean(r["traj_correct"]) for r in recs])
            conf = np.sum([np.asarray(r["confusion"]) for r in recs], axis=0)
            methods[m] = {
                "accuracy_mean": acc[0], "accuracy_ci95": [acc[1], acc[2]],
                "trajectory_errors_mean": errs[0], "trajectory_errors_ci95": [errs[1], errs[2]],
                "trajectory_accuracy_mean": tacc[0],
                "confusion": conf.tolist(),
                "time_per_point_s": mean_ci95([r["time_per_point_s"] for r in recs])[0],
                "n": len(recs),
            }
            wrong = 1.0 - np.array([r["traj_correct"] for r in recs], dtype=np.float64)
            mean, lo, hi = band(wrong)
            series[PREDICTOR_LABELS[m]] = (mean, lo, hi)
            header += [f"{m}_wrong_fraction", f"{m}_ci95_lo", f"{m}_ci95_hi"]
            cols += [mean, lo, hi]
            run_rows += [[m, r["index"], r["traj_errors"], r["accuracy"]] for r in recs]
        write_csv(out_dir / "modes_over_time.csv", header, np.column_stack(cols).tolist())
        write_csv(out_dir / "runs.csv", ["method", "run", "trajectory_errors", "accuracy"],
                  run_rows)
        conf_rows = [[m, MODES[i], *methods[m]["confusion"][i]] for m in methods
                     for i in range(3)]
        write_csv(out_dir / "confusion.csv", ["method", "true_mode", *[f"decided_{x}" for x in
                                                                        MODES]], conf_rows)
        n = len(next(iter(records.values())))
        marks = [t for t, a, b in zip(t_min[1:], first["traj_true"][1:], first["traj_true"][:-1],
                                      strict=True) if a != b]
        plot_bands(out_dir / "modes_over_time.png", t_min, series, "time (min)",
                   "fraction of runs with a wrong mode", f"{self.title} on the paper trajectory: "
                   f"{n} runs, 95 % band", marks=marks)
        rows = [[PREDICTOR_LABELS[m], f"{s['accuracy_mean']:.4f}",
                 ci_text(*s["accuracy_ci95"], digits=4),
                 f"{s['trajectory_errors_mean']:.2f}",
                 ci_text(*s["trajectory_errors_ci95"], digits=2),
                 f"{s['time_per_point_s'] * 1e6:.1f}"] for m, s in methods.items()]
        n_win = len(t_min)
        write_markdown(out_dir / "table.md", f"{self.title} ({n} runs per method)",
                       ["method", "accuracy (held-out windows)", "95 % CI",
                        f"wrong decisions on the paper trajectory (of {n_win})", "95 % CI",
                        "µs / window"], rows,
                       [f"Trajectory fixes: the paper scenario with {TRAJ_NOISE_M:g} m white "
                        "noise per axis; held-out windows: the data generator's default mix."])
        return {"methods": methods}
