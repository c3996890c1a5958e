"""Constant-velocity Kalman tracker over per-tick emitter fixes.

State ``s = (x, y, vx, vy)`` (m, m/s); the motion model is a constant velocity driven by white
acceleration noise of spectral density ``q = accel_std_mps2²``, i.e. over a step ``dt``::

    F = [[I, dt I], [0, I]],   Q = q [[dt³/3 I, dt²/2 I], [dt²/2 I, dt I]]

Each fix enters with its own covariance (the CRLB at the fix, ``Fix.cov_m2``). A fix whose
Mahalanobis distance from the prediction exceeds the gate is rejected (a mirror solution or an
outlier); after ``max_rejects`` rejections in a row the track is restarted at the new fix, since
then it is the track, not the fixes, that is wrong. Only an *informative* accepted fix (its
covariance trace at most ``informative_ratio`` times the track's predicted position covariance
trace) ends such a run of rejections: a vague fix far away passes any gate by its own huge
covariance, and must not keep a wrong track alive.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.errors import EstimationError
from gcs_loc.estimation.base import TrackEstimate

__all__ = ["ConstantVelocityKalmanTracker"]


class ConstantVelocityKalmanTracker:
    """Kalman filter with a constant-velocity model and per-fix measurement covariance.

    Parameters
    ----------
    accel_std_mps2 : float
        Standard deviation density of the emitter's acceleration (m/s², per sqrt(s)).
    init_speed_std_mps : float
        Prior standard deviation of each velocity component at track start (m/s).
    gate_chi2 : float or None
        Mahalanobis² gate for a fix (2 d.o.f.); ``None`` accepts every fix.
    max_rejects : int
        Consecutive gated-out fixes after which the track restarts at the fix.
    informative_ratio : float
        An accepted fix resets the count of consecutive rejections only when
        ``trace(R) <= informative_ratio * trace(P_pos)`` (prediction's position covariance).
    max_cov_ratio : float or None
        Cap on the ratio of the largest to the smallest eigenvalue of a fix's covariance: the
        small eigenvalues are raised to ``λ_max / max_cov_ratio``. With the drones bunched far
        from the emitter the likelihood is an arc, precise in range and vague along the arc;
        its local ellipse (the CRLB) would make two fixes at different points of the arc
        contradict each other with high confidence, and the track invent a fast velocity.
    """

    def __init__(
        self,
        accel_std_mps2: float = 0.02,
        init_speed_std_mps: float = 3.0,
        gate_chi2: float | None = 25.0,
        max_rejects: int = 2,
        max_cov_ratio: float | None = 4.0,
        informative_ratio: float = 10.0,
    ) -> None:
        if accel_std_mps2 <= 0 or init_speed_std_mps <= 0:
            raise EstimationError("tracker noise levels must be > 0")
        self.q = float(accel_std_mps2) ** 2
        self.init_speed_var = float(init_speed_std_mps) ** 2
        self.gate_chi2 = gate_chi2
        self.max_rejects = int(max_rejects)
        self.max_cov_ratio = max_cov_ratio
        self.informative_ratio = float(informative_ratio)
        self._x: NDArray[np.float64] | None = None
        self._p: NDArray[np.float64] | None = None
        self._t_s = 0.0
        self._rejects = 0
        self.rejected = 0
        self.restarts = 0

    @property
    def initialised(self) -> bool:
        """Whether a track exists (after the first usable fix)."""
        return self._x is not None

    def _transition(self, dt: float) -> tuple[NDArray, NDArray]:
        i2 = np.eye(2)
        f = np.block([[i2, dt * i2], [np.zeros((2, 2)), i2]])
        adt = abs(dt)
        q = self.q * np.block(
            [[adt**3 / 3.0 * i2, adt**2 / 2.0 * i2], [adt**2 / 2.0 * i2, adt * i2]]
        )
        return f, q

    def _predicted(self, t_s: float) -> tuple[NDArray, NDArray]:
        if self._x is None or self._p is None:
            raise EstimationError("the tracker has no track yet (no usable fix so far)")
        f, q = self._transition(float(t_s) - self._t_s)
        return f @ self._x, f @ self._p @ f.T + q

    def _start(self, t_s: float, z: NDArray, r: NDArray) -> None:
        self._x = np.array([z[0], z[1], 0.0, 0.0])
        p = np.zeros((4, 4))
        p[:2, :2] = r
        p[2, 2] = p[3, 3] = self.init_speed_var
        self._p = p
        self._t_s = float(t_s)
        self._rejects = 0

    def _regularised(self, cov_m2: ArrayLike) -> NDArray[np.float64] | None:
        r = np.asarray(cov_m2, dtype=np.float64).reshape(2, 2)
        if not np.all(np.isfinite(r)):
            return None
        r = 0.5 * (r + r.T)
        w, vec = np.linalg.eigh(r)
        if w[0] <= 0.0:
            return None
        if self.max_cov_ratio is not None and w[1] > self.max_cov_ratio * w[0]:
            w = np.maximum(w, w[1] / self.max_cov_ratio)
            r = (vec * w) @ vec.T
        return r

    def mahalanobis2(self, t_s: float, pos_m: ArrayLike, cov_m2: ArrayLike) -> float:
        """Squared Mahalanobis distance of a fix from the track's prediction (inf when the fix
        is unusable); raises ``EstimationError`` without a track."""
        z = np.asarray(pos_m, dtype=np.float64).reshape(2)
        r = self._regularised(cov_m2)
        if r is None or not np.all(np.isfinite(z)):
            return float("inf")
        x, p = self._predicted(t_s)
        innov = z - x[:2]
        return float(innov @ np.linalg.solve(p[:2, :2] + r, innov))

    def update(self, t_s: float, pos_m: ArrayLike, cov_m2: ArrayLike) -> bool:
        """Fuse a fix at vehicle time ``t_s``.

        Parameters
        ----------
        t_s : float
            Epoch of the fix, seconds.
        pos_m : array_like, shape (2,)
            Fix position, metres.
        cov_m2 : array_like, shape (2, 2)
            Fix covariance, m². A non-finite or non positive-definite covariance skips the fix.

        Returns
        -------
        bool
            Whether the fix was used (started, updated or restarted the track).
        """
        z = np.asarray(pos_m, dtype=np.float64).reshape(2)
        r = self._regularised(cov_m2)
        if r is None or not np.all(np.isfinite(z)):
            return False
        if self._x is None:
            self._start(t_s, z, r)
            return True
        x, p = self._predicted(t_s)
        s = p[:2, :2] + r
        innov = z - x[:2]
        m2 = float(innov @ np.linalg.solve(s, innov))
        if self.gate_chi2 is not None and m2 > self.gate_chi2:
            self._rejects += 1
            self.rejected += 1
            if self._rejects > self.max_rejects:
                self.restarts += 1
                self._start(t_s, z, r)
                return True
            return False
        self._correct(t_s, z, r, x, p)
        if np.trace(r) <= self.informative_ratio * np.trace(p[:2, :2]):
            self._rejects = 0
        return True

    def _correct(self, t_s: float, z: NDArray, r: NDArray, x: NDArray, p: NDArray) -> None:
        """Fuse an accepted fix ``z`` (2,) of covariance ``r`` into the prediction ``x``, ``p``
        to ``t_s`` (subclasses with another state override it)."""
        s = p[:2, :2] + r
        k = np.linalg.solve(s, p[:2, :]).T  # (4, 2) = P Hᵀ S⁻¹
        self._x = x + k @ (z - x[:2])
        ikh = np.eye(4)
        ikh[:, :2] -= k
        self._p = ikh @ p @ ikh.T + k @ r @ k.T  # Joseph form
        self._p = 0.5 * (self._p + self._p.T)
        self._t_s = float(t_s)

    def estimate(self, t_s: float) -> TrackEstimate:
        """The track predicted to vehicle time ``t_s`` (the state is not changed)."""
        x, p = self._predicted(t_s)
        return TrackEstimate(float(t_s), x[:2].copy(), x[2:].copy(), p)
