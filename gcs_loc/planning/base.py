"""The planning seam (``docs/interfaces.md`` "Planning"): swarm state in, one safe step out.

::

    state = SwarmState(pos_m=(M, 2), vel_mps=(M, 2), alive=(M,), altitude_m=(M,))
    result = planner.plan(state, samples_m (H, K, 2), rng) -> PlanResult
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.errors import PlanningError

__all__ = ["SwarmState", "PlanResult", "SwarmPlanner"]


def _as_array(name: str, value: ArrayLike, shape: tuple[int, ...], dtype=np.float64) -> NDArray:
    arr = np.array(value, dtype=dtype, copy=True)
    if arr.shape != shape:
        raise PlanningError(f"{name} must have shape {shape}, got {arr.shape}")
    if dtype is np.float64 and not np.all(np.isfinite(arr)):
        raise PlanningError(f"{name} must be finite, got {arr!r}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class SwarmState:
    """Where the swarm is at the start of a planning tick.

    Parameters
    ----------
    pos_m : array_like, shape (M, 2)
        East/north positions in the mission's local frame, metres.
    vel_mps : array_like, shape (M, 2)
        East/north velocities, m/s.
    alive : array_like of bool, shape (M,)
        ``False`` for a lost drone: it is left out of the optimisation and of the information,
        holds its position and stays an obstacle for separation.
    altitude_m : array_like, shape (M,)
        Flight altitude above the emitter's ground, metres (slant ranges).
    """

    pos_m: NDArray[np.float64]
    vel_mps: NDArray[np.float64]
    alive: NDArray[np.bool_]
    altitude_m: NDArray[np.float64]

    def __post_init__(self) -> None:
        pos = np.asarray(self.pos_m, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1:
            raise PlanningError(f"pos_m must have shape (M, 2) with M >= 1, got {pos.shape}")
        m = pos.shape[0]
        object.__setattr__(self, "pos_m", _as_array("pos_m", pos, (m, 2)))
        object.__setattr__(self, "vel_mps", _as_array("vel_mps", self.vel_mps, (m, 2)))
        object.__setattr__(self, "alive", _as_array("alive", self.alive, (m,), dtype=bool))
        alt = _as_array("altitude_m", self.altitude_m, (m,))
        if np.any(alt < 0):
            raise PlanningError(f"altitude_m must be >= 0, got {alt}")
        object.__setattr__(self, "altitude_m", alt)

    @property
    def m(self) -> int:
        """Number of drones, lost ones included."""
        return int(self.pos_m.shape[0])


@dataclass(frozen=True)
class PlanResult:
    """The outcome of one planning tick.

    Attributes
    ----------
    next_pos_m : ndarray, shape (M, 2)
        Position to command for the end of this tick (lost drones: their current position).
    next_vel_mps : ndarray, shape (M, 2)
        Velocity feed-forward at that point (lost drones: zero).
    trajectory_m : ndarray, shape (M, H, 2)
        The planned positions after each of the H steps (row 0 is ``next_pos_m``).
    cost : float
        Objective of the returned plan (decayed mean trace CRLB, m², plus penalties); ``inf``
        when nothing was optimised (every drone lost), ``nan`` for the "hold" fallback (not a
        point of the search space).
    feasible : bool
        True when the returned step satisfies every hard constraint as planned.
    fallback : str or None
        None, or one sentence saying why a safe action (hold / brake / repair) was returned.
    evaluations : int
        Cost evaluations used (one per candidate plan).
    violations : list of str
        What the returned step still violates (empty when ``feasible``).
    """

    next_pos_m: NDArray[np.float64]
    next_vel_mps: NDArray[np.float64]
    trajectory_m: NDArray[np.float64]
    cost: float
    feasible: bool
    fallback: str | None
    evaluations: int
    violations: list[str] = field(default_factory=list)


class SwarmPlanner(ABC):
    """A receding-horizon planner: one call per tick, keeps its own warm start."""

    @abstractmethod
    def plan(self, state: SwarmState, samples_m: ArrayLike, rng: np.random.Generator) -> PlanResult:
        """Plan the next step.

        Parameters
        ----------
        state : SwarmState
            Current positions, velocities, alive flags and altitudes of the M drones.
        samples_m : array_like, shape (H, K, 2)
            K predicted emitter positions (m) for each of the H horizon steps (the emitter at the
            end of tick h+1).
        rng : numpy.random.Generator
            The only source of randomness.

        Returns
        -------
        PlanResult
        """

    @abstractmethod
    def reset(self) -> None:
        """Forget the warm start (e.g. after the swarm was moved by hand)."""
