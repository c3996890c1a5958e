"""``gcs-loc replay`` without a mission on real RSS recordings (issue 14 items 5 and 7):
recordings converted with ``gcs-loc convert-rss``, replayed by a real ``gcs-loc`` subprocess,
judged against the data sets' true transmitter positions (docs/realdata.md)."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs_loc.geo import LocalFrame

ROOT = Path(__file__).resolve().parents[2]
REAL_RSS = ROOT / ".." / "shared" / "data" / "real-rss"
GCS_LOC = [sys.executable, "-c", "import sys; from gcs_loc.cli import main; sys.exit(main())"]

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not REAL_RSS.is_dir(), reason=f"the real RSS data sets are not at {REAL_RSS}"),
]


def _gcs_loc(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*GCS_LOC, *args], cwd=ROOT, capture_output=True, text=True, timeout=120)


def _ground_m(frame_of: dict, lat_deg: float, lon_deg: float) -> float:
    """Distance on the ground (m) of a lat/lon from the sidecar's true emitter."""
    truth = LocalFrame(frame_of["lat_deg"], frame_of["lon_deg"])
    return float(np.hypot(*truth.to_local(lat_deg, lon_deg)[:2]))


@pytest.mark.parametrize("source, name, outdoor", [
    ("powder-frs/stationary/stationary2.json", "powder-stationary2", True),
    ("powder-frs/stationary/stationary6.json", "powder-stationary6", True),
    ("ble-calib2021", "ble-node2", False),
])
def test_a_converted_real_recording_is_located_by_replay_without_a_mission(
        source, name, outdoor, tmp_path) -> None:
    conv = _gcs_loc("convert-rss", str(REAL_RSS / source), "--out", str(tmp_path), "--quiet")
    assert conv.returncode == 0, conv.stderr
    tlog, side = tmp_path / f"{name}.tlog", tmp_path / f"{name}.truth.json"
    truth = json.loads(side.read_text())
    out = tmp_path / "out"
    run = _gcs_loc("replay", str(tlog), "--truth", str(side), "--out", str(out))
    assert run.returncode == 0, run.stderr
    said = run.stdout + run.stderr
    # it says what it assumed, one line each: drones, origin, channel, region, tick
    assumed = [line for line in said.splitlines() if "assumed:" in line]
    assert len(assumed) >= 7, said
    assert any("p0 unknown" in line for line in assumed)
    assert any("geofence" in line for line in assumed)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed"
    assert s["vehicles"] == len(truth["receivers"])
    # the final error is reported against the sidecar's truth, in the summary and the track
    assert s["final_error_m"] is not None and math.isfinite(s["final_error_m"])
    assert f"final error {s['final_error_m']:.1f} m from the truth" in said
    with open(out / "track.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["err_m"] != ""]
    assert len(rows) == s["ticks"] >= 2
    last10 = [float(r["err_m"]) for r in rows[-10:]]
    assert s["final_error_m"] == pytest.approx(float(np.mean(last10)), abs=0.01)
    fin = s["final_estimate"]
    final_m = _ground_m(truth["emitter"], fin["lat_deg"], fin["lon_deg"])
    assert final_m == pytest.approx(float(rows[-1]["err_m"]), abs=0.5)
    if outdoor:
        # better than the trivial guess, the receivers' centroid (~830 m and ~230 m here)
        rx = np.array([[r["first_lat_deg"], r["first_lon_deg"]] for r in truth["receivers"]])
        centroid = LocalFrame(truth["emitter"]["lat_deg"], truth["emitter"]["lon_deg"]).to_local(
            rx[:, 0], rx[:, 1])[:, :2].mean(axis=0)
        assert final_m < 0.8 * float(np.hypot(*centroid))
