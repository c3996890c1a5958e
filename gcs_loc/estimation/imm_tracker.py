"""IMM-EKF tracker over per-tick emitter fixes: the paper's IMM-EKF localiser (``ml-imm``).

The estimator ``estimator.method: ml-imm`` is the per-tick robust ML fix
(:class:`gcs_loc.estimation.MaximumLikelihoodLocaliser`) fused by an interacting-multiple-model
EKF over constant velocity, tangential acceleration and coordinated turn — the very filter of the
``imm`` predictor (:class:`gcs_loc.prediction.imm.ImmPredictor`, its tuned noise levels and mode
transition matrix), run recursively over the whole mission instead of over a window. The gate,
restart and covariance regularisation are those of
:class:`gcs_loc.estimation.ConstantVelocityKalmanTracker`: a fix is gated on the IMM's
moment-matched prediction ``(x, y, vx, vy)``; the reported track is that moment-matched mixture.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs_loc.estimation.tracker import ConstantVelocityKalmanTracker
from gcs_loc.prediction.imm import NZ, ImmPredictor

__all__ = ["ImmEkfTracker"]


def _moments(z: NDArray, p: NDArray, mu: NDArray) -> tuple[NDArray, NDArray]:
    """Moment-matched (x, y, vx, vy) mean (4,) and covariance (4, 4) of the models' states
    ``z`` (3, 6), ``p`` (3, 6, 6) weighted by ``mu`` (3,)."""
    zz, pp = z[:, :4], p[:, :4, :4]
    mean = mu @ zz
    d = zz - mean
    cov = np.einsum("j,jkl->kl", mu, pp) + np.einsum("j,jk,jl->kl", mu, d, d)
    return mean, 0.5 * (cov + cov.T)


class ImmEkfTracker(ConstantVelocityKalmanTracker):
    """IMM-EKF (CV / CA / CT) tracker with the CV tracker's gate and restarts.

    Parameters
    ----------
    imm : ImmPredictor, optional
        The filter's models and noise levels (default: the ``imm`` predictor's defaults).
    init_speed_std_mps, gate_chi2, max_rejects, max_cov_ratio, informative_ratio
        As :class:`~gcs_loc.estimation.ConstantVelocityKalmanTracker`.
    """

    def __init__(self, imm: ImmPredictor | None = None, init_speed_std_mps: float = 3.0,
                 gate_chi2: float | None = 25.0, max_rejects: int = 2,
                 max_cov_ratio: float | None = 4.0, informative_ratio: float = 10.0) -> None:
        super().__init__(accel_std_mps2=0.02, init_speed_std_mps=init_speed_std_mps,
                         gate_chi2=gate_chi2, max_rejects=max_rejects,
                         max_cov_ratio=max_cov_ratio, informative_ratio=informative_ratio)
        self.imm = imm if imm is not None else ImmPredictor()
        self._z = np.zeros((3, NZ))
        self._pz = np.zeros((3, NZ, NZ))
        self._mu = np.full(3, 1.0 / 3.0)

    @property
    def mode_probabilities(self) -> NDArray[np.float64]:
        """(3,) probabilities of CV, CA, CT at the last fix."""
        return self._mu.copy()

    def _start(self, t_s: float, z: NDArray, r: NDArray) -> None:
        super()._start(t_s, z, r)
        z0 = np.zeros(NZ)
        z0[:2] = z
        p0 = np.zeros((NZ, NZ))
        p0[:2, :2] = r
        p0[2, 2] = p0[3, 3] = self.init_speed_var
        p0[4, 4] = self.imm.a0_sd**2
        p0[5, 5] = self.imm.w0_sd**2
        self._z = np.repeat(z0[None], 3, 0)
        self._pz = np.repeat(p0[None], 3, 0)
        self._mu = np.full(3, 1.0 / 3.0)

    def _predicted(self, t_s: float) -> tuple[NDArray, NDArray]:
        if self._x is None:
            return super()._predicted(t_s)  # raises: no track yet
        dt = float(t_s) - self._t_s
        if dt <= 0.0:
            return _moments(self._z, self._pz, self._mu)
        t = np.full(3, dt)
        zp = np.empty_like(self._z)
        pp = np.empty_like(self._pz)
        for j in range(3):
            a, b = self.imm._predict(j, self._z[j:j + 1], self._pz[j:j + 1], t[:1])
            zp[j], pp[j] = a[0], b[0]
        return _moments(zp, pp, self._mu @ self.imm.trans)

    def _correct(self, t_s: float, z: NDArray, r: NDArray, x: NDArray, p: NDArray) -> None:
        dt = max(float(t_s) - self._t_s, 1e-3)
        zn, pn, mu = self.imm.cycle(self._z[None], self._pz[None], self._mu[None],
                                    np.array([dt]), z[None], r[None])
        self._z, self._pz, self._mu = zn[0], pn[0], mu[0]
        self._x, self._p = _moments(self._z, self._pz, self._mu)
        self._t_s = float(t_s)
