"""Serial (MAVLink) byte faults: garbage, truncated packets, the device unplugged."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware_bridge.clock import Clock
from firmware_bridge.errors import TransportError
from firmware_bridge.host.byte_port import BytePort
from sim.faults.spec import FaultItem, active_value


@dataclass
class SerialCounters:
    writes: int = 0
    garbage: int = 0
    truncated: int = 0
    unplugged_writes: int = 0
    discarded_bytes: int = 0  # arrived while unplugged: lost


class FaultyPort(BytePort):
    """A BytePort whose writes (one MAVLink packet each) get garbage before them or are cut short;
    while unplugged, writes raise TransportError (as a vanished tty does) and reads return nothing."""

    def __init__(
        self,
        inner: BytePort,
        items: tuple[FaultItem, ...],
        clock: Clock,
        *,
        rng: np.random.Generator,
        t0_ns: int = 0,
    ) -> None:
        self.inner = inner
        self.items = tuple(items)
        self.clock = clock
        self.t0_ns = int(t0_ns)
        self.counters = SerialCounters()
        self._rng = rng

    def _t_s(self) -> float:
        return (self.clock.now_ns() - self.t0_ns) * 1e-9

    def unplugged(self) -> bool:
        t = self._t_s()
        return any(i.key == "unplug" and i.active(t) for i in self.items)

    def write(self, data: bytes) -> None:
        if self.unplugged():
            self.counters.unplugged_writes += 1
            raise TransportError("serial device unplugged (injected fault): write failed")
        t = self._t_s()
        rng = self._rng
        out = bytes(data)
        if len(out) > 1 and rng.random() < active_value(self.items, "truncate", t):
            out = out[: int(rng.integers(1, len(out)))]
            self.counters.truncated += 1
        if rng.random() < active_value(self.items, "garbage", t):
            junk = rng.integers(0, 256, int(rng.integers(1, 65)), dtype=np.uint8).tobytes()
            out = junk + out
            self.counters.garbage += 1
        self.counters.writes += 1
        self.inner.write(out)

    def read(self, timeout_s: float) -> bytes:
        if self.unplugged():
            self.counters.discarded_bytes += len(self.inner.read(timeout_s))  # what arrives is lost
            return b""
        return self.inner.read(timeout_s)

    def close(self) -> None:
        self.inner.close()
