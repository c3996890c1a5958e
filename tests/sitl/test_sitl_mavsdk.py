"""MAVSDK's native 4.x API flies the swarm: one vehicle, then three at once, concurrently."""

from __future__ import annotations

import asyncio
import math

import pymap3d
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.telemetry import FlightMode

from sitl_sim import SwarmConfig, VehicleConfig, start_swarm

pytestmark = pytest.mark.integration

ORIGIN = (47.397742, 8.545594, 488.0)


async def _fly(system, north_m: float, alt_m: float) -> tuple[float, float]:
    action, tel = ActionAsync(system), TelemetryAsync(system)
    async for h in tel.subscribe_health():
        if h.is_global_position_ok and h.is_home_position_ok and h.is_armable:
            break
    await action.arm()
    await action.set_takeoff_altitude(alt_m)
    await action.takeoff()
    async for pos in tel.subscribe_position():
        if pos.relative_altitude_m > alt_m - 0.5:
            break
    assert await tel.armed()
    start = pos
    e, n, _ = pymap3d.geodetic2enu(start.latitude_deg, start.longitude_deg, ORIGIN[2], *ORIGIN)
    lat, lon, _ = pymap3d.enu2geodetic(e, n + north_m, 0.0, *ORIGIN)
    await action.goto_location(float(lat), float(lon), start.absolute_altitude_m, 0.0)
    async for pos in tel.subscribe_position():
        if abs(pos.latitude_deg - lat) < 5e-6 and abs(pos.longitude_deg - lon) < 5e-6:
            break
    assert await tel.flight_mode() == FlightMode.OFFBOARD     # how MAVSDK names ArduCopter GUIDED
    return float(lat), float(lon)


async def _session(ports: list[int], rtl: bool) -> list[tuple[int, tuple[float, float]]]:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        for p in ports:
            await sdk.add_any_connection(f"udpout://127.0.0.1:{p}")
        first = await sdk.first_autopilot(timeout_s=10.0)
        assert first is not None
        systems = await sdk.get_systems()
        while len(systems) < len(ports):
            async for _ in sdk.on_new_system():
                break
            systems = await sdk.get_systems()
        ids = [await s.get_system_id() for s in systems]
        targets = await asyncio.gather(*(_fly(s, 40.0 + 10 * k, 12.0) for k, s in enumerate(systems)))
        if rtl:
            await ActionAsync(systems[0]).return_to_launch()
            async for mode in TelemetryAsync(systems[0]).subscribe_flight_mode():
                if mode == FlightMode.RETURN_TO_LAUNCH:
                    break
        return list(zip(ids, targets, strict=True))


def _run(ports, rtl=False):
    return asyncio.run(asyncio.wait_for(_session(ports, rtl), timeout=60.0))


def _check(swarm, results, n, rtl=False):
    assert sorted(sid for sid, _ in results) == list(range(1, n + 1))
    for sid, (lat, lon) in results:
        v = swarm.vehicle(sid - 1)
        e, nn, _ = pymap3d.geodetic2enu(lat, lon, ORIGIN[2], *ORIGIN)
        mode = 6 if rtl and sid == results[0][0] else 4
        if mode == 4:
            assert math.hypot(v.pos_m[0] - e, v.pos_m[1] - nn) < 1.5
            assert v.pos_m[2] == pytest.approx(12.0, abs=1.0)
        assert v.armed and v.custom_mode == mode


def test_mavsdk_flies_one_vehicle():
    cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=1, start_x_m=5.0)], speedup=10.0, base_port=0)
    with start_swarm(cfg) as sw:
        _check(sw, _run(sw.ports, rtl=True), 1, rtl=True)


def test_mavsdk_flies_three_vehicles_concurrently():
    cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=i + 1, start_x_m=20.0 * i) for i in range(3)],
                      speedup=10.0, base_port=0)
    with start_swarm(cfg) as sw:
        _check(sw, _run(sw.ports), 3)
