"""Outputs of an experiment: statistics with 95 % intervals, CSVs, band plots, markdown tables.

Plots use matplotlib's object API on an Agg canvas (no pyplot, no global figure state).
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

__all__ = ["mean_ci95", "ci_text", "band", "write_csv", "plot_bands", "write_markdown", "write_json",
           "finite_or_none"]


def mean_ci95(values: ArrayLike) -> tuple[float, float, float]:
    """Mean of the finite values and its two-sided 95 % Student-t interval.

    Parameters
    ----------
    values : array_like, shape (N,)

    Returns
    -------
    (mean, lo, hi) : floats
        NaN when there is no finite value; ``lo`` and ``hi`` NaN for a single value (one run
        has no interval).
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(x.mean())
    if x.size == 1:
        return mean, math.nan, math.nan
    half = float(stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return mean, mean - half, mean + half


def ci_text(lo: float, hi: float, digits: int = 1) -> str:
    """``[lo, hi]`` for a table, or ``— (1 run)`` when there is no interval."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "— (1 run)"
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]"


def band(values: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
    """Per-column mean and 95 % interval of ``values`` (N runs, T points), NaN-aware.

    Returns
    -------
    (mean, lo, hi) : ndarrays, shape (T,)
    """
    x = np.asarray(values, dtype=np.float64)
    out = np.array([mean_ci95(x[:, j]) for j in range(x.shape[1])]).reshape(-1, 3)
    return out[:, 0], out[:, 1], out[:, 2]


def finite_or_none(v: Any) -> Any:
    """JSON-safe: NaN/inf become None, numpy scalars become Python numbers (recursively)."""
    if isinstance(v, dict):
        return {str(k): finite_or_none(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [finite_or_none(x) for x in v]
    if isinstance(v, np.ndarray):
        return finite_or_none(v.tolist())
    if isinstance(v, np.integer | bool | np.bool_):
        return v.item() if hasattr(v, "item") else v
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(float(v)) else None
    return v


def write_json(path: Path, obj: Any) -> Path:
    """Write ``obj`` as strict JSON atomically (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(finite_or_none(obj), indent=1, allow_nan=False) + "\n",
                   encoding="utf-8")
    os.replace(tmp, path)
    return path


def _cell(v: Any) -> str:
    if v is None:  # a NaN read back from a run's JSON record
        return ""
    if isinstance(v, float | np.floating):
        return "" if not math.isfinite(float(v)) else f"{float(v):.6g}"
    return str(v)


def write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> Path:
    """A CSV with a header row; NaN cells are empty."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(list(header))
        for r in rows:
            w.writerow([_cell(v) for v in r])
    return path


def plot_bands(
    path: Path,
    x: ArrayLike,
    series: dict[str, tuple[NDArray, NDArray, NDArray]],
    xlabel: str,
    ylabel: str,
    title: str,
    logy: bool = False,
    marks: Sequence[float] = (),
) -> Path:
    """Mean lines with shaded 95 % bands, one per method; vertical lines at ``marks``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 4.5), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    xx = np.asarray(x, dtype=np.float64)
    for name, (mean, lo, hi) in series.items():
        (line,) = ax.plot(xx, mean, label=name, lw=1.6)
        ok = np.isfinite(lo) & np.isfinite(hi)
        if ok.any():
            ax.fill_between(xx, np.where(ok, lo, np.nan), np.where(ok, hi, np.nan),
                            color=line.get_color(), alpha=0.2, lw=0)
    for mk in marks:
        ax.axvline(mk, color="0.6", lw=0.8, ls="--")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def write_markdown(path: Path, title: str, header: Sequence[str],
                   rows: Sequence[Sequence[Any]], notes: Sequence[str] = ()) -> Path:
    """A markdown file: a heading, one table, then notes."""
    lines = [f"## {title}", "", "| " + " | ".join(header) + " |",
             "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(_cell(v) if not isinstance(v, str) else v for v in r) + " |"
              for r in rows]
    if notes:
        lines += [""] + [f"{n}" for n in notes]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
