"""Synthetic target trajectories with realistic fix noise, for training and evaluation.

Each sample is one window of ``W`` noisy fixes plus the true positions of the next ``H`` ticks.
The target follows CV / CA / CT motion, optionally switching mode once somewhere in the window or
horizon. The label is the mode that governs the last interval of the window (the *current* mode).

Ranges (all drawn uniformly unless said otherwise; see ``docs/prediction.md``):

* tick ``dt`` 30–60 s; start speed 30–180 m/min (0.5–3 m/s); heading any;
* CT: turn per tick ±8°–60° (60° per tick = a U-turn in 3 ticks), speed constant;
* CA: speed change per tick ±6 %–20 % of the start speed, in a direction (and, only if neither
  can, at a reduced rate) that keeps the speed within 0.25 m/s – 200/60 m/s (slower than the
  drones) over the window; later the speed saturates at those limits (the target goes on at
  constant speed);
* mode switch: with probability ``switch_prob`` a second mode (other than the first) takes over at a
  random interval of the window and the next 10 ticks (or the horizon, if longer).

The statistics do not depend on the horizon asked for (up to 10 ticks): the trajectory is always
simulated for the window and at least 10 further ticks.

Noise (``noise=``):

* ``"crlb"``: per window a plausible swarm geometry around the emitter — 3–8 drones at 100 m
  altitude, log-uniform horizontal ranges 80–800 m, random bearings — whose CRLB
  (:meth:`gcs_loc.rss.LogDistanceRssModel.crlb`, paper RF defaults) divided by the number of RSS
  samples fused per tick (15–60) is the fix covariance; Gaussian fixes from it.
* ``"mixed"``: as ``crlb``, and each fix is an outlier with probability 0.1 at 4× the spread.
* ``"heavy"``: Student-t fixes (ν = 3) with the CRLB as scale matrix.
* ``"white"``: isotropic white Gaussian noise, σ log-uniform 0.5–5 m per axis (the paper's §6.1
  data: tracks with "standard Gaussian white noise").
* ``"default"``: per window 50 % ``crlb``, 20 % ``mixed``, 20 % ``heavy``, 10 % ``white``.
* ``"mission"``: the noise the service actually feeds the predictor in the shipped missions
  (``docs/prediction.md``, "Fix noise in the missions"): the ``crlb`` covariance shape rescaled so
  that its RMS per axis over the window's mean true step per tick is log-uniform in
  :data:`MISSION_RATIO_RANGE` (0.5–5); Gaussian fixes.
* ``"none"``: exact positions (tests).

Everything is drawn from the one :class:`numpy.random.Generator` passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gcs_loc.prediction.base import MODES
from gcs_loc.rss import LogDistanceRssModel

__all__ = ["TrajectoryBatch", "generate_windows", "NOISE_KINDS", "MISSION_RATIO_RANGE"]

NOISE_KINDS = ("default", "crlb", "mixed", "heavy", "white", "mission", "none")
#: fix noise (RMS per axis) / true step per tick of the ``mission`` noise, log-uniform.
MISSION_RATIO_RANGE = (0.5, 5.0)
VMIN_MPS = 0.25
VMAX_MPS = 200.0 / 60.0
SPEED_RANGE_MPS = (30.0 / 60.0, 180.0 / 60.0)
TURN_RANGE_RAD = (np.deg2rad(8.0), np.deg2rad(60.0))  # per tick
ACCEL_REL_RANGE = (0.06, 0.20)  # speed change per tick / start speed
DT_RANGE_S = (30.0, 60.0)
MIN_FUTURE = 10  # ticks simulated after the window, whatever the horizon


@dataclass(frozen=True)
class TrajectoryBatch:
    """A batch of windows with their futures.

    Attributes
    ----------
    fixes_m : ndarray, shape (B, W, 2)
        Noisy fixes, oldest first, metres.
    cov_m2 : ndarray, shape (B, W, 2, 2)
        Nominal covariance of each fix (the scaled CRLB), m²; zeros for ``noise="none"``.
    truth_m : ndarray, shape (B, W, 2)
        True positions at the fixes' times.
    future_m : ndarray, shape (B, H, 2)
        True positions at the next H ticks.
    dt_s : ndarray, shape (B,)
        Tick, s.
    mode : ndarray of int, shape (B,)
        Current mode (index into :data:`MODES`).
    switched : ndarray of bool, shape (B,)
        Whether the mode changes somewhere in the window or horizon.
    new_mode_steps : ndarray of int, shape (B,), optional
        Intervals of the window (of its W - 1) governed by the second mode: 0 without a switch in
        the window, 1 when only the last interval is (the switch happened one tick ago). None
        where unknown (windows not from :func:`generate_windows`).
    """

    fixes_m: NDArray[np.float64]
    cov_m2: NDArray[np.float64]
    truth_m: NDArray[np.float64]
    future_m: NDArray[np.float64]
    dt_s: NDArray[np.float64]
    mode: NDArray[np.int64]
    switched: NDArray[np.bool_]
    new_mode_steps: NDArray[np.int64] | None = None

    def __len__(self) -> int:
        return int(self.fixes_m.shape[0])

    def mode_names(self) -> NDArray[np.str_]:
        """Current mode names, shape (B,)."""
        return np.asarray(MODES)[self.mode]


def _mode_params(
    mode: NDArray[np.int64], v0: NDArray[np.float64], dt: NDArray[np.float64], span: int,
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Turn rate (rad/s) and acceleration (m/s²) for each sample's mode, shapes (B,).

    The CA rate holds without leaving [VMIN, VMAX] for ``span`` ticks (the window): the drawn
    direction if it can, else the other, and the rate is reduced only if neither can.
    """
    b = mode.shape[0]
    sign_w = rng.choice([-1.0, 1.0], size=b)
    turn = sign_w * rng.uniform(*TURN_RANGE_RAD, size=b) / dt
    rel = rng.uniform(*ACCEL_REL_RANGE, size=b)
    want_up = rng.random(b) < 0.5
    up_max = (VMAX_MPS / v0 - 1.0) / span  # largest relative rate per tick that stays <= VMAX
    down_max = (1.0 - VMIN_MPS / v0) / span
    up_ok, down_ok = rel <= up_max, rel <= down_max
    up = np.where(want_up, up_ok | (~down_ok & (up_max >= down_max)),
                  ~down_ok & (up_ok | (up_max >= down_max)))
    rel = np.minimum(rel, np.where(up, up_max, down_max))
    accel = np.where(up, 1.0, -1.0) * rel * v0 / dt
    omega = np.where(mode == 2, turn, 0.0)
    accel = np.where(mode == 1, accel, 0.0)
    return omega, accel


def _simulate_truth(
    b: int, n_ticks: int, window: int, switch_prob: float, rng: np.random.Generator
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """True positions (B, n_ticks, 2), dt (B,), current mode (B,), switched (B,), and the
    window's intervals under the second mode (B,)."""
    dt = rng.uniform(*DT_RANGE_S, size=b)
    v = rng.uniform(*SPEED_RANGE_MPS, size=b)
    psi = rng.uniform(0.0, 2.0 * np.pi, size=b)
    n_int = n_ticks - 1
    m1 = rng.integers(0, 3, size=b)
    m2 = (m1 + rng.integers(1, 3, size=b)) % 3
    switched = rng.random(b) < switch_prob
    tau = np.where(switched, rng.integers(1, n_int, size=b), n_int + 1)  # first interval of m2
    w1, a1 = _mode_params(m1, v, dt, window - 1, rng)
    w2, a2 = _mode_params(m2, v, dt, window - 1, rng)
    pos = np.zeros((b, n_ticks, 2))
    pos[:, 0] = rng.uniform(-2000.0, 2000.0, size=(b, 2))
    for i in range(n_int):
        second = i >= tau
        w = np.where(second, w2, w1)
        a = np.where(second, a2, a1)
        v_new = np.clip(v + a * dt, VMIN_MPS, VMAX_MPS)
        dist = 0.5 * (v + v_new) * dt
        dpsi = w * dt
        small = np.abs(dpsi) < 1e-9
        safe = np.where(small, 1.0, dpsi)
        # chord of an arc of length `dist` turning by dpsi
        fx = np.where(small, np.cos(psi), (np.sin(psi + dpsi) - np.sin(psi)) / safe)
        fy = np.where(small, np.sin(psi), (np.cos(psi) - np.cos(psi + dpsi)) / safe)
        pos[:, i + 1, 0] = pos[:, i, 0] + dist * fx
        pos[:, i + 1, 1] = pos[:, i, 1] + dist * fy
        psi = psi + dpsi
        v = v_new
    last = window - 2  # the interval ending at the last fix
    mode = np.where(last >= tau, m2, m1)
    new_steps = np.clip(window - 1 - tau, 0, window - 1)
    return pos, dt, mode, switched, new_steps


def _crlb_cov(b: int, rng: np.random.Generator, model: LogDistanceRssModel) -> NDArray:
    """Per-window fix covariance (B, 2, 2) from random swarm geometries, m²."""
    n_drones = rng.integers(3, 9, size=b)
    cov = np.empty((b, 2, 2))
    for m in np.unique(n_drones):
        idx = np.flatnonzero(n_drones == m)
        r = np.exp(rng.uniform(np.log(80.0), np.log(800.0), size=(idx.size, m)))
        th = rng.uniform(0.0, 2.0 * np.pi, size=(idx.size, m))
        uav = np.stack([r * np.cos(th), r * np.sin(th), np.full_like(r, 100.0)], axis=-1)
        cov[idx] = model.crlb(uav, np.zeros((idx.size, 2)))
    n_rss = rng.integers(15, 61, size=b)
    cov = cov / n_rss[:, None, None]
    bad = ~np.all(np.isfinite(cov), axis=(1, 2))
    cov[bad] = 400.0 * np.eye(2)
    return cov


def generate_windows(
    n: int,
    rng: np.random.Generator,
    window: int = 6,
    horizon: int = 10,
    noise: str = "default",
    switch_prob: float = 0.2,
) -> TrajectoryBatch:
    """Draw ``n`` windows of noisy fixes with their true futures.

    Parameters
    ----------
    n : int
        Batch size B.
    rng : numpy.random.Generator
        The only source of randomness.
    window : int
        Fixes per window W (>= 2).
    horizon : int
        Future ticks H (>= 1).
    noise : str
        One of :data:`NOISE_KINDS` (module docstring).
    switch_prob : float
        Probability that the mode switches once within the window or horizon.

    Returns
    -------
    TrajectoryBatch
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    if noise not in NOISE_KINDS:
        raise ValueError(f"noise must be one of {NOISE_KINDS}, got {noise!r}")
    if window < 2 or horizon < 1 or n < 1:
        raise ValueError("need n >= 1, window >= 2, horizon >= 1")
    # the same motion statistics whatever the horizon asked for: always simulate >= MIN_FUTURE
    n_ticks = window + max(horizon, MIN_FUTURE)
    pos, dt, mode, switched, new_steps = _simulate_truth(n, n_ticks, window, switch_prob, rng)
    truth = pos[:, :window]
    future = pos[:, window: window + horizon]
    if noise == "none":
        cov = np.zeros((n, window, 2, 2))
        fixes = truth.copy()
    else:
        if noise == "default":
            kind = rng.choice(4, size=n, p=[0.5, 0.2, 0.2, 0.1])
        else:
            kind = np.full(n, {"crlb": 0, "mixed": 1, "heavy": 2, "white": 3, "mission": 0}[noise])
        base = _crlb_cov(n, rng, LogDistanceRssModel())  # (B, 2, 2)
        if noise == "mission":
            ratio = np.exp(rng.uniform(*np.log(MISSION_RATIO_RANGE), size=n))
            step = np.linalg.norm(np.diff(truth, axis=1), axis=-1).mean(1)
            sd = np.sqrt(np.trace(base, axis1=-2, axis2=-1) / 2.0)
            base = base * ((ratio * step / sd) ** 2)[:, None, None]
        jitter = np.exp(rng.normal(0.0, 0.2, size=(n, window)))  # fix-to-fix variation
        cov = base[:, None] * jitter[:, :, None, None]
        white_sd = np.exp(rng.uniform(np.log(0.5), np.log(5.0), size=n))
        white = (kind == 3)[:, None, None, None]
        cov = np.where(white, (white_sd**2)[:, None, None, None] * np.eye(2), cov)
        chol = np.linalg.cholesky(cov + 1e-9 * np.eye(2))
        z = rng.standard_normal((n, window, 2))
        outlier = (rng.random((n, window)) < 0.1) & (kind == 1)[:, None]
        z = np.where(outlier[..., None], 4.0 * z, z)
        chi = rng.chisquare(3.0, size=(n, window)) / 3.0
        z = np.where((kind == 2)[:, None, None], z / np.sqrt(chi)[..., None], z)
        fixes = truth + np.einsum("bwij,bwj->bwi", chol, z)
    return TrajectoryBatch(fixes, cov, truth, future, dt, mode.astype(np.int64), switched,
                           new_steps.astype(np.int64))
