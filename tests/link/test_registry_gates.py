"""The registry's plausibility gates on one seam (decoded frames in, a settable monotonic clock):
a ``time_boot_ms`` running ahead of what the wall time allows is rejected whole and counted,
so it neither moves the vehicle clock nor reaches the RSS/position queues; a clock that runs at
its measured rate, resumes after a silence, or restarts (reboot) is kept."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs_loc.link.registry import VehicleRegistry

ENC = mav2.MAVLink(None, srcSystem=1, srcComponent=1)


def _decode(buf: bytes):
    return mav2.MAVLink(None).decode(bytearray(buf))


def _pos(t_ms: int, lat: int = 473977420):
    return _decode(ENC.global_position_int_encode(t_ms, lat, 85455940, 588000, 100000,
                                                  0, 0, 0, 0).pack(ENC))


def _rss(t_ms: int, value: float = -60.0):
    return _decode(ENC.named_value_float_encode(t_ms, b"RSS", value).pack(ENC))


class Clock:
    def __init__(self) -> None:
        self.t_s = 100.0

    def __call__(self) -> float:
        return self.t_s


def _registry_at_60x() -> tuple[VehicleRegistry, Clock, int]:
    """A registry that has heard drone 1 for 5 wall seconds at 60x (20 Hz)."""
    clock = Clock()
    reg = VehicleRegistry([1], clock=clock)
    t_ms = 10_000
    for _ in range(100):
        assert reg.ingest(_pos(t_ms), 0.0)
        clock.t_s += 0.05
        t_ms += 3000
    return reg, clock, t_ms


def test_ten_future_positions_are_rejected_and_the_clock_stays() -> None:
    reg, clock, t_ms = _registry_at_60x()
    before = reg.state(1).time_boot_ms
    reg.drain_positions()
    for k in range(10):
        assert not reg.ingest(_pos(t_ms + 3_600_000 + k, lat=473000000), 0.0)
    assert reg.ingest(_rss(2**32 - 1), 0.0) is False
    c = reg.snapshot_counters()
    assert c["rejected_clock_ahead"] == 11
    assert reg.state(1).time_boot_ms == before
    assert reg.drain_positions() == [] and reg.drain_rss() == []
    # the genuine drone goes on, at its own pace
    clock.t_s += 0.05
    assert reg.ingest(_pos(t_ms), 0.0)
    assert reg.state(1).time_boot_ms == t_ms and reg.state(1).lat_deg > 47.39


def test_a_clock_at_its_measured_rate_and_after_a_silence_is_kept() -> None:
    reg, clock, t_ms = _registry_at_60x()
    clock.t_s += 20.0  # 20 wall seconds of silence: 1,200 vehicle seconds at 60x
    t_ms += 1_200_000
    assert reg.ingest(_pos(t_ms), 0.0)
    assert reg.state(1).time_boot_ms == t_ms
    assert reg.snapshot_counters()["rejected_clock_ahead"] == 0


def test_a_reboot_restarts_the_clock_and_the_old_one_may_resume() -> None:
    reg, clock, t_ms = _registry_at_60x()
    clock.t_s += 0.05
    assert reg.ingest(_pos(1_000), 0.0)  # a reboot: the clock restarts
    assert reg.state(1).time_boot_ms == 1_000
    clock.t_s += 0.05
    assert reg.ingest(_pos(t_ms), 0.0)  # readings of the old clock are not "ahead"
    assert reg.snapshot_counters()["rejected_clock_ahead"] == 0


def test_non_finite_rss_and_impossible_positions_are_counted_by_reason() -> None:
    reg = VehicleRegistry([1], clock=Clock())
    assert not reg.ingest(_rss(1000, float("nan")), 0.0)
    assert not reg.ingest(_pos(1000, lat=900_000_001), 0.0)
    c = reg.snapshot_counters()
    assert c["rejected_rss_not_finite"] == 1 and c["rejected_position_invalid"] == 1
    assert c["messages_bad"] == 2


def test_a_clock_faster_than_measured_is_taken_after_half_a_second_not_locked_out() -> None:
    """Measured at 60x, the drone's clock then runs at 600x: its readings run ahead of what the
    gate allows, but consistently, so after 5 readings over 0.5 wall s they are its clock."""
    reg, clock, t_ms = _registry_at_60x()
    clock.t_s += 2.0  # a 2 s silence at 600x: 1,200 s of vehicle time, more than 2 x 60 x 2
    t_ms += 1_200_000
    took = []
    for _ in range(12):
        took.append(reg.ingest(_pos(t_ms), 0.0))
        clock.t_s += 0.1
        t_ms += 60_000
    assert not any(took[:5]) and all(took[6:])  # taken once 0.5 wall s have passed
    assert reg.state(1).time_boot_ms == t_ms - 60_000
