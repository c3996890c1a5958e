"""Batched A-criterion: P=60 particles x H=5 steps x K=64 samples x M=5 drones.

One *evaluation* is one particle's objective over the horizon (H x K A-criteria of M drones).
Baseline in the same run: the generic path (build the FIM, ``np.linalg.inv``, trace).
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmarks.common import time_repeats, write_result
from gcs_loc.rss import LogDistanceRssModel


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_rss")
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args(argv)
    p, h, k, m = 60, 5, 64, 5
    rng = np.random.default_rng(0)
    model = LogDistanceRssModel()
    uav = np.concatenate(
        [rng.uniform(-2000, 2000, (p, h, 1, m, 2)), np.full((p, h, 1, m, 1), 100.0)], axis=-1
    )
    target = rng.uniform(-500, 500, (1, h, k, 2))

    def closed_form():
        return model.a_criterion(uav, target, unknown_p0=False)

    def closed_form_unknown():
        return model.a_criterion(uav, target, unknown_p0=True)

    def generic():
        return np.trace(np.linalg.inv(model.fim(uav, target)), axis1=-2, axis2=-1)

    np.testing.assert_allclose(closed_form(), generic(), rtol=1e-8)
    rows = []
    base = float(np.median(time_repeats(generic, args.repeats)))
    for name, fn in (("a_criterion (known p0)", closed_form),
                     ("a_criterion (unknown p0, Schur)", closed_form_unknown),
                     ("baseline: fim + np.linalg.inv", generic)):
        t = float(np.median(time_repeats(fn, args.repeats)))
        rows.append({
            "path": name, "median_ms": t * 1e3, "evals_per_s": p / t,
            "ns_per_drone_sample": t / (p * h * k * m) * 1e9, "speedup_vs_baseline": base / t,
        })
    print(f"P={p} H={h} K={k} M={m}, median of {args.repeats}\n")
    print("| path | median ms | evaluations/s | ns per drone-sample | x baseline |")
    print("|---|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['path']} | {r['median_ms']:.2f} | {r['evals_per_s']:,.0f} | "
              f"{r['ns_per_drone_sample']:.1f} | {r['speedup_vs_baseline']:.2f} |")
    write_result("rss", {"P": p, "H": h, "K": k, "M": m, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
