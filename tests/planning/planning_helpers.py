"""Helpers of the planner tests: small missions and target samples built in code."""

from __future__ import annotations

import numpy as np

from gcs_loc.mission.models import Constraints, Mission, Origin, Planner, Vehicle


def make_mission(m: int = 5, optimizer: str = "pso", particles: int = 20, iterations: int = 10,
                 horizon: int = 3, samples: int = 16, unknown_p0: bool = False, **constraints):
    """A mission with ``m`` drones near the origin; constraint overrides as keyword arguments."""
    vehicles = [
        Vehicle(id=f"u{i}", sysid=i + 1, connection="udpout:127.0.0.1:14550",
                start_x_m=60.0 * i, start_y_m=0.0, altitude_m=100.0)
        for i in range(m)
    ]
    emitter = {"p0_dbm": "unknown"} if unknown_p0 else {}
    return Mission(
        name="t", origin=Origin(lat_deg=47.0, lon_deg=8.0), vehicles=vehicles, duration_s=600,
        emitter=emitter,
        planner=Planner(tick_s=30, horizon=horizon, samples=samples, optimizer=optimizer,
                        particles=particles, iterations=iterations, groups=min(4, particles),
                        t_m=2, t_h=4, t_g=5),
        constraints=Constraints(**constraints),
    )




def target_samples(rng: np.random.Generator, h: int, k: int, centre=(1200.0, 900.0), spread=40.0):
    """(h, k, 2) samples of an emitter drifting east from ``centre``."""
    base = np.asarray(centre) + np.array([30.0, 0.0]) * np.arange(1, h + 1)[:, None]
    return base[:, None, :] + rng.normal(0.0, spread, (h, k, 2))


def posterior_case(rng: np.random.Generator, m: int, h: int, k: int, p: int, g: int,
                   spread_m: float = 800.0):
    """A random posterior-objective case: pos0, vel0 (M, 2), altitudes (M,), samples (H, K, 2)
    of K trajectories that move between steps, candidates u (P, M, H, 2), gathered places
    (G, 3) within ±``spread_m`` and their weights in ticks (G,)."""
    pos0 = rng.uniform(-300, 300, (m, 2))
    vel0 = rng.uniform(-3, 3, (m, 2))
    alt = rng.uniform(50, 150, m)
    samples = rng.normal([1500.0, 800.0], 300.0, (1, k, 2)) + np.cumsum(
        rng.normal(0.0, 60.0, (h, k, 2)), axis=0)
    places = np.column_stack([rng.uniform(-spread_m, spread_m, (g, 2)), rng.uniform(50, 150, g)])
    weights = rng.uniform(0.1, 1.0, g)
    u = rng.uniform(-1, 1, (p, m, h, 2))
    return pos0, vel0, alt, samples, u, places, weights

