"""CAN wire faults (host -> firmware): loss, delay, jitter, duplicates, reordering, bit flips, flood, bus-off."""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import can
import numpy as np

from firmware_bridge.clock import Clock, s_to_ns
from firmware_bridge.errors import ConfigError
from sim.faults.spec import FaultItem, active_value

CAN_LINE_RATE_FPS = 1_000_000 / 111  # 8-byte standard frames at 1 Mbit/s (with stuffing), ~9000 frames/s
FLOOD_IDS = (0x702, 0x7FF)  # above every id of ours (0x701 is the highest): they load the bus, never win it
MAX_FLOOD_PER_RECV = 4096


@dataclass
class WireCounters:
    passed: int = 0  # frames taken off the inner bus
    delivered: int = 0  # frames handed to the reader (duplicates included, flood excluded)
    lost: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    flood: int = 0
    busoff_dropped: int = 0
    send_refused: int = 0  # sends that raised (bus-off)
    sent: int = 0  # sends forwarded to the inner bus
    send_dropped: int = 0  # sends that vanished (role "robot", bus-off)


class FaultyBus(can.BusABC):
    """A python-can bus that injects wire faults into what `inner` carries, in the injected clock's time.

    role "robot" (the firmware's end): received frames are lost, delayed (delay + uniform jitter,
    counted from the poll that takes the frame off the inner bus; jitter reorders too), duplicated,
    swapped with the next one, bit-flipped; foreign frames arrive at the flood rate; during bus-off
    nothing arrives and what the firmware sends vanishes.
    role "host": during bus-off `send` raises can.CanOperationError (the host counts it and the
    frame is not logged, since it was not sent) and nothing arrives; else a pass-through.
    `t0_ns`: the clock time fault windows count from.
    """

    def __init__(
        self,
        inner: can.BusABC,
        items: tuple[FaultItem, ...],
        clock: Clock,
        *,
        rng: np.random.Generator,
        role: str = "robot",
        t0_ns: int = 0,
    ) -> None:
        if role not in ("robot", "host"):
            raise ConfigError(f"FaultyBus role must be 'robot' or 'host', got {role!r}")
        self.inner = inner
        self.items = tuple(items)
        self.clock = clock
        self.role = role
        self.t0_ns = int(t0_ns)
        self.counters = WireCounters()
        self._rng = rng
        self._pending: list[tuple[int, int, bool, can.Message]] = []  # heap of (due_ns, order, is_flood, msg)
        self._order = 0
        self._held: can.Message | None = None  # reorder: waits for the next frame
        self._last_flood_ns: int | None = None
        self._flood_debt = 0.0
        self.channel_info = f"faulty({getattr(inner, 'channel_info', '?')})"
        super().__init__(channel=None)

    def _t_s(self) -> float:
        return (self.clock.now_ns() - self.t0_ns) * 1e-9

    def bus_off(self) -> bool:
        t_s = self._t_s()
        return any(i.key == "busoff" and i.active(t_s) for i in self.items)

    # ---- sending ------------------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.bus_off():
            if self.role == "host":
                self.counters.send_refused += 1
                raise can.CanOperationError("bus-off: the controller left the bus (injected fault)")
            self.counters.send_dropped += 1
            return
        self.counters.sent += 1
        self.inner.send(msg, timeout)

    # ---- receiving ----------------------------------------------------------------------------------
    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        now_ns = self.clock.now_ns()
        t_s = (now_ns - self.t0_ns) * 1e-9
        off = self.bus_off()
        # block on the inner bus only when nothing is waiting here (a Notifier thread must not spin)
        wait = timeout if (not self._pending and self._held is None and self.role == "host") else 0.0
        while True:
            msg = self.inner.recv(wait)
            wait = 0.0
            if msg is None:
                break
            self.counters.passed += 1
            if off:
                self.counters.busoff_dropped += 1
                continue
            if self.role == "robot":
                self._inject(msg, now_ns, t_s)
            else:
                self._push(now_ns, msg)
        if self.role == "robot" and not off:
            self._flood(now_ns, t_s)
        if self._held is not None and not self._pending and active_value(self.items, "reorder", t_s) == 0.0:
            self._push(now_ns, self._held)  # nothing came after it: let it go
            self._held = None
        if self._pending and self._pending[0][0] <= now_ns:
            _, _, is_flood, msg = heapq.heappop(self._pending)
            if not is_flood:
                self.counters.delivered += 1
            return msg, False
        return None, False

    def _push(self, due_ns: int, msg: can.Message, is_flood: bool = False) -> None:
        heapq.heappush(self._pending, (due_ns, self._order, is_flood, msg))
        self._order += 1

    def _inject(self, msg: can.Message, now_ns: int, t_s: float) -> None:
        rng = self._rng
        if rng.random() < active_value(self.items, "loss", t_s):
            self.counters.lost += 1
            return
        ber = active_value(self.items, "bitflip", t_s)
        if ber > 0.0:
            msg = self._flip(msg, ber)
        delay_s = (
            active_value(self.items, "delay_ms", t_s) * 1e-3
            + rng.random() * active_value(self.items, "jitter_ms", t_s) * 1e-3
        )
        due = now_ns + s_to_ns(delay_s)
        copies = 2 if rng.random() < active_value(self.items, "dup", t_s) else 1
        if copies == 2:
            self.counters.duplicated += 1
        if self._held is not None:  # the held frame goes right after this one
            for _ in range(copies):
                self._push(due, msg)
            self._push(due, self._held)
            self._held = None
            return
        if rng.random() < active_value(self.items, "reorder", t_s):
            self.counters.reordered += 1
            self._held = msg
            return
        for _ in range(copies):
            self._push(due, msg)

    def _flip(self, msg: can.Message, ber: float) -> can.Message:
        n_bits = 8 * len(msg.data) + 11
        flips = np.flatnonzero(self._rng.random(n_bits) < ber)
        if flips.size == 0:
            return msg
        self.counters.corrupted += 1
        data = bytearray(msg.data)
        can_id = msg.arbitration_id
        for bit in flips.tolist():
            if bit < 8 * len(data):
                data[bit // 8] ^= 1 << (bit % 8)
            else:
                can_id ^= 1 << (bit - 8 * len(data))
        return can.Message(
            timestamp=msg.timestamp,
            arbitration_id=can_id & 0x7FF,
            data=bytes(data),
            is_extended_id=False,
            is_rx=True,
            channel=msg.channel,
        )

    def _flood(self, now_ns: int, t_s: float) -> None:
        fraction = active_value(self.items, "flood", t_s)
        if fraction <= 0.0:
            self._last_flood_ns = None
            return
        if self._last_flood_ns is None:
            self._last_flood_ns = now_ns
            return
        self._flood_debt += (now_ns - self._last_flood_ns) * 1e-9 * CAN_LINE_RATE_FPS * fraction
        self._last_flood_ns = now_ns
        n = min(int(self._flood_debt), MAX_FLOOD_PER_RECV)
        self._flood_debt -= int(self._flood_debt)
        if n <= 0:
            return
        ids = self._rng.integers(FLOOD_IDS[0], FLOOD_IDS[1] + 1, n)
        payload = self._rng.integers(0, 256, (n, 8), dtype=np.uint8)  # (n, 8)
        for k in range(n):
            m = can.Message(arbitration_id=int(ids[k]), data=payload[k].tobytes(), is_extended_id=False, is_rx=True)
            self._push(now_ns, m, is_flood=True)
        self.counters.flood += n

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()
