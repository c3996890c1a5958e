"""The swarm's local East-North-Up frame ↔ WGS-84 (through pymap3d); flat ground at the origin."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray

__all__ = ["EnuFrame"]


@dataclass(frozen=True)
class EnuFrame:
    """ENU frame at ``(lat0_deg, lon0_deg, alt0_m)``: x = east, y = north, up = height (m)."""

    lat0_deg: float
    lon0_deg: float
    alt0_m: float

    def to_geodetic(self, x_m: ArrayLike, y_m: ArrayLike, up_m: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
        """(lat_deg, lon_deg, alt_m AMSL), each of the broadcast shape of the inputs."""
        lat, lon, alt = pymap3d.enu2geodetic(x_m, y_m, up_m, self.lat0_deg, self.lon0_deg, self.alt0_m)
        return np.asarray(lat, float), np.asarray(lon, float), np.asarray(alt, float)

    def to_local(self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> tuple[float, float, float]:
        """(x_m, y_m, up_m) of a geodetic point (``alt_m`` AMSL)."""
        e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, self.lat0_deg, self.lon0_deg, self.alt0_m)
        return float(e), float(n), float(u)
