"""The mission's local East-North frame ↔ WGS-84, through pymap3d."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray

__all__ = ["LocalFrame"]


@dataclass(frozen=True)
class LocalFrame:
    """East-North-Up frame at ``(lat0_deg, lon0_deg, alt0_m)``; x = east, y = north, metres."""

    lat0_deg: float
    lon0_deg: float
    alt0_m: float = 0.0

    def to_local(
        self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """(..., 3) east, north, up (m) of geodetic points (``alt_m`` AMSL, default the origin's)."""
        alt = self.alt0_m if alt_m is None else alt_m
        e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt, self.lat0_deg, self.lon0_deg, self.alt0_m)
        return np.stack(np.broadcast_arrays(e, n, u), axis=-1).astype(np.float64)

    def to_geodetic(
        self, x_m: ArrayLike, y_m: ArrayLike, up_m: ArrayLike = 0.0
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(lat_deg, lon_deg, alt_m AMSL) of local points."""
        lat, lon, alt = pymap3d.enu2geodetic(x_m, y_m, up_m, self.lat0_deg, self.lon0_deg, self.alt0_m)
        return np.asarray(lat, float), np.asarray(lon, float), np.asarray(alt, float)
