"""Benchmark and evaluation of target-motion prediction (issue 5).

Prints markdown tables and writes ``benchmarks/results/prediction.json``:

1. mode accuracy of the CNN vs the IMM's mode decisions on held-out windows, on two sets:
   ``realistic`` (CRLB-derived / mixed / heavy-tailed fix noise, 20 % mode switches) and ``paper``
   (the paper's §6.1 test: white Gaussian noise of 1 m, one mode per window);
2. RMSE of the point prediction per horizon step, CNN+RNN vs single RNN vs IMM vs CV;
3. calibration: fraction of true positions inside the 90 % ellipse of the K samples;
4. latency of ``predict_samples`` at K = 64 (median of repeats) with the ratio against CV.

Run: ``.venv/bin/python -m benchmarks prediction`` (defaults: 3600 windows per set, seed 2026), or
``.venv/bin/python -m benchmarks.bench_prediction --windows N --weights FILE``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from benchmarks.common import time_repeats, write_result
from gcs_loc.prediction import default_weights_path
from gcs_loc.prediction.cv import CvKalmanPredictor
from gcs_loc.prediction.data import TrajectoryBatch, generate_windows
from gcs_loc.prediction.evaluation import evaluate_predictor, noise_to_step
from gcs_loc.prediction.imm import ImmPredictor
from gcs_loc.prediction.nn import NnPredictor


def _paper_set(n: int, rng: np.random.Generator, horizon: int) -> TrajectoryBatch:
    """The paper's test: one motion state per window, white Gaussian noise of 1 m per axis."""
    d = generate_windows(n, rng, horizon=horizon, noise="none", switch_prob=0.0)
    fixes = d.truth_m + rng.standard_normal(d.truth_m.shape)
    cov = np.broadcast_to(np.eye(2), d.cov_m2.shape).copy()
    return TrajectoryBatch(fixes, cov, d.truth_m, d.future_m, d.dt_s, d.mode, d.switched)


def _by_noise(data: TrajectoryBatch, scores: dict) -> list[dict]:
    """Mode accuracy of CNN and IMM by noise-to-step ratio (windows without a switch)."""
    ratio = noise_to_step(data)
    edges = [0.0, 0.05, 0.1, 0.2, 0.4, np.inf]
    rows = []
    print("\n#### mode accuracy by fix noise / step per tick (windows without a mode switch)\n")
    print("| noise / step | windows | CNN | IMM |")
    print("|---|---|---|---|")
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (ratio >= lo) & (ratio < hi) & ~data.switched
        cnn = float(np.mean(scores["CNN+RNN (nn)"].decisions[sel] == data.mode[sel]))
        imm = float(np.mean(scores["IMM"].decisions[sel] == data.mode[sel]))
        rows.append({"lo": lo, "hi": hi, "windows": int(sel.sum()), "cnn": cnn, "imm": imm})
        print(f"| {lo:.2f}–{hi:.2f} | {sel.sum()} | {100 * cnn:.1f} % | {100 * imm:.1f} % |")
    sw = data.switched
    cnn = float(np.mean(scores["CNN+RNN (nn)"].decisions[sw] == data.mode[sw]))
    imm = float(np.mean(scores["IMM"].decisions[sw] == data.mode[sw]))
    print(f"| (mode switch in window/horizon) | {sw.sum()} | {100 * cnn:.1f} % | {100 * imm:.1f} % |")
    rows.append({"switched": True, "windows": int(sw.sum()), "cnn": cnn, "imm": imm})
    return rows


def _latency_ms(pred, fixes, cov, k: int, repeats: int) -> float:
    rng = np.random.default_rng(0)
    times = time_repeats(lambda: pred.predict_samples(fixes, 60.0, 5, k, rng, cov_m2=cov), repeats)
    return 1e3 * float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=3600)
    ap.add_argument("--horizon", type=int, default=5)
    ap.add_argument("--k", type=int, default=64)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--weights", type=Path, default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)

    weights = args.weights or default_weights_path()
    nn = NnPredictor.from_file(weights)
    methods = {
        "CNN+RNN (nn)": nn,
        "single RNN": NnPredictor.from_file(weights, single=True),
        "IMM": ImmPredictor(),
        "CV Kalman": CvKalmanPredictor(),
    }
    rng = np.random.default_rng(args.seed)
    sets = {
        "realistic": generate_windows(args.windows, rng, horizon=args.horizon),
        "paper": _paper_set(args.windows, rng, args.horizon),
    }
    result: dict = {"windows": args.windows, "k": args.k, "horizon": args.horizon,
                    "seed": args.seed, "weights": str(weights), "sets": {}}
    for set_name, data in sets.items():
        scores = {
            name: evaluate_predictor(name, p, data, args.horizon, args.k, rng)
            for name, p in methods.items()
        }
        result["sets"][set_name] = {
            name: {
                "mode_accuracy": s.mode_accuracy,
                "confusion": None if s.confusion is None else s.confusion.tolist(),
                "rmse_m": s.rmse_m.tolist(),
                "coverage90": s.coverage90.tolist(),
            }
            for name, s in scores.items()
        }
        hs = " | ".join(f"h={h + 1}" for h in range(args.horizon))
        print(f"\n### {set_name} ({args.windows} held-out windows, seed {args.seed})\n")
        print("| method | mode acc. | RMSE m: " + hs + " | 90 % ellipse coverage (mean) |")
        print("|---|---|" + "---|" * args.horizon + "---|")
        for name, s in scores.items():
            acc = "—" if s.mode_accuracy is None else f"{100 * s.mode_accuracy:.1f} %"
            rm = " | ".join(f"{v:.1f}" for v in s.rmse_m)
            print(f"| {name} | {acc} | {rm} | {s.coverage90.mean():.3f} |")
        if set_name == "realistic":
            result["accuracy_by_noise"] = _by_noise(data, scores)
    fixes = sets["realistic"].fixes_m[0]
    cov = sets["realistic"].cov_m2[0]
    lat = {name: _latency_ms(p, fixes, cov, args.k, args.repeats) for name, p in methods.items()}
    base = lat["CV Kalman"]
    print(f"\n### predict_samples latency, K = {args.k}, H = 5 (median of {args.repeats})\n")
    print("| method | ms per call | × CV |")
    print("|---|---|---|")
    for name, v in lat.items():
        print(f"| {name} | {v:.3f} | {v / base:.2f} |")
    result["latency_ms"] = lat
    path = write_result("prediction", result)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
