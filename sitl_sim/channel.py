"""A realistic RF channel for the simulated RSS sensor, composed of small, separately seeded parts.

The base sample is the log-distance model's (``gcs_loc.rss``: ``p0 − 10 γ log10 d`` plus
``σ0² d^α`` noise), drawn exactly as without a channel; each enabled component then changes it:

* :class:`ShadowingField` — spatially correlated log-normal shadowing over the receivers' (east,
  north) positions, exponential (Gudmundson) correlation ``exp(−r / d_c)``, as a sum of random
  sinusoids (a spectral representation: O(N) per sample, no covariance matrix, unbounded area);
  two receivers at the same place see the same value; the field is fixed to the ground under
  the receivers (an emitter moving a few hundred metres in a mission keeps its surroundings);
* :class:`TwoRayGround` — the ground reflection's interference with the direct ray;
* :class:`AntennaPattern` — the receiver antenna's gain toward the emitter in the drone's body
  frame (heading, roll and pitch), relative to its peak gain (``p0`` is what the antenna sees at
  its peak);
* :class:`RicianFading` — small-scale fading, a Rician envelope whose time correlation follows
  the coherence time ``0.423 c / (f v)`` of the drone's speed;
* :class:`Interferer` — a second emitter on the same channel; the powers add;
* :class:`Receiver` — per-drone offset, quantisation, sensitivity floor and dropouts; a sample
  not received is NaN (the simulator then sends nothing).

:class:`ChannelConfig` is the ``channel:`` section of a scenario (``docs/contracts.md`` §6.5); every
component is off unless configured, and ``preset: realistic`` starts from :data:`PRESETS`.
Nothing here knows sockets or clocks: :meth:`Channel.apply` is a pure function of its inputs and
the channel's seeded state.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sitl_sim.errors import SitlConfigError

__all__ = [
    "ShadowingConfig", "FadingConfig", "AntennaConfig", "TwoRayConfig", "ReceiverConfig",
    "InterfererConfig", "ChannelConfig", "PRESETS",
    "ShadowingField", "RicianFading", "AntennaPattern", "TwoRayGround", "Interferer", "Receiver",
    "Channel", "body_frame_angles", "attitude_from_accel",
]

C_MPS = 299_792_458.0
G_MPS2 = 9.80665
MIN_GAIN_DB = -40.0          # deepest null / fade a component reports (dB)


# -- configuration -------------------------------------------------------------------------------
def _num(d: dict, key: str, path: str, default: float, lo: float, hi: float) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise SitlConfigError(f"{path}.{key}: must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v) or not lo <= v <= hi:
        raise SitlConfigError(f"{path}.{key}: must be finite and in [{lo:g}, {hi:g}], got {v!r}")
    return v


def _keys(d: Any, cls: type, path: str) -> dict:
    if not isinstance(d, dict):
        raise SitlConfigError(f"{path}: must be a mapping, got {type(d).__name__}")
    extra = sorted(set(d) - {f.name for f in fields(cls)})
    if extra:
        raise SitlConfigError(f"{path}.{extra[0]}: unknown key")
    return d


@dataclass(frozen=True)
class ShadowingConfig:
    """Log-normal shadowing: ``sigma_db`` (dB), ``decorrelation_m`` (m, where the correlation is
    1/e), ``sinusoids`` (terms of the spectral sum)."""

    sigma_db: float = 6.0
    decorrelation_m: float = 100.0
    sinusoids: int = 256

    @classmethod
    def from_dict(cls, d: dict, path: str) -> ShadowingConfig:
        _keys(d, cls, path)
        return cls(_num(d, "sigma_db", path, cls.sigma_db, 0.0, 30.0),
                   _num(d, "decorrelation_m", path, cls.decorrelation_m, 0.1, 1e5),
                   int(_num(d, "sinusoids", path, cls.sinusoids, 8, 8192)))


@dataclass(frozen=True)
class FadingConfig:
    """Rician fading: ``k_factor`` (linear, 0 = Rayleigh), ``environment_speed_mps`` (the speed
    the scatterers lend a hovering drone, so its fading still changes)."""

    k_factor: float = 4.0
    environment_speed_mps: float = 0.1

    @classmethod
    def from_dict(cls, d: dict, path: str) -> FadingConfig:
        _keys(d, cls, path)
        return cls(_num(d, "k_factor", path, cls.k_factor, 0.0, 1e4),
                   _num(d, "environment_speed_mps", path, cls.environment_speed_mps, 1e-3, 100.0))


PATTERNS = ("isotropic", "dipole", "patch")
BORESIGHTS = ("forward", "down")


@dataclass(frozen=True)
class AntennaConfig:
    """Receiver antenna: ``pattern`` (``isotropic``, ``dipole`` along the body's vertical axis,
    ``patch`` with a cos² power pattern), ``boresight`` of a patch (``forward`` or ``down``),
    ``front_to_back_db`` of a patch, ``rear_loss_db`` (airframe blockage: this much more loss for
    an emitter straight behind, ``(1 − cos az)/2`` of it in between)."""

    pattern: str = "dipole"
    boresight: str = "forward"
    front_to_back_db: float = 20.0
    rear_loss_db: float = 0.0

    @classmethod
    def from_dict(cls, d: dict, path: str) -> AntennaConfig:
        _keys(d, cls, path)
        pat = d.get("pattern", cls.pattern)
        if pat not in PATTERNS:
            raise SitlConfigError(f"{path}.pattern: must be one of {', '.join(PATTERNS)}, got {pat!r}")
        bs = d.get("boresight", cls.boresight)
        if bs not in BORESIGHTS:
            raise SitlConfigError(f"{path}.boresight: must be one of {', '.join(BORESIGHTS)}, got {bs!r}")
        return cls(pat, bs, _num(d, "front_to_back_db", path, cls.front_to_back_db, 0.0, 40.0),
                   _num(d, "rear_loss_db", path, cls.rear_loss_db, 0.0, 40.0))


@dataclass(frozen=True)
class TwoRayConfig:
    """Ground reflection: ``emitter_height_m`` above the ground, ``reflection`` coefficient."""

    emitter_height_m: float = 1.5
    reflection: float = -0.9

    @classmethod
    def from_dict(cls, d: dict, path: str) -> TwoRayConfig:
        _keys(d, cls, path)
        return cls(_num(d, "emitter_height_m", path, cls.emitter_height_m, 0.0, 1000.0),
                   _num(d, "reflection", path, cls.reflection, -1.0, 1.0))


@dataclass(frozen=True)
class ReceiverConfig:
    """Receivers: ``offset_db`` (each drone's offset uniform in ±offset_db), ``quantisation_db``
    (0 = none), ``sensitivity_dbm`` (no sample below it; None = none), ``dropout_prob``."""

    offset_db: float = 0.0
    quantisation_db: float = 0.0
    sensitivity_dbm: float | None = None
    dropout_prob: float = 0.0

    @classmethod
    def from_dict(cls, d: dict, path: str) -> ReceiverConfig:
        _keys(d, cls, path)
        sens = d.get("sensitivity_dbm")
        return cls(_num(d, "offset_db", path, 0.0, 0.0, 40.0),
                   _num(d, "quantisation_db", path, 0.0, 0.0, 20.0),
                   None if sens is None else _num(d, "sensitivity_dbm", path, 0.0, -200.0, 100.0),
                   _num(d, "dropout_prob", path, 0.0, 0.0, 1.0))


@dataclass(frozen=True)
class InterfererConfig:
    """A second, stationary emitter on the same channel: position (m), ``p0_dbm``, ``gamma``."""

    x_m: float = 0.0
    y_m: float = 0.0
    p0_dbm: float = 20.0
    gamma: float = 2.5

    @classmethod
    def from_dict(cls, d: dict, path: str) -> InterfererConfig:
        _keys(d, cls, path)
        for k in ("x_m", "y_m"):
            if k not in d:
                raise SitlConfigError(f"{path}.{k}: missing")
        return cls(_num(d, "x_m", path, 0.0, -1e6, 1e6), _num(d, "y_m", path, 0.0, -1e6, 1e6),
                   _num(d, "p0_dbm", path, cls.p0_dbm, -100.0, 100.0),
                   _num(d, "gamma", path, cls.gamma, 1e-6, 10.0))


# The ``realistic`` preset (docs/channel.md: the shadowing figures are those fitted to the real
# outdoor data set, the carrier is its 462.7 MHz).
PRESETS: dict[str, dict] = {
    "off": {},
    "realistic": {
        "carrier_hz": 462.7e6,
        "shadowing": {"sigma_db": 6.0, "decorrelation_m": 100.0},
        "antenna": {"pattern": "dipole", "rear_loss_db": 2.0},
        "receiver": {"offset_db": 3.0, "quantisation_db": 1.0, "sensitivity_dbm": -110.0},
    },
}

_PARTS = {"shadowing": ShadowingConfig, "fading": FadingConfig, "antenna": AntennaConfig,
          "two_ray": TwoRayConfig, "receiver": ReceiverConfig, "interferer": InterfererConfig}


@dataclass(frozen=True)
class ChannelConfig:
    """The ``channel:`` section of a scenario; a component left ``None`` is off.

    ``carrier_hz`` sets the wavelength of the fading's coherence time and of the two-ray phase.
    """

    carrier_hz: float = 462.7e6
    shadowing: ShadowingConfig | None = None
    fading: FadingConfig | None = None
    antenna: AntennaConfig | None = None
    two_ray: TwoRayConfig | None = None
    receiver: ReceiverConfig | None = None
    interferer: InterfererConfig | None = None

    @property
    def enabled(self) -> bool:
        """True when any component is on."""
        return any(getattr(self, k) is not None for k in _PARTS)

    @classmethod
    def from_dict(cls, d: dict | None, path: str = "scenario.channel") -> ChannelConfig:
        """Build from the mapping: ``preset`` (``off`` or ``realistic``) first, then the explicit
        keys, merged per component over the preset's (``{preset: realistic, shadowing:
        {sigma_db: 8}}`` keeps the preset's decorrelation distance). A key whose value is None
        counts as not given; a preset's component is turned off by its neutral value
        (``sigma_db: 0``, ``offset_db: 0``, ``pattern: isotropic``).

        Raises
        ------
        SitlConfigError
            With the key path of the first problem.
        """
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise SitlConfigError(f"{path}: must be a mapping, got {type(d).__name__}")
        # a key given as None is not given (a mission model's full dump holds every key)
        d = {k: ({q: w for q, w in v.items() if w is not None} if isinstance(v, dict) else v)
             for k, v in d.items() if v is not None}
        allowed = {"preset", "carrier_hz", *_PARTS}
        extra = sorted(set(d) - allowed)
        if extra:
            raise SitlConfigError(f"{path}.{extra[0]}: unknown key")
        name = d.get("preset", "off")
        if name not in PRESETS:
            raise SitlConfigError(f"{path}.preset: must be one of {', '.join(PRESETS)}, got {name!r}")
        merged: dict = {k: (dict(v) if isinstance(v, dict) else v) for k, v in PRESETS[name].items()}
        for k, v in d.items():
            if k == "preset":
                continue
            if k in _PARTS and isinstance(v, dict) and isinstance(merged.get(k), dict):
                merged[k] = {**merged[k], **v}
            else:
                merged[k] = v
        kw: dict = {"carrier_hz": _num(merged, "carrier_hz", path, cls.carrier_hz, 1e6, 1e11)}
        for k, part in _PARTS.items():
            v = merged.get(k)
            kw[k] = None if v is None else part.from_dict(v, f"{path}.{k}")
        return cls(**kw)

    def to_dict(self) -> dict:
        """The mapping :meth:`from_dict` reads back to this configuration (no preset)."""
        out: dict = {"carrier_hz": self.carrier_hz}
        for k in _PARTS:
            v = getattr(self, k)
            if v is not None:
                out[k] = asdict(v)
        return out


# -- components ----------------------------------------------------------------------------------
class ShadowingField:
    """Zero-mean Gaussian field with covariance ``σ² exp(−r / d_c)`` over the plane.

    ``S(x) = σ sqrt(2/N) Σ_n cos(k_n · x + φ_n)`` with the wave vectors drawn from the field's
    spectral density: uniform directions and ``|k|`` with CDF ``1 − 1/sqrt(1 + (d_c |k|)²)`` (the
    2-D Fourier transform of the exponential), uniform phases.

    Parameters
    ----------
    cfg : ShadowingConfig
    rng : numpy.random.Generator
    """

    def __init__(self, cfg: ShadowingConfig, rng: np.random.Generator):
        n = cfg.sinusoids
        u = rng.random(n)
        k_mag = np.sqrt(1.0 / (1.0 - u) ** 2 - 1.0) / cfg.decorrelation_m        # rad/m
        theta = rng.uniform(0.0, 2.0 * np.pi, n)
        self.k_rad_per_m = np.stack([k_mag * np.cos(theta), k_mag * np.sin(theta)])  # (2, N)
        self.phase_rad = rng.uniform(0.0, 2.0 * np.pi, n)
        self.amp_db = cfg.sigma_db * math.sqrt(2.0 / n)

    def at(self, xy_m: NDArray) -> NDArray[np.float64]:
        """Shadowing (dB) at positions ``xy_m`` of shape (..., 2) (east, north m); shape (...).

        The phases are summed in float64 and their cosines taken in float32 (a tenth of the
        time: vectorised): within 20 km of the origin the field is off by under 0.01 dB.
        """
        xy = np.asarray(xy_m, dtype=np.float64)
        arg = (xy[..., :2] @ self.k_rad_per_m + self.phase_rad).astype(np.float32)
        np.cos(arg, out=arg)
        return self.amp_db * arg.sum(axis=-1, dtype=np.float64)


class RicianFading:
    """Per-drone Rician envelope (dB) with first-order (AR(1)) time correlation.

    The scattered part ``z`` (complex Gaussian, unit power) evolves as ``z ← ρ z + sqrt(1 − ρ²) w``
    with ``ρ = 0.5^(Δt / T_c)`` and ``T_c = 0.423 c / (f v)`` (the lag at which the envelope's
    correlation has fallen to about a half); the envelope is
    ``|sqrt(K/(K+1)) + sqrt(1/(K+1)) z|``, so its mean power is 1 (0 dB).

    Parameters
    ----------
    cfg : FadingConfig
    carrier_hz : float
    count : int
        Number of drones M.
    rng : numpy.random.Generator
    """

    def __init__(self, cfg: FadingConfig, carrier_hz: float, count: int, rng: np.random.Generator):
        self.cfg = cfg
        self.carrier_hz = carrier_hz
        self.rng = rng
        self.los = math.sqrt(cfg.k_factor / (cfg.k_factor + 1.0))
        self.scatter = math.sqrt(1.0 / (cfg.k_factor + 1.0))
        self.z = self._cn(count)
        self.last_t_s: float | None = None

    def _cn(self, n: int) -> NDArray[np.complex128]:
        w = self.rng.standard_normal((2, n))
        return (w[0] + 1j * w[1]) * math.sqrt(0.5)

    def coherence_time_s(self, speed_mps: NDArray) -> NDArray[np.float64]:
        """``T_c`` (s) at speed(s) ``speed_mps`` (m/s), floored at the environment's speed."""
        v = np.maximum(np.asarray(speed_mps, dtype=np.float64), self.cfg.environment_speed_mps)
        return 0.423 * C_MPS / (self.carrier_hz * v)

    def envelope(self, t_s: float, speed_mps: NDArray) -> NDArray[np.float64]:
        """Linear envelope at sim time ``t_s`` (s) for drone speeds ``speed_mps`` (M,) m/s."""
        if self.last_t_s is not None:
            dt = max(t_s - self.last_t_s, 0.0)
            rho = 0.5 ** (dt / self.coherence_time_s(speed_mps))
            self.z = rho * self.z + np.sqrt(1.0 - rho * rho) * self._cn(self.z.shape[0])
        self.last_t_s = t_s
        return np.abs(self.los + self.scatter * self.z)

    def gain_db(self, t_s: float, speed_mps: NDArray) -> NDArray[np.float64]:
        """Fading (dB) at ``t_s``, shape (M,), at most :data:`MIN_GAIN_DB` deep."""
        return np.maximum(20.0 * np.log10(np.maximum(self.envelope(t_s, speed_mps), 1e-12)),
                          MIN_GAIN_DB)


def attitude_from_accel(accel_mps2: NDArray, yaw_rad: NDArray) -> tuple[NDArray, NDArray]:
    """(roll, pitch) rad of multicopters from their horizontal acceleration (ENU, (M, 3)) and
    compass yaw (M,): as ``sitl_sim.physics`` reports them in ATTITUDE."""
    acc = np.asarray(accel_mps2, dtype=np.float64)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    fwd = acc[:, 1] * c + acc[:, 0] * s
    right = acc[:, 0] * c - acc[:, 1] * s
    return np.arctan2(right, G_MPS2), -np.arctan2(fwd, G_MPS2)


def body_frame_angles(los_enu_m: NDArray, roll_rad: NDArray, pitch_rad: NDArray,
                      yaw_rad: NDArray) -> NDArray[np.float64]:
    """The line of sight in the body frame (FRD: forward, right, down), unit vectors.

    Parameters
    ----------
    los_enu_m : ndarray, shape (M, 3)
        Drone → emitter vector (east, north, up) m.
    roll_rad, pitch_rad, yaw_rad : ndarray, shape (M,)
        Attitude (ZYX: yaw is the compass heading, positive pitch is nose up, positive roll is
        right wing down).

    Returns
    -------
    ndarray, shape (M, 3)
        Unit (forward, right, down) components.
    """
    v = np.asarray(los_enu_m, dtype=np.float64)
    n, e, d = v[:, 1], v[:, 0], -v[:, 2]
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    x1, y1 = cy * n + sy * e, -sy * n + cy * e            # undo yaw
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    x2, z2 = cp * x1 - sp * d, sp * x1 + cp * d           # undo pitch
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    y3, z3 = cr * y1 + sr * z2, -sr * y1 + cr * z2        # undo roll
    b = np.stack([x2, y3, z3], axis=-1)
    return b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)


class AntennaPattern:
    """Gain (dB, relative to the peak) of the receiver antenna toward a body-frame direction.

    * ``isotropic``: 0 dB;
    * ``dipole`` along the body's down axis: ``20 log10 |cos(π/2 cos θ) / sin θ|`` with θ the
      angle from the axis (0 dB broadside, a null straight above and below);
    * ``patch``: ``20 log10 cos ψ`` (a cos² power pattern) with ψ the angle from the boresight,
      no lower than ``−front_to_back_db``;

    all no deeper than :data:`MIN_GAIN_DB`, plus the airframe's ``rear_loss_db (1 − cos az)/2``
    (az the body azimuth, 0 ahead).
    """

    def __init__(self, cfg: AntennaConfig):
        self.cfg = cfg

    def gain_db(self, body_unit: NDArray) -> NDArray[np.float64]:
        """Gain (dB) toward the unit FRD directions ``body_unit`` (M, 3); shape (M,)."""
        b = np.asarray(body_unit, dtype=np.float64)
        cfg = self.cfg
        if cfg.pattern == "dipole":
            cos_t = np.clip(b[:, 2], -1.0, 1.0)
            sin_t = np.sqrt(1.0 - cos_t * cos_t)
            f = np.abs(np.cos(0.5 * np.pi * cos_t)) / np.maximum(sin_t, 1e-12)
            g = 20.0 * np.log10(np.maximum(f, 1e-12))
        elif cfg.pattern == "patch":
            cos_p = b[:, 0] if cfg.boresight == "forward" else b[:, 2]
            g = np.maximum(20.0 * np.log10(np.maximum(cos_p, 1e-12)), -cfg.front_to_back_db)
        else:
            g = np.zeros(b.shape[0])
        g = np.maximum(g, MIN_GAIN_DB)
        if cfg.rear_loss_db > 0.0:
            h = np.hypot(b[:, 0], b[:, 1])
            cos_az = np.where(h > 1e-9, b[:, 0] / np.maximum(h, 1e-12), 1.0)
            g = g - cfg.rear_loss_db * 0.5 * (1.0 - cos_az)
        return g


class TwoRayGround:
    """Gain (dB) of the two-ray ground model over the direct ray alone.

    ``20 log10 |1 + Γ (d_los / d_ref) exp(−j 2π (d_ref − d_los) / λ)|``, with the reflected path
    ``d_ref`` from the emitter's mirror image under the flat ground; no deeper than
    :data:`MIN_GAIN_DB`.
    """

    def __init__(self, cfg: TwoRayConfig, carrier_hz: float):
        self.cfg = cfg
        self.wavelength_m = C_MPS / carrier_hz

    def gain_db(self, horizontal_m: NDArray, uav_height_m: NDArray) -> NDArray[np.float64]:
        """At horizontal distances (M,) m and drone heights above ground (M,) m; shape (M,)."""
        r = np.asarray(horizontal_m, dtype=np.float64)
        h_r = np.maximum(np.asarray(uav_height_m, dtype=np.float64), 0.0)
        h_t = self.cfg.emitter_height_m
        d_los = np.sqrt(r * r + (h_r - h_t) ** 2)
        d_ref = np.sqrt(r * r + (h_r + h_t) ** 2)
        ph = 2.0 * np.pi * (d_ref - d_los) / self.wavelength_m
        a = self.cfg.reflection * d_los / np.maximum(d_ref, 1e-12)
        mag = np.abs(1.0 + a * np.exp(-1j * ph))
        return np.maximum(20.0 * np.log10(np.maximum(mag, 1e-12)), MIN_GAIN_DB)


class Interferer:
    """A stationary second emitter: its mean log-distance power (dBm) at the drones."""

    def __init__(self, cfg: InterfererConfig):
        self.cfg = cfg
        self.pos_m = np.array([cfg.x_m, cfg.y_m, 0.0])

    def los_enu_m(self, uav_m: NDArray) -> NDArray[np.float64]:
        """Drone → interferer vectors (M, 3) m."""
        return self.pos_m - np.asarray(uav_m, dtype=np.float64)

    def power_dbm(self, uav_m: NDArray) -> NDArray[np.float64]:
        """Mean power (dBm) at drone positions ``uav_m`` (M, 3) m; distance at least 1 m."""
        d = np.maximum(np.linalg.norm(self.los_enu_m(uav_m), axis=-1), 1.0)
        return self.cfg.p0_dbm - 10.0 * self.cfg.gamma * np.log10(d)


class Receiver:
    """Per-drone offset (dB, drawn once), then quantisation, dropouts and the sensitivity floor.

    Parameters
    ----------
    cfg : ReceiverConfig
    count : int
    rng : numpy.random.Generator
    """

    def __init__(self, cfg: ReceiverConfig, count: int, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.offset_db = rng.uniform(-cfg.offset_db, cfg.offset_db, count)

    def read(self, power_dbm: NDArray) -> NDArray[np.float64]:
        """Readings (dBm) of powers ``power_dbm`` (M,); NaN where nothing is received."""
        x = np.asarray(power_dbm, dtype=np.float64) + self.offset_db
        q = self.cfg.quantisation_db
        if q > 0.0:
            x = np.floor(x / q + 0.5) * q
        lost = self.rng.random(x.shape[0]) < self.cfg.dropout_prob
        if self.cfg.sensitivity_dbm is not None:
            lost |= x < self.cfg.sensitivity_dbm
        return np.where(lost, np.nan, x)


class Channel:
    """The enabled components of a :class:`ChannelConfig`, applied to base RSS samples.

    Parameters
    ----------
    cfg : ChannelConfig
    count : int
        Number of drones M.
    seed : numpy.random.SeedSequence
        Each component draws from its own child, so turning one on leaves the others' draws as
        they were.
    """

    def __init__(self, cfg: ChannelConfig, count: int, seed: np.random.SeedSequence):
        self.cfg = cfg
        ss = seed.spawn(len(_PARTS))
        gens = {k: np.random.Generator(np.random.PCG64(s)) for k, s in zip(_PARTS, ss, strict=True)}
        self.shadowing = (ShadowingField(cfg.shadowing, gens["shadowing"])
                          if cfg.shadowing is not None and cfg.shadowing.sigma_db > 0 else None)
        self.fading = (RicianFading(cfg.fading, cfg.carrier_hz, count, gens["fading"])
                       if cfg.fading is not None else None)
        self.antenna = AntennaPattern(cfg.antenna) if cfg.antenna is not None else None
        self.two_ray = TwoRayGround(cfg.two_ray, cfg.carrier_hz) if cfg.two_ray is not None else None
        self.interferer = Interferer(cfg.interferer) if cfg.interferer is not None else None
        self.receiver = (Receiver(cfg.receiver, count, gens["receiver"])
                         if cfg.receiver is not None else None)

    def apply(self, base_dbm: NDArray, t_s: float, uav_m: NDArray, vel_mps: NDArray,
              accel_mps2: NDArray, yaw_rad: NDArray, emitter_m: NDArray) -> NDArray[np.float64]:
        """The channel's readings from the base samples.

        Parameters
        ----------
        base_dbm : ndarray, shape (M,)
            Log-distance samples (dBm).
        t_s : float
            Sim time (s).
        uav_m, vel_mps, accel_mps2 : ndarray, shape (M, 3)
            Drones' true ENU position (m, up above the ground), velocity, acceleration.
        yaw_rad : ndarray, shape (M,)
            Compass heading (rad).
        emitter_m : ndarray, shape (2,)
            Emitter (east, north) m, on the ground.

        Returns
        -------
        ndarray, shape (M,)
            Readings (dBm), NaN where the receiver got nothing.
        """
        uav = np.asarray(uav_m, dtype=np.float64)
        rss = np.array(base_dbm, dtype=np.float64)
        tgt = np.asarray(emitter_m, dtype=np.float64)
        if self.shadowing is not None:
            rss += self.shadowing.at(uav[:, :2])
        if self.two_ray is not None:
            rss += self.two_ray.gain_db(np.hypot(uav[:, 0] - tgt[0], uav[:, 1] - tgt[1]), uav[:, 2])
        if self.antenna is not None or self.interferer is not None:
            roll, pitch = attitude_from_accel(accel_mps2, yaw_rad)
        if self.antenna is not None:
            los = np.column_stack([tgt[0] - uav[:, 0], tgt[1] - uav[:, 1], -uav[:, 2]])
            rss += self.antenna.gain_db(body_frame_angles(los, roll, pitch, yaw_rad))
        if self.fading is not None:
            v = np.asarray(vel_mps, dtype=np.float64)
            rss += self.fading.gain_db(t_s, np.linalg.norm(v, axis=-1))
        if self.interferer is not None:
            i_dbm = self.interferer.power_dbm(uav)
            if self.antenna is not None:
                b = body_frame_angles(self.interferer.los_enu_m(uav), roll, pitch, yaw_rad)
                i_dbm = i_dbm + self.antenna.gain_db(b)
            rss = 10.0 * np.log10(10.0 ** (rss / 10.0) + 10.0 ** (i_dbm / 10.0))
        if self.receiver is not None:
            rss = self.receiver.read(rss)
        return rss
