"""The ``scenario.channel`` section of a mission: the simulated RF channel (``docs/contracts.md`` §6.5).

Validated here with the mission; ``sitl_sim`` reads the same mapping (``sitl_sim.channel``),
resolves ``preset`` and fills in the defaults. Every component is off unless given; a component
given as ``{}`` is on with its defaults. Every key defaults to ``None`` ("not given"), so that a
value written in the file survives ``model_dump(exclude_defaults=True)`` even where it equals
the default (``receiver: {offset_db: 0}`` over ``preset: realistic`` turns the offsets off).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["Channel", "Shadowing", "Fading", "Antenna", "TwoRay", "Receiver", "Interferer"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, str_strip_whitespace=True)


def _num(lo: float, hi: float, *, gt: bool = False):
    bound = Field(gt=lo, le=hi, allow_inf_nan=False) if gt else Field(ge=lo, le=hi,
                                                                       allow_inf_nan=False)
    return Annotated[float, bound] | None


class Shadowing(_Strict):
    """Log-normal shadowing, correlation ``exp(−r / decorrelation_m)`` (defaults 6 dB, 100 m, 256)."""

    sigma_db: _num(0, 30) = None
    decorrelation_m: _num(0.1, 1e5) = None
    sinusoids: Annotated[int, Field(ge=8, le=8192)] | None = None


class Fading(_Strict):
    """Rician small-scale fading (``k_factor`` linear, default 4; 0 is Rayleigh)."""

    k_factor: _num(0, 1e4) = None
    environment_speed_mps: _num(1e-3, 100) = None


class Antenna(_Strict):
    """The drones' receiving antenna in their body frame (default a dipole, patch forward)."""

    pattern: Literal["isotropic", "dipole", "patch"] | None = None
    boresight: Literal["forward", "down"] | None = None
    front_to_back_db: _num(0, 40) = None
    rear_loss_db: _num(0, 40) = None


class TwoRay(_Strict):
    """Flat-ground reflection interfering with the direct ray (defaults 1.5 m, −0.9)."""

    emitter_height_m: _num(0, 1000) = None
    reflection: _num(-1, 1) = None


class Receiver(_Strict):
    """Per-drone offsets (uniform in ±offset_db), quantisation, sensitivity floor, dropouts."""

    offset_db: _num(0, 40) = None
    quantisation_db: _num(0, 20) = None
    sensitivity_dbm: _num(-200, 100) = None
    dropout_prob: _num(0, 1) = None


class Interferer(_Strict):
    """A second, stationary emitter on the same channel (defaults 20 dBm, γ 2.5)."""

    x_m: Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]
    y_m: Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]
    p0_dbm: _num(-100, 100) = None
    gamma: _num(0, 10, gt=True) = None


class Channel(_Strict):
    """The simulated RF channel: ``preset`` (``off`` or ``realistic``), then explicit components
    merged key by key over the preset's."""

    preset: Literal["off", "realistic"] | None = None
    carrier_hz: _num(1e6, 1e11) = None
    shadowing: Shadowing | None = None
    fading: Fading | None = None
    antenna: Antenna | None = None
    two_ray: TwoRay | None = None
    receiver: Receiver | None = None
    interferer: Interferer | None = None
