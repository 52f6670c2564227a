"""Byte streams for MAVLink: a serial device (or pty), or UDP.

    open_port("/dev/ttyUSB0@921600")     serial device at 921600 baud (raw mode)
    open_port("/dev/pts/5")               pty slave (or serial at the default baud)
    open_port("udpout:127.0.0.1:14550")   send to that address, bind an ephemeral port
    open_port("udpin:127.0.0.1:14550")    bind that address, answer whoever sent last

`open_pty_pair()` gives a connected (master port, slave path) pair for tests
and for running the firmware against a host on one machine. Only stdlib
(os, termios, select, socket); no pyserial.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import termios
import tty
from abc import ABC, abstractmethod
from dataclasses import dataclass

from firmware_bridge.errors import ConfigError, TransportError

DEFAULT_BAUD = 921600
_READ_CHUNK = 4096


class BytePort(ABC):
    @abstractmethod
    def write(self, data: bytes) -> None: ...

    @abstractmethod
    def read(self, timeout_s: float) -> bytes:
        """Whatever bytes are available within `timeout_s` (b"" if none)."""

    @abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> BytePort:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FdPort(BytePort):
    """A raw file descriptor: pty master, or an opened serial device."""

    def __init__(self, fd: int, name: str = "fd", own: bool = True) -> None:
        self.fd = fd
        self.name = name
        self._own = own
        self._closed = False

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.fd, view)
            except OSError as exc:
                raise TransportError(f"{self.name}: write failed: {exc}") from exc
            view = view[n:]

    def read(self, timeout_s: float) -> bytes:
        if self._closed:
            return b""
        try:
            ready, _, _ = select.select([self.fd], [], [], max(timeout_s, 0.0))
            if not ready:
                return b""
            return os.read(self.fd, _READ_CHUNK)
        except OSError as exc:
            if exc.errno == errno.EIO or self._closed:  # pty peer closed: nothing to read
                return b""
            raise TransportError(f"{self.name}: read failed: {exc}") from exc
        except ValueError:  # fd closed by another thread
            return b""

    def close(self) -> None:
        if self._own and not self._closed:
            self._closed = True
            os.close(self.fd)


def _baud_constant(baud: int) -> int:
    const = getattr(termios, f"B{baud}", None)
    if const is None:
        raise ConfigError(f"unsupported serial baud rate {baud}")
    return const


def make_raw(fd: int, baud: int | None = None) -> None:
    """No echo, no line editing, no CR/LF translation, 8N1; optionally set the baud rate."""
    tty.setraw(fd, termios.TCSANOW)
    attrs = termios.tcgetattr(fd)
    attrs[2] |= termios.CLOCAL | termios.CREAD
    if baud is not None:
        attrs[4] = attrs[5] = _baud_constant(baud)
    termios.tcsetattr(fd, termios.TCSANOW, attrs)


class SerialPort(FdPort):
    def __init__(self, path: str, baud: int = DEFAULT_BAUD) -> None:
        _baud_constant(baud)
        try:
            fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        except OSError as exc:
            raise TransportError(f"cannot open serial device {path}: {exc}") from exc
        try:
            make_raw(fd, baud)
        except termios.error as exc:
            os.close(fd)
            raise TransportError(f"{path} is not a serial device: {exc}") from exc
        super().__init__(fd, name=path)


class UdpPort(BytePort):
    """UDP datagrams. `listen=True`: bind `address` and reply to the last sender; else send to `address`."""

    def __init__(self, host: str, port: int, listen: bool) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._listen = listen
        try:
            if listen:
                self._sock.bind((host, port))
                self._peer: tuple[str, int] | None = None
            else:
                self._sock.bind(("0.0.0.0" if host not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
                self._peer = (host, port)
        except OSError as exc:
            self._sock.close()
            raise TransportError(f"cannot {'bind' if listen else 'open'} UDP {host}:{port}: {exc}") from exc
        self.name = f"udp{'in' if listen else 'out'}:{host}:{port}"

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def write(self, data: bytes) -> None:
        if self._peer is None:  # nobody has talked to us yet
            return
        try:
            self._sock.sendto(data, self._peer)
        except OSError as exc:
            raise TransportError(f"{self.name}: send failed: {exc}") from exc

    def read(self, timeout_s: float) -> bytes:
        try:
            ready, _, _ = select.select([self._sock], [], [], max(timeout_s, 0.0))
            if not ready:
                return b""
            data, sender = self._sock.recvfrom(65535)
        except (OSError, ValueError):
            return b""  # closed by another thread, or ICMP port unreachable from a peer that went away
        if self._listen:
            self._peer = sender
        return data

    def close(self) -> None:
        self._sock.close()


def open_port(spec: str) -> BytePort:
    if not isinstance(spec, str) or not spec:
        raise ConfigError("a MAVLink device is a serial path[@baud], udpout:HOST:PORT or udpin:HOST:PORT")
    kind, _, rest = spec.partition(":")
    if kind in ("udpin", "udpout"):
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit():
            raise ConfigError(f"UDP spec {spec!r} must be {kind}:HOST:PORT")
        return UdpPort(host, int(port), listen=kind == "udpin")
    path, _, baud = spec.removeprefix("serial:").partition("@")
    if baud and not baud.isdigit():
        raise ConfigError(f"serial spec {spec!r}: baud after @ must be an integer")
    return SerialPort(path, int(baud) if baud else DEFAULT_BAUD)


@dataclass
class PtyPair:
    """A pty: `master` is the firmware's end, `slave_path` what a host opens as a serial device."""

    master: FdPort
    slave_path: str
    _slave_fd: int

    def close(self) -> None:
        self.master.close()
        os.close(self._slave_fd)

    def __enter__(self) -> PtyPair:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_pty_pair() -> PtyPair:
    """A pty in raw mode; the slave end stays open (so the master never reads EIO) until close()."""
    master_fd, slave_fd = os.openpty()
    make_raw(slave_fd)
    return PtyPair(FdPort(master_fd, name="pty-master"), os.ttyname(slave_fd), slave_fd)
