"""RSS over MAVLink matches the log-distance model; a seed reproduces the same samples."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2
from sitl_client import MavTestClient

from gcs_loc.rss import LogDistanceRssModel
from sitl_sim import RfConfig, Scenario, SwarmConfig, VehicleConfig, start_swarm

pytestmark = pytest.mark.integration

RF = RfConfig(p0_dbm=25.0, gamma=2.2, alpha=1.0, sigma0_db=0.13, rss_name="RSS", rate_hz=10.0)


def _cfg(seed: int, speedup: float = 100.0) -> SwarmConfig:
    return SwarmConfig(vehicles=[VehicleConfig(sysid=1, start_x_m=200.0, start_y_m=0.0),
                                 VehicleConfig(sysid=2, start_x_m=0.0, start_y_m=800.0)],
                       scenario=Scenario.stationary(0.0, 0.0), rf=RF, speedup=speedup, seed=seed,
                       base_port=0)


def _rss(c: MavTestClient, duration_s: float) -> dict[int, float]:
    c.send(c.mav.request_data_stream_encode(c.target, 1, mav2.MAV_DATA_STREAM_ALL, 0, 0))
    return {m.time_boot_ms: m.value for m in c.collect("NAMED_VALUE_FLOAT", duration_s)
            if m.name == "RSS"}


def test_rss_mean_and_variance_at_two_distances():
    model = LogDistanceRssModel(RF.p0_dbm, RF.gamma, RF.alpha, RF.sigma0_db)
    with start_swarm(_cfg(seed=11)) as sw, \
            MavTestClient(sw.ports[0], target=1) as c1, MavTestClient(sw.ports[1], target=2) as c2:
        c1.wait("HEARTBEAT")
        c2.wait("HEARTBEAT")
        near = np.array(list(_rss(c1, 1.5).values()))
        far = np.array(list(_rss(c2, 1.0).values()))
    for x, d in ((near, 200.0), (far, 800.0)):
        n = len(x)
        assert n > 600
        mu, var = float(model.mean_dbm(d)), float(model.var_db2(d))
        assert abs(x.mean() - mu) < 5.0 * np.sqrt(var / n)
        assert x.var(ddof=1) == pytest.approx(var, rel=5.0 * np.sqrt(2.0 / (n - 1)))
    # the two distances are told apart by ~13 dB
    assert near.mean() - far.mean() == pytest.approx(10 * RF.gamma * np.log10(4.0), abs=0.6)


def test_rss_samples_are_reproducible_from_the_seed():
    runs = []
    for seed in (5, 5, 6):
        with start_swarm(_cfg(seed=seed, speedup=50.0)) as sw, MavTestClient(sw.ports[0]) as c:
            c.wait("HEARTBEAT")
            runs.append(_rss(c, 0.4))
    common = sorted(set(runs[0]) & set(runs[1]) & set(runs[2]))
    assert len(common) > 20
    assert [runs[0][t] for t in common] == [runs[1][t] for t in common]
    assert [runs[0][t] for t in common] != [runs[2][t] for t in common]
