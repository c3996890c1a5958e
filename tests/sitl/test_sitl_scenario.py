"""The emitter truth: closed form vs fine integration, the mission's dict shape, validation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs_loc.mission.models import Scenario as MissionScenario
from sitl_sim import Scenario, SitlConfigError

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def _integrate(sc: Scenario, t_end_s: float, dt_s: float = 0.005) -> np.ndarray:
    """Fine Euler integration of the same script (the reference)."""
    x, y = sc.emitter_start.x_m, sc.emitter_start.y_m
    v, h = sc.emitter_start.speed_mps, math.radians(sc.emitter_start.heading_deg)
    bounds = np.cumsum([s.duration_s for s in sc.segments])
    out = []
    n = int(round(t_end_s / dt_s))
    for k in range(n):
        t = (k + 0.5) * dt_s
        i = int(np.searchsorted(bounds, t, side="right"))
        seg = sc.segments[i] if i < len(sc.segments) else None
        w = math.radians(seg.turn_rate_dps) if seg is not None else 0.0
        a = seg.accel_mps2 if seg is not None else 0.0
        x += v * math.sin(h) * dt_s
        y += v * math.cos(h) * dt_s
        h += w * dt_s
        v = max(0.0, v + a * dt_s)
        out.append((x, y))
    return np.array(out)


@pytest.mark.slow
def test_paper_scenario_matches_fine_integration():
    with open(MISSIONS / "paper.yaml", encoding="utf-8") as f:
        sc = Scenario.from_dict(yaml.safe_load(f)["scenario"])
    ref = _integrate(sc, 4000.0, dt_s=0.01)
    t = (np.arange(len(ref)) + 1) * 0.01
    pos, vel, mode = sc.state(t[::1000])
    np.testing.assert_allclose(pos, ref[::1000], atol=0.05)
    assert sc.mode_at(100.0) == "cv" and sc.mode_at(1300.0) == "ct" and sc.mode_at(2500.0) == "ca"
    assert sc.mode_at(3700.0) == "cv"                       # CV after the script
    # continues at constant velocity after the last segment
    p1, p2 = np.array(sc.emitter_truth(3700.0)), np.array(sc.emitter_truth(3800.0))
    _, v_end, _ = sc.state(3600.0)
    np.testing.assert_allclose(p2 - p1, 100.0 * v_end, atol=1e-9)


def test_turns_decelerations_and_compass_heading():
    sc = Scenario.from_dict({
        "emitter_start": {"x_m": 10, "y_m": -5, "speed_mps": 2.0, "heading_deg": 90},
        "segments": [{"mode": "cv", "duration_s": 10},
                     {"mode": "ct", "duration_s": 45, "turn_rate_dps": -2.0},
                     {"mode": "ca", "duration_s": 30, "accel_mps2": -0.1}]})   # stops after 20 s
    assert sc.emitter_truth(10.0) == pytest.approx((30.0, -5.0))               # heading 90 = east
    ref = _integrate(sc, 120.0)
    t = (np.arange(len(ref)) + 1) * 0.005
    pos, vel, _ = sc.state(t[::400])
    np.testing.assert_allclose(pos, ref[::400], atol=0.02)
    _, v, _ = sc.state(np.array([80.0, 100.0]))
    np.testing.assert_allclose(v, 0.0, atol=1e-12)                            # stopped, stays
    assert sc.emitter_truth(-5.0) == sc.emitter_truth(0.0)


def test_same_shape_as_the_mission_scenario():
    d = {"emitter_start": {"x_m": 1200, "y_m": 900, "speed_mps": 1.0, "heading_deg": 120},
         "segments": [{"mode": "cv", "duration_s": 120},
                      {"mode": "ct", "duration_s": 120, "turn_rate_dps": 0.5},
                      {"mode": "ca", "duration_s": 120, "accel_mps2": 0.005}]}
    dumped = MissionScenario.model_validate(d).model_dump()
    a, b = Scenario.from_dict(dumped), Scenario.from_dict(d)
    assert a == b
    assert Scenario.from_dict(a.to_dict()) == a


@pytest.mark.parametrize("bad, where", [
    ({"segments": []}, "scenario.segments"),
    ({"segments": [{"mode": "zz", "duration_s": 1}]}, "scenario.segments[0].mode"),
    ({"segments": [{"mode": "ct", "duration_s": 1}]}, "scenario.segments[0]"),
    ({"segments": [{"mode": "cv", "duration_s": 1, "accel_mps2": 1}]}, "scenario.segments[0]"),
    ({"segments": [{"mode": "cv", "duration_s": -1}]}, "scenario.segments[0].duration_s"),
    ({"segments": [{"mode": "cv", "duration_s": 1, "oops": 1}]}, "scenario.segments[0].oops"),
    ({"emitter_start": {"x_m": float("nan")}, "segments": [{"mode": "cv", "duration_s": 1}]},
     "scenario.emitter_start.x_m"),
    ({"emitter_start": {"speed_mps": "fast"}, "segments": [{"mode": "cv", "duration_s": 1}]},
     "scenario.emitter_start.speed_mps"),
    ({"segments": [{"mode": "cv", "duration_s": 1}], "extra": 1}, "scenario.extra"),
    ([1, 2], "scenario"),
])
def test_bad_scenarios_name_their_key(bad, where):
    with pytest.raises(SitlConfigError) as e:
        Scenario.from_dict(bad)
    assert str(e.value).startswith(where)


def test_from_yaml_reads_a_scenario_or_a_mission(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("segments:\n  - {mode: cv, duration_s: 5}\nemitter_start: {x_m: 3}\n")
    assert Scenario.from_yaml(p).emitter_truth(1.0) == (3.0, 0.0)
    assert Scenario.from_yaml(MISSIONS / "quick.yaml").emitter_start.x_m == 1200.0
    with pytest.raises(SitlConfigError, match="cannot read"):
        Scenario.from_yaml(tmp_path / "missing.yaml")
    (tmp_path / "bad.yaml").write_text("segments: [\n")
    with pytest.raises(SitlConfigError, match="not valid YAML"):
        Scenario.from_yaml(tmp_path / "bad.yaml")
