"""Byte streams for MAVLink: a serial device (or pty), or UDP.

    open_port("/dev/ttyUSB0@921600")     serial device at 921600 baud (raw mode)
    open_port("/dev/pts/5")               pty slave (or serial at the default baud)
    open_port("udpout:127.0.0.1:14550")   send to that address, bind an ephemeral port
    open_port("udpin:127.0.0.1:14550")    bind that address, answer whoever sent last

`open_pty_pair()` gives a connected (master port, slave path) pair for tests
and for running the firmware against a host on one machine. Only stdlib
(os, termios, select, socket); no pyserial.

Writes never block. Each `write(data)` is one unit (one or more whole MAVLink
packets); what the OS does not take at once waits in a bounded queue
(`max_queued_bytes`), flushed without blocking at the next `write`, `read` or
`flush`. When a new unit does not fit, the oldest waiting units make room for
it (the newest telemetry and the newest command are the ones worth sending),
except a unit the OS has taken part of: it is always finished first, so the
peer never sees a partial packet followed by a different one. Every unit
dropped is counted in `port.tx` (`TxCounters`). A peer that stops reading
therefore costs telemetry, never the writer's control loop.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import termios
import threading
import tty
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from firmware_bridge.errors import ConfigError, TransportError

DEFAULT_BAUD = 921600
_READ_CHUNK = 4096
DEFAULT_TX_QUEUE_BYTES = 2048  # ~24 state periods of firmware telemetry, ~38 host setpoints


@dataclass
class TxCounters:
    """What a port's writer did with the units handed to `write`."""

    units: int = 0  # write() calls
    sent_bytes: int = 0  # taken by the OS
    dropped_units: int = 0  # never sent: the queue was full (oldest waiting ones first)
    dropped_bytes: int = 0
    queued_bytes: int = 0  # waiting now
    peak_queued_bytes: int = 0
    send_errors: int = 0  # flushes from read() that failed (write() raises them instead)
    last_error: str = ""


class TxQueue:
    """Bounded queue of whole units in front of a non-blocking `send(view) -> bytes taken` (0: would block).

    Not thread-safe by itself; the port holds a lock around it."""

    def __init__(self, max_bytes: int, counters: TxCounters) -> None:
        if max_bytes < 1:
            raise ConfigError(f"a port's write queue needs max_queued_bytes >= 1, got {max_bytes}")
        self.max_bytes = max_bytes
        self.counters = counters
        self._units: deque[bytes] = deque()
        self._head_sent = 0  # bytes of _units[0] already taken by the OS
        self._queued = 0  # bytes still to send, over all units

    @property
    def pending(self) -> bool:
        return bool(self._units)

    def flush(self, send: Callable[[memoryview], int]) -> None:
        """Send what the OS takes now; stops at the first short write. A unit whose send fails (the
        device is gone) is dropped, counted, and the TransportError raised."""
        while self._units:
            head = self._units[0]
            try:
                n = send(memoryview(head)[self._head_sent :])
            except TransportError:
                self._units.popleft()
                self._queued -= len(head) - self._head_sent
                self.counters.dropped_units += 1
                self.counters.dropped_bytes += len(head) - self._head_sent
                self.counters.queued_bytes = self._queued
                self._head_sent = 0
                raise
            self.counters.sent_bytes += n
            self._queued -= n
            self._head_sent += n
            if self._head_sent < len(head):
                break
            self._units.popleft()
            self._head_sent = 0
        self.counters.queued_bytes = self._queued

    def push(self, unit: bytes, send: Callable[[memoryview], int]) -> None:
        c = self.counters
        c.units += 1
        try:
            self.flush(send)
        except TransportError:  # the device is gone: this unit goes with the failed one
            c.dropped_units += 1
            c.dropped_bytes += len(unit)
            raise
        if not self._units:  # the usual case: straight to the OS, queue only what it did not take
            try:
                n = send(memoryview(unit))
            except TransportError:
                c.dropped_units += 1
                c.dropped_bytes += len(unit)
                raise
            c.sent_bytes += n
            if n == len(unit):
                return
            self._units.append(unit)
            self._head_sent = n
            self._queued = len(unit) - n
        else:
            while self._queued + len(unit) > self.max_bytes and self._droppable():
                self._drop_oldest_waiting()
            if self._queued + len(unit) > self.max_bytes:
                c.dropped_units += 1
                c.dropped_bytes += len(unit)
            else:
                self._units.append(unit)
                self._queued += len(unit)
        c.queued_bytes = self._queued
        c.peak_queued_bytes = max(c.peak_queued_bytes, self._queued)

    def clear(self) -> None:
        for k, unit in enumerate(self._units):
            self.counters.dropped_units += 1
            self.counters.dropped_bytes += len(unit) - (self._head_sent if k == 0 else 0)
        self._units.clear()
        self._head_sent = self._queued = 0
        self.counters.queued_bytes = 0

    def _droppable(self) -> bool:
        """A waiting unit that can go: any but a head the OS has taken part of."""
        return len(self._units) > 1 or (len(self._units) == 1 and self._head_sent == 0)

    def _drop_oldest_waiting(self) -> None:
        k = 1 if self._head_sent else 0
        unit = self._units[k]
        del self._units[k]
        self._queued -= len(unit)
        self.counters.dropped_units += 1
        self.counters.dropped_bytes += len(unit)


class BytePort(ABC):
    @abstractmethod
    def write(self, data: bytes) -> None:
        """Hand over one unit (whole packets); never blocks (see the module docstring)."""

    @abstractmethod
    def read(self, timeout_s: float) -> bytes:
        """Whatever bytes are available within `timeout_s` (b"" if none)."""

    @abstractmethod
    def close(self) -> None: ...

    @property
    def tx_dropped_units(self) -> int:
        """Units handed to `write` that were never sent (a port without a queue drops none)."""
        return 0

    def __enter__(self) -> BytePort:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class QueuedPort(BytePort):
    """A port whose writes go through a `TxQueue` in front of a non-blocking `_send` (FdPort, UdpPort)."""

    def __init__(self, name: str, max_queued_bytes: int) -> None:
        self.name = name
        self.tx = TxCounters()
        self._queue = TxQueue(max_queued_bytes, self.tx)
        self._tx_lock = threading.Lock()  # a host writes from its stream thread and flushes from its reader

    @property
    def tx_dropped_units(self) -> int:
        return self.tx.dropped_units

    @abstractmethod
    def _send(self, view: memoryview) -> int:
        """Bytes the OS took now (0: it would block); TransportError when the device is gone."""

    def _writable(self) -> bool:
        """Whether a unit can be handed over now (False: drop it quietly); may raise TransportError."""
        return True

    def write(self, data: bytes) -> None:
        if not data:
            return
        with self._tx_lock:
            if self._writable():
                self._queue.push(bytes(data), self._send)

    def flush(self) -> None:
        """Send what the OS takes now of what is waiting; never blocks."""
        with self._tx_lock:
            if self._queue.pending and self._writable():
                self._queue.flush(self._send)

    def _flush_before_read(self) -> None:
        """A failed flush must not cost the input: count it here; the next write() raises it."""
        try:
            self.flush()
        except TransportError as exc:
            self.tx.send_errors += 1
            self.tx.last_error = str(exc)


class FdPort(QueuedPort):
    """A raw file descriptor: pty master, or an opened serial device. Set non-blocking here."""

    def __init__(
        self, fd: int, name: str = "fd", own: bool = True, max_queued_bytes: int = DEFAULT_TX_QUEUE_BYTES
    ) -> None:
        super().__init__(name, max_queued_bytes)
        self.fd = fd
        self._own = own
        self._closed = False
        os.set_blocking(fd, False)

    def _send(self, view: memoryview) -> int:
        try:
            return os.write(self.fd, view)
        except BlockingIOError:
            return 0
        except OSError as exc:
            raise TransportError(f"{self.name}: write failed: {exc}") from exc

    def _writable(self) -> bool:
        if self._closed:
            raise TransportError(f"{self.name}: write on a closed port")
        return True

    def read(self, timeout_s: float) -> bytes:
        if self._closed:
            return b""
        self._flush_before_read()
        try:
            ready, _, _ = select.select([self.fd], [], [], max(timeout_s, 0.0))
            if not ready:
                return b""
            return os.read(self.fd, _READ_CHUNK)
        except BlockingIOError:  # readable a moment ago, drained since
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO or self._closed:  # pty peer closed: nothing to read
                return b""
            raise TransportError(f"{self.name}: read failed: {exc}") from exc
        except ValueError:  # fd closed by another thread
            return b""

    def close(self) -> None:
        if not self._own:  # the owner closes the descriptor; this port stays usable until then
            return
        with self._tx_lock:
            if self._closed:
                return
            self._closed = True
            self._queue.clear()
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


class UdpPort(QueuedPort):
    """UDP datagrams. `listen=True`: bind `address` and reply to the last sender; else send to `address`.

    One unit is one datagram; the socket is non-blocking and what it refuses waits in the bounded queue."""

    def __init__(self, host: str, port: int, listen: bool, max_queued_bytes: int = DEFAULT_TX_QUEUE_BYTES) -> None:
        super().__init__(f"udp{'in' if listen else 'out'}:{host}:{port}", max_queued_bytes)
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
        self._sock.setblocking(False)

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def _send(self, view: memoryview) -> int:
        try:
            self._sock.sendto(view, self._peer)
        except BlockingIOError:
            return 0
        except OSError as exc:
            raise TransportError(f"{self.name}: send failed: {exc}") from exc
        return len(view)

    def _writable(self) -> bool:
        return self._peer is not None  # nobody has talked to us yet

    def read(self, timeout_s: float) -> bytes:
        self._flush_before_read()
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
        with self._tx_lock:
            self._queue.clear()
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
