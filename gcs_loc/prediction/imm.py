"""A compact interacting-multiple-model (IMM) EKF with CV, CA and CT motion models, on numpy.

All three models share one state ``z = (x, y, vx, vy, a_t, ω)`` (m, m/s, along-track acceleration
m/s², turn rate rad/s), so mixing needs no state-size adapters:

* CV: velocity constant; ``a_t`` and ``ω`` carried unchanged and unused;
* CA: speed changes by ``a_t`` along the current heading (tangential acceleration);
* CT: coordinated turn at rate ``ω`` with constant speed.

CA and CT are non-linear; their Jacobians are central differences of the (vectorised) transition.
Each window is filtered from scratch: the state starts from the first two fixes and the remaining
fixes are processed with the standard IMM cycle (mixing, per-model EKF predict/update, mode
probability update). The mode decision is the most probable model at the last fix; the prediction
is the mixture of the three models' own extrapolations weighted by the mode probabilities.
Everything is batched over windows.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from gcs_loc.prediction.base import MODES, MotionPredictor, PredictiveMixture, batch_dt
from gcs_loc.prediction.cv import CvKalmanPredictor, _safe_chol

__all__ = ["ImmPredictor", "f_cv", "f_ca", "f_ct"]

NZ = 6
_EPS = np.array([1e-3, 1e-3, 1e-4, 1e-4, 1e-6, 1e-7])


def f_cv(z: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    """CV transition of states (N, 6) over ticks (N,)."""
    out = z.copy()
    out[:, 0] += z[:, 2] * t
    out[:, 1] += z[:, 3] * t
    return out


def f_ca(z: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    """Tangential-acceleration transition of states (N, 6) over ticks (N,)."""
    out = z.copy()
    speed = np.hypot(z[:, 2], z[:, 3])
    safe = np.maximum(speed, 1e-9)
    ux, uy = z[:, 2] / safe, z[:, 3] / safe
    new_speed = speed + z[:, 4] * t
    dist = speed * t + 0.5 * z[:, 4] * t * t
    out[:, 0] += dist * ux
    out[:, 1] += dist * uy
    out[:, 2] = new_speed * ux
    out[:, 3] = new_speed * uy
    return out


def f_ct(z: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    """Coordinated-turn transition of states (N, 6) over ticks (N,)."""
    out = z.copy()
    w = z[:, 5]
    wt = w * t
    small = np.abs(wt) < 1e-6
    sw = np.where(small, 1.0, w)
    s, c = np.sin(wt), np.cos(wt)
    a = np.where(small, t - w * w * t**3 / 6.0, s / sw)
    b = np.where(small, w * t * t / 2.0, (1.0 - c) / sw)
    vx, vy = z[:, 2], z[:, 3]
    out[:, 0] += a * vx - b * vy
    out[:, 1] += b * vx + a * vy
    out[:, 2] = c * vx - s * vy
    out[:, 3] = s * vx + c * vy
    return out


def _jacobian(f: Callable, z: NDArray, t: NDArray) -> NDArray[np.float64]:
    """Central-difference Jacobian (N, 6, 6) of ``f`` at states (N, 6)."""
    n = z.shape[0]
    zz = np.repeat(z[None], 2 * NZ, 0)  # (12, N, 6)
    for i in range(NZ):
        zz[2 * i, :, i] += _EPS[i]
        zz[2 * i + 1, :, i] -= _EPS[i]
    fz = f(zz.reshape(-1, NZ), np.tile(t, 2 * NZ)).reshape(2 * NZ, n, NZ)
    jac = (fz[0::2] - fz[1::2]) / (2.0 * _EPS[:, None, None])  # (6, N, 6): d f / d z_i
    return np.transpose(jac, (1, 2, 0))


class ImmPredictor(MotionPredictor):
    """IMM-EKF over CV / CA / CT (``method: imm``).

    Parameters
    ----------
    window : int
        Fixes used (the last ``window``).
    p_stay : float
        Probability of keeping the mode from one tick to the next.
    q_vel_m2ps3 : float
        White-acceleration density of all models (position/velocity), m²/s³.
    q_acc_m2ps5 : float
        Random-walk density of the tangential acceleration in CA, m²/s⁵.
    q_turn_rad2ps3 : float
        Random-walk density of the turn rate in CT, rad²/s³.
    default_fix_sd_m : float
        Fix noise per axis when no covariance is given, m.
    a0_sd_mps2, w0_sd_radps : float
        Prior standard deviations of the tangential acceleration and the turn rate.

    Notes
    -----
    The defaults were tuned by a small grid search on the generator's realistic windows
    (``docs/prediction.md``), for mode accuracy and RMSE.
    """

    method = "imm"

    def __init__(
        self,
        window: int = 6,
        p_stay: float = 0.95,
        q_vel_m2ps3: float = 2.0e-4,
        q_acc_m2ps5: float = 2.0e-8,
        q_turn_rad2ps3: float = 2.0e-8,
        default_fix_sd_m: float = 10.0,
        a0_sd_mps2: float = 0.005,
        w0_sd_radps: float = 0.005,
    ):
        if not 0.0 < p_stay < 1.0:
            raise ValueError(f"p_stay must be in (0, 1), got {p_stay}")
        self.window = int(window)
        off = (1.0 - p_stay) / 2.0
        self.trans = np.full((3, 3), off) + np.eye(3) * (p_stay - off)
        self.q = (q_vel_m2ps3, q_acc_m2ps5, q_turn_rad2ps3)
        self.default_fix_sd_m = float(default_fix_sd_m)
        self.a0_sd, self.w0_sd = float(a0_sd_mps2), float(w0_sd_radps)
        self.models = (f_cv, f_ca, f_ct)
        self.fallback = CvKalmanPredictor(default_fix_sd_m=default_fix_sd_m)

    # -- filter ------------------------------------------------------------------------------
    def _qmat(self, t: NDArray[np.float64], j: int) -> NDArray[np.float64]:
        """Process noise (N, 6, 6) of model ``j`` over ticks ``t`` (N,)."""
        qv, qa, qw = self.q
        q = np.zeros((t.shape[0], NZ, NZ))
        for ax in (0, 1):
            q[:, ax, ax] = qv * t**3 / 3.0
            q[:, ax, ax + 2] = q[:, ax + 2, ax] = qv * t**2 / 2.0
            q[:, ax + 2, ax + 2] = qv * t
        q[:, 4, 4] = (qa if j == 1 else 1e-3 * qa) * t
        q[:, 5, 5] = (qw if j == 2 else 1e-3 * qw) * t
        return q

    def _predict(self, j: int, z: NDArray, p: NDArray, t: NDArray) -> tuple[NDArray, NDArray]:
        f = self.models[j]
        jac = _jacobian(f, z, t)
        return f(z, t), jac @ p @ np.swapaxes(jac, 1, 2) + self._qmat(t, j)

    def cycle(
        self, z: NDArray[np.float64], p: NDArray[np.float64], mu: NDArray[np.float64],
        t: NDArray[np.float64], fix_m: NDArray[np.float64], r_m2: NDArray[np.float64],
    ) -> tuple[NDArray, NDArray, NDArray]:
        """One IMM cycle (mixing, per-model EKF predict over ``t`` and update, mode update).

        Parameters
        ----------
        z : ndarray, shape (B, 3, 6)
            Per-model states.
        p : ndarray, shape (B, 3, 6, 6)
        mu : ndarray, shape (B, 3)
            Mode probabilities over :data:`MODES`.
        t : ndarray, shape (B,)
            Time since the last fix, s (> 0).
        fix_m : ndarray, shape (B, 2)
            The new fix, m.
        r_m2 : ndarray, shape (B, 2, 2)
            Its covariance, m².

        Returns
        -------
        z, p, mu
            As given, after the fix.
        """
        b = z.shape[0]
        c = mu @ self.trans  # (B, 3): predicted mode probabilities
        mix = mu[:, :, None] * self.trans[None] / np.maximum(c[:, None, :], 1e-300)  # (B,i,j)
        z_mix = np.einsum("bij,bik->bjk", mix, z)
        dz = z[:, :, None, :] - z_mix[:, None, :, :]  # (B, i, j, 6)
        p_mix = np.einsum("bij,bikl->bjkl", mix, p) + np.einsum(
            "bij,bijk,bijl->bjkl", mix, dz, dz
        )
        lik = np.empty((b, 3))
        zn = np.empty_like(z)
        pn = np.empty_like(p)
        for j in range(3):
            zp, pp = self._predict(j, z_mix[:, j], p_mix[:, j], t)
            s = pp[:, :2, :2] + r_m2
            s_inv = np.linalg.inv(s)
            nu = fix_m - zp[:, :2]
            gain = pp[:, :, :2] @ s_inv
            zn[:, j] = zp + np.einsum("bij,bj->bi", gain, nu)
            pj = pp - gain @ pp[:, :2, :]
            pn[:, j] = 0.5 * (pj + np.swapaxes(pj, 1, 2))
            maha = np.einsum("bi,bij,bj->b", nu, s_inv, nu)
            lik[:, j] = -0.5 * maha - 0.5 * np.log(np.linalg.det(s)) - np.log(2.0 * np.pi)
        lik -= lik.max(1, keepdims=True)
        mu = c * np.exp(lik)
        mu /= mu.sum(1, keepdims=True)
        return zn, pn, mu

    def run(
        self, fixes_m: NDArray[np.float64], dt_s: NDArray[np.float64], r_m2: NDArray[np.float64]
    ) -> tuple[NDArray, NDArray, NDArray]:
        """Filter windows (B, W, 2) with W >= 2.

        Returns
        -------
        z : ndarray, shape (B, 3, 6)
            Per-model state at the last fix.
        p : ndarray, shape (B, 3, 6, 6)
        mu : ndarray, shape (B, 3)
            Mode probabilities over :data:`MODES`.
        """
        b, w, _ = fixes_m.shape
        t = dt_s
        z0 = np.zeros((b, NZ))
        z0[:, :2] = fixes_m[:, 1]
        z0[:, 2:4] = (fixes_m[:, 1] - fixes_m[:, 0]) / t[:, None]
        p0 = np.zeros((b, NZ, NZ))
        p0[:, :2, :2] = r_m2[:, 1]
        p0[:, 2:4, 2:4] = (r_m2[:, 0] + r_m2[:, 1]) / (t * t)[:, None, None]
        p0[:, :2, 2:4] = r_m2[:, 1] / t[:, None, None]
        p0[:, 2:4, :2] = r_m2[:, 1] / t[:, None, None]
        p0[:, 4, 4] = self.a0_sd**2
        p0[:, 5, 5] = self.w0_sd**2
        z = np.repeat(z0[:, None], 3, 1)
        p = np.repeat(p0[:, None], 3, 1)
        mu = np.full((b, 3), 1.0 / 3.0)
        for i in range(2, w):
            z, p, mu = self.cycle(z, p, mu, t, fixes_m[:, i], r_m2[:, i])
        return z, p, mu

    def _r(self, b: int, w: int, cov_m2: NDArray | None) -> NDArray[np.float64]:
        if cov_m2 is not None:
            return np.asarray(cov_m2, dtype=np.float64) + 1e-6 * np.eye(2)
        return np.broadcast_to(self.default_fix_sd_m**2 * np.eye(2), (b, w, 2, 2)).copy()

    # -- interface ---------------------------------------------------------------------------
    def _window(self, fixes_m, cov_m2):
        x = np.asarray(fixes_m, dtype=np.float64)[:, -self.window:]
        cov = None if cov_m2 is None else np.asarray(cov_m2)[:, -self.window:]
        return x, cov

    def modes_batch(self, fixes_m, dt_s, cov_m2=None):
        x, cov = self._window(fixes_m, cov_m2)
        b, w, _ = x.shape
        if w < 3:
            return np.full(b, MODES[0])
        _, _, mu = self.run(x, batch_dt(dt_s, b), self._r(b, w, cov))
        return np.asarray(MODES)[np.argmax(mu, 1)]

    def mode_probs(self, fixes_m, dt_s, cov_m2=None) -> NDArray[np.float64]:
        """Mode probabilities (B, 3) at the last fix of windows (B, W >= 3, 2)."""
        x, cov = self._window(fixes_m, cov_m2)
        b, w, _ = x.shape
        return self.run(x, batch_dt(dt_s, b), self._r(b, w, cov))[2]

    def predict_batch(self, fixes_m, dt_s, horizon, cov_m2=None) -> PredictiveMixture:
        x, cov = self._window(fixes_m, cov_m2)
        b, w, _ = x.shape
        if w < 3:
            return self.fallback.predict_batch(x, dt_s, horizon, cov)
        t = batch_dt(dt_s, b)
        z, p, mu = self.run(x, t, self._r(b, w, cov))
        mean = np.empty((b, 3, horizon, 2))
        chol = np.empty((b, 3, horizon, 2, 2))
        for j in range(3):
            zj, pj = z[:, j], p[:, j]
            for h in range(horizon):
                zj, pj = self._predict(j, zj, pj, t)
                mean[:, j, h] = zj[:, :2]
                chol[:, j, h] = _safe_chol(pj[:, :2, :2])
        return PredictiveMixture(mu, mean, chol)
