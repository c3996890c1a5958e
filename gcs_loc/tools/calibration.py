"""Receiver calibration from recordings with a known transmitter (``docs/realdata.md``).

Fixed receivers are rarely calibrated: each reads the same signal some dB off the others, and
within one recording those offsets cannot be told from the emitter's position (issue 14). With
other recordings of the same receivers and known transmitters they can: the joint log-distance
model over recordings j and receivers i::

    r = P_j + b_i − 10 γ log10 d + e          (Σ_i b_i = 0)

is linear in the level P_j of each recording, each receiver's offset b_i and the common path-loss
exponent γ, so one least-squares solve gives them (:func:`fit_receiver_calibration`).
``gcs-loc convert-rss FOLDER --calibrate`` writes, for every recording, the calibration fitted
on the *other* recordings of the folder (leave one recording out: the recording being located
never calibrates itself) as ``<name>.calibration.json``, keyed by that recording's system ids;
``gcs-loc replay LOG --calibration FILE`` subtracts the offsets and takes γ and the offsets'
remaining uncertainty as the estimator's priors.

The file (``docs/contracts.md`` §4.1, ``convert-rss``)::

    {"gamma": 3.1, "gamma_sd": 0.1, "offset_sd_db": 3.2,
     "offsets_db": {"1": -4.2, "2": 1.5, ...},            # by system id
     "from": ["powder-stationary1", ...], "method": "..."}
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs_loc.errors import InputError, OutputError
from gcs_loc.tools.realdata import Recording

__all__ = ["ReceiverCalibration", "SysidCalibration", "fit_receiver_calibration",
           "write_calibration", "read_calibration", "leave_one_out"]

#: the offsets' remaining uncertainty is never taken below this (dB)
OFFSET_SD_FLOOR_DB = 1.0
#: nor γ's below this
GAMMA_SD_FLOOR = 0.05
METHOD = ("joint least squares r = P_j + b_i - 10 gamma log10 d over the recordings named in "
          "'from' (true transmitter positions); offsets sum to zero; gamma_sd: jackknife over "
          "recordings; offset_sd_db: RMS of each receiver's mean residual per recording")


@dataclass(frozen=True)
class ReceiverCalibration:
    """Offsets by receiver name and the common path-loss exponent.

    Attributes
    ----------
    offsets_db : dict of str to float
        b_i of every receiver heard, dB (they sum to zero).
    gamma, gamma_sd : float
        Path-loss exponent and its sd (jackknife over recordings, floored).
    offset_sd_db : float
        How far a receiver's offset in a new recording may be from b_i, dB: the RMS of each
        receiver's mean residual per recording (floored at 1 dB).
    rms_db : float
        RMS residual of the fit, dB.
    recordings : tuple of str
        The recordings it was fitted on.
    """

    offsets_db: dict[str, float]
    gamma: float
    gamma_sd: float
    offset_sd_db: float
    rms_db: float
    recordings: tuple[str, ...]


@dataclass(frozen=True)
class SysidCalibration:
    """A calibration file as ``gcs-loc replay --calibration`` reads it: offsets by system id."""

    offsets_db: dict[int, float]
    gamma: float
    gamma_sd: float
    offset_sd_db: float


def _solve(recs: Sequence[Recording], names: list[str]) -> tuple[np.ndarray, np.ndarray,
                                                                    np.ndarray, np.ndarray]:
    """Least squares of the joint model; returns (b (B,), γ, residuals (N,), rows' (j, i))."""
    col = {n: k for k, n in enumerate(names)}
    j_count, b_count = len(recs), len(names)
    blocks, ys, who = [], [], []
    for j, r in enumerate(recs):
        u = r.local_m()
        d = np.maximum(np.sqrt(np.sum(u * u, axis=1)), 1.0)
        a = np.zeros((r.n, j_count + b_count + 1))
        a[:, j] = 1.0
        a[np.arange(r.n), j_count + np.array([col[r.receivers[k]] for k in r.receiver])] = 1.0
        a[:, -1] = -10.0 * np.log10(d)
        blocks.append(a)
        ys.append(r.rss_db)
        who.append(np.column_stack([np.full(r.n, j), [col[r.receivers[k]] for k in r.receiver]]))
    a = np.vstack(blocks)
    y = np.concatenate(ys)
    # Σ b = 0 as one heavily weighted row (the levels P_j take the common part)
    con = np.zeros((1, a.shape[1]))
    con[0, j_count:j_count + b_count] = 1.0e3
    x = np.linalg.lstsq(np.vstack([a, con]), np.concatenate([y, [0.0]]), rcond=None)[0]
    return x[j_count:j_count + b_count], np.array(x[-1]), y - a @ x, np.vstack(who)


def fit_receiver_calibration(recs: Sequence[Recording]) -> ReceiverCalibration:
    """Fit :class:`ReceiverCalibration` to recordings with known transmitters.

    Raises
    ------
    InputError
        Fewer than 2 recordings (offsets and levels are not separable in one), or a fit that
        is not determined (a receiver's samples all at one distance, ...).
    """
    recs = list(recs)
    if len(recs) < 2:
        raise InputError(f"a receiver calibration needs at least 2 recordings with known "
                         f"transmitters, got {len(recs)}")
    names = sorted({n for r in recs for n in r.receivers})
    b, gamma, resid, who = _solve(recs, names)
    if not (np.all(np.isfinite(b)) and math.isfinite(float(gamma))):
        raise InputError("the receiver calibration is not determined by these recordings")
    jack = [float(_solve(recs[:k] + recs[k + 1:], names)[1]) for k in range(len(recs))]
    n = len(recs)
    gamma_sd = math.sqrt((n - 1) / n * float(np.sum((np.array(jack) - np.mean(jack)) ** 2)))
    # each receiver's mean residual in each recording: how far its offset wanders
    keys, inv = np.unique(who[:, 0] * len(names) + who[:, 1], return_inverse=True)
    mean_res = np.bincount(inv, weights=resid) / np.bincount(inv)
    offset_sd = math.sqrt(float(np.mean(mean_res ** 2))) if keys.size else 0.0
    return ReceiverCalibration(
        offsets_db={nm: float(v) for nm, v in zip(names, b, strict=True)},
        gamma=float(gamma), gamma_sd=max(gamma_sd, GAMMA_SD_FLOOR),
        offset_sd_db=max(offset_sd, OFFSET_SD_FLOOR_DB),
        rms_db=float(np.sqrt(np.mean(resid ** 2))), recordings=tuple(r.name for r in recs))


def leave_one_out(recs: Sequence[Recording]) -> list[tuple[Recording, ReceiverCalibration]]:
    """Each recording with the calibration fitted on all the others."""
    recs = list(recs)
    return [(r, fit_receiver_calibration(recs[:k] + recs[k + 1:])) for k, r in enumerate(recs)]


def _document(cal: ReceiverCalibration, rec: Recording) -> dict[str, Any]:
    offs = {str(k + 1): cal.offsets_db[name] for k, name in enumerate(rec.receivers)
            if name in cal.offsets_db}
    return {"recording": rec.name, "gamma": cal.gamma, "gamma_sd": cal.gamma_sd,
            "offset_sd_db": cal.offset_sd_db, "offsets_db": offs, "rms_db": cal.rms_db,
            "uncalibrated_sysids": [k + 1 for k, name in enumerate(rec.receivers)
                                    if name not in cal.offsets_db],
            "from": list(cal.recordings), "method": METHOD}


def write_calibration(cal: ReceiverCalibration, rec: Recording, out_dir: Path) -> Path:
    """``out_dir/<rec.name>.calibration.json``: ``cal`` keyed by ``rec``'s system ids (receiver
    k of ``rec.receivers`` is system id k + 1, as in its tlog)."""
    path = Path(out_dir) / f"{rec.name}.calibration.json"
    try:
        path.write_text(json.dumps(_document(cal, rec), indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror}") from exc
    return path


def _number(path: Path, doc: Mapping[str, Any], key: str, lo: float, hi: float) -> float:
    v = doc.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not (lo <= float(v) <= hi):
        raise InputError(f"{path}: '{key}' must be a number in [{lo:g}, {hi:g}], got {v!r}")
    return float(v)


def read_calibration(path: Path) -> SysidCalibration:
    """Read a calibration file (module docstring).

    Raises
    ------
    InputError
        Unreadable, not JSON, or a key missing or out of range (one sentence naming it).
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read the calibration {path}: {exc.strerror}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a JSON calibration file ({exc})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: a calibration file is a JSON object, got {type(doc).__name__}")
    offs = doc.get("offsets_db")
    if not isinstance(offs, dict):
        raise InputError(f"{path}: 'offsets_db' must be an object of system id to dB")
    out: dict[int, float] = {}
    for k, v in offs.items():
        if not (isinstance(k, str) and k.isdigit() and 1 <= int(k) <= 255):
            raise InputError(f"{path}: offsets_db key {k!r} is not a system id 1..255")
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                or abs(v) > 100:
            raise InputError(f"{path}: offsets_db[{k!r}] must be a finite number of dB within "
                             f"±100, got {v!r}")
        out[int(k)] = float(v)
    return SysidCalibration(offsets_db=out, gamma=_number(path, doc, "gamma", 0.5, 10.0),
                            gamma_sd=_number(path, doc, "gamma_sd", 1e-3, 3.0),
                            offset_sd_db=_number(path, doc, "offset_sd_db", 0.0, 30.0))
