"""Pack and unpack the bridge's MAVLink 2 traffic (standard `common` messages only).

Host -> firmware
    HEARTBEAT  type ONBOARD_CONTROLLER, custom_mode = fingerprint << 16
    SET_POSITION_TARGET_LOCAL_NED  frame BODY_NED (8), type_mask 0x05E7: vx, vy (= 0), yaw_rate
               (the message PX4 offboard and ArduPilot Rover guided accept)
    COMMAND_LONG  COMPONENT_ARM_DISARM, param1 = 0, param2 = 21196 (force disarm) = EStop
Firmware -> host
    HEARTBEAT  type GROUND_ROVER, custom_mode = fingerprint << 16 | faults << 8 | mode,
               base_mode ARMED while driving, system_status ACTIVE / STANDBY / EMERGENCY
    LOCAL_POSITION_NED + ATTITUDE  odometry pose, world velocity, yaw and yaw rate

The bridge's own frames are x forward, y left, yaw counter-clockwise (see
`messages`); MAVLink is NED / forward-right-down, so y, yaw and yaw rate
change sign here and only here. Over MAVLink the wire carries a yaw rate, so
the host converts (u_s, u_phi) with the shared wheelbase before encoding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from firmware_bridge.errors import ChecksumError, FrameError, RangeError, UnknownFrameError
from firmware_bridge.protocol.messages import Fault, Mode, Odometry
from firmware_bridge.protocol.spec import (
    PROTOCOL_VERSION,
    SPEED_RANGE_MPS,
    YAW_RATE_RANGE_RPS,
    fingerprint16,
)

TYPE_MASK_VELOCITY_YAW_RATE = 0x05E7
FRAME_BODY_NED = mavlink2.MAV_FRAME_BODY_NED
FORCE_DISARM_MAGIC = 21196
MAVLINK2_MAGIC = 0xFD
SEQ_MODULUS = 256
HOST_SYSTEM_ID = 255
HOST_COMPONENT_ID = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
FIRMWARE_SYSTEM_ID = 1
FIRMWARE_COMPONENT_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1

MAVLINK_CANONICAL = (
    f"sgnav-bridge mavlink v{PROTOCOL_VERSION}\n"
    f"SET_POSITION_TARGET_LOCAL_NED frame {FRAME_BODY_NED} mask 0x{TYPE_MASK_VELOCITY_YAW_RATE:04X} "
    f"vx {SPEED_RANGE_MPS} yaw_rate {YAW_RATE_RANGE_RPS} vy 0\n"
    f"COMMAND_LONG {mavlink2.MAV_CMD_COMPONENT_ARM_DISARM} 0 {FORCE_DISARM_MAGIC} estop\n"
    "HEARTBEAT custom_mode fingerprint<<16|faults<<8|mode\n"
    "LOCAL_POSITION_NED ATTITUDE odometry; FLU<->NED at the wire\n"
)
MAVLINK_FINGERPRINT = fingerprint16(MAVLINK_CANONICAL)

Source = tuple[int, int]  # (system id, component id)


# ---- decoded events -----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class MavSetpoint:
    src: Source
    seq: int
    vx_mps: float  # forward
    yaw_rate_rps: float  # counter-clockwise
    time_boot_ms: int  # the host's send time on its boot clock (the firmware's age rule: command_age)


@dataclass(frozen=True, slots=True)
class MavEStop:
    src: Source
    seq: int


@dataclass(frozen=True, slots=True)
class MavHeartbeat:
    src: Source
    seq: int
    fingerprint: int
    mode: Mode
    faults: Fault
    from_firmware: bool


@dataclass(frozen=True, slots=True)
class MavPosition:
    src: Source
    seq: int
    x_m: float
    y_m: float
    vx_world_mps: float
    vy_world_mps: float


@dataclass(frozen=True, slots=True)
class MavAttitude:
    src: Source
    seq: int
    yaw_rad: float
    yaw_rate_rps: float


@dataclass(frozen=True, slots=True)
class MavOther:
    """A valid MAVLink 2 message the bridge does not use (it still counts for sequence checks)."""

    src: Source
    seq: int
    name: str


MavEvent = MavSetpoint | MavEStop | MavHeartbeat | MavPosition | MavAttitude | MavOther


def pack_custom_mode(fingerprint: int, mode: Mode = Mode.STAND, faults: Fault = Fault.NONE) -> int:
    return (fingerprint & 0xFFFF) << 16 | (int(faults) & 0xFF) << 8 | (int(mode) & 0xFF)


class _Sink:
    """File-like object that pymavlink writes packed messages into."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.chunks.append(bytes(data))

    def take(self) -> bytes:
        out = b"".join(self.chunks)
        self.chunks.clear()
        return out


def _in_range(name: str, value: float, bounds: tuple[float, float]) -> float:
    if not (math.isfinite(value) and bounds[0] <= value <= bounds[1]):
        raise RangeError(f"{name} = {value!r} is outside [{bounds[0]}, {bounds[1]}]")
    return value


class MavlinkCodec:
    """One MAVLink 2 endpoint (system id, component id): encoders for what it sends, a stream decoder."""

    def __init__(self, system_id: int, component_id: int) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self._sink = _Sink()
        self._tx = mavlink2.MAVLink(self._sink, srcSystem=system_id, srcComponent=component_id)
        self._rx = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._rx.robust_parsing = True

    # ---- host side --------------------------------------------------------------------------------
    def encode_host_heartbeat(self) -> bytes:
        self._tx.heartbeat_send(
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink2.MAV_AUTOPILOT_INVALID,
            0,
            pack_custom_mode(MAVLINK_FINGERPRINT),
            mavlink2.MAV_STATE_ACTIVE,
        )
        return self._sink.take()

    def encode_setpoint(
        self,
        vx_mps: float,
        yaw_rate_rps: float,
        time_boot_ms: int,
        target: Source = (FIRMWARE_SYSTEM_ID, FIRMWARE_COMPONENT_ID),
    ) -> bytes:
        """Body-frame velocity setpoint; inputs in the bridge's frame (x forward, yaw CCW)."""
        _in_range("vx_mps", vx_mps, SPEED_RANGE_MPS)
        _in_range("yaw_rate_rps", yaw_rate_rps, YAW_RATE_RANGE_RPS)
        self._tx.set_position_target_local_ned_send(
            time_boot_ms & 0xFFFFFFFF,
            target[0],
            target[1],
            FRAME_BODY_NED,
            TYPE_MASK_VELOCITY_YAW_RATE,
            0.0,
            0.0,
            0.0,
            vx_mps,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            -yaw_rate_rps,
        )
        return self._sink.take()

    def encode_estop(self, target: Source = (FIRMWARE_SYSTEM_ID, FIRMWARE_COMPONENT_ID)) -> bytes:
        self._tx.command_long_send(
            target[0],
            target[1],
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
            0,
            0.0,
            float(FORCE_DISARM_MAGIC),
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )
        return self._sink.take()

    # ---- firmware side ----------------------------------------------------------------------------
    def encode_firmware_heartbeat(self, mode: Mode, faults: Fault) -> bytes:
        base_mode = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if mode == Mode.DRIVE:
            base_mode |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        if faults & Fault.ESTOP:
            status = mavlink2.MAV_STATE_EMERGENCY
        elif faults:
            status = mavlink2.MAV_STATE_CRITICAL
        else:
            status = mavlink2.MAV_STATE_ACTIVE if mode == Mode.DRIVE else mavlink2.MAV_STATE_STANDBY
        self._tx.heartbeat_send(
            mavlink2.MAV_TYPE_GROUND_ROVER,
            mavlink2.MAV_AUTOPILOT_GENERIC,
            base_mode,
            pack_custom_mode(MAVLINK_FINGERPRINT, mode, faults),
            status,
        )
        return self._sink.take()

    def encode_state(self, time_boot_ms: int, odom: Odometry) -> bytes:
        """LOCAL_POSITION_NED + ATTITUDE for one odometry sample."""
        vx_w = odom.vx_mps * math.cos(odom.yaw_rad)
        vy_w = odom.vx_mps * math.sin(odom.yaw_rad)
        t = time_boot_ms & 0xFFFFFFFF
        self._tx.local_position_ned_send(t, odom.x_m, -odom.y_m, 0.0, vx_w, -vy_w, 0.0)
        self._tx.attitude_send(t, 0.0, 0.0, -odom.yaw_rad, 0.0, 0.0, -odom.yaw_rate_rps)
        return self._sink.take()

    # ---- decoding -----------------------------------------------------------------------------------
    def decode(self, data: bytes) -> list[MavEvent | FrameError]:
        """Feed stream bytes; returns the events completed so far, with a FrameError for each bad message.

        Never raises: everything wrong with the bytes comes back as a FrameError in the list.
        """
        try:
            messages = self._rx.parse_buffer(data) or []
        except Exception as exc:  # pymavlink's internals: whatever they raise is a frame error to us
            return [FrameError(f"MAVLink parser: {type(exc).__name__}: {exc}")]
        out: list[MavEvent | FrameError] = []
        for msg in messages:
            try:
                out.append(self._event(msg))
            except FrameError as exc:
                out.append(exc)
        return out

    def _event(self, msg: mavlink2.MAVLink_message) -> MavEvent:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            reason = getattr(msg, "reason", "")
            if "crc" in reason.lower():
                raise ChecksumError(f"MAVLink: {reason}")
            raise FrameError(f"MAVLink: {reason or 'bad data'}")
        if kind.startswith("UNKNOWN_"):  # an id outside the dialect: its CRC cannot even be checked
            raise UnknownFrameError(f"MAVLink: message {kind} is not in the common dialect")
        if msg.get_msgbuf()[0] != MAVLINK2_MAGIC:
            raise UnknownFrameError(f"MAVLink 1 message {kind}: the bridge speaks MAVLink 2 only")
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        seq = msg.get_seq()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._check_target(msg)
            if msg.coordinate_frame != FRAME_BODY_NED or msg.type_mask != TYPE_MASK_VELOCITY_YAW_RATE:
                raise UnknownFrameError(
                    f"setpoint frame {msg.coordinate_frame} mask 0x{msg.type_mask:04X}: only frame "
                    f"{FRAME_BODY_NED} with mask 0x{TYPE_MASK_VELOCITY_YAW_RATE:04X} is accepted"
                )
            if msg.vy != 0.0:
                raise RangeError(
                    f"setpoint vy = {msg.vy}: the firmware drives a car-like model (vy must be 0)"
                )
            vx = _in_range("vx", msg.vx, SPEED_RANGE_MPS)
            yaw_rate = -_in_range("yaw_rate", msg.yaw_rate, YAW_RATE_RANGE_RPS)
            return MavSetpoint(src, seq, vx, yaw_rate, int(msg.time_boot_ms))
        if kind == "COMMAND_LONG":
            self._check_target(msg)
            if (
                msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
                and msg.param1 == 0.0
                and msg.param2 == float(FORCE_DISARM_MAGIC)
            ):
                return MavEStop(src, seq)
            return MavOther(src, seq, kind)
        if kind == "HEARTBEAT":
            mode_raw = msg.custom_mode & 0xFF
            if mode_raw > max(Mode):
                raise RangeError(f"heartbeat mode {mode_raw} is not defined")
            return MavHeartbeat(
                src,
                seq,
                msg.custom_mode >> 16,
                Mode(mode_raw),
                Fault((msg.custom_mode >> 8) & 0xFF),
                msg.type != mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
            )
        if kind == "LOCAL_POSITION_NED":
            return MavPosition(src, seq, msg.x, -msg.y, msg.vx, -msg.vy)
        if kind == "ATTITUDE":
            return MavAttitude(src, seq, -msg.yaw, -msg.yawspeed)
        return MavOther(src, seq, kind)

    def _check_target(self, msg: mavlink2.MAVLink_message) -> None:
        if msg.target_system not in (0, self.system_id):
            raise UnknownFrameError(
                f"{msg.get_type()} for system {msg.target_system}, we are {self.system_id}"
            )


def forward_speed(position: MavPosition, yaw_rad: float) -> float:
    """Body forward speed from world-frame velocity and yaw (bridge frame)."""
    return position.vx_world_mps * math.cos(yaw_rad) + position.vy_world_mps * math.sin(yaw_rad)
