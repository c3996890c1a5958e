"""missions/paper-realistic.yaml flown briefly through `gcs-loc sim`: the tlog's RSS shows the channel.

Over real UDP MAVLink against sitl_sim in its own process. The RSS the ground station logged is
compared with the log-distance model at the drones' reported positions and the emitter's truth:
every reading is a whole dB (the preset's quantisation), and the per-drone mean residual, once
the simulator's own shadowing field (rebuilt from the mission's seed) is taken off, follows each
drone's receiver offset drawn from that seed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs_loc.cli import main
from gcs_loc.link.tlog import read_tlog
from gcs_loc.rss import LogDistanceRssModel
from sitl_sim import Scenario
from sitl_sim.channel import Channel
from sitl_sim.geo import EnuFrame

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


def _short(tmp_path: Path) -> tuple[Path, dict]:
    d = yaml.safe_load((ROOT / "missions" / "paper-realistic.yaml").read_text())
    d["duration_s"] = 180.0
    d["planner"].update(particles=16, iterations=12, groups=2, samples=16)
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(d))
    return path, d


def _rss_rows(tlog: Path, d: dict) -> np.ndarray:
    """(sysid, t_s, rss_dbm, x_m, y_m, alt_m) per logged RSS, at the drone's last reported fix."""
    o = d["origin"]
    frame = EnuFrame(o["lat_deg"], o["lon_deg"], o["alt_m"])
    last: dict[int, tuple[float, float, float]] = {}
    rows = []
    for rec in read_tlog(tlog):
        m = rec.msg
        if m is None:
            continue
        kind, sysid = m.get_type(), m.get_srcSystem()
        if kind == "GLOBAL_POSITION_INT":
            x, y, _ = frame.to_local(m.lat / 1e7, m.lon / 1e7, m.alt / 1e3)
            last[sysid] = (x, y, m.relative_alt / 1e3)
        elif kind == "NAMED_VALUE_FLOAT" and m.name == "RSS" and sysid in last:
            rows.append((sysid, m.time_boot_ms / 1e3, m.value, *last[sysid]))
    return np.array(rows, dtype=np.float64)


def test_paper_realistic_rss_is_quantised_and_carries_per_drone_offsets(tmp_path):
    mpath, d = _short(tmp_path)
    out = tmp_path / "run"
    assert main(["sim", str(mpath), "--out", str(out), "--quiet"]) == 0
    r = _rss_rows(out / "telemetry.tlog", d)
    sysids = [v["sysid"] for v in d["vehicles"]]
    assert set(np.unique(r[:, 0]).astype(int)) == set(sysids)
    # the preset quantises to 1 dB (without a channel the readings are continuous)
    assert np.all(r[:, 2] == np.round(r[:, 2]))
    assert len(np.unique(r[:, 2])) > 10
    # residual about the log-distance model at the true geometry, less the simulator's shadowing
    scen = Scenario.from_dict(d["scenario"])
    chan = Channel(scen.channel, len(sysids), np.random.SeedSequence(d["sim"]["seed"]).spawn(3)[2])
    em = d["emitter"]
    model = LogDistanceRssModel(em["p0_dbm"], em["gamma"], em["alpha"], em["sigma0_db"])
    tgt, _, _ = scen.state(r[:, 1])
    dist = np.sqrt(np.sum((r[:, 3:5] - tgt) ** 2, axis=1) + r[:, 5] ** 2)
    res = r[:, 2] - model.mean_dbm(dist) - chan.shadowing.at(r[:, 3:5])
    flying = r[:, 5] > 90.0
    per_drone = np.array([res[(r[:, 0] == s) & flying].mean() for s in sysids])
    assert all(((r[:, 0] == s) & flying).sum() > 100 for s in sysids)
    off = chan.receiver.offset_db
    assert np.ptp(off) > 2.0            # the seed's offsets are told apart by several dB
    # with the offsets taken off, the drones agree (the rest is noise, ~0.6 dB per drone, and the
    # antenna's airframe loss, which depends on each drone's heading)
    assert np.std(per_drone - off) < 0.6 * np.std(per_drone)
    assert np.corrcoef(per_drone, off)[0, 1] > 0.8
