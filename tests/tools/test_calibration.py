"""Receiver calibration from recordings with known transmitters (gcs_loc.tools.calibration):
planted offsets and γ recovered, leave-one-out never sees the recording it calibrates, and the
file's round trip and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs_loc.errors import InputError
from gcs_loc.geo import LocalFrame
from gcs_loc.tools.calibration import (
    fit_receiver_calibration,
    leave_one_out,
    read_calibration,
    write_calibration,
)
from gcs_loc.tools.realdata import Recording

NAMES = ("alpha", "bravo", "charlie", "delta", "echo")
OFFSETS_DB = np.array([4.0, -3.0, 1.5, -6.0, 3.5])  # sum 0
GAMMA = 3.2


def _recording(k: int, rng: np.random.Generator, names=NAMES, noise_db: float = 2.0) -> Recording:
    """Fixed receivers around a transmitter at a different place in each recording; the level
    P_j differs per recording (another power), the offsets are the receivers'."""
    truth = LocalFrame(40.76, -111.84)
    tx = rng.uniform(-300.0, 300.0, 2)
    rx_xy = np.array([[-500.0, -400.0], [600.0, -300.0], [450.0, 550.0], [-350.0, 500.0],
                      [50.0, -700.0]])[[NAMES.index(n) for n in names]]
    per = 40
    rx = np.repeat(np.arange(len(names)), per)
    xy = rx_xy[rx] - tx  # receivers relative to this recording's transmitter
    lat, lon, _ = truth.to_geodetic(xy[:, 0], xy[:, 1], np.zeros(rx.size))
    d = np.hypot(xy[:, 0], xy[:, 1])
    level = -20.0 + 5.0 * k
    off = OFFSETS_DB[[NAMES.index(n) for n in names]]
    rss = level + off[rx] - 10.0 * GAMMA * np.log10(d) + rng.normal(0.0, noise_db, rx.size)
    return Recording(f"rec{k}", "powder-frs", f"rec{k}.json", 0.0, np.arange(rx.size, dtype=float),
                     rx.astype(np.int64), tuple(names), rss, np.asarray(lat), np.asarray(lon),
                     np.zeros(rx.size), 40.76, -111.84, 0.0, ())


def test_planted_offsets_and_gamma_are_recovered() -> None:
    rng = np.random.default_rng(4)
    recs = [_recording(k, rng) for k in range(6)]
    cal = fit_receiver_calibration(recs)
    got = np.array([cal.offsets_db[n] for n in NAMES])
    np.testing.assert_allclose(got, OFFSETS_DB, atol=0.6)
    assert abs(sum(cal.offsets_db.values())) < 1e-6
    assert cal.gamma == pytest.approx(GAMMA, abs=0.15)
    assert 0.05 <= cal.gamma_sd < 0.3  # the jackknife sd over six recordings
    assert cal.rms_db == pytest.approx(2.0, abs=0.2)  # the planted noise
    assert cal.offset_sd_db >= 1.0  # floored
    assert cal.recordings == tuple(f"rec{k}" for k in range(6))


def test_leave_one_out_never_calibrates_a_recording_on_itself() -> None:
    rng = np.random.default_rng(5)
    recs = [_recording(k, rng) for k in range(4)]
    pairs = leave_one_out(recs)
    assert [r.name for r, _ in pairs] == ["rec0", "rec1", "rec2", "rec3"]
    for rec, cal in pairs:
        assert rec.name not in cal.recordings and len(cal.recordings) == 3


def test_file_is_keyed_by_the_recordings_system_ids_and_reads_back(tmp_path) -> None:
    rng = np.random.default_rng(6)
    cal = fit_receiver_calibration([_recording(k, rng) for k in range(3)])
    # a recording that heard only three of the receivers, and one the calibration never saw
    other = _recording(9, rng, names=("bravo", "delta", "echo"))
    other = Recording(**{**other.__dict__, "receivers": ("bravo", "delta", "zulu")})
    path = write_calibration(cal, other, tmp_path)
    doc = json.loads(path.read_text())
    assert path.name == "rec9.calibration.json"
    assert set(doc["offsets_db"]) == {"1", "2"} and doc["uncalibrated_sysids"] == [3]
    back = read_calibration(path)
    assert back.offsets_db == {1: cal.offsets_db["bravo"], 2: cal.offsets_db["delta"]}
    assert (back.gamma, back.gamma_sd, back.offset_sd_db) == (cal.gamma, cal.gamma_sd,
                                                              cal.offset_sd_db)


def test_one_recording_cannot_calibrate() -> None:
    with pytest.raises(InputError, match="at least 2 recordings"):
        fit_receiver_calibration([_recording(0, np.random.default_rng(1))])


@pytest.mark.parametrize("doc, what", [
    ("{not json", "not a JSON calibration file"),
    ("[1, 2]", "is a JSON object"),
    ('{"gamma": 3, "gamma_sd": 0.1, "offset_sd_db": 2}', "'offsets_db' must be an object"),
    ('{"gamma": 3, "gamma_sd": 0.1, "offset_sd_db": 2, "offsets_db": {"x": 1}}',
     "key 'x' is not a system id"),
    ('{"gamma": 3, "gamma_sd": 0.1, "offset_sd_db": 2, "offsets_db": {"1": "loud"}}',
     r"offsets_db\['1'\] must be a finite number"),
    ('{"gamma": 30, "gamma_sd": 0.1, "offset_sd_db": 2, "offsets_db": {}}',
     "'gamma' must be a number in"),
    ('{"gamma": 3, "offset_sd_db": 2, "offsets_db": {}}', "'gamma_sd' must be a number"),
])
def test_a_bad_calibration_file_is_one_sentence_naming_what(tmp_path, doc, what) -> None:
    path = tmp_path / "cal.json"
    path.write_text(doc)
    with pytest.raises(InputError, match=what) as err:
        read_calibration(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(InputError, match="cannot read the calibration"):
        read_calibration(tmp_path / "missing.json")
