"""COMMAND_LONG with acknowledgement: send, wait on the registry's Condition, resend, decide.

Behaviour (what MAVSDK 4.x and MAVProxy do, ``docs/contracts.md`` §3.4): the identical
command is resent every ``resend_s`` until an ack for that command id arrives, at most ``tries``
sends. ``MAV_RESULT_IN_PROGRESS`` stops the resends and extends the wait for the final ack. A
final result other than ACCEPTED raises :class:`~gcs_loc.errors.CommandRejected`; silence raises
:class:`~gcs_loc.errors.VehicleTimeout`. Vehicles must treat repeated commands idempotently.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from gcs_loc.errors import CommandRejected, VehicleTimeout
from gcs_loc.link.base import (
    AUTOPILOT_COMPID,
    COMMAND_NAMES,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_IN_PROGRESS,
)
from gcs_loc.link.registry import VehicleRegistry

__all__ = ["CommandLongSender"]


class CommandLongSender:
    """Send COMMAND_LONG and wait for its COMMAND_ACK.

    Parameters
    ----------
    registry : VehicleRegistry
        Where acks arrive (its Condition is what the sender waits on).
    send : callable
        ``send(sysid, message)``: pack and write one message to the vehicle's connection.
    encode : callable
        ``encode(**fields)`` building a COMMAND_LONG message (a codec's ``command_long_encode``).
    resend_s : float
        Seconds to wait for an ack before sending again.
    tries : int
        Sends before giving up.
    in_progress_s : float
        After MAV_RESULT_IN_PROGRESS, how long to wait for the final ack.
    """

    def __init__(
        self,
        registry: VehicleRegistry,
        send: Callable[[int, Any], None],
        encode: Callable[..., Any],
        resend_s: float = 0.5,
        tries: int = 4,
        in_progress_s: float = 10.0,
    ):
        if tries < 1 or resend_s <= 0:
            raise ValueError("tries must be >= 1 and resend_s > 0")
        self._registry = registry
        self._send = send
        self._encode = encode
        self.resend_s = float(resend_s)
        self.tries = int(tries)
        self.in_progress_s = float(in_progress_s)

    def run(
        self,
        sysid: int,
        command: int,
        params: Sequence[float] = (),
        name: str = "",
        target_component: int = AUTOPILOT_COMPID,
    ) -> int:
        """Send ``command`` to ``sysid`` until it is acknowledged.

        Parameters
        ----------
        sysid : int
        command : int
            ``MAV_CMD`` id.
        params : sequence of up to 7 floats
            param1..param7 (missing ones are 0).
        name : str
            What to call it in errors (default: the command's known name or its id).

        Returns
        -------
        int
            ``MAV_RESULT_ACCEPTED``.

        Raises
        ------
        CommandRejected
            The final ack is not ACCEPTED.
        VehicleTimeout
            No final ack after ``tries`` sends.
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        label = name or COMMAND_NAMES.get(command, f"command {command}")
        msg = self._encode(
            target_system=sysid,
            target_component=target_component,
            command=command,
            confirmation=0,
            param1=p[0],
            param2=p[1],
            param3=p[2],
            param4=p[3],
            param5=p[4],
            param6=p[5],
            param7=p[6],
        )
        reg = self._registry
        mark = reg.ack_mark(sysid, command)
        sends = 0
        while sends < self.tries:
            self._send(sysid, msg)
            sends += 1
            reg.count("commands_sent")
            if sends > 1:
                reg.count("command_resends")
            result = reg.wait_ack(sysid, command, mark, self.resend_s)
            while result == MAV_RESULT_IN_PROGRESS:
                mark = reg.ack_mark(sysid, command)
                result = reg.wait_ack(sysid, command, mark, self.in_progress_s)
                if result is None:
                    raise VehicleTimeout(
                        f"vehicle sysid {sysid} reported {label} in progress but gave no final answer "
                        f"within {self.in_progress_s:g} s"
                    )
            if result is None:
                continue
            if result != MAV_RESULT_ACCEPTED:
                raise CommandRejected(result, command, sysid, name=label)
            return result
        raise VehicleTimeout(
            f"vehicle sysid {sysid} did not acknowledge {label} after {sends} sends over "
            f"{sends * self.resend_s:g} s"
        )
