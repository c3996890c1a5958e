"""Paths home that keep the obstacles and the separation (issue 16), judged by the SITL's truth
after the service exits: seeded returns with one obstacle in the way of several drones' straight
lines home and homes shuffled so the returns cross (``benchmarks/bench_returns.py`` flies 30 of
them). Every drone is down at exit and came home by its guided path; over the whole return
(truth CSV at 5 Hz from the last tick on) no airborne drone comes within the obstacle's margin
and no two come closer than the separation limit in 3-D. The control flies the same case as the
ending was before (RTL only, one altitude): straight through the obstacle and too close."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.bench_returns import fly_return

pytestmark = [pytest.mark.integration, pytest.mark.slow]  # ~65 s for the four


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_guided_returns_keep_out_of_the_obstacle_margin_and_apart(tmp_path: Path,
                                                                  seed: int) -> None:
    r = fly_return(seed, tmp_path, guided=True)
    assert r["status"] in ("completed", "completed_with_events"), r
    assert r["airborne_at_exit"] == [] and r["vehicles_landed"] == 5, r
    assert r["routes"] == ["guided"] * 5, r
    # the case measures something: straight lines home would have entered the margin
    assert r["straight_lines_crossing_margin"] >= 1, r
    assert r["entries_margin"] == 0 and min(r["min_clearance_m"]) >= r["margin_m"], r
    assert r["min_separation_m"] >= r["min_separation_limit_m"], r
    assert r["time_to_land_s"] is not None


def test_the_ending_before_flew_through_the_obstacle_and_too_close(tmp_path: Path) -> None:
    """The control of the test above (seed 1): RTL only, one return altitude."""
    r = fly_return(1, tmp_path, guided=False)
    assert r["airborne_at_exit"] == [] and r["routes"] == ["rtl"] * 5, r
    assert r["entries_obstacle"] > 0 and min(r["min_clearance_m"]) < 0.0, r
    assert r["min_separation_m"] < r["min_separation_limit_m"], r
