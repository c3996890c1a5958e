"""Safety of what is sent: every step checked before it goes out, RTL for every drone at the end."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.errors import GcsLocError
from gcs_loc.mission import Constraints
from gcs_loc.planning.constraints import pair_path_min_distance

__all__ = ["SetpointGuard", "return_all_to_launch", "closing_pairs"]


def closing_pairs(
    pos_m: ArrayLike, vel_mps: ArrayLike, min_separation_m: float, horizon_s: float,
    slack_m: float = 1.0,
) -> NDArray[np.bool_]:
    """(M,) drones that, flying on as commanded, would come within the minimum separation of
    another within ``horizon_s`` while getting closer (the runtime guard of the stream).

    A pair already closer than ``min_separation_m + slack_m`` stops only when it would close
    by more than ``slack_m`` within the horizon: the plan may fly such a pair apart or along
    the gap (the pre-send check lets it open the gap, never close it), and a stop on any
    closing at all would freeze a drone for good next to one that does not move (a drone
    that went home and landed), the noise of a hovering drone's position being enough.

    Parameters
    ----------
    pos_m, vel_mps : array_like, shape (M, 2)
        Where the drones are (NaN: unknown, never stopped on its account) and their
        commanded velocities.
    min_separation_m, horizon_s, slack_m : float
    """
    p = np.asarray(pos_m, dtype=np.float64)
    v = np.asarray(vel_mps, dtype=np.float64)
    known = np.all(np.isfinite(p), axis=1)
    p = np.where(known[:, None], p, 0.0)
    d_min = pair_path_min_distance(p, p + v * horizon_s)
    d_now = np.sqrt(np.sum((p[:, None] - p[None, :]) ** 2, axis=-1))
    rel_v = v[:, None] - v[None, :]
    closing = np.sum((p[:, None] - p[None, :]) * rel_v, axis=-1) < 0
    limit = np.minimum(min_separation_m, d_now - slack_m)
    pair = (d_min < limit) & closing & known[:, None] & known[None, :]
    np.fill_diagonal(pair, False)
    return np.any(pair, axis=1)


class SetpointGuard:
    """Refuses a swarm step that breaks a hard constraint; the refused step becomes a hold.

    Parameters
    ----------
    constraints : Constraints
    check : callable
        ``check(prev_m, next_m, constraints, alive) -> list[str]``
        (:func:`gcs_loc.planning.check_positions`).
    """

    def __init__(self, constraints: Constraints, check: Callable[..., list[str]]) -> None:
        self.constraints = constraints
        self._check = check
        self.refused = 0

    def vet(
        self, prev_m: ArrayLike, next_m: ArrayLike, alive: ArrayLike
    ) -> tuple[NDArray[np.float64], list[str]]:
        """The step to fly and why it was refused.

        Parameters
        ----------
        prev_m, next_m : array_like, shape (M, 2)
            Where the drones are commanded from and to, local metres.
        alive : array_like of bool, shape (M,)

        Returns
        -------
        (step_m, reasons)
            ``next_m`` when it is safe (``reasons`` empty); otherwise ``prev_m`` (hold) and the
            violations.
        """
        prev = np.asarray(prev_m, dtype=np.float64)
        nxt = np.asarray(next_m, dtype=np.float64)
        alive_b = np.asarray(alive, dtype=bool)
        if nxt.shape != prev.shape or not np.all(np.isfinite(nxt[alive_b])):
            self.refused += 1
            return prev.copy(), ["the plan's next positions are not finite"]
        reasons = list(self._check(prev, nxt, self.constraints, alive_b))
        if reasons:
            self.refused += 1
            return prev.copy(), reasons
        return nxt.copy(), []


def return_all_to_launch(
    hub: Any, sysids: Sequence[int], say: Callable[[str], None]
) -> list[str]:
    """Command RTL (ACK-confirmed) to every drone this station took charge of, and to every
    other armed or lost one; the failures as sentences.

    A drone the station armed or put in a mode (``hub.engaged_sysids``) gets it whatever its
    heartbeats say: a heartbeat can be replayed or spoofed, an RTL to a drone that really
    landed costs a refusal (docs/contracts.md §3.7). A lost drone is still tried (its uplink may
    work); one never commanded and never heard, or on the ground and disarmed, needs no RTL.
    """
    problems: list[str] = []
    engaged = set(hub.engaged_sysids)
    for sysid in sysids:
        st = hub.state(sysid)
        if sysid not in engaged and (not st.heard or (not st.armed and not st.lost)):
            continue
        try:
            hub.rtl(sysid)
            say(f"vehicle sysid {sysid}: RTL confirmed")
        except GcsLocError as exc:
            problems.append(f"vehicle sysid {sysid}: RTL not confirmed ({exc})")
    return problems
