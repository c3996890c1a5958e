"""What the emitter's predicted path adds to the live map's per-tick work (issue 19).

Two costs:

- the numeric tick's summary of the target samples (:func:`gcs_loc.service.tick.
  sample_summary`, the (H, 2) mean and (H, 2, 2) covariance of the (H, K, 2) samples), per
  tick in µs (new work with no baseline of its own: the tick's ``predict_ms`` is milliseconds);
- the map's snapshot on the runner's thread (:meth:`gcs_loc.service.ui.UiView.snapshot`, one
  WGS-84 conversion of every point of the tick) of a quick-mission tick (5 drones, H = 3, a plan,
  one posterior mode) with and without ``predicted_m``/``predicted_cov_m2``, alternated in
  blocks in one run so that machine load hits both alike.

Medians over ``--repeats`` blocks of ``--calls`` calls each.

Run: ``.venv/bin/python -m benchmarks ui_snapshot [--repeats N] [--calls N]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import write_result  # noqa: E402
from gcs_loc.estimation.posterior import Mode  # noqa: E402
from gcs_loc.mission import load_mission  # noqa: E402
from gcs_loc.service.live import NullView  # noqa: E402
from gcs_loc.service.tick import sample_summary  # noqa: E402
from gcs_loc.service.ui import UiState, UiView, static_of_mission  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _block_s(fn: Any, calls: int) -> float:
    """Wall seconds per call of ``fn()`` over ``calls`` calls."""
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_ui_snapshot")
    ap.add_argument("--repeats", type=int, default=7, help="alternated blocks of each")
    ap.add_argument("--calls", type=int, default=200, help="calls per block")
    args = ap.parse_args(argv)
    mission = load_mission(ROOT / "missions" / "quick.yaml")
    h, k, m = mission.planner.horizon, mission.planner.samples, len(mission.vehicles)
    rng = np.random.default_rng(0)
    samples = (np.array([1500.0, 300.0]) + np.arange(1, h + 1)[:, None, None] * 20.0
               + 80.0 * rng.standard_normal((h, k, 2)))
    pred_m, pred_cov = sample_summary(samples)
    uav = rng.uniform(-300.0, 300.0, (m, 2))
    base = {"tick": 5, "ticks": 20, "t_s": 180.0, "est_m": np.array([1480.0, 290.0]),
            "est_cov_m2": np.diag([9e4, 4e3]), "uav_m": uav,
            "plan_m": uav[:, None, :] + np.arange(1, h + 1)[None, :, None] * 30.0,
            "true_m": np.array([1500.0, 300.0]),
            "modes": (Mode(1.0, np.array([1490.0, 295.0]), np.eye(2)),)}
    with_pred = {**base, "predicted_m": pred_m, "predicted_cov_m2": pred_cov}
    view = UiView(NullView(), UiState(static_of_mission(mission)), mission)
    for info in (base, with_pred):  # warm-up
        view.snapshot(info)
    times: dict[str, list[float]] = {"snapshot without predicted": [],
                                     "snapshot with predicted": [], "sample_summary": []}
    for r in range(args.repeats):
        order = (base, with_pred) if r % 2 == 0 else (with_pred, base)
        for info in order:
            name = "snapshot with predicted" if info is with_pred else "snapshot without predicted"
            times[name].append(_block_s(lambda i=info: view.snapshot(i), args.calls))
        times["sample_summary"].append(_block_s(lambda: sample_summary(samples), args.calls))
    med = {name: float(np.median(v)) for name, v in times.items()}
    ratio = med["snapshot with predicted"] / med["snapshot without predicted"]
    print(f"quick mission: H = {h}, K = {k}, {m} drones; medians of {args.repeats} blocks of "
          f"{args.calls} calls\n")
    print("| per tick | median |")
    print("|---|---|")
    for name in ("snapshot without predicted", "snapshot with predicted"):
        print(f"| {name} | {med[name] * 1e3:.3f} ms |")
    print(f"| sample_summary (H, K, 2) | {med['sample_summary'] * 1e6:.1f} µs |")
    print(f"\nsnapshot with / without: {ratio:.3f}")
    path = write_result("ui_snapshot", {
        "horizon": h, "samples": k, "drones": m, "repeats": args.repeats,
        "calls": args.calls, "median_s": med, "ratio": ratio,
        "blocks_s": {name: v for name, v in times.items()}})
    print(f"\nresults: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
