"""Pack and unpack the bridge's CAN frames (layouts from `protocol.spec`).

    can_id, data = encode(Command(speed_mps=0.5, steer_rad=0.1, seq=3))
    message = decode(can_id, data)      # raises FrameError and nothing else

`decode` checks, in order: a standard 11-bit data frame, a known id, 8 bytes,
the checksum, then every signal against its range (reserved bits must be 0).
"""

from __future__ import annotations

import math
from typing import Any

import can

from firmware_bridge.errors import ChecksumError, FrameError, LengthError, RangeError, UnknownFrameError
from firmware_bridge.protocol.crc import crc16_ccitt, crc32_words
from firmware_bridge.protocol.messages import Command, EStop, FirmwareHeartbeat, HostHeartbeat, StatePose, StateTwist
from firmware_bridge.protocol.spec import BY_ID, BY_TYPE, CAN_ID_LIMIT, FRAME_BYTES, FrameSpec

Message = Command | EStop | HostHeartbeat | FirmwareHeartbeat | StatePose | StateTwist

_MASK64 = (1 << 64) - 1


def frame_crc(spec: FrameSpec, payload: int) -> int:
    """The checksum a frame with this payload carries."""
    if spec.crc_bits == 32:
        return crc32_words((spec.can_id, payload))
    return crc16_ccitt(spec.can_id.to_bytes(2, "big") + payload.to_bytes(6, "little"))


def encode(message: Message) -> tuple[int, bytes]:
    """Message dataclass -> (arbitration id, 8 data bytes). Out-of-range values raise RangeError."""
    spec = BY_TYPE.get(type(message))
    if spec is None:
        raise UnknownFrameError(f"no CAN frame carries {type(message).__name__}")
    payload = 0
    for sig in spec.signals:
        if not sig.is_field:
            continue
        value = getattr(message, sig.name)
        if sig.kind is float and not math.isfinite(value):
            raise RangeError(f"{spec.name}.{sig.name} must be finite, got {value}")
        raw = sig.to_raw(value)
        if not sig.raw_min <= raw <= sig.raw_max:
            bounds = f"[{sig.minimum}, {sig.maximum}] {sig.unit}".rstrip()
            raise RangeError(f"{spec.name}.{sig.name} = {value!r} is outside {bounds}")
        payload |= (raw & ((1 << sig.length) - 1)) << sig.start_bit
    word = payload | (frame_crc(spec, payload) << spec.payload_bits)
    return spec.can_id, word.to_bytes(FRAME_BYTES, "little")


def decode(
    can_id: int,
    data: bytes | bytearray | memoryview,
    *,
    is_extended_id: bool = False,
    is_remote_frame: bool = False,
    is_error_frame: bool = False,
) -> Message:
    """(arbitration id, data) -> message dataclass; raises only FrameError subclasses."""
    if is_error_frame or is_remote_frame or is_extended_id:
        raise UnknownFrameError("the bridge uses standard 11-bit data frames only")
    if not isinstance(can_id, int) or not 0 <= can_id < CAN_ID_LIMIT:
        raise UnknownFrameError(f"arbitration IDs must be less than 2^11, got {can_id!r}")
    spec = BY_ID.get(can_id)
    if spec is None:
        raise UnknownFrameError(f"no frame with id 0x{can_id:03X}")
    try:
        raw_bytes = bytes(data)
    except TypeError as exc:
        raise LengthError(f"{spec.name}: data is not bytes ({type(data).__name__})") from exc
    if len(raw_bytes) != FRAME_BYTES:
        raise LengthError(f"{spec.name}: expected {FRAME_BYTES} data bytes, got {len(raw_bytes)}")
    word = int.from_bytes(raw_bytes, "little")
    payload_bits = spec.payload_bits
    payload = word & ((1 << payload_bits) - 1)
    carried = word >> payload_bits
    expected = frame_crc(spec, payload)
    if carried != expected:
        raise ChecksumError(f"{spec.name}: checksum 0x{carried:X} != 0x{expected:X}")
    values: dict[str, Any] = {}
    for sig in spec.signals:
        if sig.name == "crc":
            continue
        raw = (payload >> sig.start_bit) & ((1 << sig.length) - 1)
        if sig.signed and raw >> (sig.length - 1):
            raw -= 1 << sig.length
        if not sig.raw_min <= raw <= sig.raw_max:
            raise RangeError(f"{spec.name}.{sig.name}: raw {raw} outside [{sig.raw_min}, {sig.raw_max}]")
        if sig.is_field:
            try:
                values[sig.name] = sig.to_physical(raw)
            except ValueError as exc:  # an enum without this value
                raise RangeError(f"{spec.name}.{sig.name}: {raw} is not a defined value") from exc
    return spec.message_type(**values)


def decode_can_message(msg: can.Message) -> Message:
    """Decode a python-can Message (raises only FrameError)."""
    try:
        return decode(
            msg.arbitration_id,
            msg.data,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame,
        )
    except FrameError:
        raise
    except Exception as exc:  # a malformed Message object: still a frame error to our callers
        raise FrameError(f"undecodable CAN message: {exc}") from exc


def to_can_message(message: Message, timestamp: float = 0.0, channel: str | int | None = None) -> can.Message:
    can_id, data = encode(message)
    return can.Message(
        timestamp=timestamp,
        arbitration_id=can_id,
        data=data,
        is_extended_id=False,
        channel=channel,
        is_rx=False,
    )
