"""The one definition of the CAN protocol: ids, bit layouts, scales, ranges, units.

Everything else derives from the tables below: the codec (`protocol.can_codec`),
the DBC file (`protocol.dbc` writes `sgnav.dbc` from them), the range checks,
and the protocol fingerprint carried in every heartbeat, so a host and a
firmware built from different tables refuse to drive each other.

Every frame is CAN 2.0, 11-bit id, 8 data bytes, little-endian (Intel) bit
numbering: bit k is bit k%8 of data byte k//8. A frame is a payload followed
by its checksum:
- frames the firmware acts on (Command, EStop, HostHeartbeat) and the firmware
  heartbeat carry a 32-bit payload and a CRC-32 (STM32/Unitree CRC over the two
  words [can_id, payload as LE u32]); a corrupted command must never drive.
- telemetry frames (StatePose, StateTwist) carry a 48-bit payload and a
  CRC-16/CCITT-FALSE over the id as 2 big-endian bytes then the 6 payload bytes.
Signals named `reserved*` must be zero.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from enum import IntEnum

from firmware_bridge.protocol import messages as m

PROTOCOL_VERSION = 1
FRAME_BYTES = 8
CAN_ID_LIMIT = 1 << 11

# Physical ranges (SI units), the single source for every check on either transport.
SPEED_RANGE_MPS = (-2.0, 2.0)
STEER_RANGE_RAD = (-1.5, 1.5)
POSITION_RANGE_M = (-327.67, 327.67)
YAW_RANGE_RAD = (-3.1416, 3.1416)
VX_RANGE_MPS = (-4.0, 4.0)
YAW_RATE_RANGE_RPS = (-8.0, 8.0)

NODES = ("HOST", "FIRMWARE")


@dataclass(frozen=True)
class Signal:
    name: str
    start_bit: int
    length: int
    signed: bool = False
    scale: float = 1.0
    minimum: float = 0.0
    maximum: float = 0.0
    unit: str = ""
    comment: str = ""
    kind: type = int  # float (scaled), int, bool, or an IntEnum / IntFlag class
    raw_min: int = field(init=False)
    raw_max: int = field(init=False)

    def __post_init__(self) -> None:
        raw_min = round(self.minimum / self.scale)
        raw_max = round(self.maximum / self.scale)
        lo, hi = (
            (-(1 << (self.length - 1)), (1 << (self.length - 1)) - 1)
            if self.signed
            else (0, (1 << self.length) - 1)
        )
        if not (lo <= raw_min <= raw_max <= hi):
            raise ValueError(
                f"signal {self.name}: range [{self.minimum}, {self.maximum}] does not fit {self.length} bits"
            )
        object.__setattr__(self, "raw_min", raw_min)
        object.__setattr__(self, "raw_max", raw_max)

    @property
    def is_field(self) -> bool:
        """True for signals that appear in the message dataclass."""
        return not (self.name.startswith("reserved") or self.name == "crc")

    @property
    def choices(self) -> dict[int, str]:
        if isinstance(self.kind, type) and issubclass(self.kind, IntEnum):
            return {int(v): v.name for v in self.kind}
        return {}

    def to_raw(self, value: float) -> int:
        """Physical value -> raw integer, rounding to the nearest step."""
        return round(float(value) / self.scale) if self.kind is float else int(value)

    def to_physical(self, raw: int) -> float | int | bool:
        if self.kind is float:
            return raw * self.scale
        if self.kind is bool:
            return bool(raw)
        return self.kind(raw)


@dataclass(frozen=True)
class FrameSpec:
    name: str
    can_id: int
    sender: str
    receiver: str
    period_ms: int
    crc_bits: int  # 32: 32-bit payload + CRC-32; 16: 48-bit payload + CRC-16
    message_type: type
    signals: tuple[Signal, ...]
    comment: str

    @property
    def payload_bits(self) -> int:
        return 64 - self.crc_bits


def _crc(crc_bits: int) -> Signal:
    return Signal(
        "crc",
        64 - crc_bits,
        crc_bits,
        maximum=float((1 << crc_bits) - 1),
        comment=f"CRC-{crc_bits} of this frame (see the DBC header comment)",
    )


def _heartbeat(
    name: str, can_id: int, sender: str, receiver: str, message_type: type, comment: str
) -> FrameSpec:
    last = (
        Signal("mode", 28, 4, maximum=float(max(m.Mode)), comment="firmware mode", kind=m.Mode)
        if message_type is m.FirmwareHeartbeat
        else Signal("reserved", 28, 4, comment="must be 0")
    )
    return FrameSpec(
        name,
        can_id,
        sender,
        receiver,
        100,
        32,
        message_type,
        (
            Signal("fingerprint", 0, 16, maximum=65535.0, comment="16-bit protocol fingerprint"),
            Signal("protocol_version", 16, 8, maximum=255.0, comment="protocol version"),
            Signal("seq", 24, 4, maximum=15.0, comment="heartbeat counter mod 16"),
            last,
            _crc(32),
        ),
        comment,
    )


FRAMES: tuple[FrameSpec, ...] = (
    FrameSpec(
        "EStop",
        0x010,
        "HOST",
        "FIRMWARE",
        0,
        32,
        m.EStop,
        (
            Signal("reason", 0, 8, maximum=float(max(m.EStopReason)), comment="why", kind=m.EStopReason),
            Signal("seq", 8, 4, maximum=15.0, comment="counter mod 16"),
            Signal("reserved", 12, 20, comment="must be 0"),
            _crc(32),
        ),
        "Emergency stop: the firmware stops on any frame with this id, valid or not.",
    ),
    FrameSpec(
        "Command",
        0x100,
        "HOST",
        "FIRMWARE",
        20,
        32,
        m.Command,
        (
            Signal("speed_mps", 0, 12, True, 0.001, *SPEED_RANGE_MPS, "m/s", "car-like speed u_s", float),
            Signal(
                "steer_rad",
                12,
                12,
                True,
                0.001,
                *STEER_RANGE_RAD,
                "rad",
                "car-like steering angle u_phi, + left",
                float,
            ),
            Signal("seq", 24, 4, maximum=15.0, comment="command counter mod 16"),
            Signal("drive_enable", 28, 1, maximum=1.0, comment="1: drive; 0: stop and stand", kind=bool),
            Signal("reserved", 29, 3, comment="must be 0"),
            _crc(32),
        ),
        "Setpoint stream, sent at a fixed rate with the latest setpoint.",
    ),
    FrameSpec(
        "StatePose",
        0x180,
        "FIRMWARE",
        "HOST",
        20,
        16,
        m.StatePose,
        (
            Signal("x_m", 0, 16, True, 0.01, *POSITION_RANGE_M, "m", "odometry x (forward at start)", float),
            Signal("y_m", 16, 16, True, 0.01, *POSITION_RANGE_M, "m", "odometry y (left at start)", float),
            Signal(
                "yaw_rad",
                32,
                16,
                True,
                0.0001,
                *YAW_RANGE_RAD,
                "rad",
                "odometry yaw, counter-clockwise",
                float,
            ),
            _crc(16),
        ),
        "Odometry pose.",
    ),
    FrameSpec(
        "StateTwist",
        0x181,
        "FIRMWARE",
        "HOST",
        20,
        16,
        m.StateTwist,
        (
            Signal("vx_mps", 0, 16, True, 0.001, *VX_RANGE_MPS, "m/s", "forward speed", float),
            Signal(
                "yaw_rate_rps",
                16,
                16,
                True,
                0.001,
                *YAW_RATE_RANGE_RPS,
                "rad/s",
                "yaw rate, counter-clockwise",
                float,
            ),
            Signal("mode", 32, 4, maximum=float(max(m.Mode)), comment="firmware mode", kind=m.Mode),
            Signal("counter", 36, 4, maximum=15.0, comment="state sample counter mod 16"),
            Signal(
                "faults", 40, 8, maximum=255.0, comment="latched fault bits (messages.Fault)", kind=m.Fault
            ),
            _crc(16),
        ),
        "Body velocity, firmware mode and fault bits.",
    ),
    _heartbeat(
        "HostHeartbeat",
        0x700,
        "HOST",
        "FIRMWARE",
        m.HostHeartbeat,
        "Host alive; the firmware drives only while these arrive with our fingerprint.",
    ),
    _heartbeat(
        "FirmwareHeartbeat",
        0x701,
        "FIRMWARE",
        "HOST",
        m.FirmwareHeartbeat,
        "Firmware alive, with its fingerprint and mode.",
    ),
)

BY_ID: dict[int, FrameSpec] = {f.can_id: f for f in FRAMES}
BY_NAME: dict[str, FrameSpec] = {f.name: f for f in FRAMES}
BY_TYPE: dict[type, FrameSpec] = {f.message_type: f for f in FRAMES}
FIRMWARE_BOUND_IDS: tuple[int, ...] = tuple(f.can_id for f in FRAMES if f.receiver == "FIRMWARE")
COMMAND_SEQ_MODULUS = 16


def _validate() -> None:
    for frame in FRAMES:
        if not 0 <= frame.can_id < CAN_ID_LIMIT:
            raise ValueError(f"{frame.name}: arbitration IDs must be less than 2^11, got 0x{frame.can_id:X}")
        used = 0
        for sig in frame.signals:
            mask = ((1 << sig.length) - 1) << sig.start_bit
            if used & mask or sig.start_bit + sig.length > 64:
                raise ValueError(f"{frame.name}.{sig.name} overlaps another signal or leaves the frame")
            used |= mask
        if used != (1 << 64) - 1:
            raise ValueError(f"{frame.name}: signals must cover all 64 bits")
    if len(BY_ID) != len(FRAMES):
        raise ValueError("two frames share a CAN id")


_validate()


def canonical_text() -> str:
    """Every layout fact in a stable text form (input of the fingerprint)."""
    lines = [f"sgnav-bridge v{PROTOCOL_VERSION}"]
    for f in FRAMES:
        lines.append(f"{f.name} 0x{f.can_id:03X} {f.sender}->{f.receiver} crc{f.crc_bits}")
        for s in f.signals:
            lines.append(
                f"  {s.name} {s.start_bit}|{s.length} {'s' if s.signed else 'u'} {s.scale!r} "
                f"[{s.raw_min},{s.raw_max}] {s.unit} {s.kind.__name__}"
            )
    return "\n".join(lines) + "\n"


def fingerprint16(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:2], "big")


FINGERPRINT = fingerprint16(canonical_text())


def quantize(frame_name: str, signal_name: str, value: float) -> float:
    """The value a signal carries after encoding (what the receiver decodes)."""
    sig = next(s for s in BY_NAME[frame_name].signals if s.name == signal_name)
    return sig.to_raw(value) * sig.scale


def saturate(frame_name: str, signal_name: str, value: float) -> float:
    """Clip a physical value into a signal's range (for telemetry, which must always be sendable)."""
    sig = next(s for s in BY_NAME[frame_name].signals if s.name == signal_name)
    if not math.isfinite(value):
        return 0.0
    return min(max(float(value), sig.minimum), sig.maximum)


def wrap_angle_rad(angle_rad: float) -> float:
    """Angle into [-pi, pi]."""
    return math.remainder(angle_rad, 2.0 * math.pi)
