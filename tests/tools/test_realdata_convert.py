"""The real-data converter (``gcs-loc convert-rss``, docs/realdata.md) and the naive baseline fit:
real recordings read back from the tlogs they become, the baseline on a simulated channel."""

from __future__ import annotations

import datetime as dt
import json
import math
from pathlib import Path

import numpy as np
import pytest

from gcs_loc.cli import main
from gcs_loc.errors import EstimationError, InputError
from gcs_loc.geo import LocalFrame
from gcs_loc.rss import LogDistanceRssModel
from gcs_loc.rss.baseline import fit_log_distance
from gcs_loc.service.replay import read_log, read_truth
from gcs_loc.tools.realdata import load_ble, load_powder, load_recordings
from gcs_loc.tools.rss2tlog import BOOT_OFFSET_S, write_recording

REAL_RSS = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real-rss"
POWDER = REAL_RSS / "powder-frs" / "stationary"
BLE = REAL_RSS / "ble-calib2021"
needs_data = pytest.mark.skipif(not POWDER.is_dir() or not BLE.is_dir(),
                                reason=f"the real RSS data sets are not at {REAL_RSS}")


@needs_data
def test_a_powder_recording_reads_back_from_its_tlog_sample_for_sample(tmp_path) -> None:
    src = POWDER / "stationary2.json"
    rec = load_powder(src)
    tlog, side = write_recording(rec, tmp_path)
    content = read_log(tlog)
    raw = json.loads(src.read_text())
    usable = [r for s in raw.values() for r in s["rx_data"]
              if math.isfinite(r[0]) and (r[1], r[2]) != (0, 0)]
    n_raw = len(usable)
    assert rec.n == n_raw == 110  # of 121: a shuttle heard nothing and had no fix
    rss = [s for k, s in content.events if k == "rss"]
    pos = [s for k, s in content.events if k == "pos"]
    assert len(rss) == len(pos) == n_raw
    assert content.bad == 0
    assert content.rss_sysids == list(range(1, len(rec.receivers) + 1))
    # every RSS sample keeps its value (float32 on the wire) and receiver, on the receiver's clock
    names = sorted({r[3] for r in usable})
    by_key = {}
    for stamp, snap in raw.items():
        t = dt.datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S").replace(tzinfo=dt.UTC).timestamp()
        ms = int(round((t - rec.t0_unix_s + BOOT_OFFSET_S) * 1000))
        for r in snap["rx_data"]:
            if math.isfinite(r[0]) and (r[1], r[2]) != (0, 0):
                by_key[(ms, names.index(r[3]) + 1)] = r
    assert len(by_key) == n_raw
    for s, p in zip(rss, pos, strict=True):
        r = by_key[(s.time_boot_ms, s.sysid)]
        assert s.rss_dbm == pytest.approx(r[0], abs=1e-4)
        assert (p.sysid, p.time_boot_ms) == (s.sysid, s.time_boot_ms)
        assert p.lat_deg == pytest.approx(r[1], abs=1e-7) and p.lon_deg == pytest.approx(r[2], abs=1e-7)
    truth = json.loads(side.read_text())
    tx = np.array([s["tx_coords"][0] for s in raw.values()])
    assert truth["emitter"]["lat_deg"] == pytest.approx(float(np.median(tx[:, 0])))
    assert read_truth(side) == (truth["emitter"]["lat_deg"], truth["emitter"]["lon_deg"])
    assert truth["dataset"]["licence"] == "MIT" and truth["assumptions"]
    assert [r["sysid"] for r in truth["receivers"]] == content.rss_sysids


@needs_data
def test_the_ble_folder_becomes_one_recording_per_node_with_the_robot_as_the_drone(tmp_path) -> None:
    recs = load_ble(BLE, tag_height_m=0.5)
    assert [r.name for r in recs] == [f"ble-node{k}" for k in range(1, 7)]
    node1 = recs[0]
    cells = [line.split(",")[5] for line in (BLE / "calibration_df.csv").read_text().splitlines()[1:]]
    assert node1.n == sum(c != "" for c in cells)
    tlog, side = write_recording(node1, tmp_path)
    content = read_log(tlog)
    assert content.rss_sysids == [1]
    pos = [s for k, s in content.events if k == "pos"]
    # node 1 is 2.08 m high, the tag 0.5 m: the drone is 1.58 m above the "emitter"
    assert {round(p.relative_alt_m, 3) for p in pos} == {1.58}
    # the robot's positions come back in metres of the flat's frame (degE7: ~1 cm)
    frame = node1.frame()
    xy = frame.to_local(np.array([p.lat_deg for p in pos]), np.array([p.lon_deg for p in pos]))
    np.testing.assert_allclose(xy[:, :2], node1.local_m()[:, :2], atol=0.02)
    assert json.loads(side.read_text())["dataset"]["licence"] == "CC BY 4.0"


def test_the_baseline_recovers_a_simulated_channel() -> None:
    rng = np.random.default_rng(3)
    model = LogDistanceRssModel(p0_dbm=-40.0, gamma=3.2, alpha=0.0, sigma0_db=2.0)
    uav_m = np.column_stack([rng.uniform(-500, 500, (400, 2)), np.full(400, 20.0)])
    target_m = np.array([180.0, -260.0])
    rss = model.simulate(uav_m[:, None, :], target_m, rng)[:, 0]
    fit = fit_log_distance(rss, uav_m)
    assert np.hypot(*(fit.pos_m - target_m)) < 15.0
    assert fit.gamma == pytest.approx(3.2, abs=0.2)
    assert fit.p0_dbm == pytest.approx(-40.0, abs=3.0)
    assert fit.rms_db == pytest.approx(2.0, abs=0.3)


def test_the_baseline_refuses_too_few_samples() -> None:
    with pytest.raises(EstimationError, match="at least 4"):
        fit_log_distance([-50.0, -60.0, np.nan, -70.0], np.zeros((4, 2)))


def test_bad_sources_are_one_line_input_errors(tmp_path, capsys) -> None:
    with pytest.raises(InputError, match="not a recording"):
        load_recordings(tmp_path)
    bad = tmp_path / "stationary99.json"
    bad.write_text('{"2022-04-25 15:09:51": {"rx_data": [[1, 2]]}}')
    assert main(["convert-rss", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "stationary99.json" in err[0] and "POWDER" in err[0]
    truth = tmp_path / "t.json"
    truth.write_text('{"emitter": {"lat_deg": "north"}}')
    with pytest.raises(InputError, match="emitter.lat_deg"):
        read_truth(truth)
    truth.write_text('{"emitter": {"lat_deg": 91.0, "lon_deg": 0.0}}')
    with pytest.raises(InputError, match="not a lat/lon"):
        read_truth(truth)


def test_velocities_of_a_moving_receiver_are_its_finite_differences(tmp_path) -> None:
    from gcs_loc.tools.realdata import Recording
    from gcs_loc.tools.rss2tlog import _velocities_mps

    frame = LocalFrame(40.0, -111.0)
    t_s = np.arange(5.0) * 2.0
    lat, lon, _ = frame.to_geodetic(3.0 * t_s, -1.0 * t_s, 0.0)
    rec = Recording("m", "powder-frs", "x.json", 0.0, t_s, np.zeros(5, dtype=np.int64), ("bus",),
                    np.full(5, -70.0), lat, lon, np.zeros(5), 40.0, -111.0, 0.0, ())
    v = _velocities_mps(rec)
    np.testing.assert_allclose(v, np.tile([3.0, -1.0], (5, 1)), atol=0.01)
    assert not rec.fixed()[0]
    assert math.isfinite(float(v.sum()))
