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


def test_receivers_calibrated_on_the_other_recordings_locate_a_recording(tmp_path) -> None:
    """``convert-rss --calibrate``: each recording's receivers calibrated on the others (leave
    one out); ``replay --calibration`` takes the offsets off and γ as its prior, says so, and
    on POWDER stationary6 (calibrated on stationary4 and 7, which share 23 of its receivers)
    ends within 60 m of the truth (the naive fit: 44 m; the receivers' centroid: 228 m)."""
    src = tmp_path / "src"
    src.mkdir()
    for k in (4, 6, 7):
        name = f"stationary{k}.json"
        (src / name).write_bytes((REAL_RSS / "powder-frs" / "stationary" / name).read_bytes())
    conv = _gcs_loc("convert-rss", str(src), "--out", str(tmp_path), "--calibrate")
    assert conv.returncode == 0, conv.stderr
    assert "calibration powder-stationary6.calibration.json" in conv.stdout
    cal = json.loads((tmp_path / "powder-stationary6.calibration.json").read_text())
    assert cal["from"] == ["powder-stationary4", "powder-stationary7"]
    assert len(cal["offsets_db"]) >= 20 and 2.0 < cal["gamma"] < 4.5
    out = tmp_path / "out"
    run = _gcs_loc("replay", str(tmp_path / "powder-stationary6.tlog"), "--truth",
                   str(tmp_path / "powder-stationary6.truth.json"), "--calibration",
                   str(tmp_path / "powder-stationary6.calibration.json"), "--out", str(out))
    assert run.returncode == 0, run.stderr
    assert "assumed: receivers calibrated: offsets of system id(s)" in run.stdout + run.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["final_error_m"] < 60.0, s["final_error_m"]


def test_calibrate_needs_three_recordings_and_a_bad_calibration_is_one_line(tmp_path) -> None:
    one = REAL_RSS / "powder-frs" / "stationary" / "stationary6.json"
    conv = _gcs_loc("convert-rss", str(one), "--out", str(tmp_path), "--calibrate")
    assert conv.returncode == 2
    assert conv.stderr.strip().count("\n") == 0 and "at least 3 recordings" in conv.stderr
    assert not list(tmp_path.glob("*.tlog"))  # nothing half-written
    ok = _gcs_loc("convert-rss", str(one), "--out", str(tmp_path), "--quiet")
    assert ok.returncode == 0, ok.stderr
    bad = tmp_path / "bad.json"
    bad.write_text('{"gamma": 3, "gamma_sd": 0.2, "offset_sd_db": 3, "offsets_db": {"1": "x"}}')
    run = _gcs_loc("replay", str(tmp_path / "powder-stationary6.tlog"), "--calibration", str(bad),
                   "--out", str(tmp_path / "out"))
    assert run.returncode == 2
    assert run.stderr.strip().count("\n") == 0 and "offsets_db['1']" in run.stderr
    assert not (tmp_path / "out").exists()
