"""Byte transports behind a MAVLink connection string (UDP in/out, TCP client, serial).

A port only moves bytes; framing, parsing and signing live in the hub's codecs. Every port is
non-blocking and exposes ``fileno()`` so that one reader thread per connection can block in a
selector on it (together with a wake-up pipe) instead of polling.

Connection strings follow pymavlink's syntax::

    udpin:HOST:PORT   (also udp:)   listen; reply to every peer heard (per-vehicle address kept)
    udpout:HOST:PORT                send to HOST:PORT; the vehicle learns our address from our
                                    first packet, so the hub sends a HEARTBEAT on open
    tcp:HOST:PORT                   TCP client (reconnects after the peer closes)
    /dev/ttyUSB0[,BAUD]             serial device (POSIX termios), default 57600 baud
"""

from __future__ import annotations

import errno
import os
import socket
from abc import ABC, abstractmethod

from gcs_loc.errors import VehicleError

try:  # POSIX only: serial ports
    import termios
    import tty

    _TermiosError: type[BaseException] = termios.error
except ImportError:  # pragma: no cover - Windows
    termios = None  # type: ignore[assignment]
    tty = None  # type: ignore[assignment]
    _TermiosError = OSError

__all__ = ["Port", "UdpInPort", "UdpOutPort", "TcpClientPort", "SerialPort", "open_port"]

Address = tuple[str, int]
UDP_MAX_PACKET_LEN = 65535
_SOFT_ERRNOS = {errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED, errno.EINTR}


class Port(ABC):
    """A non-blocking byte transport.

    Attributes
    ----------
    connection : str
        The connection string it was opened from.
    stream : bool
        True for byte streams (TCP, serial), False for datagrams.
    """

    connection: str
    stream: bool = False

    @abstractmethod
    def fileno(self) -> int:
        """The descriptor to wait on for readability."""

    @abstractmethod
    def read(self) -> tuple[bytes, Address | None] | None:
        """Read what is available.

        Returns
        -------
        (data, address) or None
            ``None`` when nothing could be read right now (spurious wake-up, ICMP refusal).
            ``data == b""`` on a stream means the peer closed it.
        """

    @abstractmethod
    def write(self, buf: bytes, address: Address | None = None) -> None:
        """Send ``buf`` (to ``address`` where the transport can address peers)."""

    @abstractmethod
    def close(self) -> None:
        """Release the descriptor."""

    def reconnect(self) -> None:  # noqa: B027 - optional hook, datagram ports need none
        """Re-open a closed stream (no-op for datagram ports)."""

    @property
    def peer_address(self) -> Address | None:
        """The one address the vehicle talks from (``udpout``), None when any may (``udpin``)
        or the port has no addresses (streams)."""
        return None


def _split_host_port(rest: str, connection: str) -> Address:
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit():
        raise VehicleError(f"connection {connection!r} must be of the form kind:HOST:PORT")
    return (host or "0.0.0.0", int(port))


def _recv_datagram(sock: socket.socket) -> tuple[bytes, Address] | None:
    """One datagram from a non-blocking UDP socket; None when nothing is ready (soft errors)."""
    try:
        data, addr = sock.recvfrom(UDP_MAX_PACKET_LEN)
    except OSError as exc:
        if exc.errno in _SOFT_ERRNOS:
            return None
        raise
    return data, addr


class UdpInPort(Port):
    """A bound UDP socket that answers every peer it has heard from."""

    def __init__(self, connection: str, address: Address):
        self.connection = connection
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._sock.bind(address)
        except OSError as exc:
            self._sock.close()
            raise VehicleError(f"cannot listen on {connection}: {exc.strerror}") from exc
        self._sock.setblocking(False)
        self._peers: list[Address] = []

    @property
    def local_address(self) -> Address:
        """The bound (host, port)."""
        return self._sock.getsockname()

    def fileno(self) -> int:
        return self._sock.fileno()

    def read(self) -> tuple[bytes, Address | None] | None:
        got = _recv_datagram(self._sock)
        if got is not None and got[1] not in self._peers:
            self._peers.append(got[1])
        return got

    def write(self, buf: bytes, address: Address | None = None) -> None:
        targets = [address] if address is not None else list(self._peers)
        for addr in targets:
            try:
                self._sock.sendto(buf, addr)
            except OSError as exc:
                if exc.errno not in _SOFT_ERRNOS:
                    raise

    def close(self) -> None:
        self._sock.close()


class UdpOutPort(Port):
    """A UDP socket that sends to a fixed vehicle address (ArduPilot SITL's ``udpin`` side)."""

    def __init__(self, connection: str, address: Address):
        self.connection = connection
        try:
            resolved = (socket.gethostbyname(address[0]), address[1])
        except OSError as exc:
            raise VehicleError(f"cannot resolve the host of {connection}: {exc}") from exc
        self._dest = resolved
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)

    @property
    def peer_address(self) -> Address | None:
        # a wildcard or broadcast destination answers from addresses of its own
        if self._dest[0] == "0.0.0.0" or self._dest[0].endswith(".255"):
            return None
        return self._dest

    def fileno(self) -> int:
        return self._sock.fileno()

    def read(self) -> tuple[bytes, Address | None] | None:
        return _recv_datagram(self._sock)

    def write(self, buf: bytes, address: Address | None = None) -> None:
        try:
            self._sock.sendto(buf, self._dest)
        except OSError as exc:
            if exc.errno not in _SOFT_ERRNOS:
                raise

    def close(self) -> None:
        self._sock.close()


class TcpClientPort(Port):
    """A TCP client stream; after the peer closes it, :meth:`reconnect` dials again."""

    stream = True

    def __init__(self, connection: str, address: Address, connect_timeout_s: float = 5.0):
        self.connection = connection
        self._address = address
        self._timeout_s = connect_timeout_s
        self._sock = self._dial()

    def _dial(self) -> socket.socket:
        try:
            sock = socket.create_connection(self._address, timeout=self._timeout_s)
        except OSError as exc:
            raise VehicleError(f"cannot connect to {self.connection}: {exc}") from exc
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        return sock

    def fileno(self) -> int:
        return self._sock.fileno()

    def read(self) -> tuple[bytes, Address | None] | None:
        try:
            data = self._sock.recv(UDP_MAX_PACKET_LEN)
        except OSError as exc:
            if exc.errno in _SOFT_ERRNOS:
                return None
            if exc.errno in (errno.ECONNRESET, errno.EPIPE, errno.ENOTCONN):
                return b"", None
            raise
        return data, None

    def write(self, buf: bytes, address: Address | None = None) -> None:
        try:
            self._sock.sendall(buf)
        except BlockingIOError:
            pass  # a full kernel buffer drops telemetry rather than blocking the caller
        except OSError as exc:
            if exc.errno not in (errno.ECONNRESET, errno.EPIPE, errno.ENOTCONN, errno.EBADF):
                raise

    def reconnect(self) -> None:
        old = self._sock
        self._sock = self._dial()
        old.close()

    def close(self) -> None:
        self._sock.close()


class SerialPort(Port):
    """A serial device (POSIX tty: raw mode, 8N1, no flow control), non-blocking.

    Uses ``termios`` directly (no pyserial needed). A pseudo-terminal works too, which is how the
    tests drive it.
    """

    stream = True

    def __init__(self, connection: str, device: str, baud: int):
        self.connection = connection
        self._device = device
        self._baud = int(baud)
        self._fd = self._open()

    def _open(self) -> int:
        try:
            fd = os.open(self._device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise VehicleError(f"cannot open serial device {self._device}: {exc.strerror}") from exc
        try:
            if termios is None or tty is None:
                raise OSError("no termios on this platform")
            speed = getattr(termios, f"B{self._baud}", None)
            if speed is None:
                raise VehicleError(f"baud rate {self._baud} of {self.connection!r} is not supported")
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            attrs[2] = (attrs[2] | termios.CLOCAL | termios.CREAD) & ~termios.CRTSCTS
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (OSError, _TermiosError) as exc:
            os.close(fd)
            raise VehicleError(f"{self._device} is not a serial device: {exc}") from exc
        except VehicleError:
            os.close(fd)
            raise
        return fd

    def fileno(self) -> int:
        return self._fd

    def read(self) -> tuple[bytes, Address | None] | None:
        try:
            data = os.read(self._fd, 4096)
        except BlockingIOError:
            return None
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.ENXIO, errno.EBADF):  # hung up / unplugged
                return b"", None
            raise
        return data, None

    def write(self, buf: bytes, address: Address | None = None) -> None:
        view = memoryview(buf)
        try:
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
        except BlockingIOError:
            pass  # a full output buffer drops telemetry rather than blocking the caller
        except OSError as exc:
            if exc.errno not in (errno.EIO, errno.ENXIO, errno.EBADF):
                raise

    def reconnect(self) -> None:
        fd = self._open()
        os.close(self._fd)
        self._fd = fd

    def close(self) -> None:
        try:
            os.close(self._fd)
        except OSError:
            pass


def open_port(connection: str) -> Port:
    """Open the transport named by a pymavlink-style connection string.

    Raises
    ------
    VehicleError
        The string is malformed or the port cannot be opened.
    """
    kind, sep, rest = connection.partition(":")
    kind = kind.lower()
    if sep and kind in ("udpin", "udp"):
        return UdpInPort(connection, _split_host_port(rest, connection))
    if sep and kind == "udpout":
        return UdpOutPort(connection, _split_host_port(rest, connection))
    if sep and kind == "tcp":
        return TcpClientPort(connection, _split_host_port(rest, connection))
    if sep and kind in ("tcpin", "udpbcast", "mcast", "ws", "wsserver", "uds"):
        raise VehicleError(f"connection kind {kind!r} of {connection!r} is not supported")
    device, _, baud = connection.partition(",")
    if os.path.exists(device):
        return SerialPort(connection, device, int(baud) if baud.isdigit() else 57600)
    raise VehicleError(
        f"connection {connection!r} is neither udpin:/udpout:/tcp:HOST:PORT nor an existing serial device"
    )
