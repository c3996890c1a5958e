"""Ingest: interpolation of RSS samples onto the drone's path, duplicates, stale samples."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_loc.estimation import InterpolatingRssIngest
from gcs_loc.geo import LocalFrame
from gcs_loc.link.base import PositionSample, RssSample

FRAME = LocalFrame(47.397742, 8.545594, 488.0)


def _pos(sysid: int, t_s: float, x_m: float, y_m: float, alt_m: float = 100.0,
         ve: float = 0.0, vn: float = 0.0) -> PositionSample:
    lat, lon, _ = FRAME.to_geodetic(x_m, y_m, 0.0)
    return PositionSample(sysid, int(round(t_s * 1000)), float(lat), float(lon), alt_m, vn, ve)


def _line(sysid: int, t0: float, t1: float, dt: float, v_e: float, x0: float = 0.0):
    """Reports of a drone flying east at v_e m/s from x0 at t0."""
    ts = np.arange(t0, t1 + 1e-9, dt)
    return [_pos(sysid, t, x0 + v_e * (t - t0), 0.0, 100.0, ve=v_e) for t in ts]


def test_rss_sample_is_placed_by_linear_interpolation() -> None:
    ing = InterpolatingRssIngest(FRAME, [1])
    ing.add_positions(_line(1, 0.0, 20.0, 1.0, v_e=5.0))
    ing.add_rss([RssSample(1, 3250, -60.0), RssSample(1, 7900, -61.0)])
    b = ing.close_tick(0.0, 10.0)
    assert b.n == 2
    np.testing.assert_allclose(b.t_s, [3.25, 7.9])
    np.testing.assert_allclose(b.uav_m[:, 0], [16.25, 39.5], atol=1e-3)
    np.testing.assert_allclose(b.uav_m[:, 1], 0.0, atol=1e-3)
    np.testing.assert_allclose(b.uav_m[:, 2], 100.0)
    np.testing.assert_allclose(b.rss_dbm, [-60.0, -61.0])


def test_out_of_order_positions_are_sorted_before_interpolating() -> None:
    ing = InterpolatingRssIngest(FRAME, [1])
    reports = _line(1, 0.0, 10.0, 1.0, v_e=2.0)
    ing.add_positions(reports[::-1])
    ing.add_rss([RssSample(1, 4500, -50.0)])
    b = ing.close_tick(0.0, 10.0)
    np.testing.assert_allclose(b.uav_m[0, 0], 9.0, atol=1e-3)


def test_duplicates_and_stale_samples_are_dropped_and_counted() -> None:
    ing = InterpolatingRssIngest(FRAME, [1, 2])
    ing.add_positions(_line(1, 0.0, 30.0, 1.0, v_e=1.0) + _line(2, 0.0, 30.0, 1.0, v_e=1.0))
    assert ing.add_positions(_line(1, 0.0, 5.0, 1.0, v_e=1.0)) == 0  # duplicate reports
    assert ing.counters.position_duplicate == 6
    kept = ing.add_rss([RssSample(1, 1000, -50.0), RssSample(1, 1000, -50.0),
                        RssSample(2, 1000, -51.0), RssSample(9, 1000, -40.0)])
    assert kept == 2
    assert ing.counters.rss_duplicate == 1
    assert ing.counters.rss_foreign == 1
    b = ing.close_tick(0.0, 10.0)
    assert b.n == 2 and sorted(b.sysid.tolist()) == [1, 2]
    # a late packet for the closed tick, and a clock that stepped back: stale
    assert ing.add_rss([RssSample(1, 9000, -50.0), RssSample(2, 200, -50.0)]) == 0
    assert ing.counters.rss_stale == 2
    # the next tick's samples pass
    assert ing.add_rss([RssSample(1, 12000, -50.0)]) == 1
    assert ing.close_tick(10.0, 20.0).n == 1


def test_samples_after_the_tick_wait_for_the_next_one() -> None:
    ing = InterpolatingRssIngest(FRAME, [1])
    ing.add_positions(_line(1, 0.0, 25.0, 1.0, v_e=1.0))
    ing.add_rss([RssSample(1, 5000, -50.0), RssSample(1, 10000, -50.0), RssSample(1, 15000, -49.0)])
    b1 = ing.close_tick(0.0, 10.0)
    b2 = ing.close_tick(10.0, 20.0)
    assert b1.t_s.tolist() == [5.0]
    assert b2.t_s.tolist() == [10.0, 15.0]


def test_short_extrapolation_uses_velocity_and_far_samples_are_unaligned() -> None:
    ing = InterpolatingRssIngest(FRAME, [1], max_gap_s=2.0)
    ing.add_positions(_line(1, 0.0, 10.0, 1.0, v_e=4.0))
    # 1.5 s after the last report: extrapolated; 5 s after: no position known
    ing.add_rss([RssSample(1, 11500, -50.0), RssSample(1, 15000, -50.0)])
    b = ing.close_tick(10.0, 20.0)
    assert b.n == 1
    np.testing.assert_allclose(b.uav_m[0, 0], 46.0, atol=1e-3)
    assert ing.counters.rss_unaligned == 1


def test_no_interpolation_across_a_long_telemetry_gap() -> None:
    ing = InterpolatingRssIngest(FRAME, [1], max_gap_s=1.0)
    ing.add_positions([_pos(1, 0.0, 0.0, 0.0), _pos(1, 1.0, 1.0, 0.0), _pos(1, 20.0, 20.0, 0.0)])
    ing.add_rss([RssSample(1, 10000, -50.0), RssSample(1, 500, -50.0)])
    b = ing.close_tick(0.0, 30.0)
    assert b.t_s.tolist() == [0.5]
    assert ing.counters.rss_unaligned == 1


def test_positions_at_gives_nan_for_drones_without_reports() -> None:
    ing = InterpolatingRssIngest(FRAME, [1, 2])
    ing.add_positions(_line(1, 0.0, 10.0, 1.0, v_e=1.0))
    p = ing.positions_at(np.array([2.5, 5.0]))
    assert p.shape == (2, 2, 3)
    np.testing.assert_allclose(p[0, :, 0], [2.5, 5.0], atol=1e-3)
    assert np.all(np.isnan(p[1]))


def test_history_is_pruned_but_keeps_an_anchor() -> None:
    ing = InterpolatingRssIngest(FRAME, [1], keep_s=5.0)
    ing.add_positions(_line(1, 0.0, 100.0, 1.0, v_e=1.0))
    ing.close_tick(0.0, 50.0)
    rep = ing.reports_between(0.0, 100.0)[0]
    assert rep[0, 0] == pytest.approx(45.0)
    assert rep.shape[0] == 55  # 45 .. 99 s
