"""The mission a replay without one builds (docs/contracts.md §5.1): channel, region, assumptions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs_loc.geo import LocalFrame
from gcs_loc.link.base import PositionSample, RssSample
from gcs_loc.service.replay import LogContent, assumptions, default_mission

FRAME = LocalFrame(40.0, -111.0, 0.0)


def _content(xy_m: np.ndarray, sysids: list[int]) -> LogContent:
    lat, lon, _ = FRAME.to_geodetic(xy_m[:, 0], xy_m[:, 1], 0.0)
    events: list[tuple[str, object]] = []
    for k, (la, lo) in enumerate(zip(lat, lon, strict=True)):
        sid = sysids[k % len(sysids)]
        events.append(("pos", PositionSample(sid, 1000 * k, float(la), float(lo), 0.0, 0.0, 0.0)))
        events.append(("rss", RssSample(sid, 1000 * k, -70.0)))
    first = events[0][1]
    assert isinstance(first, PositionSample)
    return LogContent(events, sorted(set(sysids)), len(events), 0, {s: 1 for s in sysids},
                      first_position=first, first_alt_amsl_m=0.0)


@pytest.mark.parametrize("extent_m, margin_m", [(10.0, 100.0), (400.0, 1200.0), (2500.0, 3000.0)])
def test_the_region_is_the_flown_box_widened_by_three_extents_within_limits(extent_m, margin_m):
    xy = np.array([[0.0, 0.0], [extent_m, 0.0], [extent_m, extent_m / 2], [0.0, extent_m / 2]])
    content = _content(xy, [3, 9])
    mission = default_mission(content, Path("x.tlog"), None)
    fence = np.array(mission.constraints.geofence)
    # in the mission's frame (origin = the first fix, here the box's corner at (0, 0))
    np.testing.assert_allclose(fence.min(axis=0), [-margin_m, -margin_m], atol=0.5)
    np.testing.assert_allclose(fence.max(axis=0), [extent_m + margin_m, extent_m / 2 + margin_m],
                               atol=0.5)
    assert [v.sysid for v in mission.vehicles] == [3, 9]
    em = mission.emitter
    assert em.unknown_p0 and em.alpha == 0.0 and em.sigma0_db == 4.0 and em.gamma == 2.5
    lines = assumptions(mission, content)
    assert all(line.startswith("assumed: ") for line in lines)
    assert any(f"widened by {margin_m:.0f} m" in line for line in lines)
    assert any("[3, 9]" in line for line in lines)
    # the particle filter learns the channel and assumes a static emitter, and says so
    est = mission.estimator
    assert est.method == "particle" and est.gamma == "unknown" and est.sigma == "unknown"
    assert est.static_fraction == 1.0 and est.receiver_offset_sd_db > 0
    assert any("does not move" in line for line in lines)


@pytest.mark.parametrize("method", ["ml-kalman", "ml-imm"])
def test_the_ml_fix_estimators_say_they_take_the_channel_as_given(method):
    """``ml-kalman`` and ``ml-imm`` fuse the same ML fixes: neither learns gamma, the noise scale
    or receiver offsets, whatever the estimator section asks of the particle filter."""
    xy = np.array([[0.0, 0.0], [400.0, 0.0], [400.0, 200.0], [0.0, 200.0]])
    content = _content(xy, [3, 9])
    base = default_mission(content, Path("x.tlog"), None)
    est = base.estimator  # the particle filter's: gamma, sigma and offsets unknown
    assert est.gamma == "unknown" and est.sigma == "unknown" and est.receiver_offset_sd_db > 0
    mission = base.model_copy(update={"estimator": est.model_copy(update={"method": method})})
    lines = assumptions(mission, content)
    channel = [line for line in lines if "gamma" in line or "noise" in line
               or "receiver" in line]
    assert channel == ["assumed: path-loss exponent gamma 2.5 (not estimated)",
                       "assumed: RSS noise 4 dB at every range (alpha 0)"], lines
    assert not any("does not move" in line for line in lines)
