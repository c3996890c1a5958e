"""Readers of two public real-RSS data sets with the transmitters' true positions.

Each recording becomes a :class:`Recording`: one row per RSS sample (time, receiver, RSS,
receiver position), the true transmitter position, and the assumptions the conversion made.
:mod:`gcs_loc.tools.rss2tlog` writes a recording as a tlog that ``gcs-loc replay`` reads
(``docs/contracts.md`` §4.1, ``docs/realdata.md``).

The two formats:

* **POWDER FRS** (outdoor, 462.7 MHz, MIT licence): one JSON file per recording mapping a time
  stamp ``"YYYY-mm-dd HH:MM:SS"`` to ``{"rx_data": [[rss_db, lat, lon, name], ...],
  "tx_coords": [[lat, lon]], ...}``. Receivers are fixed or on shuttles; RSS is relative to each
  device (uncalibrated).
* **BLE calib2021** (indoor, 2.4 GHz, CC BY 4.0): a folder with ``calibration_df.csv`` (``ts`` ns,
  ``x``, ``y`` m, ``rssi_1..rssi_6`` dBm of a robot's tag heard by six fixed nodes) and
  ``anchors.csv`` (``id, x, y, z``). By reciprocity each node is an "emitter" and the robot one
  moving receiver: one recording per node.
"""

from __future__ import annotations

import csv
import datetime as dt
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from gcs_loc.errors import InputError
from gcs_loc.geo import LocalFrame

__all__ = [
    "Recording",
    "DataSetCredit",
    "CREDITS",
    "BLE_ORIGIN",
    "DEFAULT_TAG_HEIGHT_M",
    "load_powder",
    "load_ble",
    "load_recordings",
]

# The BLE flat has only local coordinates; it is placed at this arbitrary geodetic point.
BLE_ORIGIN = LocalFrame(52.2200, 21.0100, 100.0)
# Height of the robot's tag above the floor: not given by the data set, assumed.
DEFAULT_TAG_HEIGHT_M = 0.5
# A receiver whose reported positions span less than this is taken as fixed.
FIXED_SPAN_M = 1.0


@dataclass(frozen=True)
class DataSetCredit:
    """Where a data set comes from and under which licence (cite it when you use it)."""

    dataset: str
    source: str
    licence: str
    citation: str


CREDITS = {
    "powder-frs": DataSetCredit(
        "powder-frs",
        "GitHub mhrafi66/wireless_localization_frs_uofu (commit 44ff59206a7e): measurements of "
        "the POWDER testbed, University of Utah",
        "MIT",
        "POWDER testbed RSS localization data set, 462.7 MHz FRS transmitters, University of Utah",
    ),
    "ble-calib2021": DataSetCredit(
        "ble-calib2021",
        "GitHub marckolak/ble-rss-fingerprints-calib2021 (commit 0a69aaa7006), Zenodo DOI "
        "10.5281/zenodo.5457591",
        "CC BY 4.0",
        "M. Kolakowski, \"Automated Calibration of RSS Fingerprinting Based Systems Using a "
        "Mobile Robot and Machine Learning\", Sensors 21, 6270 (2021)",
    ),
}


@dataclass(frozen=True)
class Recording:
    """One real recording: N RSS samples at known receiver positions, and the true emitter.

    Attributes
    ----------
    name : str
        File-name-safe name (``powder-stationary0``, ``ble-node3``).
    dataset : str
        A key of :data:`CREDITS`.
    source : str
        The file the samples come from (its name).
    t0_unix_s : float
        Wall time of ``t_s == 0``, seconds since the Unix epoch.
    t_s : ndarray, shape (N,)
        Sample times from the recording's start, s, non-decreasing.
    receiver : ndarray of int, shape (N,)
        Index into ``receivers`` of the receiver of each sample.
    receivers : tuple of str
        Receiver names, sorted.
    rss_db : ndarray, shape (N,)
        Received signal strength, dB (dBm for BLE; relative to each device for POWDER), finite.
    lat_deg, lon_deg : ndarray, shape (N,)
        The receiver's position at each sample, degrees.
    height_m : ndarray, shape (N,)
        The receiver's height above the emitter, m (0 where unknown).
    truth_lat_deg, truth_lon_deg : float
        The emitter's true position (median over the recording), degrees.
    truth_spread_m : float
        Largest distance of a per-snapshot true position from that median, m (0 for a node).
    assumptions : tuple of str
        What the conversion assumed, one sentence each.
    """

    name: str
    dataset: str
    source: str
    t0_unix_s: float
    t_s: NDArray[np.float64]
    receiver: NDArray[np.int64]
    receivers: tuple[str, ...]
    rss_db: NDArray[np.float64]
    lat_deg: NDArray[np.float64]
    lon_deg: NDArray[np.float64]
    height_m: NDArray[np.float64]
    truth_lat_deg: float
    truth_lon_deg: float
    truth_spread_m: float
    assumptions: tuple[str, ...]

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t_s.shape[0])

    def frame(self) -> LocalFrame:
        """A local frame at the true emitter (errors measured in it are metres on the ground)."""
        return LocalFrame(self.truth_lat_deg, self.truth_lon_deg, 0.0)

    def local_m(self, frame: LocalFrame | None = None) -> NDArray[np.float64]:
        """(N, 3) receiver east, north (m, in ``frame``, default :meth:`frame`) and height (m)."""
        f = frame if frame is not None else self.frame()
        en = f.to_local(self.lat_deg, self.lon_deg)[:, :2]
        return np.column_stack([en, self.height_m])

    def fixed(self) -> NDArray[np.bool_]:
        """(R,) whether each receiver stayed within :data:`FIXED_SPAN_M` over the recording."""
        xy = self.local_m()[:, :2]
        span = np.zeros(len(self.receivers))
        for r in range(len(self.receivers)):
            pts = xy[self.receiver == r]
            if pts.shape[0] > 1:
                span[r] = float(np.max(np.ptp(pts, axis=0)))
        return span < FIXED_SPAN_M


def _fail(path: Path, what: str) -> InputError:
    return InputError(f"{path}: {what}")


def load_powder(path: Path) -> Recording:
    """One POWDER FRS recording (``stationary<k>.json``).

    Raises
    ------
    InputError
        Unreadable, not JSON, not the format, or without a finite RSS sample.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _fail(path, f"cannot be read as a POWDER recording ({exc})") from exc
    if not isinstance(data, dict) or not data:
        raise _fail(path, "is not a POWDER recording (expected an object of time-stamped snapshots)")
    rows: list[tuple[float, float, float, float, str]] = []
    tx: list[tuple[float, float]] = []
    try:
        for stamp, snap in data.items():
            t = dt.datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S").replace(tzinfo=dt.UTC).timestamp()
            tx.append((float(snap["tx_coords"][0][0]), float(snap["tx_coords"][0][1])))
            for rss, lat, lon, name in snap["rx_data"]:
                rows.append((t, float(rss), float(lat), float(lon), str(name)))
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise _fail(path, f"is not a POWDER recording: bad snapshot ({type(exc).__name__}: {exc})"
                    ) from exc
    n_all = len(rows)
    # -inf RSS (nothing heard) and a shuttle without a position (lat = lon = 0) are left out
    rows = [r for r in rows if all(math.isfinite(v) for v in r[1:4]) and (r[2], r[3]) != (0, 0)]
    if not rows:
        raise _fail(path, "holds no finite RSS sample")
    rows.sort(key=lambda r: (r[0], r[4]))
    names = tuple(sorted({r[4] for r in rows}))
    index = {n: i for i, n in enumerate(names)}
    t_unix = np.array([r[0] for r in rows])
    tx_arr = np.array(tx)
    truth = np.median(tx_arr, axis=0)
    spread = LocalFrame(float(truth[0]), float(truth[1])).to_local(tx_arr[:, 0], tx_arr[:, 1])
    return Recording(
        name=f"powder-{path.stem}", dataset="powder-frs", source=path.name,
        t0_unix_s=float(t_unix[0]), t_s=t_unix - t_unix[0],
        receiver=np.array([index[r[4]] for r in rows], dtype=np.int64), receivers=names,
        rss_db=np.array([r[1] for r in rows]), lat_deg=np.array([r[2] for r in rows]),
        lon_deg=np.array([r[3] for r in rows]), height_m=np.zeros(len(rows)),
        truth_lat_deg=float(truth[0]), truth_lon_deg=float(truth[1]),
        truth_spread_m=float(np.max(np.hypot(spread[:, 0], spread[:, 1]))),
        assumptions=(
            "RSS is in dB relative to each receiver (uncalibrated) and is sent as if in dBm",
            "receiver and transmitter heights are unknown: every receiver at height 0 (2-D ranges)",
            "time stamps are read as UTC (only their differences matter)",
            f"{n_all - len(rows)} of {n_all} samples are left out: RSS not finite (nothing "
            "heard) or no receiver position (lat = lon = 0)",
            "the transmitter's true position is the median of its per-snapshot positions",
        ),
    )


def _read_csv(path: Path) -> list[dict[str, str]]:
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise _fail(path, f"cannot be read as CSV ({exc})") from exc


def _column(path: Path, rows: list[dict[str, str]], key: str) -> NDArray[np.float64]:
    """A numeric column; empty cells are NaN."""
    try:
        return np.array([float(r[key]) if r[key] not in ("", None) else np.nan for r in rows])
    except KeyError as exc:
        raise _fail(path, f"has no column {key!r}") from exc
    except ValueError as exc:
        raise _fail(path, f"column {key!r}: {exc}") from exc


def load_ble(folder: Path, tag_height_m: float = DEFAULT_TAG_HEIGHT_M) -> list[Recording]:
    """The six recordings of the BLE calib2021 folder, one per fixed node taken as the emitter.

    Parameters
    ----------
    folder : Path
        Holds ``calibration_df.csv`` and ``anchors.csv``.
    tag_height_m : float
        Height of the robot's tag above the floor, m (the data set does not give it).

    Raises
    ------
    InputError
        Missing or malformed files.
    """
    folder = Path(folder)
    if not (tag_height_m >= 0 and math.isfinite(tag_height_m)):
        raise InputError(f"tag height must be a finite number >= 0 m, got {tag_height_m}")
    cal_path, anc_path = folder / "calibration_df.csv", folder / "anchors.csv"
    cal, anchors = _read_csv(cal_path), _read_csv(anc_path)
    if not cal or not anchors:
        raise _fail(folder, "calibration_df.csv or anchors.csv has no rows")
    ts_ns = _column(cal_path, cal, "ts")
    x_m, y_m = _column(cal_path, cal, "x"), _column(cal_path, cal, "y")
    order = np.argsort(ts_ns, kind="stable")
    t_unix = ts_ns[order] * 1e-9
    lat, lon, _ = BLE_ORIGIN.to_geodetic(x_m[order], y_m[order], 0.0)
    a_id = _column(anc_path, anchors, "id").astype(int)
    a_xyz = np.column_stack([_column(anc_path, anchors, k) for k in ("x", "y", "z")])
    out: list[Recording] = []
    for node, (ax, ay, az) in zip(a_id, a_xyz, strict=True):
        rss = _column(cal_path, cal, f"rssi_{node}")[order]
        ok = np.isfinite(rss) & np.isfinite(lat) & np.isfinite(lon)
        if not ok.any():
            raise _fail(cal_path, f"column rssi_{node} holds no finite sample")
        t_lat, t_lon, _ = BLE_ORIGIN.to_geodetic(ax, ay, 0.0)
        out.append(Recording(
            name=f"ble-node{node}", dataset="ble-calib2021", source=cal_path.name,
            t0_unix_s=float(t_unix[ok][0]), t_s=t_unix[ok] - t_unix[ok][0],
            receiver=np.zeros(int(ok.sum()), dtype=np.int64), receivers=("robot",),
            rss_db=rss[ok], lat_deg=lat[ok], lon_deg=lon[ok],
            height_m=np.full(int(ok.sum()), abs(float(az) - tag_height_m)),
            truth_lat_deg=float(t_lat), truth_lon_deg=float(t_lon), truth_spread_m=0.0,
            assumptions=(
                f"node {node} is the emitter and the robot the one receiver (the link is "
                "reciprocal: the robot's tag transmits, the node receives)",
                f"the flat's local frame is placed at lat {BLE_ORIGIN.lat0_deg}, lon "
                f"{BLE_ORIGIN.lon0_deg} (the data set has no geodetic position)",
                f"the robot's tag is {tag_height_m:g} m above the floor, the node {az:g} m: "
                f"the receiver is {abs(float(az) - tag_height_m):.2f} m above the emitter",
                "empty RSS cells (nothing received) are left out",
            ),
        ))
    return out


def load_recordings(source: Path, tag_height_m: float = DEFAULT_TAG_HEIGHT_M) -> list[Recording]:
    """Every recording at ``source``: a POWDER ``.json`` file, a folder of them, or the BLE
    folder (one holding ``calibration_df.csv``).

    Raises
    ------
    InputError
        ``source`` is none of these, or a file in it is malformed.
    """
    source = Path(source)
    if source.is_file() and source.suffix == ".json":
        return [load_powder(source)]
    if source.is_dir() and (source / "calibration_df.csv").is_file():
        return load_ble(source, tag_height_m)
    if source.is_dir():
        files = sorted(source.glob("*.json"), key=lambda p: (len(p.stem), p.stem))
        if files:
            return [load_powder(p) for p in files]
    raise InputError(
        f"{source}: not a recording: give a POWDER .json file, a folder of them, or the BLE "
        "folder holding calibration_df.csv"
    )
