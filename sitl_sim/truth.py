"""Truth CSV: one row per RSS epoch with the emitter's and every vehicle's true state.

Columns: ``t_s, time_boot_ms, emitter_x_m, emitter_y_m, emitter_vx_mps, emitter_vy_mps, mode``,
then for each vehicle (by sysid k) ``uav<k>_x_m, uav<k>_y_m, uav<k>_alt_m, uav<k>_rss_dbm``
(true position in the swarm's local frame, height above ground, and the RSS value sent, outliers
included). Flushed every row.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from sitl_sim.errors import SitlConfigError

__all__ = ["TruthCsvWriter"]


class TruthCsvWriter:
    """Write the truth CSV.

    Parameters
    ----------
    path : path
    sysids : sequence of int
    """

    def __init__(self, path: str | Path, sysids):
        try:
            self._f = open(Path(path), "w", newline="", encoding="utf-8")  # noqa: SIM115
        except OSError as e:
            raise SitlConfigError(f"cannot write truth CSV {path} ({e.strerror})") from None
        self._w = csv.writer(self._f)
        head = ["t_s", "time_boot_ms", "emitter_x_m", "emitter_y_m", "emitter_vx_mps",
                "emitter_vy_mps", "mode"]
        for k in sysids:
            head += [f"uav{k}_x_m", f"uav{k}_y_m", f"uav{k}_alt_m", f"uav{k}_rss_dbm"]
        self._w.writerow(head)

    def write(self, t_s: float, time_boot_ms: int, pos_m, vel_mps, mode: str, uav_m: np.ndarray,
              rss_dbm: np.ndarray) -> None:
        """One row; ``uav_m`` (M, 3), ``rss_dbm`` (M,)."""
        row = [f"{t_s:.3f}", time_boot_ms, f"{pos_m[0]:.3f}", f"{pos_m[1]:.3f}",
               f"{vel_mps[0]:.4f}", f"{vel_mps[1]:.4f}", mode]
        for p, r in zip(uav_m, rss_dbm, strict=True):
            row += [f"{p[0]:.3f}", f"{p[1]:.3f}", f"{p[2]:.3f}", f"{r:.3f}"]
        self._w.writerow(row)
        self._f.flush()

    def close(self) -> None:
        self._f.close()
