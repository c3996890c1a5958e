"""The ``scenario.channel`` section of a mission: the simulated RF channel (``docs/contracts.md`` §6.5).

Validated here with the mission; ``sitl_sim`` reads the same mapping (``sitl_sim.channel``) and
resolves ``preset``. Every component is off unless given; a component given as ``{}`` is on
with the defaults below.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["Channel", "Shadowing", "Fading", "Antenna", "TwoRay", "Receiver", "Interferer"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, str_strip_whitespace=True)


class Shadowing(_Strict):
    """Log-normal shadowing with exponential spatial correlation ``exp(−r / decorrelation_m)``."""

    sigma_db: Annotated[float, Field(ge=0, le=30, allow_inf_nan=False)] = 6.0
    decorrelation_m: Annotated[float, Field(ge=0.1, le=1e5, allow_inf_nan=False)] = 100.0
    sinusoids: Annotated[int, Field(ge=8, le=8192)] = 256


class Fading(_Strict):
    """Rician small-scale fading (``k_factor`` linear; 0 is Rayleigh)."""

    k_factor: Annotated[float, Field(ge=0, le=1e4, allow_inf_nan=False)] = 4.0
    environment_speed_mps: Annotated[float, Field(ge=1e-3, le=100, allow_inf_nan=False)] = 0.1


class Antenna(_Strict):
    """The drones' receiving antenna in their body frame."""

    pattern: Literal["isotropic", "dipole", "patch"] = "dipole"
    boresight: Literal["forward", "down"] = "forward"
    front_to_back_db: Annotated[float, Field(ge=0, le=40, allow_inf_nan=False)] = 20.0
    rear_loss_db: Annotated[float, Field(ge=0, le=40, allow_inf_nan=False)] = 0.0


class TwoRay(_Strict):
    """Flat-ground reflection interfering with the direct ray."""

    emitter_height_m: Annotated[float, Field(ge=0, le=1000, allow_inf_nan=False)] = 1.5
    reflection: Annotated[float, Field(ge=-1, le=1, allow_inf_nan=False)] = -0.9


class Receiver(_Strict):
    """Per-drone offsets (uniform in ±offset_db), quantisation, sensitivity floor, dropouts."""

    offset_db: Annotated[float, Field(ge=0, le=40, allow_inf_nan=False)] = 0.0
    quantisation_db: Annotated[float, Field(ge=0, le=20, allow_inf_nan=False)] = 0.0
    sensitivity_dbm: Annotated[float, Field(ge=-200, le=100, allow_inf_nan=False)] | None = None
    dropout_prob: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.0


class Interferer(_Strict):
    """A second, stationary emitter on the same channel."""

    x_m: Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]
    y_m: Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]
    p0_dbm: Annotated[float, Field(ge=-100, le=100, allow_inf_nan=False)] = 20.0
    gamma: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] = 2.5


class Channel(_Strict):
    """The simulated RF channel: ``preset`` (``off`` or ``realistic``), then explicit components
    merged key by key over the preset's."""

    preset: Literal["off", "realistic"] = "off"
    carrier_hz: Annotated[float, Field(ge=1e6, le=1e11, allow_inf_nan=False)] = 462.7e6
    shadowing: Shadowing | None = None
    fading: Fading | None = None
    antenna: Antenna | None = None
    two_ray: TwoRay | None = None
    receiver: Receiver | None = None
    interferer: Interferer | None = None
