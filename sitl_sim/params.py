"""The parameter set each vehicle exposes over the MAVLink parameter protocol (ArduCopter names).

Values are stored as floats; ``type`` is the ``MAV_PARAM_TYPE`` reported in ``PARAM_VALUE`` (the
value itself is sent as a float, ArduPilot's "C cast" encoding).
"""

from __future__ import annotations

import math

__all__ = ["ParamStore", "INT8", "INT16", "INT32", "REAL32"]

INT8, INT16, INT32, REAL32 = 2, 4, 6, 9

# name: (default, type, lo, hi)   (units as ArduCopter: cm, cm/s, s)
_DEFS: dict[str, tuple[float, int, float, float]] = {
    "SYSID_THISMAV": (1, INT16, 1, 255),
    "SYSID_MYGCS": (255, INT16, 1, 255),
    "WPNAV_SPEED": (1200, REAL32, 20, 10000),
    "WPNAV_ACCEL": (300, REAL32, 50, 5000),
    "WPNAV_SPEED_UP": (250, REAL32, 10, 5000),
    "WPNAV_SPEED_DN": (150, REAL32, 10, 5000),
    "WPNAV_RADIUS": (200, REAL32, 5, 100000),
    "RTL_ALT": (1500, INT32, 0, 800000),
    "LAND_SPEED": (50, INT16, 30, 200),
    "LAND_ALT_LOW": (1000, INT16, 100, 10000),
    "FENCE_ENABLE": (0, INT8, 0, 1),
    "FENCE_RADIUS": (300, REAL32, 30, 100000),
    "FENCE_ALT_MAX": (100, REAL32, 10, 1000),
    "FS_GCS_ENABLE": (0, INT8, 0, 7),
    "FS_GCS_TIMEOUT": (5, REAL32, 0.1, 120),
    "GUID_TIMEOUT": (3, REAL32, 0.1, 5),
    "BATT_CAPACITY": (20000, INT32, 0, 1e7),
    "BATT_LOW_MAH": (0, REAL32, 0, 1e7),
    "BATT_FS_LOW_ACT": (2, INT8, 0, 2),
    "DISARM_DELAY": (10, INT8, 0, 127),
    "SR0_POSITION": (2, INT16, 0, 50),
}


class ParamStore:
    """Ordered name → value store with ArduCopter ranges.

    Parameters
    ----------
    overrides : dict
        Initial values that differ from the defaults (e.g. ``SYSID_THISMAV``).
    """

    def __init__(self, overrides: dict[str, float] | None = None):
        self._names = list(_DEFS)
        self._values = {k: float(v[0]) for k, v in _DEFS.items()}
        for k, v in (overrides or {}).items():
            self._values[k] = float(v)

    def __len__(self) -> int:
        return len(self._names)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __contains__(self, name: str) -> bool:
        return name in self._values

    def index(self, name: str) -> int:
        return self._names.index(name)

    def name_at(self, index: int) -> str:
        return self._names[index]

    def type_of(self, name: str) -> int:
        return _DEFS[name][1]

    def set(self, name: str, value: float) -> bool:
        """Set ``name``; False (and nothing changes) when out of range or not finite."""
        _, typ, lo, hi = _DEFS[name]
        if not math.isfinite(value) or not lo <= value <= hi:
            return False
        self._values[name] = float(round(value)) if typ != REAL32 else float(value)
        return True

    def items(self):
        return [(n, self._values[n]) for n in self._names]
