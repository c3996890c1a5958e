"""Is the covariance the mode CNNs read in flight calibrated, and how much does it matter?

Two measurements (``docs/prediction.md``, "Telling the 12-fix CNN the fixes' covariances"):

1. **In flight.** The paper mission flown in lockstep (fig13's "ours": CNN+RNN + HPSO, the
   service's estimator and tracker) for ``--runs`` seeds; every tick the ``(fix, covariance)``
   the predictor is given — the tracker's ``pos_m`` and ``pos_cov_m2`` — is compared with the
   emitter's true position: normalised estimation error squared ``NEES = eᵀ C⁻¹ e`` (a
   calibrated 2-D Gaussian: mean 2, median 1.39, 10 % above 4.61) and error / RMS sd, by how
   many fixes the window held (1–5: CV fallback, 6–11: the 6-fix member, >= 12: the 12-fix one);
   and the same NEES for the raw ML fixes the tracker accepted (their CRLB, at the fix's
   epoch), by estimation tick.
2. **The cause, in the core alone.** The localiser treats the emitter as static within a
   tick. The same NEES for ML fixes of an emitter moving at 1.5 m/s through a 60 s tick while
   5 drones on an arc 300 / 800 m away follow it at 0 / 1.5 / 3 m/s, fitted as they are and
   with the drones' positions moved into the emitter's frame (its true velocity).
3. **Sensitivity.** Mode accuracy of the shipped members on validation windows (3,600 of each
   set from ``default_rng(999)``, as ``bench_cnn_ensemble``'s V1; never the evaluation seeds)
   given no covariance, the true one, and the true one scaled by 0.35, 0.5 and 2 (0.35 ≈ the
   over-confidence measured in 1.).

``python -m benchmarks.bench_cov_calibration [--runs N]`` (default 6 runs, ≈ 1 min); writes
``benchmarks/results/cov_calibration.json``.
"""

from __future__ import annotations

import argparse
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import write_result  # noqa: E402
from gcs_loc.prediction.evaluation import CHI2_2DOF_90  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCALES = (("none", None), ("true", 1.0), ("x0.35", 0.35), ("x0.5", 0.5), ("x2", 2.0))


@contextmanager
def _recording_fixes(out: list):
    """Record every tick's (batch, estimate) made by any EstimationPipeline (one-off
    instrumentation of this benchmark: the lockstep builds its pipeline inside)."""
    from gcs_loc.estimation.pipeline import EstimationPipeline

    inner = EstimationPipeline.estimate

    def estimate(self, batch):
        est = inner(self, batch)
        out.append((batch, est))
        return est

    EstimationPipeline.estimate = estimate
    try:
        yield
    finally:
        EstimationPipeline.estimate = inner


def _nees(e: np.ndarray, cov: np.ndarray) -> float:
    return float(e @ np.linalg.solve(cov, e))


def _nees_stats(nees: np.ndarray) -> dict:
    """Mean, median and share above the 90 % bound of NEES values (calibrated 2-D: 2, 1.39,
    0.10)."""
    return {"nees_mean": float(nees.mean()), "nees_median": float(np.median(nees)),
            "above_90": float(np.mean(nees > CHI2_2DOF_90))}


def _in_flight(runs: int) -> dict:
    """NEES of the tracker's covariance (what the predictor gets) and of the raw ML fixes'
    (the CRLB the tracker is fed) over ``runs`` lockstep flights of the paper mission."""
    from gcs_loc.experiments.definitions.missions import build_method
    from gcs_loc.experiments.lockstep import LockstepWorld, fly_lockstep
    from gcs_loc.mission import load_mission

    mission = load_mission(ROOT / "missions" / "paper.yaml")
    samples = []  # (fixes in the window, NEES, error / RMS sd)
    fix_nees = []  # (tick index, NEES of the tick's accepted ML fix at its epoch)
    for seed in range(runs):
        predictor, planner = build_method(mission, "ours")
        given: list[tuple[np.ndarray, np.ndarray, int]] = []
        inner = predictor.predict_samples

        def recording(fixes, dt_s, horizon, k, rng, cov_m2=None, _inner=inner, _given=given):
            _given.append((np.asarray(fixes)[-1].copy(), np.asarray(cov_m2)[-1].copy(),
                           len(fixes)))
            return _inner(fixes, dt_s, horizon, k, rng, cov_m2=cov_m2)

        predictor.predict_samples = recording
        ticks: list = []
        with _recording_fixes(ticks):
            rec = fly_lockstep(mission, predictor, planner, np.random.SeedSequence([2026, seed]))
        truth = LockstepWorld(mission, np.random.default_rng(0)).truth  # the emitter's path
        for k, (batch, est) in enumerate(ticks):
            if est.fix is not None and est.fix_used:
                e = est.fix.pos_m - truth(float(np.mean(batch.t_s)))
                fix_nees.append((k, _nees(e, est.fix.cov_m2)))
        est = np.stack([rec["est_x_m"], rec["est_y_m"]], 1)
        true = np.stack([rec["true_x_m"], rec["true_y_m"]], 1)
        for fix, cov, n in given:  # the tick whose track position is the window's last fix
            row = np.flatnonzero(np.all(np.abs(est - fix) < 1e-9, axis=1))
            if row.size != 1:
                continue
            e = fix - true[row[0]]
            samples.append((n, _nees(e, cov), float(np.hypot(*e) / np.sqrt(np.trace(cov) / 2.0))))
        print(f"run {seed}: {len(given)} predictor calls, final error "
              f"{rec['final_error_m']:.1f} m", flush=True)
    a = np.array(samples)
    rows = []
    print("\n| fixes in the window | ticks | NEES mean | NEES median | share above the 90 % "
          "bound | error / RMS sd, median |")
    print("|---|---|---|---|---|---|")
    for lo, hi in ((1, 5), (6, 11), (12, 10**6)):
        sel = (a[:, 0] >= lo) & (a[:, 0] <= hi)
        if not sel.any():
            continue
        row = {"lo": lo, "hi": hi, "ticks": int(sel.sum()), **_nees_stats(a[sel, 1]),
               "err_over_sd_median": float(np.median(a[sel, 2]))}
        rows.append(row)
        label = f"{lo}–{hi}" if hi < 10**6 else f">= {lo}"
        print(f"| {label} | {row['ticks']} | {row['nees_mean']:.2f} | {row['nees_median']:.2f} "
              f"| {row['above_90']:.2f} | {row['err_over_sd_median']:.2f} |")
    print("(calibrated: NEES mean 2, median 1.39, 10 % above the bound)")
    f = np.array(fix_nees)
    fix_rows = []
    print("\n| ML fixes the tracker accepted, ticks | fixes | NEES mean | NEES median | share "
          "above the 90 % bound |")
    print("|---|---|---|---|---|")
    for lo, hi in ((0, 20), (20, 40), (40, 10**6)):
        sel = (f[:, 0] >= lo) & (f[:, 0] < hi)
        if not sel.any():
            continue
        row = {"lo": lo, "hi": hi, "fixes": int(sel.sum()), **_nees_stats(f[sel, 1])}
        fix_rows.append(row)
        label = f"{lo}–{hi - 1}" if hi < 10**6 else f">= {lo}"
        print(f"| {label} | {row['fixes']} | {row['nees_mean']:.2f} | {row['nees_median']:.2f} "
              f"| {row['above_90']:.2f} |")
    return {"track": rows, "fixes": fix_rows}


def _moving_emitter(trials: int = 150) -> list[dict]:
    """NEES of ML fixes when the emitter moves during the tick (the localiser assumes it
    static) and the drones chase it: 5 drones on a 60° arc at 300 or 800 m from the emitter's
    tick-mean position, 100 m altitude, 60 samples each at 1 Hz; the emitter moves away from
    them at 1.5 m/s, the drones follow at 0, 1.5 or 3 m/s; the paper mission's RF model. Each
    batch is fitted as it is (static model) and with the drones' positions moved into the
    emitter's frame by its true velocity (motion-compensated)."""
    from gcs_loc.rss import LogDistanceRssModel
    from gcs_loc.rss.locate import locate

    model = LogDistanceRssModel(p0_dbm=30.0, gamma=2.5, alpha=1.0, sigma0_db=0.13)
    rng = np.random.default_rng(2026)
    t = np.arange(60.0) - 29.5
    rows = []
    print("\n| distance | drones' speed | static model: NEES median | above the bound | error "
          "median | motion-compensated: NEES median | above the bound | error median |")
    print("|---|---|---|---|---|---|---|---|")
    for dist_m in (300.0, 800.0):
        for drone_mps in (0.0, 1.5, 3.0):
            out: dict[bool, list[tuple[float, float]]] = {False: [], True: []}
            for _ in range(trials):
                c = rng.uniform(0.0, 2.0 * np.pi)
                th = c + np.deg2rad(np.linspace(-30.0, 30.0, 5))
                start = np.stack([dist_m * np.cos(th), dist_m * np.sin(th)], -1)  # (5, 2)
                away = -np.array([np.cos(c), np.sin(c)])
                emitter = t[:, None] * 1.5 * away  # (60, 2), at the origin at the mean epoch
                xy = start[None] + t[:, None, None] * drone_mps * away  # (60, 5, 2)
                uav = np.concatenate([xy, np.full((60, 5, 1), 100.0)], -1)
                rss = model.simulate(uav, emitter, rng).reshape(-1)
                for comp in (False, True):
                    u = uav.reshape(-1, 3).copy()
                    if comp:
                        u[:, :2] -= np.repeat(emitter, 5, axis=0)
                    fix = locate(rss, u, model)
                    out[comp].append((_nees(fix.pos_m, fix.cov_m2), float(np.hypot(*fix.pos_m))))
            row = {"distance_m": dist_m, "drones_mps": drone_mps}
            for comp, key in ((False, "static"), (True, "compensated")):
                a = np.array(out[comp])
                row[key] = {**_nees_stats(a[:, 0]), "error_median_m": float(np.median(a[:, 1]))}
            rows.append(row)
            st, co = row["static"], row["compensated"]
            print(f"| {dist_m:.0f} m | {drone_mps} m/s | {st['nees_median']:.2f} | "
                  f"{st['above_90']:.2f} | {st['error_median_m']:.1f} m | "
                  f"{co['nees_median']:.2f} | {co['above_90']:.2f} | "
                  f"{co['error_median_m']:.1f} m |")
    return rows


def _sensitivity() -> list[dict]:
    """Mode accuracy of the shipped members given mis-scaled covariances."""
    import torch

    from gcs_loc.prediction import default_weights_path
    from gcs_loc.prediction.data import generate_windows
    from gcs_loc.prediction.nn import NnPredictor

    torch.set_num_threads(1)
    nn = NnPredictor.from_file(default_weights_path())
    rows = []
    print("\n| validation set | " + " | ".join(name for name, _ in SCALES) + " |")
    print("|---|" + "---|" * len(SCALES))
    for noise in ("default", "mission"):
        for w in nn.windows:
            d = generate_windows(3600, np.random.default_rng(999), window=w, horizon=5,
                                 noise=noise)
            acc = {name: float(np.mean(
                nn.mode_probs(d.fixes_m, None if f is None else d.cov_m2 * f).argmax(1)
                == d.mode)) for name, f in SCALES}
            rows.append({"noise": noise, "window": w, "accuracy": acc})
            set_name = "realistic" if noise == "default" else "mission"
            print(f"| {set_name}, W = {w} | "
                  + " | ".join(f"{100 * acc[n]:.2f} %" for n, _ in SCALES) + " |")
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_cov_calibration")
    ap.add_argument("--runs", type=int, default=6)
    args = ap.parse_args(argv)
    result = {"runs": args.runs, "in_flight": _in_flight(args.runs),
              "moving_emitter": _moving_emitter(), "sensitivity": _sensitivity()}
    print(f"\nwrote {write_result('cov_calibration', result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
