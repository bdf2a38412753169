"""Byte transports under a MAVLink link: UDP in/out, TCP client, serial (termios).

Each exposes ``fileno()``, ``read(timeout_s) -> bytes`` (b'' on timeout),
``read_from(timeout_s) -> (bytes, addr | None)``, ``write(data)`` and ``close()``.

UDP links are pinned (``UdpTransport``): a udpout link talks only to its configured
host:port; a udpin link talks to the peer it was given, or else to the address the owner
pins with ``pin(addr)`` (``Link`` pins the sender of the first valid autopilot HEARTBEAT)
and never follows a later sender. Until then nothing is sent (``unsent`` counts it).
Once pinned, datagrams from any other address are dropped unparsed and counted
(``foreign_datagrams``, reason ``foreign_address``).
"""

from __future__ import annotations

import os
import select
import socket
import termios
import tty

from .rx_policy import AddressPin
from .urls import Endpoint


class TransportError(OSError):
    """The link's byte channel failed (socket closed, device gone)."""


class _Base:
    def fileno(self) -> int:  # pragma: no cover - overridden
        raise TransportError("no file descriptor")

    def _wait(self, timeout_s: float) -> bool:
        r, _, _ = select.select([self.fileno()], [], [], max(0.0, timeout_s))
        return bool(r)


class UdpTransport(_Base):
    """UDP: 'udpin' binds host:port, 'udpout' sends to host:port; both pinned (module doc).

    ``peer``: for udpin, a fixed peer to talk to (default: pinned later with ``pin``)."""

    def __init__(self, ep: Endpoint, peer: tuple[str, int] | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.unsent = 0  # datagrams dropped because no peer was known yet
        self.foreign_datagrams = 0  # datagrams from another address than the pinned peer
        self.last_foreign: tuple[str, int] | None = None
        if ep.kind == "udpin":
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((ep.host, ep.port))
        else:
            self.sock.bind(("0.0.0.0", 0))
            host = socket.gethostbyname(ep.host)
            peer = ("127.0.0.1" if host == "0.0.0.0" else host, ep.port)  # 0.0.0.0 = loopback
        if peer is not None:
            peer = (socket.gethostbyname(peer[0]), int(peer[1]))
        self.pin_state = AddressPin(peer)
        self.fixed_peer = peer is not None

    @property
    def peer(self) -> tuple[str, int] | None:
        """Where we send (None: not pinned yet)."""
        return self.pin_state.peer

    @peer.setter
    def peer(self, addr: tuple[str, int] | None) -> None:  # re-point explicitly (tests, tools)
        self.pin_state.peer = addr

    @property
    def pinned(self) -> bool:
        return self.pin_state.pinned

    def pin(self, addr: tuple[str, int]) -> bool:
        """Talk only to addr from now on, unless pinned already; True when addr is the peer."""
        return self.pin_state.pin(addr)

    def fileno(self) -> int:
        return self.sock.fileno()

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    def read_from(self, timeout_s: float) -> tuple[bytes, tuple[str, int] | None]:
        """One datagram and its sender; (b'', None) on timeout or a dropped foreign datagram."""
        if not self._wait(timeout_s):
            return b"", None
        try:
            data, addr = self.sock.recvfrom(65535)
        except (BlockingIOError, ConnectionRefusedError):
            return b"", None
        peer = self.pin_state.peer
        if peer is not None and addr != peer:
            self.foreign_datagrams += 1
            self.last_foreign = addr
            return b"", None
        return data, addr

    def read(self, timeout_s: float) -> bytes:
        return self.read_from(timeout_s)[0]

    def write(self, data: bytes) -> None:
        peer = self.pin_state.peer
        if peer is None:
            self.unsent += 1
            return
        try:
            self.sock.sendto(data, peer)
        except ConnectionRefusedError:
            pass  # nobody listening yet (ICMP port unreachable); UDP is fire-and-forget

    def close(self) -> None:
        self.sock.close()


class TcpTransport(_Base):
    def __init__(self, ep: Endpoint, connect_timeout_s: float = 5.0):
        try:
            self.sock = socket.create_connection((ep.host, ep.port), timeout=connect_timeout_s)
        except OSError as exc:
            raise TransportError(f"cannot connect to tcp {ep.host}:{ep.port}: {exc}") from exc
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(None)

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self, timeout_s: float) -> bytes:
        if not self._wait(timeout_s):
            return b""
        data = self.sock.recv(65535)
        if not data:
            raise TransportError("tcp peer closed the connection")
        return data

    def read_from(self, timeout_s: float) -> tuple[bytes, None]:
        return self.read(timeout_s), None

    def write(self, data: bytes) -> None:
        self.sock.sendall(data)

    def close(self) -> None:
        self.sock.close()


class SerialTransport(_Base):
    """A serial device in raw mode at the given baud (POSIX termios)."""

    def __init__(self, ep: Endpoint):
        speed = getattr(termios, f"B{ep.baud}", None)
        if speed is None:
            raise TransportError(f"serial baud {ep.baud} not supported by termios")
        try:
            self.fd = os.open(ep.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise TransportError(f"cannot open serial device {ep.device}: {exc}") from exc
        tty.setraw(self.fd)
        attrs = termios.tcgetattr(self.fd)
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(self.fd, termios.TCSANOW, attrs)

    def fileno(self) -> int:
        return self.fd

    def read(self, timeout_s: float) -> bytes:
        if not self._wait(timeout_s):
            return b""
        try:
            return os.read(self.fd, 4096)
        except BlockingIOError:
            return b""

    def read_from(self, timeout_s: float) -> tuple[bytes, None]:
        return self.read(timeout_s), None

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.fd, view)
            except BlockingIOError:
                select.select([], [self.fd], [], 0.1)
                continue
            view = view[n:]

    def close(self) -> None:
        os.close(self.fd)


def open_transport(ep: Endpoint, peer: tuple[str, int] | None = None):
    """The transport for an endpoint (``peer``: a udpin link's fixed peer)."""
    if ep.kind in ("udpin", "udpout"):
        return UdpTransport(ep, peer)
    if ep.kind == "tcpout":
        return TcpTransport(ep)
    if ep.kind == "serial":
        return SerialTransport(ep)
    raise ValueError(f"unknown endpoint kind {ep.kind!r}")
