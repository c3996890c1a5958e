"""Configuration of a SITL swarm: the in-process API of ``docs/interfaces.md`` ("SITL swarm").

All values are SI and checked on construction (a bad value raises :class:`SitlConfigError`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from sitl_sim.errors import SitlConfigError
from sitl_sim.scenario import Scenario

__all__ = ["FaultConfig", "VehicleConfig", "RfConfig", "SwarmConfig", "parse_signing_key"]


def _finite(name: str, v: float, lo: float = -math.inf, hi: float = math.inf) -> None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise SitlConfigError(f"{name} must be a finite number, got {v!r}")
    if not lo <= v <= hi:
        raise SitlConfigError(f"{name} must be in [{lo:g}, {hi:g}], got {v!r}")


def parse_signing_key(key: bytes | str | None) -> bytes | None:
    """A 32-byte MAVLink 2 signing key from bytes or 64 hex digits (``None`` passes through)."""
    if key is None:
        return None
    if isinstance(key, str):
        try:
            key = bytes.fromhex(key.strip())
        except ValueError:
            raise SitlConfigError("signing key must be 64 hex digits") from None
    if not isinstance(key, bytes | bytearray) or len(key) != 32:
        raise SitlConfigError("signing key must be exactly 32 bytes (64 hex digits)")
    return bytes(key)


@dataclass(frozen=True)
class FaultConfig:
    """Faults injected on one vehicle (all off by default). Randomness comes from the swarm seed.

    Parameters
    ----------
    loss_pct : float
        Probability (%) that any datagram, sent or received, is dropped.
    latency_s : float
        Wall-clock delay (s) added to every datagram in both directions.
    silent_from_s, silent_to_s : float or None
        Sim-time window (s) in which the vehicle neither sends nor receives anything.
    gps_glitch_at_s : float or None
        Sim time (s) at which the reported position jumps by ``gps_glitch_offset_m`` (east,
        north) for ``gps_glitch_duration_s``; the vehicle's true motion is not affected.
    rss_outlier_fraction : float
        Fraction in [0, 1] of RSS samples to which ``rss_outlier_db`` is added.
    refuse_modes : tuple of int
        Copter custom modes (e.g. 4, GUIDED) this vehicle refuses to enter: DO_SET_MODE and
        SET_MODE for them are answered MAV_RESULT_DENIED.
    gps_fix_type : int
        ``GPS_RAW_INT.fix_type`` the vehicle reports (``GPS_FIX_TYPE``: 0 no GPS, 1 no fix,
        2 2D, 3 3D, ... 6 RTK fixed). Below 3 the vehicle has no home (no HOME_POSITION), its
        SYS_STATUS GPS health bit and pre-arm bit are clear, and arming is denied.
    ekf_unhealthy : bool
        The navigation filter is bad: EKF_STATUS_REPORT flags only attitude, SYS_STATUS's AHRS
        health and pre-arm bits are clear, and arming is denied.
    """

    loss_pct: float = 0.0
    latency_s: float = 0.0
    silent_from_s: float | None = None
    silent_to_s: float | None = None
    gps_glitch_at_s: float | None = None
    gps_glitch_duration_s: float = 10.0
    gps_glitch_offset_m: tuple[float, float] = (50.0, 0.0)
    rss_outlier_fraction: float = 0.0
    rss_outlier_db: float = 20.0
    refuse_modes: tuple[int, ...] = ()
    gps_fix_type: int = 3
    ekf_unhealthy: bool = False

    def __post_init__(self) -> None:
        _finite("loss_pct", self.loss_pct, 0.0, 100.0)
        _finite("latency_s", self.latency_s, 0.0, 60.0)
        if (self.silent_from_s is None) != (self.silent_to_s is None):
            raise SitlConfigError("a silent window needs both silent_from_s and silent_to_s")
        if self.silent_from_s is not None:
            _finite("silent_from_s", self.silent_from_s, 0.0)
            _finite("silent_to_s", self.silent_to_s, self.silent_from_s)
        if self.gps_glitch_at_s is not None:
            _finite("gps_glitch_at_s", self.gps_glitch_at_s, 0.0)
        _finite("gps_glitch_duration_s", self.gps_glitch_duration_s, 0.0)
        object.__setattr__(self, "gps_glitch_offset_m", tuple(self.gps_glitch_offset_m))
        if len(self.gps_glitch_offset_m) != 2:
            raise SitlConfigError("gps_glitch_offset_m must be (east_m, north_m)")
        for v in self.gps_glitch_offset_m:
            _finite("gps_glitch_offset_m", v, -1e5, 1e5)
        _finite("rss_outlier_fraction", self.rss_outlier_fraction, 0.0, 1.0)
        _finite("rss_outlier_db", self.rss_outlier_db, -200.0, 200.0)
        object.__setattr__(self, "refuse_modes", tuple(int(m) for m in self.refuse_modes))
        if isinstance(self.gps_fix_type, bool) or self.gps_fix_type not in range(7):
            raise SitlConfigError(f"gps_fix_type must be an integer in 0..6, got {self.gps_fix_type!r}")
        if not isinstance(self.ekf_unhealthy, bool):
            raise SitlConfigError("ekf_unhealthy must be True or False")

    @property
    def nav_ok(self) -> bool:
        """A 3D fix and a healthy EKF (what ArduCopter's pre-arm checks want)."""
        return self.gps_fix_type >= 3 and not self.ekf_unhealthy

    def silent_at(self, t_s: float) -> bool:
        """True inside the silent window."""
        return self.silent_from_s is not None and self.silent_from_s <= t_s < self.silent_to_s

    def glitch_at(self, t_s: float) -> bool:
        """True while the GPS glitch is active."""
        a = self.gps_glitch_at_s
        return a is not None and a <= t_s < a + self.gps_glitch_duration_s


@dataclass(frozen=True)
class VehicleConfig:
    """One simulated multicopter.

    Parameters
    ----------
    sysid : int
        MAVLink system id (1..254), component id 1.
    start_x_m, start_y_m : float
        Spawn point on the ground (east, north metres from the swarm origin); it is the home.
    max_speed_mps : float
        Airframe horizontal speed limit; ``WPNAV_SPEED`` starts at this value.
    max_accel_mps2 : float
        Horizontal acceleration limit.
    climb_rate_mps, descent_rate_mps : float
        Vertical speed limits.
    battery_mah : float
        Capacity; hovering draws ``hover_current_a``.
    battery_start_pct : float
        Charge at the start, % of ``battery_mah`` (100: full).
    battery_low_mah : float
        ``BATT_LOW_MAH``: in the air, when the remaining charge falls below it the low-battery
        failsafe runs ``BATT_FS_LOW_ACT`` (RTL by default) once; 0 disables it.
    signing_key : bytes or str or None
        Per-vehicle 32-byte key (overrides the swarm's).
    faults : FaultConfig
    """

    sysid: int
    start_x_m: float = 0.0
    start_y_m: float = 0.0
    max_speed_mps: float = 12.0
    max_accel_mps2: float = 3.0
    climb_rate_mps: float = 2.5
    descent_rate_mps: float = 1.5
    battery_mah: float = 20000.0
    hover_current_a: float = 12.0
    battery_start_pct: float = 100.0
    battery_low_mah: float = 0.0
    signing_key: bytes | str | None = None
    faults: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        if isinstance(self.sysid, bool) or not isinstance(self.sysid, int) or not 1 <= self.sysid <= 254:
            raise SitlConfigError(f"sysid must be an integer in 1..254, got {self.sysid!r}")
        _finite("start_x_m", self.start_x_m, -1e6, 1e6)
        _finite("start_y_m", self.start_y_m, -1e6, 1e6)
        _finite("max_speed_mps", self.max_speed_mps, 0.1, 100.0)
        _finite("max_accel_mps2", self.max_accel_mps2, 0.1, 50.0)
        _finite("climb_rate_mps", self.climb_rate_mps, 0.1, 50.0)
        _finite("descent_rate_mps", self.descent_rate_mps, 0.1, 50.0)
        _finite("battery_mah", self.battery_mah, 1.0, 1e7)
        _finite("hover_current_a", self.hover_current_a, 0.0, 1e4)
        _finite("battery_start_pct", self.battery_start_pct, 0.0, 100.0)
        _finite("battery_low_mah", self.battery_low_mah, 0.0, 1e7)
        object.__setattr__(self, "signing_key", parse_signing_key(self.signing_key))
        if not isinstance(self.faults, FaultConfig):
            raise SitlConfigError("faults must be a FaultConfig")


@dataclass(frozen=True)
class RfConfig:
    """The emitter's log-distance model and the RSS sensor (``gcs_loc.rss`` conventions).

    ``rate_hz`` is in sim time; the RSS goes out as ``NAMED_VALUE_FLOAT`` named ``rss_name``.
    """

    p0_dbm: float = 30.0
    gamma: float = 2.5
    alpha: float = 1.0
    sigma0_db: float = 0.13
    rss_name: str = "RSS"
    rate_hz: float = 1.0

    def __post_init__(self) -> None:
        _finite("p0_dbm", self.p0_dbm, -100.0, 100.0)
        _finite("gamma", self.gamma, 1e-6, 10.0)
        _finite("alpha", self.alpha, 0.0, 4.0)
        _finite("sigma0_db", self.sigma0_db, 1e-9, 20.0)
        _finite("rate_hz", self.rate_hz, 1e-3, 100.0)
        if not isinstance(self.rss_name, str) or not 1 <= len(self.rss_name.encode()) <= 10:
            raise SitlConfigError("rss_name must be 1..10 ASCII characters")


@dataclass(frozen=True)
class SwarmConfig:
    """A whole swarm.

    Parameters
    ----------
    origin_lat_deg, origin_lon_deg, origin_alt_m : float
        Origin of the local East-North-Up frame (ground level, AMSL metres).
    vehicles : sequence of VehicleConfig
        Vehicle i listens on ``127.0.0.1:(base_port + 10 i)``.
    scenario : Scenario or None
        The emitter's motion; ``None`` is a stationary emitter at the origin.
    rf : RfConfig
    speedup : float
        Sim seconds per wall second.
    seed : int
        Seeds every random draw (RSS noise, faults).
    base_port : int
        0 picks free ports (see ``Swarm.ports``).
    physics_dt_s : float
        Fixed physics step (sim s).
    signing_key : bytes or str or None
        Key for every vehicle without its own.
    truth_csv : path or None
        Where to write the truth CSV (one row per RSS epoch), see ``docs/sitl.md``.
    status_rate_cap_hz : float
        Status messages (HEARTBEAT, SYS_STATUS, ATTITUDE, VFR_HUD, BATTERY_STATUS, ...) are sent
        at most this often per *wall* second; time-stamped data (GLOBAL_POSITION_INT,
        LOCAL_POSITION_NED, POSITION_TARGET_GLOBAL_INT, RSS) always keeps its sim-time rate.
    host : str
        Address to bind (default loopback).
    udp_out : str or None
        ``"HOST:PORT"``: every vehicle also sends to this address from the start, without waiting
        to hear from a GCS (QGroundControl listening on UDP 14550; then pick another
        ``base_port``). Replies still go to the latest sender.
    """

    origin_lat_deg: float = 47.397742
    origin_lon_deg: float = 8.545594
    origin_alt_m: float = 488.0
    vehicles: tuple[VehicleConfig, ...] = (VehicleConfig(sysid=1),)
    scenario: Scenario | None = None
    rf: RfConfig = field(default_factory=RfConfig)
    speedup: float = 1.0
    seed: int = 0
    base_port: int = 14550
    physics_dt_s: float = 0.1
    signing_key: bytes | str | None = None
    truth_csv: Path | str | None = None
    status_rate_cap_hz: float = 5.0
    host: str = "127.0.0.1"
    udp_out: str | None = None

    def __post_init__(self) -> None:
        _finite("origin_lat_deg", self.origin_lat_deg, -90.0, 90.0)
        _finite("origin_lon_deg", self.origin_lon_deg, -180.0, 180.0)
        _finite("origin_alt_m", self.origin_alt_m, -500.0, 10000.0)
        object.__setattr__(self, "vehicles", tuple(self.vehicles))
        if not self.vehicles:
            raise SitlConfigError("a swarm needs at least one vehicle")
        if len(self.vehicles) > 250:
            raise SitlConfigError("at most 250 vehicles")
        sysids = [v.sysid for v in self.vehicles]
        if len(set(sysids)) != len(sysids):
            raise SitlConfigError(f"vehicle sysids must be unique, got {sysids}")
        _finite("speedup", self.speedup, 1e-3, 10000.0)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise SitlConfigError(f"seed must be an integer >= 0, got {self.seed!r}")
        if isinstance(self.base_port, bool) or not isinstance(self.base_port, int):
            raise SitlConfigError(f"base_port must be an integer, got {self.base_port!r}")
        if self.base_port != 0 and not (1024 <= self.base_port
                                        and self.base_port + 10 * (len(self.vehicles) - 1) <= 65535):
            raise SitlConfigError(
                f"base_port {self.base_port} with {len(self.vehicles)} vehicles leaves 1024..65535")
        _finite("physics_dt_s", self.physics_dt_s, 1e-3, 1.0)
        _finite("status_rate_cap_hz", self.status_rate_cap_hz, 0.5, 1000.0)
        object.__setattr__(self, "signing_key", parse_signing_key(self.signing_key))
        if self.udp_out is not None:
            self.udp_out_addr  # noqa: B018 - validates
        if self.scenario is not None and not isinstance(self.scenario, Scenario):
            raise SitlConfigError("scenario must be a sitl_sim.Scenario (use Scenario.from_dict)")

    @property
    def udp_out_addr(self) -> tuple[str, int] | None:
        """``udp_out`` as ``(host, port)``."""
        if self.udp_out is None:
            return None
        host, sep, port = str(self.udp_out).rpartition(":")
        try:
            p = int(port)
        except ValueError:
            p = -1
        if not sep or not host or not 1 <= p <= 65535:
            raise SitlConfigError(f"udp_out must be HOST:PORT, got {self.udp_out!r}")
        return host, p

    @property
    def effective_scenario(self) -> Scenario:
        """The scenario, or a stationary emitter at the origin."""
        return self.scenario if self.scenario is not None else Scenario.stationary(0.0, 0.0)

    def key_for(self, v: VehicleConfig) -> bytes | None:
        """The signing key vehicle ``v`` uses (its own, else the swarm's)."""
        return v.signing_key if v.signing_key is not None else self.signing_key
