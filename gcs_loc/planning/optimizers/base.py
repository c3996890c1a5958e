"""The optimiser interface: minimise a batched objective over the box ``[-1, 1]^D``.

Every optimiser here is a particle swarm with P particles and T iterations; it evaluates the
objective once for the initial swarm and once per iteration, so it spends ``P · (T + 1)``
evaluations. A warm start ``x0`` (the previous MPC solution shifted by one step) is used in one
of two ways (``warm_mode``):

- ``"seed"`` (default): ``x0`` becomes particle 0 and a fraction ``warm_frac`` of the swarm is
  scattered around it (σ = ``warm_sigma``), the rest uniform in the box;
- ``"candidate"``: ``x0`` is evaluated once (one extra evaluation) and competes with the swarm's
  result but does not steer the swarm, which starts as from a cold start.

Either way the result is never worse than the warm start. ``docs/planner.md`` compares them.

Particles leaving the box are put back on the nearest face and that velocity component is zeroed
(pyswarms' ``'nearest'`` strategy).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import NDArray

from gcs_loc.errors import PlanningError

__all__ = ["OptimResult", "SwarmOptimizer", "Objective", "fused_update", "update_personal_best"]

# objective: (P, *shape) -> (P,)
Objective = Callable[[NDArray[np.float64]], NDArray[np.float64]]


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_TO_UNIT = 1.0 / 9007199254740992.0  # 2**-53


@nb.njit(inline="always", cache=True, nogil=True)
def _uniform(state):
    """Next uniform [0, 1) double of the splitmix64 stream in ``state`` (1,) uint64 (in place)."""
    z = state[0] + _GOLDEN
    state[0] = z
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    z = z ^ (z >> _S31)
    return np.float64(z >> _S11) * _TO_UNIT


@nb.njit(cache=True, error_model="numpy", nogil=True)
def fused_update(x, v, w, a0, i0, a1, i1, a2, i2, coefs, n_r, vmax, state):
    """One PSO move in place: ``v ← w v + Σ_j coefs_j r_j (a_j[i_j] − x)``, then ``x ← x + v``.

    Up to three attractors: particle p is pulled towards row ``i_j[p]`` of ``a_j`` (R_j, D)
    (its own personal best, its group's best, the global best: no (P, D) copies are made);
    ``coefs`` (3,); the first ``n_r`` ≤ 3 terms are active (a zero coefficient switches one off),
    each with its own uniform draw per particle and coordinate from the splitmix64 stream
    ``state`` (1,) uint64 (advanced in place; seeded from the caller's Generator, so runs are
    reproducible and no global RNG is used; no (J, P, D) array of draws is allocated). Velocities are clipped to ``±vmax``; a coordinate leaving ``[-1, 1]`` is
    put on the face and its velocity zeroed.
    """
    c0, c1, c2 = coefs[0], coefs[1], coefs[2]
    for p in range(x.shape[0]):
        r0, r1, r2 = i0[p], i1[p], i2[p]
        for d in range(x.shape[1]):
            xv = x[p, d]
            vv = w * v[p, d] + c0 * _uniform(state) * (a0[r0, d] - xv)
            if n_r > 1:
                vv += c1 * _uniform(state) * (a1[r1, d] - xv)
            if n_r > 2:
                vv += c2 * _uniform(state) * (a2[r2, d] - xv)
            vv = min(max(vv, -vmax), vmax)
            xn = xv + vv
            if xn > 1.0:
                xn = 1.0
                vv = 0.0
            elif xn < -1.0:
                xn = -1.0
                vv = 0.0
            x[p, d] = xn
            v[p, d] = vv


@nb.njit(cache=True, error_model="numpy", nogil=True)
def update_personal_best(x, f, pbest_x, pbest_f):
    """Copy the rows of x (P, D) that improved on ``pbest_f`` (P,) in place; return argmin."""
    for p in range(x.shape[0]):
        if f[p] < pbest_f[p]:
            pbest_f[p] = f[p]
            for d in range(x.shape[1]):
                pbest_x[p, d] = x[p, d]
    g = 0
    for p in range(1, x.shape[0]):
        if pbest_f[p] < pbest_f[g]:
            g = p
    return g


@dataclass(frozen=True)
class OptimResult:
    """Best point found.

    Attributes
    ----------
    x : ndarray, shape ``shape``
        The best decision vector (in ``[-1, 1]``).
    f : float
        Its objective.
    evaluations : int
        Objective evaluations spent (rows evaluated).
    history : ndarray, shape (T + 1,)
        Best objective after the initial swarm and after each iteration.
    archive_x : ndarray, shape (P, *shape)
        Every particle's personal best (for repair / fallback), sorted by objective.
    archive_f : ndarray, shape (P,)
    """

    x: NDArray[np.float64]
    f: float
    evaluations: int
    history: NDArray[np.float64]
    archive_x: NDArray[np.float64]
    archive_f: NDArray[np.float64]


class SwarmOptimizer(ABC):
    """Base of the particle-swarm optimisers.

    Parameters
    ----------
    particles : int
        P, swarm size (≥ 2).
    iterations : int
        T, velocity updates (≥ 1).
    inertia : tuple of float
        ``(w_start, w_end)``, linearly interpolated over the iterations.
    c1, c2 : float
        Cognitive and social acceleration coefficients.
    vmax_frac : float
        Particle speed limit, as a fraction of the box width (2).
    warm_mode : {"candidate", "seed"}
        How a warm start is used (module docstring).
    warm_frac : float
        ``"seed"`` mode: fraction of the swarm scattered around the warm start (σ = ``warm_sigma``).
    """

    name = "base"

    def __init__(
        self,
        particles: int = 60,
        iterations: int = 100,
        inertia: tuple[float, float] = (0.9, 0.4),
        c1: float = 1.49445,
        c2: float = 1.49445,
        vmax_frac: float = 0.5,
        warm_mode: str = "seed",
        warm_frac: float = 0.25,
        warm_sigma: float = 0.1,
    ):
        if particles < 2:
            raise PlanningError(f"particles must be >= 2, got {particles}")
        if iterations < 1:
            raise PlanningError(f"iterations must be >= 1, got {iterations}")
        self.particles = int(particles)
        self.iterations = int(iterations)
        self.inertia = (float(inertia[0]), float(inertia[1]))
        self.c1 = float(c1)
        self.c2 = float(c2)
        self.vmax = 2.0 * float(vmax_frac)
        if warm_mode not in ("candidate", "seed"):
            raise PlanningError(f"warm_mode must be 'candidate' or 'seed', got {warm_mode!r}")
        self.warm_mode = warm_mode
        self.warm_frac = float(warm_frac)
        self.warm_sigma = float(warm_sigma)

    # -- shared machinery ----------------------------------------------------------------------
    def _init_swarm(self, shape: tuple[int, ...], rng: np.random.Generator, x0: NDArray | None):
        p, d = self.particles, int(np.prod(shape))
        x = rng.uniform(-1.0, 1.0, (p, d))
        if x0 is not None:
            x0 = np.asarray(x0, dtype=np.float64).reshape(-1)
            if x0.shape != (d,):
                raise PlanningError(f"warm start has {x0.size} values, expected {d}")
            n_warm = max(0, min(p - 1, int(round(self.warm_frac * p))))
            x[0] = np.clip(x0, -1.0, 1.0)
            if n_warm:
                x[1 : 1 + n_warm] = np.clip(
                    x0 + self.warm_sigma * rng.standard_normal((n_warm, d)), -1.0, 1.0
                )
        v = rng.uniform(-1.0, 1.0, (p, d)) * (0.1 * self.vmax)
        return x, v

    def _move(self, x: NDArray, v: NDArray) -> tuple[NDArray, NDArray]:
        v = np.clip(v, -self.vmax, self.vmax)
        xn = x + v
        out = (xn < -1.0) | (xn > 1.0)
        xn = np.clip(xn, -1.0, 1.0)
        v = np.where(out, 0.0, v)
        return xn, v

    def _step(self, x, v, t, attractors, coefs, rng) -> None:
        """Move the swarm in place towards ``attractors``.

        Each attractor is a (P, D) array (row p for particle p), a (D,) array (one point for
        all), or a pair ``(rows (R, D), index (P,))`` (particle p pulled towards ``rows[index[p]]``).
        The uniform draws come from a splitmix64 stream inside the fused update, seeded once
        per :meth:`minimize` from ``rng`` (and reseeded from ``rng`` if used outside it).
        """
        p = x.shape[0]
        if getattr(self, "_idx_p", None) is None or self._idx_p.shape[0] != p:
            self._idx_p = np.arange(p, dtype=np.intp)
            self._idx_0 = np.zeros(p, dtype=np.intp)
        att = []
        for a in attractors:
            if isinstance(a, tuple):
                att.append(a)
            elif a.ndim == 1:
                att.append((a.reshape(1, -1), self._idx_0))
            else:
                att.append((a, self._idx_p))
        while len(att) < 3:
            att.append(att[0])
        c = np.zeros(3)
        c[: len(coefs)] = coefs
        if getattr(self, "_stream", None) is None or self._stream_rng is not rng:
            self._seed_stream(rng)
        (a0, i0), (a1, i1), (a2, i2) = att
        fused_update(
            x, v, self._inertia(t), a0, i0, a1, i1, a2, i2, c, len(coefs), self.vmax, self._stream
        )

    def _seed_stream(self, rng: np.random.Generator) -> None:
        """Seed the update's random stream from ``rng`` (one draw)."""
        self._stream = np.array([rng.integers(0, 2**63, dtype=np.int64)], dtype=np.uint64)
        self._stream_rng = rng

    def _inertia(self, t: int) -> float:
        w0, w1 = self.inertia
        return w0 + (w1 - w0) * t / max(1, self.iterations - 1)

    def minimize(
        self,
        fun: Objective,
        shape: tuple[int, ...],
        rng: np.random.Generator,
        x0: NDArray | None = None,
    ) -> OptimResult:
        """Minimise ``fun`` over ``[-1, 1]^shape``.

        Parameters
        ----------
        fun : callable
            ``fun(X (P, *shape)) -> (P,)``, finite or ``inf``.
        shape : tuple of int
            Shape of one decision vector.
        rng : numpy.random.Generator
            The only source of randomness.
        x0 : ndarray, shape ``shape``, optional
            Warm start.

        Returns
        -------
        OptimResult
        """
        if not isinstance(rng, np.random.Generator):
            raise PlanningError("rng must be a numpy.random.Generator")
        shape = tuple(int(s) for s in shape)

        def flat_fun(xf: NDArray) -> NDArray:
            f = np.asarray(fun(xf.reshape((xf.shape[0],) + shape)), dtype=np.float64)
            if f.shape != (xf.shape[0],):
                raise PlanningError(f"objective returned shape {f.shape}, expected ({xf.shape[0]},)")
            return np.where(np.isnan(f), np.inf, f)

        d = int(np.prod(shape))
        if x0 is not None and np.asarray(x0).size != d:
            raise PlanningError(f"warm start has {np.asarray(x0).size} values, expected {d}")
        seed_x0 = x0 if self.warm_mode == "seed" else None
        x, v = self._init_swarm(shape, rng, seed_x0)
        self._seed_stream(rng)
        pbest_x, pbest_f, history, evals = self._run(flat_fun, x, v, rng)
        if x0 is not None and self.warm_mode == "candidate":
            xw = np.clip(np.asarray(x0, dtype=np.float64).reshape(1, d), -1.0, 1.0)
            fw = flat_fun(xw)
            evals += 1
            pbest_x = np.vstack([xw, pbest_x])
            pbest_f = np.concatenate([fw, pbest_f])
            history = list(np.minimum(history, fw[0]))
        order = np.argsort(pbest_f, kind="stable")
        return OptimResult(
            x=pbest_x[order[0]].reshape(shape).copy(),
            f=float(pbest_f[order[0]]),
            evaluations=evals,
            history=np.asarray(history),
            archive_x=pbest_x[order].reshape((-1,) + shape),
            archive_f=pbest_f[order],
        )

    @abstractmethod
    def _run(
        self, fun: Objective, x: NDArray, v: NDArray, rng: np.random.Generator
    ) -> tuple[NDArray, NDArray, list[float], int]:
        """Run the swarm from (x, v) (P, D): return (pbest_x, pbest_f, history, evaluations)."""
