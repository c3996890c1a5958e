"""Convert real RSS recordings into tlogs that ``gcs-loc replay`` reads (``docs/realdata.md``).

``gcs-loc convert-rss SOURCE --out DIR`` (or ``python -m gcs_loc.tools.rss2tlog SOURCE --out DIR``)
writes, per recording, ``DIR/<name>.tlog`` and the sidecar ``DIR/<name>.truth.json``.

In the tlog every receiver is a drone with its own system id (1, 2, ... in the order of the
receivers' sorted names; component 1) that sends, at each of its samples, on its own clock
(``time_boot_ms`` = 10 s + time since the recording's start):

* a ``HEARTBEAT`` (quadrotor, ArduPilot, standby), at most one a second;
* a ``GLOBAL_POSITION_INT`` at the receiver's position (fixed receivers: their fixed position),
  ``relative_alt`` its height above the emitter, ``vx``/``vy`` its velocity by finite
  differences;
* the RSS as ``NAMED_VALUE_FLOAT`` named ``RSS`` (``docs/contracts.md`` §3.3).

The sidecar holds the emitter's true position (``emitter.lat_deg``, ``emitter.lon_deg``: the
format ``gcs-loc replay --truth`` reads), the receivers and their system ids, the data set's
credit and licence, and every assumption of the conversion.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gcs_loc.errors import InputError, OutputError
from gcs_loc.link.codec import make_codec, mavlink2
from gcs_loc.link.tlog import TlogWriter
from gcs_loc.tools.realdata import CREDITS, DEFAULT_TAG_HEIGHT_M, Recording, load_recordings

__all__ = ["BOOT_OFFSET_S", "write_recording", "convert", "main"]

# The receivers' clocks read this much at the recording's first sample.
BOOT_OFFSET_S = 10.0
HEARTBEAT_PERIOD_S = 1.0


def _velocities_mps(rec: Recording) -> np.ndarray:
    """(N, 2) east, north velocity of each sample's receiver, m/s (finite differences per
    receiver; 0 for a receiver with one sample)."""
    xy = rec.local_m()[:, :2]
    vel = np.zeros_like(xy)
    for r in range(len(rec.receivers)):
        idx = np.flatnonzero(rec.receiver == r)
        t = rec.t_s[idx]
        if idx.size < 2 or np.ptp(t) <= 0:
            continue
        # samples at the same instant share the velocity of their first occurrence
        t_u, first = np.unique(t, return_index=True)
        if t_u.size < 2:
            continue
        v_u = np.column_stack([np.gradient(xy[idx[first], k], t_u) for k in range(2)])
        vel[idx] = v_u[np.searchsorted(t_u, t)]
    return vel


def write_recording(rec: Recording, out_dir: Path, rss_name: str = "RSS") -> tuple[Path, Path]:
    """Write ``rec`` as ``out_dir/<name>.tlog`` and its sidecar ``out_dir/<name>.truth.json``.

    Returns
    -------
    (Path, Path)
        The tlog and the sidecar.

    Raises
    ------
    InputError
        More receivers than MAVLink system ids (254).
    OutputError
        The folder cannot be written.
    """
    if len(rec.receivers) > 254:
        raise InputError(f"{rec.name}: {len(rec.receivers)} receivers, more than 254 system ids")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create {out_dir}: {exc.strerror}") from exc
    tlog_path, side_path = out_dir / f"{rec.name}.tlog", out_dir / f"{rec.name}.truth.json"
    codecs = [make_codec(r + 1, 1) for r in range(len(rec.receivers))]
    vel = _velocities_mps(rec)
    lat_e7 = np.round(rec.lat_deg * 1e7).astype(np.int64)
    lon_e7 = np.round(rec.lon_deg * 1e7).astype(np.int64)
    rel_mm = np.round(rec.height_m * 1000.0).astype(np.int64)
    boot_ms = np.round((rec.t_s + BOOT_OFFSET_S) * 1000.0).astype(np.int64)
    v_cm = np.round(vel * 100.0).astype(np.int64)
    last_hb = np.full(len(rec.receivers), -np.inf)
    name = rss_name.encode()
    with TlogWriter(tlog_path) as w:
        for k in range(rec.n):
            r = int(rec.receiver[k])
            mav = codecs[r]
            t_wall = rec.t0_unix_s + float(rec.t_s[k])
            if rec.t_s[k] - last_hb[r] >= HEARTBEAT_PERIOD_S:
                last_hb[r] = rec.t_s[k]
                hb = mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR,
                                          mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                          mavlink2.MAV_STATE_STANDBY)
                w.write(hb.pack(mav), t_wall)
            ms = int(boot_ms[k])
            pos = mav.global_position_int_encode(ms, int(lat_e7[k]), int(lon_e7[k]),
                                                 int(rel_mm[k]), int(rel_mm[k]),
                                                 int(v_cm[k, 1]), int(v_cm[k, 0]), 0, 65535)
            w.write(pos.pack(mav), t_wall)
            nvf = mav.named_value_float_encode(ms, name, float(rec.rss_db[k]))
            w.write(nvf.pack(mav), t_wall)
    fixed = rec.fixed()
    first = {r: int(np.flatnonzero(rec.receiver == r)[0]) for r in range(len(rec.receivers))}
    credit = CREDITS[rec.dataset]
    side: dict[str, Any] = {
        "recording": rec.name,
        "tlog": tlog_path.name,
        "emitter": {"lat_deg": rec.truth_lat_deg, "lon_deg": rec.truth_lon_deg,
                    "spread_m": rec.truth_spread_m, "static": True},
        "rss_name": rss_name,
        "samples": rec.n,
        "duration_s": float(rec.t_s[-1]) if rec.n else 0.0,
        "receivers": [
            {"sysid": r + 1, "name": rec.receivers[r], "fixed": bool(fixed[r]),
             "samples": int(np.sum(rec.receiver == r)),
             "first_lat_deg": float(rec.lat_deg[first[r]]),
             "first_lon_deg": float(rec.lon_deg[first[r]])}
            for r in range(len(rec.receivers))
        ],
        "dataset": {"name": credit.dataset, "file": rec.source, "source": credit.source,
                    "licence": credit.licence, "citation": credit.citation},
        "assumptions": [
            *rec.assumptions,
            f"each receiver is a drone with its own system id; its clock reads "
            f"{BOOT_OFFSET_S:g} s at the recording's first sample",
        ],
    }
    try:
        side_path.write_text(json.dumps(side, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise OutputError(f"cannot write {side_path}: {exc.strerror}") from exc
    return tlog_path, side_path


def convert(source: Path, out_dir: Path, tag_height_m: float = DEFAULT_TAG_HEIGHT_M
            ) -> list[tuple[Recording, Path, Path]]:
    """Convert every recording at ``source`` (see :func:`gcs_loc.tools.realdata.load_recordings`).

    Returns
    -------
    list of (Recording, tlog Path, sidecar Path)
    """
    return [(rec, *write_recording(rec, Path(out_dir)))
            for rec in load_recordings(Path(source), tag_height_m)]


def run(args: argparse.Namespace) -> int:
    """``gcs-loc convert-rss``: convert and list what was written."""
    recs = load_recordings(Path(args.source), args.tag_height_m)
    if getattr(args, "calibrate", False) and len(recs) < 3:
        raise InputError(f"{args.source}: --calibrate needs at least 3 recordings (each is "
                         f"calibrated on the others), found {len(recs)}")
    done = [(rec, *write_recording(rec, Path(args.out))) for rec in recs]
    cals: dict[str, Path] = {}
    if getattr(args, "calibrate", False):
        from gcs_loc.tools.calibration import leave_one_out, write_calibration

        for rec, cal in leave_one_out([rec for rec, _t, _s in done]):
            cals[rec.name] = write_calibration(cal, rec, Path(args.out))
    if not args.quiet:
        for rec, tlog, _side in done:
            also = f"; calibration {cals[rec.name].name}" if rec.name in cals else ""
            print(f"{tlog}: {rec.n} samples from {len(rec.receivers)} receiver(s) over "
                  f"{rec.t_s[-1]:.0f} s ({rec.dataset}, {CREDITS[rec.dataset].licence}){also}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m gcs_loc.tools.rss2tlog``: the same as ``gcs-loc convert-rss``."""
    from gcs_loc.cli import main as cli_main

    return cli_main(["convert-rss", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
