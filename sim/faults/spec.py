"""Seeded, composable fault injection for the lockstep episode (sim.episodes.episode) and the wire tests.

    spec = parse_fault_spec("loss=0.1,delay_ms=50,jitter_ms=20,dup=0.02,reorder=0.02,bitflip=0.001,flood,busoff@5s")
    plan = FaultPlan(spec, seed=3)                      # one plan per episode: its own random streams
    robot_bus = FaultyBus(can.Bus(...), plan.wire, clock, rng=plan.rng("wire"))   # host -> firmware faults
    port = FaultyPort(serial_port, plan.serial, clock, rng=plan.rng("serial"))   # MAVLink byte faults
    frame = plan.perception.frame(camera_frame, t_s)    # what the camera delivers: None, frozen, corrupted
    xy, ids, labels = plan.perception.people(xy, ids, labels, t_s, robot_xy)     # what the detector reports

SPEC grammar: `all`, `none`, or comma-separated items `KEY[=VALUE][@START[+DURATION]]`,
times in s (a trailing `s` or `ms` is allowed): `loss=0.3@2s+3s` loses 30 % of the
frames from 2 s to 5 s after setting off; `busoff@5s` is a 0.5 s bus-off at 5 s.
Without `@` a rate fault is active the whole episode and an event starts at its
default time. Unknown keys, repeated keys, values outside their range and
windows on keys that take none are errors (FaultSpecError names the key).

    wire (CAN, host -> firmware)   loss=P  delay_ms=MS  jitter_ms=MS  dup=P  reorder=P
                                   bitflip=P (per bit, over 64 data + 11 id bits)
                                   flood[=FRACTION of 1 Mbit/s line rate] (foreign ids)
                                   busoff (both directions down, host sends fail, then reconnect)
    serial (MAVLink, host -> fw)   garbage=P  truncate=P (per packet)  unplug (device gone, then back)
    perception                     drop_frames=P  freeze=P  depth_nan=P  depth_inf=P  depth_zero=P
                                   black=P  no_detections=P  many_boxes=P (300 ghost people)  teleport=P
    host                           host_restart (edge-run killed: silent, then a fresh host)
                                   stall (the edge pipeline stalls; the host streams its last setpoint)
    firmware                       clock_jump=SECONDS (the firmware's clock jumps, either way)

Probabilities are per frame / packet / camera frame / perception frame. Sensor faults go into the
edge pipeline's input (the frame it captures); the edge refuses what it cannot trust
(edge.runtime.pipeline.FrameGate) and coasts its tracks. `all`
composes every class but the serial ones at once (events staggered; serial
faults need the MAVLink link, so they cannot share a spec with CAN faults);
`FAULT_CLASSES` lists the classes the fault suite runs one by one.
"""

from __future__ import annotations

import heapq
import math
import zlib
from dataclasses import dataclass, field, replace

import can
import numpy as np

from firmware_bridge.clock import Clock, s_to_ns
from firmware_bridge.errors import ConfigError, TransportError
from firmware_bridge.host.byte_port import BytePort
from firmware_bridge.protocol.messages import Fault, Mode

CAN_LINE_RATE_FPS = 1_000_000 / 111  # 8-byte standard frames at 1 Mbit/s (with stuffing), ~9000 frames/s
FLOOD_IDS = (0x702, 0x7FF)  # above every id of ours (0x701 is the highest): they load the bus, never win it
GHOST_PEOPLE = 300  # many_boxes: the detector reports hundreds of people
GHOST_RANGE_M = 15.0
GHOST_ID_BASE = 2_000_000  # ghost people's ids: above every real id and every group entity id
TELEPORT_RANGE_M = (5.0, 50.0)
MAX_FLOOD_PER_RECV = 4096


class FaultSpecError(ConfigError):
    """A fault spec string is malformed; the message names the item and what is allowed."""


@dataclass(frozen=True, slots=True)
class KeySpec:
    group: str  # wire | serial | perception | host | firmware
    kind: str  # "prob" | "ms" | "flag" | "event" | "seconds"
    lo: float
    hi: float
    default: float  # value when the item is given without "=VALUE"
    start_s: float = 0.0  # events: default start
    duration_s: float = 0.0  # events: default length (0: instantaneous)
    help: str = ""


KEYS: dict[str, KeySpec] = {
    "loss": KeySpec("wire", "prob", 0.0, 1.0, 0.1, help="drop a host->firmware frame"),
    "delay_ms": KeySpec("wire", "ms", 0.0, 1000.0, 50.0, help="hold every frame this long"),
    "jitter_ms": KeySpec("wire", "ms", 0.0, 1000.0, 20.0, help="plus a uniform random 0..jitter"),
    "dup": KeySpec("wire", "prob", 0.0, 1.0, 0.02, help="deliver a frame twice"),
    "reorder": KeySpec("wire", "prob", 0.0, 1.0, 0.02, help="swap a frame with the next one"),
    "bitflip": KeySpec("wire", "prob", 0.0, 0.1, 0.001, help="bit error rate over id + data bits"),
    "flood": KeySpec("wire", "flag", 0.0, 1.0, 1.0, help="foreign frames at this fraction of line rate"),
    "busoff": KeySpec("wire", "event", 0.0, 0.0, 0.0, 3.0, 0.5, "bus-off, then reconnect"),
    "garbage": KeySpec("serial", "prob", 0.0, 1.0, 0.05, help="random bytes before a packet"),
    "truncate": KeySpec("serial", "prob", 0.0, 1.0, 0.05, help="packet cut short"),
    "unplug": KeySpec("serial", "event", 0.0, 0.0, 0.0, 3.0, 0.5, "device unplugged, then back"),
    "drop_frames": KeySpec("perception", "prob", 0.0, 1.0, 0.2, help="camera frame never arrives"),
    "freeze": KeySpec("perception", "prob", 0.0, 1.0, 0.2, help="camera repeats its previous frame"),
    "depth_nan": KeySpec("perception", "prob", 0.0, 1.0, 0.2, help="depth block NaN"),
    "depth_inf": KeySpec("perception", "prob", 0.0, 1.0, 0.2, help="depth block +inf"),
    "depth_zero": KeySpec("perception", "prob", 0.0, 1.0, 0.2, help="depth block 0 (no return)"),
    "black": KeySpec("perception", "prob", 0.0, 1.0, 0.2, help="all-black RGB"),
    "no_detections": KeySpec("perception", "prob", 0.0, 1.0, 0.2, help="detector returns nothing"),
    "many_boxes": KeySpec("perception", "prob", 0.0, 1.0, 0.2, help="hundreds of ghost people"),
    "teleport": KeySpec("perception", "prob", 0.0, 1.0, 0.2, help="a track jumps 5-50 m"),
    "host_restart": KeySpec("host", "event", 0.0, 0.0, 0.0, 3.0, 1.0, "edge-run killed, restarted"),
    "stall": KeySpec("host", "event", 0.0, 0.0, 0.0, 3.0, 1.0, "a pipeline stage stalls"),
    "clock_jump": KeySpec("firmware", "seconds", -10.0, 10.0, 0.5, 3.0, 0.0, "firmware clock jumps"),
}

CAMERA_KEYS = ("drop_frames", "freeze", "depth_nan", "depth_inf", "depth_zero", "black")

# The fault suite's rows: one class each (`sgnav sim --suite --faults all`).
FAULT_CLASSES: dict[str, str] = {
    "none": "none",
    "loss_10": "loss=0.1",
    "loss_30": "loss=0.3",
    "delay_jitter": "delay_ms=80,jitter_ms=20",
    "duplicate": "dup=0.05",
    "reorder": "reorder=0.05",
    "bitflip": "bitflip=0.001",
    "flood": "flood",
    "busoff": "busoff@3s",
    "serial_garbage": "garbage=0.05",
    "serial_truncate": "truncate=0.05",
    "serial_unplug": "unplug@3s",
    "frames_dropped": "drop_frames=0.3",
    "frames_frozen": "freeze=0.3",
    "depth_bad": "depth_nan=0.1,depth_inf=0.1,depth_zero=0.1",
    "black_images": "black=0.2",
    "no_detections": "no_detections=0.2",
    "many_boxes": "many_boxes=0.1",
    "teleport": "teleport=0.1",
    "host_restart": "host_restart@3s",
    "stage_stall": "stall@3s",
    "clock_jump_fwd": "clock_jump=0.5@3.007s",  # between two commands (they go out every 20 ms)
    "clock_jump_back": "clock_jump=-0.5@3.007s",
}
# `all` at once: events staggered so that each one meets a driving robot
_ALL_EVENTS = {"busoff": "@3s", "host_restart": "@6s", "stall": "@9s", "clock_jump": "=0.5@12s"}


@dataclass(frozen=True, slots=True)
class FaultItem:
    key: str
    value: float
    start_s: float
    end_s: float  # inf: to the end of the episode; == start_s: instantaneous

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    def fired(self, t_s: float) -> bool:
        """Instantaneous events: has it happened by t_s?"""
        return t_s >= self.start_s


@dataclass(frozen=True)
class FaultSpec:
    text: str
    items: tuple[FaultItem, ...] = ()

    def get(self, key: str) -> FaultItem | None:
        for item in self.items:
            if item.key == key:
                return item
        return None

    def group(self, name: str) -> tuple[FaultItem, ...]:
        return tuple(i for i in self.items if KEYS[i.key].group == name)

    @property
    def empty(self) -> bool:
        return not self.items

    def needs_mavlink(self) -> bool:
        return bool(self.group("serial"))

    def needs_camera(self) -> bool:
        """Camera faults: the episode renders the head camera and the edge checks every image."""
        return any(i.key in CAMERA_KEYS for i in self.items)


def _parse_time_s(text: str, item: str) -> float:
    t = text.strip().lower()
    scale = 1.0
    if t.endswith("ms"):
        t, scale = t[:-2], 1e-3
    elif t.endswith("s"):
        t = t[:-1]
    try:
        value = float(t) * scale
    except ValueError:
        raise FaultSpecError(f"fault item {item!r}: {text!r} is not a time (e.g. 5s, 250ms, 1.5)") from None
    if not math.isfinite(value) or value < 0:
        raise FaultSpecError(f"fault item {item!r}: times must be finite and >= 0, got {text!r}")
    return value


def _parse_item(raw: str) -> FaultItem:
    item = raw.strip()
    head, at, window = item.partition("@")
    key, eq, value_text = head.partition("=")
    key = key.strip()
    if key not in KEYS:
        raise FaultSpecError(f"unknown fault {key!r} in {item!r}; known faults: {', '.join(KEYS)}, or all / none")
    ks = KEYS[key]
    if eq:
        if ks.kind == "event":
            raise FaultSpecError(f"fault {key!r} takes no value (give its time as {key}@START[+DURATION])")
        try:
            value = float(value_text)
        except ValueError:
            raise FaultSpecError(f"fault {key!r}: value {value_text!r} is not a number") from None
        if not (math.isfinite(value) and ks.lo <= value <= ks.hi):
            raise FaultSpecError(f"fault {key!r}: value {value_text} is outside [{ks.lo:g}, {ks.hi:g}]")
        if ks.kind == "prob" and key == "loss" and value >= 1.0:
            raise FaultSpecError("fault 'loss': value must be < 1 (use busoff for a dead bus)")
        if ks.kind == "flag" and value <= 0:
            raise FaultSpecError(f"fault {key!r}: value must be in (0, {ks.hi:g}]")
    else:
        value = ks.default
    if ks.kind in ("event", "seconds"):
        start_s, length_s = ks.start_s, ks.duration_s
    else:
        start_s, length_s = 0.0, math.inf
    if at:
        start_text, plus, dur_text = window.partition("+")
        start_s = _parse_time_s(start_text, item)
        if plus:
            if ks.kind == "seconds":
                raise FaultSpecError(f"fault {key!r} is instantaneous: give {key}=SECONDS@START, no +DURATION")
            length_s = _parse_time_s(dur_text, item)
            if length_s <= 0:
                raise FaultSpecError(f"fault item {item!r}: the duration must be > 0")
    return FaultItem(key, value, start_s, start_s + length_s)


def parse_fault_spec(text: str) -> FaultSpec:
    """SPEC string -> FaultSpec (see the module docstring); raises FaultSpecError naming the problem."""
    if not isinstance(text, str) or not text.strip():
        raise FaultSpecError("a fault spec is all, none, or KEY[=VALUE][@START[+DURATION]],... e.g. loss=0.1")
    text = text.strip()
    if text == "none":
        return FaultSpec("none")
    if text == "all":
        parts = []
        for key, ks in KEYS.items():
            if ks.group != "serial":  # serial faults run over MAVLink, in their own rows
                parts.append(key + _ALL_EVENTS.get(key, ""))
        return replace(parse_fault_spec(",".join(parts)), text="all")
    items = []
    seen: set[str] = set()
    for raw in text.split(","):
        if not raw.strip():
            raise FaultSpecError(f"fault spec {text!r} has an empty item (two commas in a row?)")
        if raw.strip() in ("all", "none"):
            raise FaultSpecError(f"{raw.strip()!r} cannot be combined with other faults")
        item = _parse_item(raw)
        if item.key in seen:
            raise FaultSpecError(f"fault {item.key!r} is given twice in {text!r}")
        seen.add(item.key)
        items.append(item)
    spec = FaultSpec(text, tuple(items))
    if spec.needs_mavlink() and spec.group("wire"):
        raise FaultSpecError(
            "serial faults (garbage, truncate, unplug) need the MAVLink link; CAN faults need CAN: "
            "do not combine them in one spec"
        )
    return spec


def fault_classes(text: str) -> list[tuple[str, FaultSpec]]:
    """`all` -> every class of FAULT_CLASSES (the fault suite's rows); otherwise one row for the spec."""
    if isinstance(text, str) and text.strip() == "all":
        return [(name, parse_fault_spec(spec)) for name, spec in FAULT_CLASSES.items()]
    spec = parse_fault_spec(text)
    rows = [("none", parse_fault_spec("none"))]
    if not spec.empty:
        rows.append((spec.text, spec))
    return rows


# ---- the per-episode plan ------------------------------------------------------------------------------


class FaultPlan:
    """One episode's faults: the spec plus independent seeded random streams, and what happened."""

    def __init__(self, spec: FaultSpec, seed: int = 0) -> None:
        self.spec = spec
        self.seed = int(seed)
        self.wire = spec.group("wire")
        self.serial = spec.group("serial")
        self.perception = PerceptionFaults(spec.group("perception"), self.rng("perception"))
        self.host_restart = spec.get("host_restart")
        self.stall = spec.get("stall")
        self.clock_jump = spec.get("clock_jump")
        self.counters: dict[str, int] = {}
        self.report: dict = {}  # filled by sim.episodes.episode.run_episode

    def rng(self, stream: str) -> np.random.Generator:
        """An independent random stream per fault family, fixed by (seed, name)."""
        return np.random.default_rng([self.seed, zlib.crc32(stream.encode())])

    def count(self, what: str, n: int = 1) -> None:
        self.counters[what] = self.counters.get(what, 0) + n


def _value(items: tuple[FaultItem, ...], key: str, t_s: float) -> float:
    for item in items:
        if item.key == key and item.active(t_s):
            return item.value
    return 0.0


# ---- CAN ----------------------------------------------------------------------------------------------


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
        if self._held is not None and not self._pending and _value(self.items, "reorder", t_s) == 0.0:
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
        if rng.random() < _value(self.items, "loss", t_s):
            self.counters.lost += 1
            return
        ber = _value(self.items, "bitflip", t_s)
        if ber > 0.0:
            msg = self._flip(msg, ber)
        delay_s = (
            _value(self.items, "delay_ms", t_s) * 1e-3 + rng.random() * _value(self.items, "jitter_ms", t_s) * 1e-3
        )
        due = now_ns + s_to_ns(delay_s)
        copies = 2 if rng.random() < _value(self.items, "dup", t_s) else 1
        if copies == 2:
            self.counters.duplicated += 1
        if self._held is not None:  # the held frame goes right after this one
            for _ in range(copies):
                self._push(due, msg)
            self._push(due, self._held)
            self._held = None
            return
        if rng.random() < _value(self.items, "reorder", t_s):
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
        fraction = _value(self.items, "flood", t_s)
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


# ---- serial (MAVLink) ------------------------------------------------------------------------------------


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
        if len(out) > 1 and rng.random() < _value(self.items, "truncate", t):
            out = out[: int(rng.integers(1, len(out)))]
            self.counters.truncated += 1
        if rng.random() < _value(self.items, "garbage", t):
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


# ---- perception ---------------------------------------------------------------------------------------


@dataclass
class PerceptionCounters:
    frames: int = 0
    dropped: int = 0
    frozen: int = 0
    depth_nan: int = 0
    depth_inf: int = 0
    depth_zero: int = 0
    black: int = 0
    no_detections: int = 0
    many_boxes: int = 0
    teleports: int = 0


class PerceptionFaults:
    """Corrupts camera frames and the entity list the tracker reports, one seeded stream."""

    def __init__(self, items: tuple[FaultItem, ...], rng: np.random.Generator) -> None:
        self.items = tuple(items)
        self.counters = PerceptionCounters()
        self._rng = rng
        self._last_frame = None
        self._last_entities: list | None = None

    @property
    def active(self) -> bool:
        return bool(self.items)

    def _p(self, key: str, t_s: float) -> bool:
        p = _value(self.items, key, t_s)
        return p > 0.0 and self._rng.random() < p

    def frame(self, frame, t_s: float):
        """A camera frame (anything with rgb (H, W, 3) uint8 and depth_m (H, W) float32) -> the frame the
        edge receives: None (dropped), the previous frame (frozen), or a corrupted copy."""
        self.counters.frames += 1
        if self._p("drop_frames", t_s):
            self.counters.dropped += 1
            return None
        if self._p("freeze", t_s) and self._last_frame is not None:
            self.counters.frozen += 1
            return self._last_frame
        out = frame
        for key, fill in (("depth_nan", np.nan), ("depth_inf", np.inf), ("depth_zero", 0.0)):
            if self._p(key, t_s):
                depth = np.array(out.depth_m, dtype=np.float32, copy=True)
                h, w = depth.shape
                r0, c0 = int(self._rng.integers(0, h)), int(self._rng.integers(0, w))
                depth[r0:, c0:] = fill  # a block from 0 to 100 % of the image
                if self._rng.random() < 0.3:
                    depth[:] = fill
                out = replace(out, depth_m=depth)
                setattr(self.counters, key, getattr(self.counters, key) + 1)
        if self._p("black", t_s):
            out = replace(out, rgb=np.zeros_like(out.rgb))
            self.counters.black += 1
        self._last_frame = frame
        return out

    def people(
        self, xy_m: np.ndarray, ids: np.ndarray, labels: np.ndarray, t_s: float, robot_xy_m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The people a frame carries ((n, 2) positions, (n,) ids, (n,) group labels) -> what a faulty
        detector reports: nobody, one person jumped 5-50 m (an identity swap), or hundreds of ghosts
        (ids from GHOST_ID_BASE, in no group) within 15 m of the robot."""
        if self._p("no_detections", t_s):
            self.counters.no_detections += 1
            return xy_m[:0], ids[:0], labels[:0]
        if self._p("teleport", t_s) and len(ids):
            j = int(self._rng.integers(0, len(ids)))
            angle = self._rng.uniform(-math.pi, math.pi)
            dist = self._rng.uniform(*TELEPORT_RANGE_M)
            xy_m = xy_m.copy()
            xy_m[j] += np.array([math.cos(angle), math.sin(angle)]) * dist
            self.counters.teleports += 1
        if self._p("many_boxes", t_s):
            offsets = self._rng.uniform(-GHOST_RANGE_M, GHOST_RANGE_M, (GHOST_PEOPLE, 2))  # (300, 2)
            xy_m = np.concatenate([xy_m, np.asarray(robot_xy_m, np.float64)[None, :] + offsets])
            ids = np.concatenate([ids, GHOST_ID_BASE + np.arange(GHOST_PEOPLE, dtype=np.int64)])
            labels = np.concatenate([labels, np.full(GHOST_PEOPLE, -1, np.int64)])
            self.counters.many_boxes += 1
        return xy_m, ids, labels


# ---- firmware clock ---------------------------------------------------------------------------------------


class JumpClock:
    """The firmware's view of time: `base` plus `jump_s` once `base` reaches `at_ns` (a clock jump)."""

    def __init__(self, base: Clock, at_ns: int, jump_s: float) -> None:
        self.base = base
        self.at_ns = int(at_ns)
        self.jump_ns = s_to_ns(jump_s)

    def now_ns(self) -> int:
        t = self.base.now_ns()
        return t + self.jump_ns if t >= self.at_ns else t


@dataclass
class StopMonitor:
    """Watches the firmware node's output each tick: failsafe stops and the time since the last valid command.

    fault_to_stop_periods: for every DRIVE -> not DRIVE transition with a fault, command periods since the
    last command the node accepted; max_drive_gap_periods: the longest time spent in DRIVE without a fresh
    valid command (the contract: < command_timeout_periods + one tick)."""

    period_s: float
    failsafe_stops: int = 0
    fault_to_stop_periods: list[float] = field(default_factory=list)
    max_drive_gap_periods: float = 0.0
    nonfinite_outputs: int = 0
    stop_reasons: dict[str, int] = field(default_factory=dict)
    _was_driving: bool = False
    _last_cmd_ns: int | None = None
    _last_count: int = -1

    def on_tick(self, t_ns: int, node, out) -> None:
        """After each firmware tick at true time t_ns (not the node's clock, which may jump)."""
        cmd = node.last_command
        if cmd is not None and cmd.count != self._last_count:
            self._last_count = cmd.count
            self._last_cmd_ns = t_ns
        if not (math.isfinite(out.vx_mps) and math.isfinite(out.yaw_rate_rps)):
            self.nonfinite_outputs += 1
        driving = out.mode == Mode.DRIVE
        gap = math.inf if self._last_cmd_ns is None else (t_ns - self._last_cmd_ns) * 1e-9 / self.period_s
        if driving:
            self.max_drive_gap_periods = max(self.max_drive_gap_periods, gap)
        elif self._was_driving and int(out.faults) != 0:
            self.failsafe_stops += 1
            self.fault_to_stop_periods.append(gap)
            for f in Fault:
                if f and f in out.faults:
                    self.stop_reasons[f.name.lower()] = self.stop_reasons.get(f.name.lower(), 0) + 1
        self._was_driving = driving
