"""The service's own link layer (gcs_loc.link.LinkHub) flies a signed swarm end to end."""

from __future__ import annotations

import pymap3d
import pytest

from gcs_loc.link import LinkHub, VehicleSpec
from sitl_sim import Scenario, SwarmConfig, VehicleConfig, start_swarm

pytestmark = pytest.mark.integration

ORIGIN = (47.397742, 8.545594, 488.0)
KEY = bytes(range(32))


def test_linkhub_flies_a_signed_swarm():
    cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=i + 1, start_x_m=50.0 * i) for i in range(3)],
                      scenario=Scenario.stationary(1000.0, 800.0), speedup=60.0, base_port=0,
                      signing_key=KEY, seed=1)
    with start_swarm(cfg) as sw:
        specs = [VehicleSpec(sysid=i + 1, connection=f"udpout:127.0.0.1:{p}")
                 for i, p in enumerate(sw.ports)]
        with LinkHub(specs, signing_key=KEY) as hub:
            hub.wait_ready(10.0)
            for s in hub.sysids:
                hub.set_mode(s, 4)
                hub.arm(s)
                hub.takeoff(s, 60.0)
            for s in hub.sysids:
                hub.wait_state(s, lambda v: v.relative_alt_m > 59.5, 20.0, "altitude")
            lat, lon, _ = pymap3d.enu2geodetic(300.0, 200.0, 0.0, *ORIGIN)
            for s in hub.sysids:
                hub.send_position_target(s, float(lat), float(lon) + s * 1e-4, 60.0, 1.0, 2.0, 0.0)
            for s in hub.sysids:
                assert hub.wait_echo(s, float(lat), float(lon) + s * 1e-4, 60.0, 3.0)
            t = hub.wait_vehicle_time(sw.sim_time_s + 20.0, 5.0)
            rss = hub.drain_rss()
            pos = hub.drain_positions()
            assert {r.sysid for r in rss} == {1, 2, 3}
            assert all(r.time_boot_ms % 1000 == 0 for r in rss)
            assert {p.sysid for p in pos} == {1, 2, 3} and t > 20.0
            assert hub.counters["messages_bad"] == 0
            for s in hub.sysids:
                hub.rtl(s)
        assert all(sw.vehicle(i).custom_mode == 6 for i in range(3))
        assert all(sw.counters(i)["rx_unsigned"] == 0 for i in range(3))
