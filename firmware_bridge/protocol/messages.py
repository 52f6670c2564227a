"""What travels between host and firmware, independent of the wire.

The CAN codec (`protocol.can_codec`) and the MAVLink codec (`protocol.mavlink_codec`)
both turn bytes into these and back. Frame layouts live in `protocol.spec`.

Frames of reference: the robot's odometry frame and body frame are x forward,
y left, z up; yaw and yaw rate are counter-clockwise seen from above. (MAVLink
uses NED; `protocol.mavlink_codec` converts at the wire.)
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, IntFlag


class Mode(IntEnum):
    """What the firmware asks of the gait controller."""

    STAND = 0  # damped stand: no stepping
    STOP = 1  # gait active, zero velocity (failsafe first stage, or host-requested stop)
    DRIVE = 2  # tracking the host's velocity command


class Fault(IntFlag):
    """Why the firmware is not driving (latched until it re-arms)."""

    NONE = 0
    COMMAND_TIMEOUT = 0x01
    HEARTBEAT_LOST = 0x02
    CHECKSUM_STREAK = 0x04
    SEQUENCE_STREAK = 0x08
    ESTOP = 0x10
    FINGERPRINT_MISMATCH = 0x20


class EStopReason(IntEnum):
    UNSPECIFIED = 0
    OPERATOR = 1
    HOST_FAULT = 2
    OBSTACLE = 3


# ---- CAN frames (one dataclass per frame in protocol.spec.FRAMES) -------------------------------


@dataclass(frozen=True, slots=True)
class Command:
    """Host -> firmware: the car-like control (speed u_s, steering u_phi)."""

    speed_mps: float
    steer_rad: float
    seq: int
    drive_enable: bool = True


@dataclass(frozen=True, slots=True)
class EStop:
    """Host -> firmware: stop now."""

    reason: EStopReason
    seq: int


@dataclass(frozen=True, slots=True)
class HostHeartbeat:
    fingerprint: int
    protocol_version: int
    seq: int


@dataclass(frozen=True, slots=True)
class FirmwareHeartbeat:
    fingerprint: int
    protocol_version: int
    seq: int
    mode: Mode


@dataclass(frozen=True, slots=True)
class StatePose:
    """Firmware -> host: odometry pose."""

    x_m: float
    y_m: float
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class StateTwist:
    """Firmware -> host: body velocity, mode and faults."""

    vx_mps: float
    yaw_rate_rps: float
    mode: Mode
    counter: int
    faults: Fault


# ---- transport-independent views ------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Odometry:
    """What the robot knows about itself (input to the firmware's state publisher)."""

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0
    vx_mps: float = 0.0
    yaw_rate_rps: float = 0.0


@dataclass(frozen=True, slots=True)
class State:
    """The host's latest view of the robot, whichever transport it came over."""

    t_ns: int  # host receive time of the newest part
    x_m: float
    y_m: float
    yaw_rad: float
    vx_mps: float
    yaw_rate_rps: float
    mode: Mode
    faults: Fault


@dataclass(frozen=True, slots=True)
class VelocityCommand:
    """The firmware node's output each tick: what the gait controller must do."""

    t_ns: int
    vx_mps: float
    yaw_rate_rps: float
    mode: Mode
    faults: Fault
