"""Small fast missions (from missions/quick.yaml) and the checks every faulted flight must pass."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[2]


def small_mission(tmp_path: Path, duration_s: float = 300.0, **over: Any) -> Path:
    """missions/quick.yaml, ``duration_s`` long with a small planner budget, written to tmp_path."""
    d = yaml.safe_load((ROOT / "missions" / "quick.yaml").read_text())
    d["duration_s"] = duration_s
    d["planner"].update(particles=16, iterations=12, groups=2, samples=16)
    d.update(over)
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


def constraint_problems(summary: dict[str, Any], constraints: Any) -> list[str]:
    """What the flown positions (summary figures) violated; empty when every constraint held."""
    s, c = summary, constraints
    out = []
    if s["min_separation_m"] is None or s["min_separation_m"] < c.min_separation_m:
        out.append(f"separation {s['min_separation_m']} < {c.min_separation_m}")
    if s["max_speed_mps"] is None or s["max_speed_mps"] > c.vmax_mps * 1.05:
        out.append(f"speed {s['max_speed_mps']} > {c.vmax_mps}")
    if s["obstacle_violations"] != 0:
        out.append(f"{s['obstacle_violations']} obstacle violations")
    if s["geofence_violations"] != 0:
        out.append(f"{s['geofence_violations']} geofence violations")
    return out


def fault_cases() -> dict[str, tuple[dict[int, Any], float]]:
    """name -> (faults by sysid, speedup) of the in-flight fault scenarios."""
    from sitl_sim import FaultConfig

    every = range(1, 6)
    return {
        "baseline": ({}, 30.0),
        # sim time counts from the swarm's start (take-off included); 150 s of sim time =
        # 5 ticks = 5 wall seconds at 30x: longer than the hub's 3 s loss timeout
        "one_silent_5_ticks": ({3: FaultConfig(silent_from_s=150.0, silent_to_s=300.0)}, 30.0),
        "loss_30pct_all": ({s: FaultConfig(loss_pct=30.0) for s in every}, 30.0),
        "latency_500ms_all": ({s: FaultConfig(latency_s=0.5) for s in every}, 30.0),
        "gps_glitch": ({2: FaultConfig(gps_glitch_at_s=200.0, gps_glitch_offset_m=(50.0, 0.0),
                                       gps_glitch_duration_s=10.0)}, 30.0),
        "rss_outliers_10pct_20db": (
            {s: FaultConfig(rss_outlier_fraction=0.1, rss_outlier_db=20.0) for s in every}, 30.0),
    }
