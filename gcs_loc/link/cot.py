"""The Cursor-on-Target datagram sender of ``--cot udp://HOST:PORT`` (``docs/contracts.md``
§4.6): one CoT XML event per UDP datagram, as TAK clients (ATAK, WinTAK) and TAK servers take
them on their UDP inputs. The events are built in :mod:`gcs_loc.service.cot`."""

from __future__ import annotations

import socket
from dataclasses import dataclass
from urllib.parse import urlsplit

from gcs_loc.errors import InputError

__all__ = ["CotTarget", "parse_cot_url", "CotUdpSender"]

MAX_DATAGRAM_BYTES = 65_000


@dataclass(frozen=True)
class CotTarget:
    """Where CoT events go: a UDP host (name, IPv4/IPv6 address, or a multicast group) and
    port."""

    host: str
    port: int


def parse_cot_url(url: str) -> CotTarget:
    """``udp://HOST:PORT`` → :class:`CotTarget`.

    Raises
    ------
    InputError
        Not of that form (exit 2).
    """
    form = "--cot must be udp://HOST:PORT"
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as exc:
        raise InputError(f"{form}, got {url!r} ({exc})") from None
    if parts.scheme != "udp" or not parts.hostname or port is None or port == 0:
        raise InputError(f"{form}, got {url!r}")
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username:
        raise InputError(f"{form} (no path, query or user), got {url!r}")
    return CotTarget(parts.hostname, int(port))


class CotUdpSender:
    """Sends datagrams to one CoT target from an unconnected UDP socket (an ICMP refusal from
    a receiver that is not up yet never fails a later send).

    Parameters
    ----------
    target : CotTarget

    Raises
    ------
    InputError
        The host does not resolve (exit 2).
    """

    def __init__(self, target: CotTarget) -> None:
        self.target = target
        try:
            infos = socket.getaddrinfo(target.host, target.port, type=socket.SOCK_DGRAM)
        except OSError as exc:
            raise InputError(f"--cot: cannot resolve {target.host!r}: {exc}") from None
        family, _, _, _, addr = infos[0]
        self._addr = addr
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sent = 0

    def send(self, payload: bytes) -> None:
        """Send one datagram.

        Raises
        ------
        OSError
            The network refused it (the caller decides; a flight never stops for it).
        ValueError
            Larger than one UDP datagram.
        """
        if len(payload) > MAX_DATAGRAM_BYTES:
            raise ValueError(f"a CoT event of {len(payload)} bytes does not fit a datagram")
        self._sock.sendto(payload, self._addr)
        self.sent += 1

    def close(self) -> None:
        self._sock.close()
