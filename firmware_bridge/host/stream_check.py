"""A firmware stand-in that stamps every command it receives: how regular is the host's stream?

    rx = CommandReceiver(bus)          # a python-can bus the host's frames reach (virtual: same process)
    ...                                # the host streams
    rx.stop()                          # the report: {"arrivals_ns", "sent_s", "speeds_mps", "estops",
                                       #   "trips", "trip_ns"}

It runs the real firmware node (`FirmwareCanLink` + `FirmwareNode`, its failsafe included) on its own
thread, so a gap in the stream also shows as failsafe trips. `receiver_probe` is the same thing as a
`ProcessHost` probe ("firmware_bridge.host.stream_check:receiver_probe"): it runs in the stream's own
process, on a second virtual bus on the host's channel, and its report comes back at close.
"""

from __future__ import annotations

import math
import threading
import time

import can
import numpy as np

from firmware_bridge.errors import ConfigError, FrameError
from firmware_bridge.firmware.link import FirmwareCanLink
from firmware_bridge.firmware.node import FirmwareNode
from firmware_bridge.host.can_bus import parse_bus_spec
from firmware_bridge.protocol.can_codec import decode_can_message
from firmware_bridge.protocol.messages import Command, EStop, Odometry
from firmware_bridge.protocol.spec import BY_TYPE


class Column:
    """A preallocated, pre-touched float64/int64 column: appending never allocates until it is full (a
    measuring loop that keeps allocating fresh memory measures the allocator as well; also used by
    `edge.runtime.wake_latency`'s monitor)."""

    def __init__(self, dtype, capacity: int = 1 << 17) -> None:  # 2**17 commands: 43 min at 50 Hz
        self._a = np.full(capacity, 0, dtype=dtype)  # full(), not zeros(): every page written now
        self.n = 0

    def append(self, value) -> None:
        if self.n == self._a.shape[0]:
            self._a = np.concatenate([self._a, np.full(self._a.shape[0], 0, dtype=self._a.dtype)])
        self._a[self.n] = value
        self.n += 1

    def __len__(self) -> int:
        return self.n

    def array(self) -> np.ndarray:
        return self._a[: self.n].copy()


class CommandReceiver:
    def __init__(self, bus) -> None:
        self.bus = bus
        self.node = FirmwareNode()
        self.link = FirmwareCanLink(bus, self.node)
        self._odometry = Odometry()  # a stand-in that does not move
        self.command_id = BY_TYPE[Command].can_id
        self.estop_id = BY_TYPE[EStop].can_id
        self.arrivals_ns = Column(np.int64)
        self.sent_s = Column(np.float64)  # send times as the bus stamped them: tells a late sender from a late reader
        self.speeds_mps = Column(np.float64)
        self.estops = 0
        self.trip_ns: list[int] = []  # when the firmware's failsafe tripped
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="firmware-receiver", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            t = time.monotonic_ns()
            if msg is not None:
                self.link.handle_message(msg, t)
                if msg.arbitration_id == self.command_id:
                    self.arrivals_ns.append(t)
                    self.sent_s.append(msg.timestamp)  # the sender's clock at send (python-can virtual)
                    try:
                        self.speeds_mps.append(float(decode_can_message(msg).speed_mps))
                    except FrameError:  # counted by the link as a bad frame
                        self.speeds_mps.append(math.nan)
                elif msg.arbitration_id == self.estop_id:
                    self.estops += 1
            out = self.node.tick(t)
            self.link.publish(t, self._odometry, out)  # state and heartbeat, as the firmware sends them
            if self.node.counters.trips > len(self.trip_ns):
                self.trip_ns.append(t)

    def stop(self) -> dict:
        """Stop the thread; the report (see `report`)."""
        self._stop.set()
        self._thread.join()
        return self.report()

    def report(self) -> dict:
        return {
            "arrivals_ns": self.arrivals_ns.array(),
            "sent_s": self.sent_s.array(),
            "speeds_mps": self.speeds_mps.array(),
            "estops": self.estops,
            "trips": int(self.node.counters.trips),
            "trip_ns": np.asarray(self.trip_ns, dtype=np.int64),
        }


def arrival_gaps_ns(report: dict, after_ns: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(arrivals at or after `after_ns` (m,), the gaps between them (m - 1,)), int64 ns."""
    t = report["arrivals_ns"]
    t = t[t >= after_ns]
    return t, np.diff(t)


def max_gap_periods(report: dict, period_s: float, after_ns: int = 0) -> float:
    """Largest gap between two command arrivals at or after `after_ns`, in stream periods."""
    _, gaps = arrival_gaps_ns(report, after_ns)
    return float(gaps.max() * 1e-9 / period_s) if gaps.size else math.inf


def max_send_gap_periods(report: dict, period_s: float) -> float:
    """Largest gap between two commands as SENT (the host stream's own timing), in periods."""
    t = report["sent_s"][1:]  # the first is the stream's start
    return float(np.diff(t).max() / period_s) if t.size >= 2 else math.inf


class _ProbeBus:
    """The receiver's own virtual bus, closed with it."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.receiver = CommandReceiver(self.bus)

    def stop(self) -> dict:
        out = self.receiver.stop()
        self.bus.shutdown()
        return out


def receiver_probe(host, wire: dict) -> _ProbeBus:
    """ProcessHost probe: a CommandReceiver beside the stream, on the host's virtual channel."""
    spec = wire.get("can") or ""
    args = parse_bus_spec(spec) if spec else {}
    if args.get("interface") != "virtual":
        raise ConfigError(f"receiver_probe needs a virtual CAN bus, got {spec or wire.get('mavlink')!r}")
    return _ProbeBus(str(args.get("channel", "")))
