"""The simulated emitter: a ground target following scripted CV / CT / CA segments.

The dictionary shape is exactly the mission's ``scenario`` section (``gcs_loc.mission.models``)::

    {"emitter_start": {"x_m": 0, "y_m": 0, "speed_mps": 0, "heading_deg": 0},
     "segments": [{"mode": "cv" | "ct" | "ca", "duration_s": 60,
                   "turn_rate_dps": 0.0, "accel_mps2": 0.0}, ...],
     "channel": {...}}                  # optional: the RF channel, sitl_sim.channel

Headings are compass headings (0 = north = +y, 90 = east = +x); a positive turn rate turns
clockwise (the heading grows). After the last segment the emitter continues at constant velocity.
A ``ca`` segment that decelerates to a stop stays stopped until the segment ends.

The truth is closed form, a pure function of sim time: :meth:`Scenario.state` is vectorised over
``t_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sitl_sim.channel import ChannelConfig
from sitl_sim.errors import SitlConfigError

__all__ = ["EmitterStart", "Segment", "Scenario"]

MAX_LOCAL_M = 1.0e6
MODES = ("cv", "ct", "ca")


def _num(d: dict, key: str, path: str, default: float, lo: float, hi: float) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise SitlConfigError(f"{path}.{key}: must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v) or not lo <= v <= hi:
        raise SitlConfigError(f"{path}.{key}: must be finite and in [{lo:g}, {hi:g}], got {v!r}")
    return v


def _check_keys(d: Any, allowed: set[str], path: str) -> dict:
    if not isinstance(d, dict):
        raise SitlConfigError(f"{path}: must be a mapping, got {type(d).__name__}")
    extra = sorted(set(d) - allowed)
    if extra:
        raise SitlConfigError(f"{path}.{extra[0]}: unknown key")
    return d


@dataclass(frozen=True)
class EmitterStart:
    """Start state: position (m, local east/north), speed (m/s) and compass heading (deg)."""

    x_m: float = 0.0
    y_m: float = 0.0
    speed_mps: float = 0.0
    heading_deg: float = 0.0


@dataclass(frozen=True)
class Segment:
    """One motion segment: ``cv``, ``ct`` (``turn_rate_dps``) or ``ca`` (``accel_mps2``)."""

    mode: str
    duration_s: float
    turn_rate_dps: float = 0.0
    accel_mps2: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise SitlConfigError(f"segment mode must be one of {MODES}, got {self.mode!r}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise SitlConfigError(f"segment duration_s must be > 0, got {self.duration_s!r}")
        if self.mode == "ct" and self.turn_rate_dps == 0.0:
            raise SitlConfigError("a 'ct' segment needs a non-zero turn_rate_dps")
        if self.mode == "ca" and self.accel_mps2 == 0.0:
            raise SitlConfigError("a 'ca' segment needs a non-zero accel_mps2")
        if self.mode != "ct" and self.turn_rate_dps != 0.0:
            raise SitlConfigError(f"turn_rate_dps is only for 'ct' segments, not {self.mode!r}")
        if self.mode != "ca" and self.accel_mps2 != 0.0:
            raise SitlConfigError(f"accel_mps2 is only for 'ca' segments, not {self.mode!r}")


@dataclass(frozen=True)
class Scenario:
    """Scripted emitter motion and the RF channel; see the module docstring for the shape."""

    emitter_start: EmitterStart = field(default_factory=EmitterStart)
    segments: tuple[Segment, ...] = ()
    channel: ChannelConfig = field(default_factory=ChannelConfig)

    def __post_init__(self) -> None:
        object.__setattr__(self, "segments", tuple(self.segments))
        # Start state (t0, x, y, speed, heading_rad) of every segment, plus the final CV one.
        t0, x, y = 0.0, self.emitter_start.x_m, self.emitter_start.y_m
        v, h = self.emitter_start.speed_mps, math.radians(self.emitter_start.heading_deg)
        starts = []
        for seg in self.segments:
            starts.append((t0, x, y, v, h))
            dx, dy, v, h = _advance(seg, v, h, seg.duration_s)
            x, y, t0 = x + dx, y + dy, t0 + seg.duration_s
        starts.append((t0, x, y, v, h))
        object.__setattr__(self, "_starts", np.array(starts, dtype=np.float64))
        object.__setattr__(self, "_omega", np.array(
            [math.radians(s.turn_rate_dps) for s in self.segments] + [0.0]))
        object.__setattr__(self, "_acc", np.array([s.accel_mps2 for s in self.segments] + [0.0]))

    # -- construction -----------------------------------------------------------------------------
    @classmethod
    def stationary(cls, x_m: float = 0.0, y_m: float = 0.0) -> Scenario:
        """An emitter that does not move."""
        return cls(EmitterStart(x_m=x_m, y_m=y_m), (Segment("cv", 3600.0),))

    @classmethod
    def from_dict(cls, d: dict | None) -> Scenario:
        """Build from the mission's ``scenario`` mapping (or its pydantic model); unknown keys and
        bad values raise.

        Raises
        ------
        SitlConfigError
            With the key path of the first problem (``scenario.segments[1].mode: ...``).
        """
        if hasattr(d, "model_dump"):          # a gcs_loc.mission Scenario object
            d = d.model_dump()
        d = _check_keys(d, {"emitter_start", "segments", "channel"}, "scenario")
        es = _check_keys(d.get("emitter_start", {}) or {},
                         {"x_m", "y_m", "speed_mps", "heading_deg"}, "scenario.emitter_start")
        p = "scenario.emitter_start"
        start = EmitterStart(
            x_m=_num(es, "x_m", p, 0.0, -MAX_LOCAL_M, MAX_LOCAL_M),
            y_m=_num(es, "y_m", p, 0.0, -MAX_LOCAL_M, MAX_LOCAL_M),
            speed_mps=_num(es, "speed_mps", p, 0.0, 0.0, 100.0),
            heading_deg=_num(es, "heading_deg", p, 0.0, -360.0, 360.0),
        )
        segs_in = d.get("segments")
        if not isinstance(segs_in, list) or not segs_in:
            raise SitlConfigError("scenario.segments: must be a non-empty list")
        segs = []
        for i, s in enumerate(segs_in):
            p = f"scenario.segments[{i}]"
            s = _check_keys(s, {"mode", "duration_s", "turn_rate_dps", "accel_mps2"}, p)
            mode = s.get("mode")
            if mode not in MODES:
                raise SitlConfigError(f"{p}.mode: must be one of {', '.join(MODES)}, got {mode!r}")
            if "duration_s" not in s:
                raise SitlConfigError(f"{p}.duration_s: missing")
            try:
                segs.append(Segment(
                    mode=mode,
                    duration_s=_num(s, "duration_s", p, 0.0, 1e-9, 1e6),
                    turn_rate_dps=_num(s, "turn_rate_dps", p, 0.0, -180.0, 180.0),
                    accel_mps2=_num(s, "accel_mps2", p, 0.0, -10.0, 10.0),
                ))
            except SitlConfigError as e:
                if str(e).startswith("scenario."):
                    raise
                raise SitlConfigError(f"{p}: {e}") from None
        return cls(start, tuple(segs), ChannelConfig.from_dict(d.get("channel")))

    @classmethod
    def from_yaml(cls, path: str | Path) -> Scenario:
        """Read a YAML file holding either a scenario mapping or a mission with ``scenario:``."""
        import yaml

        p = Path(path)
        try:
            data = yaml.safe_load(p.read_text(encoding="utf-8"))
        except OSError as e:
            raise SitlConfigError(f"{p}: cannot read scenario file ({e.strerror})") from None
        except yaml.YAMLError as e:
            raise SitlConfigError(f"{p}: not valid YAML ({e.__class__.__name__})") from None
        if isinstance(data, dict) and "scenario" in data and "segments" not in data:
            data = data["scenario"]
        try:
            return cls.from_dict(data)
        except SitlConfigError as e:
            raise SitlConfigError(f"{p}: {e}") from None

    def to_dict(self) -> dict:
        """The mission-shaped mapping (inverse of :meth:`from_dict`)."""
        es = self.emitter_start
        return {
            "emitter_start": {"x_m": es.x_m, "y_m": es.y_m, "speed_mps": es.speed_mps,
                              "heading_deg": es.heading_deg},
            "segments": [{"mode": s.mode, "duration_s": s.duration_s,
                          "turn_rate_dps": s.turn_rate_dps, "accel_mps2": s.accel_mps2}
                         for s in self.segments],
            **({"channel": self.channel.to_dict()} if self.channel.enabled else {}),
        }

    # -- truth --------------------------------------------------------------------------------
    @property
    def duration_s(self) -> float:
        """Total scripted duration (s); the emitter continues CV afterwards."""
        return float(self._starts[-1, 0])

    def state(self, t_s: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
        """Emitter truth at sim time(s) ``t_s`` (s, negative clamps to 0).

        Parameters
        ----------
        t_s : array_like, shape (N,) or scalar

        Returns
        -------
        pos_m : ndarray, shape (..., 2)
            (east, north) metres.
        vel_mps : ndarray, shape (..., 2)
            (east, north) m/s.
        mode_index : ndarray of int, shape (...)
            Index of the active segment (``len(segments)`` in the final CV tail).
        """
        t = np.maximum(np.asarray(t_s, dtype=np.float64), 0.0)
        starts = self._starts
        idx = np.searchsorted(starts[:, 0], t, side="right") - 1
        idx = np.clip(idx, 0, len(starts) - 1)
        t0, x0, y0, v0, h0 = (starts[idx, k] for k in range(5))
        tau = t - t0
        n = len(self.segments)
        omega = self._omega[idx]
        acc = self._acc[idx]
        dx, dy, v, h = _advance_arrays(omega, acc, v0, h0, tau)
        pos = np.stack([x0 + dx, y0 + dy], axis=-1)
        vel = np.stack([v * np.sin(h), v * np.cos(h)], axis=-1)
        return pos, vel, np.minimum(idx, n)

    def emitter_truth(self, t_s: float) -> tuple[float, float]:
        """(x_m, y_m) of the emitter at sim time ``t_s`` (s)."""
        pos, _, _ = self.state(t_s)
        return float(pos[0]), float(pos[1])

    def mode_at(self, t_s: float) -> str:
        """The motion mode (``cv``/``ct``/``ca``) active at ``t_s``; ``cv`` after the script."""
        _, _, i = self.state(t_s)
        i = int(i)
        return self.segments[i].mode if i < len(self.segments) else "cv"


def _advance_arrays(omega, acc, v0, h0, tau):
    """Closed-form displacement, speed and heading after ``tau`` s (arrays broadcast).

    CT: x = v/ω (cos h0 − cos h), y = v/ω (sin h − sin h0) with h = h0 + ω τ (compass heading).
    CA: s = v0 τ + a τ²/2 along the heading, the speed clamped at 0 (a stopped target stays).
    """
    omega = np.asarray(omega, dtype=np.float64)
    acc = np.asarray(acc, dtype=np.float64)
    tau = np.asarray(tau, dtype=np.float64)
    turning = np.abs(omega) > 0
    safe_w = np.where(turning, omega, 1.0)
    h = h0 + omega * tau
    # CA with stop: time to stop where decelerating
    t_stop = np.where(acc < 0, v0 / np.where(acc < 0, -acc, 1.0), np.inf)
    tm = np.minimum(tau, t_stop)
    s = v0 * tm + 0.5 * acc * tm * tm
    v = np.maximum(v0 + acc * tm, 0.0)
    dx_line, dy_line = s * np.sin(h0), s * np.cos(h0)
    dx_turn = v0 / safe_w * (np.cos(h0) - np.cos(h))
    dy_turn = v0 / safe_w * (np.sin(h) - np.sin(h0))
    dx = np.where(turning, dx_turn, dx_line)
    dy = np.where(turning, dy_turn, dy_line)
    return dx, dy, v, h


def _advance(seg: Segment, v0: float, h0: float, tau: float) -> tuple[float, float, float, float]:
    dx, dy, v, h = _advance_arrays(math.radians(seg.turn_rate_dps), seg.accel_mps2, v0, h0, tau)
    return float(dx), float(dy), float(v), float(h)
