"""A bound TCP listening socket for the live map's HTTP server (``--ui``, docs/contracts.md
§4.7): the link layer is the one that touches sockets (§2); the server (uvicorn, in
:mod:`gcs_loc.service.ui`) serves on it."""

from __future__ import annotations

import socket

from gcs_loc.errors import InputError

__all__ = ["tcp_listen_socket"]


def tcp_listen_socket(host: str, port: int, option: str = "--ui") -> socket.socket:
    """A TCP socket bound to ``host:port`` (port 0: a free one), not yet listening.

    Raises
    ------
    InputError
        The address cannot be bound (in use, not this machine's, not resolvable), naming
        ``option`` and the address.
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        addr = socket.getaddrinfo(host, port, family, socket.SOCK_STREAM)[0][4]
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(addr)
    except OSError as exc:
        sock.close()
        raise InputError(f"{option} {host}:{port}: cannot listen there "
                         f"({exc.strerror or exc})") from None
    return sock
