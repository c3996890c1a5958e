"""The channel on the wire: what a pymavlink client receives from sitl_sim over UDP."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2
from sitl_client import MavTestClient

from sitl_sim import RfConfig, Scenario, SwarmConfig, VehicleConfig, start_swarm

pytestmark = pytest.mark.integration

RF = RfConfig(p0_dbm=25.0, gamma=2.2, alpha=1.0, sigma0_db=0.13, rss_name="RSS", rate_hz=10.0)


def _epochs(got: dict[int, float]) -> int:
    """RSS epochs (every 100 ms of sim time) between the first and last sample received."""
    return (max(got) - min(got)) // 100 + 1


def _rss(channel: dict, seed: int = 3) -> tuple[dict[int, float], dict]:
    scen = Scenario.from_dict({"segments": [{"mode": "cv", "duration_s": 3600.0}],
                               "channel": channel})
    cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=1, start_x_m=200.0, start_y_m=0.0)],
                      scenario=scen, rf=RF, speedup=100.0, seed=seed, base_port=0)
    with start_swarm(cfg) as sw, MavTestClient(sw.ports[0], target=1) as c:
        c.wait("HEARTBEAT")
        c.send(c.mav.request_data_stream_encode(c.target, 1, mav2.MAV_DATA_STREAM_ALL, 0, 0))
        got = {m.time_boot_ms: m.value for m in c.collect("NAMED_VALUE_FLOAT", 1.5)
               if m.name == "RSS"}
        stats = dict(sw.stats)
    return got, stats


def test_dropped_and_floored_samples_are_not_sent():
    full, _ = _rss({})
    half, _ = _rss({"receiver": {"dropout_prob": 0.5, "quantisation_db": 0.5}})
    assert len(full) > 600 and _epochs(half) > 600
    # without a channel every epoch's sample arrives; with dropouts about half of them
    assert len(full) / _epochs(full) > 0.98
    assert len(half) / _epochs(half) == pytest.approx(0.5, abs=0.06)
    v = np.array(list(half.values()))
    assert np.all(v * 2 == np.round(v * 2))                      # 0.5 dB steps
    # 200 m on the ground: mean -25.6 dBm, sigma 1.84 dB; a -24 dBm floor passes only the
    # samples above it: P(Z > 0.87) = 19 %
    floored, _ = _rss({"receiver": {"sensitivity_dbm": -24.0}})
    v = np.array(list(floored.values()))
    assert np.all(v >= -24.0)
    mu = 25.0 - 22.0 * np.log10(200.0)
    p_above = 0.5 * math.erfc((-24.0 - mu) / (0.13 * math.sqrt(200.0)) / math.sqrt(2.0))
    assert len(v) / _epochs(full) == pytest.approx(p_above, abs=0.05)
