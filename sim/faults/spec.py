"""The fault spec for the lockstep episode (sim.episodes.episode) and the wire tests; the injectors are its siblings.

    spec = parse_fault_spec("loss=0.1,delay_ms=50,jitter_ms=20,dup=0.02,reorder=0.02,bitflip=0.001,flood,busoff@5s")
    plan = FaultPlan(spec, seed=3)                      # one plan per episode: its own random streams
    robot_bus = FaultyBus(can.Bus(...), plan.wire, clock, rng=plan.rng("wire"))   # host -> firmware faults
    port = FaultyPort(serial_port, plan.serial, clock, rng=plan.rng("serial"))   # MAVLink byte faults
    frame = plan.perception.frame(camera_frame, t_s)    # what the camera delivers: None, frozen, corrupted
    scan = plan.lidar.scan(sweep, t_s)                  # what the LiDAR delivers: None, frozen, altered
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
    lidar (per sweep, sim.faults.lidar)  lidar_drop=P  lidar_freeze=P  lidar_phantom=P
                                   lidar_blind[=DEG] (a sector DEG wide reads NaN or a constant 0.08 m)
    host                           host_restart (edge-run killed: silent, then a fresh host)
                                   stall (the edge pipeline stalls; the host streams its last setpoint)
    firmware                       clock_jump=SECONDS (the firmware's clock jumps, either way)

Probabilities are per frame / packet / camera frame / perception frame / LiDAR sweep. Sensor faults go
into the edge pipeline's input (the frame it captures); the edge refuses what it cannot trust
(edge.runtime.pipeline.FrameGate) and coasts its tracks. Camera faults make the episode render the
camera and the edge check every image, LiDAR faults cast the LiDAR and check every sweep, whatever
the perception (`needs_camera`, `needs_lidar`). `all`
composes every class but the serial ones at once (events staggered; serial
faults need the MAVLink link, so they cannot share a spec with CAN faults);
`FAULT_CLASSES` lists the classes the fault suite runs one by one; a group's name as the spec
(`lidar`, `perception`, `wire`, ...) selects that group's classes (`fault_classes`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from firmware_bridge.errors import ConfigError


class FaultSpecError(ConfigError):
    """A fault spec string is malformed; the message names the item and what is allowed."""


@dataclass(frozen=True, slots=True)
class KeySpec:
    group: str  # wire | serial | perception | lidar | host | firmware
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
    "lidar_drop": KeySpec("lidar", "prob", 0.0, 1.0, 0.3, help="a LiDAR sweep never arrives"),
    "lidar_freeze": KeySpec("lidar", "prob", 0.0, 1.0, 0.3, help="the LiDAR repeats its last sweep"),
    "lidar_phantom": KeySpec("lidar", "prob", 0.0, 1.0, 0.3, help="phantom returns: a blob and 20 points"),
    "lidar_blind": KeySpec("lidar", "flag", 0.0, 360.0, 90.0, help="a sector DEG wide reads NaN or 0.08 m"),
    "host_restart": KeySpec("host", "event", 0.0, 0.0, 0.0, 3.0, 1.0, "edge-run killed, restarted"),
    "stall": KeySpec("host", "event", 0.0, 0.0, 0.0, 3.0, 1.0, "a pipeline stage stalls"),
    "clock_jump": KeySpec("firmware", "seconds", -10.0, 10.0, 0.5, 3.0, 0.0, "firmware clock jumps"),
}

FAULT_GROUPS = tuple(dict.fromkeys(ks.group for ks in KEYS.values()))  # `--faults GROUP`: that group's rows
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
    # the LiDAR rows: what each must show is sim.suites.fault_suite.EXPECTED (docs/safety.md)
    "lidar_dropout": "lidar_drop=1@3s+2s",  # no sweep for 2 s
    "lidar_frozen": "lidar_freeze=1@3s+2s",  # the same sweep for 2 s
    "lidar_phantom": "lidar_phantom=0.3",
    "lidar_blind": "lidar_blind=90",  # the left front, 10-100 deg, all episode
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

    def needs_lidar(self) -> bool:
        """LiDAR faults: the episode casts the LiDAR and the edge checks every sweep."""
        return bool(self.group("lidar"))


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
    """`all` -> every class of FAULT_CLASSES (the fault suite's rows); a group name (`lidar`, `wire`, ...) ->
    `none` and the classes of that group; otherwise `none` and one row for the spec."""
    name = text.strip() if isinstance(text, str) else None
    if name == "all" or name in FAULT_GROUPS:
        rows = [(row, parse_fault_spec(spec)) for row, spec in FAULT_CLASSES.items()]
        if name == "all":
            return rows
        return [rows[0]] + [(n, s) for n, s in rows[1:] if len(s.group(name)) == len(s.items)]
    spec = parse_fault_spec(text)
    rows = [("none", parse_fault_spec("none"))]
    if not spec.empty:
        rows.append((spec.text, spec))
    return rows


def active_value(items: tuple[FaultItem, ...], key: str, t_s: float) -> float:
    """The value of `key` among `items` at time t_s (0 when no item of that key is active)."""
    for item in items:
        if item.key == key and item.active(t_s):
            return item.value
    return 0.0


class SeededFaults:
    """What a fault injector fed by one seeded stream shares: its items, and whether a key fires now."""

    def __init__(self, items: tuple[FaultItem, ...], rng) -> None:
        self.items = tuple(items)
        self._rng = rng  # numpy.random.Generator: every draw of one injector comes from it, in order

    @property
    def active(self) -> bool:
        return bool(self.items)

    def _p(self, key: str, t_s: float) -> bool:
        """Whether `key` fires at t_s: its probability (active_value) against one draw."""
        p = active_value(self.items, key, t_s)
        return p > 0.0 and self._rng.random() < p
