"""Log-distance path-loss RSS model with distance-dependent noise, its FIM and CRLB.

Measurement model (paper eqs. 2–4, ``docs/math.md``)::

    r_i = p0 - 10 γ log10(d_i) + n_i,   n_i ~ N(0, σ_i²),   σ_i² = σ0² · d_i^α

with ``d_i`` the slant range between drone ``i`` and the emitter (metres). The Fisher information
for the emitter position θ = (x, y) (and optionally p0) is that of independent Gaussians whose mean
*and* variance depend on θ::

    J = Σ_i [ ∇μ_i ∇μ_iᵀ / σ_i²  +  ∇σ_i² ∇σ_i²ᵀ / (2 σ_i⁴) ]
      = Σ_i c(d_i) g_i g_iᵀ,        c(d) = ( (10γ/ln10)² / (σ0² d^α) + α²/2 ) / d²

where ``g_i = ∂d_i/∂θ`` (the unit bearing in 2-D, shortened by h/d when the drone has altitude h).
With unknown p0 the 3×3 matrix adds ``J_pp = Σ 1/σ_i²`` and ``J_θp = Σ −(10γ/ln10) g_i /(d_i σ_i²)``.

All functions broadcast over leading batch dimensions; drones are the last-but-one axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["LogDistanceRssModel", "slant_geometry", "inverse_trace_2x2"]

LN10 = float(np.log(10.0))
# Below the reference distance of the log-distance law (1 m) the model is not physical; ranges are
# clamped there so that a drone on top of the emitter gives a finite, not infinite, information.
D_MIN_M = 1.0
# A 2x2 information matrix whose determinant is below this fraction of trace²/4 is singular.
SINGULAR_RTOL = 1e-12


def slant_geometry(
    uav_m: ArrayLike, target_m: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Slant ranges and their gradients with respect to the emitter position.

    Parameters
    ----------
    uav_m : array_like, shape (..., M, 2) or (..., M, 3)
        Drone positions, east/north metres, optionally altitude above the emitter's ground (m).
    target_m : array_like, shape (..., 2)
        Emitter position (east, north) in metres, on the ground.

    Returns
    -------
    d_m : ndarray, shape (..., M)
        Slant range, clamped below at ``D_MIN_M``.
    grad : ndarray, shape (..., M, 2)
        ∂d/∂(x_t, y_t) = (t − u)_xy / d (zero where the range is clamped).
    """
    uav = np.asarray(uav_m, dtype=np.float64)
    tgt = np.asarray(target_m, dtype=np.float64)
    if uav.shape[-1] not in (2, 3):
        raise ValueError(f"uav_m must end in 2 or 3 coordinates, got shape {uav.shape}")
    if tgt.shape[-1] != 2:
        raise ValueError(f"target_m must end in 2 coordinates, got shape {tgt.shape}")
    diff = tgt[..., None, :] - uav[..., :2]  # (..., M, 2)
    h2 = uav[..., 2] ** 2 if uav.shape[-1] == 3 else 0.0
    d_raw = np.sqrt(np.sum(diff * diff, axis=-1) + h2)
    clamped = d_raw < D_MIN_M
    d = np.where(clamped, D_MIN_M, d_raw)
    grad = np.where(clamped[..., None], 0.0, diff / d[..., None])
    return d, grad


def inverse_trace_2x2(a: NDArray, b: NDArray, c: NDArray) -> NDArray[np.float64]:
    """trace of the inverse of [[a, b], [b, c]]; ``inf`` where singular or not positive definite."""
    det = a * c - b * b
    tr = a + c
    ok = (det > SINGULAR_RTOL * 0.25 * tr * tr) & (tr > 0) & np.isfinite(det)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(ok, tr / np.where(ok, det, 1.0), np.inf)
    return out


@dataclass(frozen=True)
class LogDistanceRssModel:
    """Log-distance path loss ``p0 − 10 γ log10 d`` with Gaussian noise of variance ``σ0² d^α``.

    Parameters
    ----------
    p0_dbm : float
        Received power at the 1 m reference distance (equivalent radiated power), dBm.
    gamma : float
        Path-loss exponent γ (2 in free space, 2.5–4 over ground).
    alpha : float
        Exponent α of the distance dependence of the noise variance.
    sigma0_db : float
        σ0, the noise standard deviation at 1 m, dB. σ(d) = σ0 · d^(α/2).
    """

    p0_dbm: float = 30.0
    gamma: float = 2.5
    alpha: float = 1.0
    sigma0_db: float = 0.13

    def __post_init__(self) -> None:
        for name in ("p0_dbm", "gamma", "alpha", "sigma0_db"):
            v = float(getattr(self, name))
            if not np.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}")
        if self.gamma <= 0:
            raise ValueError(f"gamma must be > 0, got {self.gamma}")
        if self.sigma0_db <= 0:
            raise ValueError(f"sigma0_db must be > 0, got {self.sigma0_db}")
        if self.alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {self.alpha}")

    # -- measurement ---------------------------------------------------------------------------
    @property
    def kappa(self) -> float:
        """10 γ / ln 10: the slope of the mean in dB per unit of ln d."""
        return 10.0 * self.gamma / LN10

    def mean_dbm(self, d_m: ArrayLike, p0_dbm: ArrayLike | None = None) -> NDArray[np.float64]:
        """Mean RSS ``p0 − 10 γ log10 d`` (dBm) at range ``d_m`` (m, clamped at 1 m), any shape."""
        p0 = self.p0_dbm if p0_dbm is None else np.asarray(p0_dbm, dtype=np.float64)
        d = np.maximum(np.asarray(d_m, dtype=np.float64), D_MIN_M)
        return p0 - 10.0 * self.gamma * np.log10(d)

    def var_db2(self, d_m: ArrayLike) -> NDArray[np.float64]:
        """Noise variance ``σ0² d^α`` (dB²) at range ``d_m`` (m, clamped at 1 m)."""
        d = np.maximum(np.asarray(d_m, dtype=np.float64), D_MIN_M)
        return self.sigma0_db**2 * d**self.alpha

    def std_db(self, d_m: ArrayLike) -> NDArray[np.float64]:
        """Noise standard deviation ``sqrt(σ0² d^α)`` (dB)."""
        return np.sqrt(self.var_db2(d_m))

    def range_from_rss_m(self, rss_dbm: ArrayLike, p0_dbm: float | None = None) -> NDArray:
        """Invert the mean: the range (m) at which the mean RSS equals ``rss_dbm``."""
        p0 = self.p0_dbm if p0_dbm is None else p0_dbm
        return 10.0 ** ((p0 - np.asarray(rss_dbm, dtype=np.float64)) / (10.0 * self.gamma))

    def simulate(
        self, uav_m: ArrayLike, target_m: ArrayLike, rng: np.random.Generator
    ) -> NDArray[np.float64]:
        """Draw RSS samples (dBm).

        Parameters
        ----------
        uav_m : array_like, shape (..., M, 2|3)
        target_m : array_like, shape (..., 2)
        rng : numpy.random.Generator
            The only source of randomness.

        Returns
        -------
        ndarray, shape (..., M)
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError("rng must be a numpy.random.Generator")
        d, _ = slant_geometry(uav_m, target_m)
        return self.mean_dbm(d) + self.std_db(d) * rng.standard_normal(d.shape)

    def log_likelihood(
        self,
        rss_dbm: ArrayLike,
        uav_m: ArrayLike,
        target_m: ArrayLike,
        p0_dbm: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """Gaussian log-likelihood of RSS samples, summed over drones.

        Parameters
        ----------
        rss_dbm : array_like, shape (..., M)
        uav_m : array_like, shape (..., M, 2|3)
        target_m : array_like, shape (..., 2)
        p0_dbm : array_like, shape (...), optional
            Overrides the model's p0 (for the unknown-p0 variant).

        Returns
        -------
        ndarray, shape (...)
            ``Σ_i −½[(r_i − μ_i)²/σ_i² + ln(2π σ_i²)]``.
        """
        d, _ = slant_geometry(uav_m, target_m)
        p0 = None if p0_dbm is None else np.asarray(p0_dbm, dtype=np.float64)[..., None]
        mu = self.mean_dbm(d, p0)
        var = self.var_db2(d)
        r = np.asarray(rss_dbm, dtype=np.float64)
        return -0.5 * np.sum((r - mu) ** 2 / var + np.log(2.0 * np.pi * var), axis=-1)

    # -- information ---------------------------------------------------------------------------
    def info_weight(self, d_m: ArrayLike) -> NDArray[np.float64]:
        """c(d) = (κ²/(σ0² d^α) + α²/2) / d², the per-drone information scale (1/m²)."""
        d = np.maximum(np.asarray(d_m, dtype=np.float64), D_MIN_M)
        return (self.kappa**2 / self.var_db2(d) + 0.5 * self.alpha**2) / (d * d)

    def fim(self, uav_m: ArrayLike, target_m: ArrayLike, unknown_p0: bool = False) -> NDArray:
        """Fisher information matrix of one epoch of M drone measurements.

        Parameters
        ----------
        uav_m : array_like, shape (..., M, 2|3)
        target_m : array_like, shape (..., 2)
        unknown_p0 : bool
            If true, p0 is a nuisance parameter and the matrix is 3×3, ordered (x, y, p0).

        Returns
        -------
        ndarray, shape (..., 2, 2) or (..., 3, 3)
            Units: 1/m² (position block), 1/(m·dB) (cross), 1/dB² (p0).
        """
        d, g = slant_geometry(uav_m, target_m)
        c = self.info_weight(d)  # (..., M)
        jpos = np.einsum("...m,...mi,...mj->...ij", c, g, g)
        if not unknown_p0:
            return jpos
        var = self.var_db2(d)
        jpp = np.sum(1.0 / var, axis=-1)
        jtp = np.einsum("...m,...mi->...i", -self.kappa / (d * var), g)
        out = np.zeros(jpos.shape[:-2] + (3, 3))
        out[..., :2, :2] = jpos
        out[..., :2, 2] = jtp
        out[..., 2, :2] = jtp
        out[..., 2, 2] = jpp
        return out

    def _effective_position_info(
        self, uav_m: ArrayLike, target_m: ArrayLike, unknown_p0: bool
    ) -> tuple[NDArray, NDArray, NDArray]:
        """(a, b, c) of the 2×2 position information ``[[a, b], [b, c]]``.

        With unknown p0 the p0 row/column is eliminated by the Schur complement
        ``J_θθ − J_θp J_pθ / J_pp`` (equal to the inverse of the position block of ``inv(J)``).
        """
        d, g = slant_geometry(uav_m, target_m)
        w = self.info_weight(d)
        gx, gy = g[..., 0], g[..., 1]
        a = np.sum(w * gx * gx, axis=-1)
        b = np.sum(w * gx * gy, axis=-1)
        c = np.sum(w * gy * gy, axis=-1)
        if unknown_p0:
            inv_var = 1.0 / self.var_db2(d)
            jpp = np.sum(inv_var, axis=-1)
            u = -self.kappa * inv_var / d
            bx, by = np.sum(u * gx, axis=-1), np.sum(u * gy, axis=-1)
            a, b, c = a - bx * bx / jpp, b - bx * by / jpp, c - by * by / jpp
        return a, b, c

    def crlb(self, uav_m: ArrayLike, target_m: ArrayLike, unknown_p0: bool = False) -> NDArray:
        """Cramér–Rao bound on the emitter position, m².

        The position block of ``inv(fim)``; with unknown p0 that block is the inverse of the Schur
        complement ``J_θθ − J_θp J_pp⁻¹ J_pθ``. Singular geometry gives a matrix of ``inf``.

        Returns
        -------
        ndarray, shape (..., 2, 2)
        """
        a, b, c = self._effective_position_info(uav_m, target_m, unknown_p0)
        det = a * c - b * b
        tr = a + c
        ok = (det > SINGULAR_RTOL * 0.25 * tr * tr) & (tr > 0) & np.isfinite(det)
        sdet = np.where(ok, det, 1.0)
        out = np.empty(a.shape + (2, 2))
        out[..., 0, 0] = np.where(ok, c / sdet, np.inf)
        out[..., 1, 1] = np.where(ok, a / sdet, np.inf)
        out[..., 0, 1] = out[..., 1, 0] = np.where(ok, -b / sdet, np.inf)
        return out

    def a_criterion(
        self, uav_m: ArrayLike, target_m: ArrayLike, unknown_p0: bool = False
    ) -> NDArray[np.float64]:
        """A-optimality criterion: trace of :meth:`crlb` (m²), ``inf`` for singular geometry.

        Returns
        -------
        ndarray, shape (...)
        """
        a, b, c = self._effective_position_info(uav_m, target_m, unknown_p0)
        return inverse_trace_2x2(a, b, c)
