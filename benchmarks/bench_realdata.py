"""Real RSS data: every recording converted to a tlog, located by ``gcs-loc replay`` (no mission:
what a new user gets, with the default estimator of the day) and by the naive offline
log-distance fit (:func:`gcs_loc.rss.baseline.fit_log_distance`); errors against the data sets'
true transmitter positions. Data sets of several recordings with fixed receivers (POWDER) are
also replayed with ``--calibration``: each recording's receivers calibrated on the *other*
recordings (leave one out, :func:`gcs_loc.tools.calibration.leave_one_out`). Writes the table into ``docs/realdata.md`` (between its markers) and
``benchmarks/results/realdata.json``.

``--data DIR`` is the folder holding ``powder-frs/`` and ``ble-calib2021/`` (default: where the
CI machine keeps the data sets, beside the repository). ``--limit N`` takes the first N
recordings of each data set (a quick look; the docs table is only rewritten for a full run).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import write_result
from gcs_loc.cli import main as gcs_loc
from gcs_loc.rss.baseline import fit_log_distance
from gcs_loc.tools.calibration import ReceiverCalibration, leave_one_out, write_calibration
from gcs_loc.tools.realdata import CREDITS, Recording, load_ble, load_powder
from gcs_loc.tools.rss2tlog import write_recording

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "real-rss"
DOC = ROOT / "docs" / "realdata.md"
BEGIN, END = "<!-- bench_realdata:begin -->", "<!-- bench_realdata:end -->"


def _recordings(data: Path, limit: int | None) -> list[Recording]:
    powder = sorted((data / "powder-frs" / "stationary").glob("*.json"),
                    key=lambda p: (len(p.stem), p.stem))
    recs = [load_powder(p) for p in powder[:limit]]
    return recs + load_ble(data / "ble-calib2021")[:limit]


def _error_m(rec: Recording, lat_deg: float | None, lon_deg: float | None) -> float:
    """Ground distance of (lat, lon) from the recording's true emitter, m (NaN: no fix)."""
    if lat_deg is None or lon_deg is None:
        return float("nan")
    return float(np.hypot(*rec.frame().to_local(lat_deg, lon_deg)[:2]))


def _replay(rec: Recording, tlog: Path, side: Path, out: Path, *extra: str) -> tuple[dict, float]:
    t0 = time.perf_counter()
    code = gcs_loc(["replay", str(tlog), "--truth", str(side), "--out", str(out), "--quiet",
                    *extra])
    if code != 0:
        raise RuntimeError(f"gcs-loc replay of {tlog} exited {code}")
    return json.loads((out / "summary.json").read_text()), time.perf_counter() - t0


def _one(rec: Recording, work: Path, cal: ReceiverCalibration | None) -> dict:
    uav = rec.local_m()
    t0 = time.perf_counter()
    fit = fit_log_distance(rec.rss_db, uav)
    fit_s = time.perf_counter() - t0
    tlog, side = write_recording(rec, work)
    s, replay_s = _replay(rec, tlog, side, work / f"{rec.name}-replay")
    fin = s["final_estimate"]
    calibrated: dict = {"calibrated_final_estimate_err_m": None,
                        "calibrated_final_error_m": None, "calibrated_gamma": None}
    if cal is not None:
        path = write_calibration(cal, rec, work)
        c, _ = _replay(rec, tlog, side, work / f"{rec.name}-calibrated", "--calibration",
                       str(path))
        cf = c["final_estimate"]
        calibrated = {"calibrated_final_estimate_err_m": _error_m(rec, cf["lat_deg"],
                                                                  cf["lon_deg"]),
                      "calibrated_final_error_m": c["final_error_m"],
                      "calibrated_gamma": cal.gamma}
    return {**calibrated,
        "recording": rec.name, "dataset": rec.dataset, "samples": rec.n,
        "receivers": len(rec.receivers), "duration_s": float(rec.t_s[-1]),
        "centroid_err_m": float(np.hypot(*uav[:, :2].mean(axis=0))),
        "baseline_err_m": float(np.hypot(*fit.pos_m)), "baseline_gamma": fit.gamma,
        "baseline_rms_db": fit.rms_db, "baseline_s": fit_s,
        "replay_final_estimate_err_m": _error_m(rec, fin["lat_deg"], fin["lon_deg"]),
        "replay_final_error_m": s["final_error_m"], "replay_rmse_m": s["rmse_m"],
        "replay_ticks": s["ticks"], "replay_s": replay_s,
    }


def _f(v: float | None, nd: int = 1) -> str:
    return "—" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def _table(rows: list[dict]) -> str:
    lines = [
        "| recording | samples | receivers | duration s | centroid m | naive fit m | fit γ | "
        "replay final estimate m | replay final_error_m | replay rmse_m | ticks | "
        "calibrated replay: final estimate m / final_error_m |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['recording']} | {r['samples']} | {r['receivers']} | {r['duration_s']:.0f} | "
            f"{_f(r['centroid_err_m'])} | {_f(r['baseline_err_m'])} | "
            f"{_f(r['baseline_gamma'], 2)} | {_f(r['replay_final_estimate_err_m'])} | "
            f"{_f(r['replay_final_error_m'])} | {_f(r['replay_rmse_m'])} | {r['replay_ticks']} | "
            f"{_f(r['calibrated_final_estimate_err_m'])} / {_f(r['calibrated_final_error_m'])} |")
    lines += ["", "| data set | recordings | median centroid m | median naive fit m | "
                  "median replay final estimate m | median replay final_error_m | "
                  "median calibrated replay final estimate / final_error_m |",
              "|---|---:|---:|---:|---:|---:|---:|"]
    for ds in CREDITS:
        sel = [r for r in rows if r["dataset"] == ds]
        if not sel:
            continue

        def med(key: str, sel: list[dict] = sel) -> float:
            v = np.array([np.nan if r[key] is None else r[key] for r in sel], dtype=float)
            return float(np.nanmedian(v)) if np.isfinite(v).any() else float("nan")

        lines.append(f"| {ds} | {len(sel)} | {_f(med('centroid_err_m'))} | "
                     f"{_f(med('baseline_err_m'))} | {_f(med('replay_final_estimate_err_m'))} | "
                     f"{_f(med('replay_final_error_m'))} | "
                     f"{_f(med('calibrated_final_estimate_err_m'))} / "
                     f"{_f(med('calibrated_final_error_m'))} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_realdata")
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--limit", type=int, default=None)
    args = ap.parse_args(argv)
    if not (args.data / "powder-frs").is_dir():
        print(f"bench_realdata: not run, no data sets at {args.data} (give --data)")
        return 0
    rows = []
    with tempfile.TemporaryDirectory(prefix="realdata-") as tmp:
        recs = _recordings(args.data, args.limit)
        powder = [r for r in recs if r.dataset == "powder-frs"]
        cals = ({r.name: c for r, c in leave_one_out(powder)} if len(powder) >= 3 else {})
        for rec in recs:
            rows.append(_one(rec, Path(tmp), cals.get(rec.name)))
            r = rows[-1]
            print(f"{r['recording']}: naive fit {r['baseline_err_m']:.1f} m, replay final "
                  f"estimate {r['replay_final_estimate_err_m']:.1f} m ({r['replay_s']:.1f} s)",
                  flush=True)
    table = _table(rows)
    print("\n" + table)
    write_result("realdata", {"rows": rows, "full": args.limit is None})
    if args.limit is None:
        text = DOC.read_text(encoding="utf-8")
        a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
        DOC.write_text(text[:a] + "\n" + table + "\n" + text[b:], encoding="utf-8")
        print(f"\ntable written to {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
