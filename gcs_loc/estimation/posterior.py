"""Summaries of a weighted particle posterior over the emitter's position.

Pure numerics: weighted moments, the 95 % ellipse, CEP50 and the modes of a 2-D particle cloud.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from gcs_loc.estimation.particle_kernels import (
    grid_bin,
    label_moments,
    label_points,
    weighted_lower_median,
)

__all__ = ["Ellipse", "Mode", "ChannelEstimate", "PosteriorSummary", "ellipse_of",
           "weighted_moments", "cep50_m", "find_modes", "mode_labels", "CHI2_2DOF_95"]

# 95 % quantile of the chi-square distribution with 2 degrees of freedom: −2 ln 0.05.
CHI2_2DOF_95 = float(-2.0 * np.log(0.05))


@dataclass(frozen=True)
class Ellipse:
    """A confidence ellipse in the local east/north frame.

    Attributes
    ----------
    semi_major_m, semi_minor_m : float
        Semi-axes, m.
    orientation_deg : float
        Direction of the major axis, degrees counter-clockwise from east, in (−90, 90].
    """

    semi_major_m: float
    semi_minor_m: float
    orientation_deg: float

    def as_dict(self) -> dict[str, float]:
        return {"semi_major_m": self.semi_major_m, "semi_minor_m": self.semi_minor_m,
                "orientation_deg": self.orientation_deg}


@dataclass(frozen=True)
class Mode:
    """One mode of the posterior: its weight, mean (m) and covariance (m²)."""

    weight: float
    mean_m: NDArray[np.float64]
    cov_m2: NDArray[np.float64]


@dataclass(frozen=True)
class ChannelEstimate:
    """Posterior mean and standard deviation of the channel's unknowns.

    Attributes
    ----------
    p0_dbm, p0_sd_db : float
        Received power at 1 m (equivalent radiated power) and its posterior sd, dB.
    gamma, gamma_sd : float
        Path-loss exponent and its posterior sd.
    sigma0_db : float
        σ0 of the noise model (the mission's value when it is known).
    offsets_db, offsets_sd_db : dict of int to float
        Each drone's (sysid's) receiver offset, dB (empty when offsets are not estimated).
    """

    p0_dbm: float
    p0_sd_db: float
    gamma: float
    gamma_sd: float
    sigma0_db: float
    offsets_db: dict[int, float] = field(default_factory=dict)
    offsets_sd_db: dict[int, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return {"p0_dbm": self.p0_dbm, "p0_sd_db": self.p0_sd_db, "gamma": self.gamma,
                "gamma_sd": self.gamma_sd, "sigma0_db": self.sigma0_db,
                "offsets_db": {str(k): v for k, v in self.offsets_db.items()},
                "offsets_sd_db": {str(k): v for k, v in self.offsets_sd_db.items()}}


@dataclass(frozen=True)
class PosteriorSummary:
    """What the filter believes at one instant.

    Attributes
    ----------
    t_s : float
        Vehicle time, s.
    mean_m : ndarray, shape (2,)
        Posterior mean position, m (the minimum mean-square-error estimate).
    cov_m2 : ndarray, shape (2, 2)
        Posterior position covariance, m².
    ellipse95 : Ellipse
        The 95 % ellipse of ``cov_m2``.
    cep50_m : float
        Radius about the mean holding half of the posterior's weight, m.
    modes : tuple of Mode
        The posterior's modes, heaviest first.
    channel : ChannelEstimate
    ess : float
        Effective sample size of the weights after the update.
    """

    t_s: float
    mean_m: NDArray[np.float64]
    cov_m2: NDArray[np.float64]
    ellipse95: Ellipse
    cep50_m: float
    modes: tuple[Mode, ...]
    channel: ChannelEstimate
    ess: float

    @property
    def n_modes(self) -> int:
        return len(self.modes)


def weighted_moments(xy: ArrayLike, w: ArrayLike) -> tuple[NDArray, NDArray]:
    """Weighted mean (D,) and covariance (D, D) of points (N, D) with weights (N,) (any scale;
    numba :func:`label_moments` with one label)."""
    pts = np.ascontiguousarray(xy, dtype=np.float64)
    if pts.ndim != 2:
        pts = pts.reshape(pts.shape[0], -1)
    wt = np.ascontiguousarray(w, dtype=np.float64)
    d = pts.shape[1]
    wsum, mean, cov = np.empty(1), np.empty((1, d)), np.empty((1, d, d))
    label_moments(pts, wt, np.zeros(pts.shape[0], dtype=np.int64), 1, wsum, mean, cov)
    return mean[0], cov[0]


def ellipse_of(cov_m2: ArrayLike, chi2: float = CHI2_2DOF_95) -> Ellipse:
    """The ellipse ``xᵀ C⁻¹ x = chi2`` of a (2, 2) covariance (95 % by default)."""
    c = np.asarray(cov_m2, dtype=np.float64).reshape(2, 2)
    vals, vecs = np.linalg.eigh(0.5 * (c + c.T))
    vals = np.maximum(vals, 0.0)
    major = vecs[:, 1]
    ang = float(np.degrees(np.arctan2(major[1], major[0])))
    if ang <= -90.0:
        ang += 180.0
    elif ang > 90.0:
        ang -= 180.0
    return Ellipse(float(np.sqrt(chi2 * vals[1])), float(np.sqrt(chi2 * vals[0])), ang)


def cep50_m(xy: ArrayLike, w: ArrayLike, centre_m: ArrayLike) -> float:
    """Weighted median of the distances of points (N, 2) from ``centre_m`` (m)."""
    pts = np.asarray(xy, dtype=np.float64)
    wt = np.ascontiguousarray(w, dtype=np.float64)
    c = np.asarray(centre_m, dtype=np.float64).reshape(2)
    r = np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1])
    return float(weighted_lower_median(r, wt, 0.5))


def mode_labels(xy: ArrayLike, w: ArrayLike, cell_m: float,
                max_cells: int = 512) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Each point's mode label and each label's weight (label 0: cells too light for a mode).

    The weights are binned on a grid of ``cell_m`` cells (coarsened so that neither side has
    more than ``max_cells``); cells holding at least 1e-4 of the weight are kept, and each
    8-connected region of kept cells is one label 1, 2, ….

    Returns
    -------
    labels : ndarray of int, shape (N,)
    label_weight : ndarray, shape (L + 1,)
        Normalised weight of each label (index 0: the unlabelled points).
    """
    pts = np.asarray(xy, dtype=np.float64)  # a strided view is fine: no copy for the kernel
    wt = np.asarray(w, dtype=np.float64)
    wt = wt / wt.sum()
    flat, hist = grid_bin(pts, wt, float(cell_m), int(max_cells))
    labels, n_lab = ndimage.label(hist >= 1e-4, structure=np.ones((3, 3), bool))
    lab_of = np.empty(flat.shape[0], dtype=np.int64)
    lab_w = np.empty(n_lab + 1)
    label_points(flat, np.ascontiguousarray(labels.ravel()), np.ascontiguousarray(wt), lab_of,
                 lab_w)
    return lab_of, lab_w


def find_modes(xy: ArrayLike, w: ArrayLike, cell_m: float, min_weight: float = 0.02,
               max_cells: int = 512) -> tuple[Mode, ...]:
    """Modes of a weighted 2-D cloud: connected regions of a weight histogram
    (:func:`mode_labels`) with the weight, mean and covariance of their particles.

    Regions lighter than ``min_weight`` are dropped; the rest are returned heaviest first (at
    least one mode: the heaviest region, or the whole cloud when no cell is heavy enough).
    """
    pts = np.asarray(xy, dtype=np.float64)
    wt = np.asarray(w, dtype=np.float64)
    wt = wt / wt.sum()
    lab_of, lab_w = mode_labels(pts, wt, cell_m, max_cells)
    lab_w = lab_w.copy()
    lab_w[0] = 0.0  # particles in cells too light to belong to a mode
    order = np.argsort(-lab_w)
    chosen = [int(k) for k in order if lab_w[k] >= min_weight and k > 0]
    if not chosen:
        chosen = [int(order[0])] if lab_w[order[0]] > 0 else []
    modes: list[Mode] = []
    if chosen:  # every label's moments in one pass (numba), the chosen ones kept
        n_lab = lab_w.shape[0]
        d = pts.shape[1]
        wsum, mean, cov = np.empty(n_lab), np.empty((n_lab, d)), np.empty((n_lab, d, d))
        label_moments(np.ascontiguousarray(pts), np.ascontiguousarray(wt), lab_of, n_lab,
                      wsum, mean, cov)
        modes = [Mode(float(lab_w[k]), mean[k].copy(), cov[k].copy()) for k in chosen]
    if not modes:  # every cell below the threshold: the whole cloud is one mode
        mean, cov = weighted_moments(pts, wt)
        modes.append(Mode(1.0, mean, cov))
    return tuple(modes)
