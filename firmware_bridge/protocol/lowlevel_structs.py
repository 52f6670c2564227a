"""Unitree-style low-level messages: LowCmd (to the motors) and LowState (from the robot).

Byte layouts (little-endian, every struct a whole number of 32-bit words; the
last word is the CRC-32 of all words before it, see `protocol.crc`):

LowCmd, 492 bytes
    0   u8[2]  head = FE EF
    2   u8     level_flag = 0xFF (low level)
    3   u8     reserved = 0
    4   u32    tick
    8   20 x MotorCmd (24 bytes each): u8 mode, u8[3] pad, f32 q_rad, f32 dq_radps, f32 tau_nm,
                                       f32 kp (Nm/rad), f32 kd (Nm s/rad)
    488 u32    crc
LowState, 388 bytes
    0   u8[2]  head = FE EF
    2   u8     level_flag = 0xFF
    3   u8     reserved = 0
    4   u32    tick
    8   f32[4] imu quaternion (w, x, y, z)
    24  f32[3] gyroscope (rad/s, body)
    36  f32[3] accelerometer (m/s^2, body)
    48  20 x MotorState (16 bytes each): u8 mode, u8[3] pad, f32 q_rad, f32 dq_radps, f32 tau_est_nm
    368 f32[4] foot force (N), legs FR, FL, RR, RL
    384 u32    crc

Motor slots: 20, of which 0-11 are used, in Unitree order FR, FL, RR, RL, each
hip, thigh, calf. A motor applies tau + kp (q - q_meas) + kd (dq - dq_meas).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware_bridge.errors import ChecksumError, LengthError, RangeError
from firmware_bridge.protocol.crc import FixedLengthCrc32

N_MOTOR_SLOTS = 20
N_MOTORS = 12
LEGS = ("FR", "FL", "RR", "RL")
JOINTS = ("hip", "thigh", "calf")
MOTOR_NAMES = tuple(f"{leg}_{joint}" for leg in LEGS for joint in JOINTS)  # (12,) in slot order
HEAD = (0xFE, 0xEF)
LEVEL_LOW = 0xFF
MOTOR_MODE_OFF = 0x00
MOTOR_MODE_SERVO = 0x01
_MOTOR_MODES = (MOTOR_MODE_OFF, MOTOR_MODE_SERVO)

_MOTOR_CMD = np.dtype(
    {
        "names": ["mode", "q", "dq", "tau", "kp", "kd"],
        "formats": ["u1", "<f4", "<f4", "<f4", "<f4", "<f4"],
        "offsets": [0, 4, 8, 12, 16, 20],
        "itemsize": 24,
    }
)
_MOTOR_STATE = np.dtype(
    {
        "names": ["mode", "q", "dq", "tau_est"],
        "formats": ["u1", "<f4", "<f4", "<f4"],
        "offsets": [0, 4, 8, 12],
        "itemsize": 16,
    }
)
LOWCMD_DTYPE = np.dtype(
    {
        "names": ["head", "level_flag", "reserved", "tick", "motor", "crc"],
        "formats": [("u1", 2), "u1", "u1", "<u4", (_MOTOR_CMD, N_MOTOR_SLOTS), "<u4"],
        "offsets": [0, 2, 3, 4, 8, 488],
        "itemsize": 492,
    }
)
LOWSTATE_DTYPE = np.dtype(
    {
        "names": [
            "head",
            "level_flag",
            "reserved",
            "tick",
            "quaternion",
            "gyroscope",
            "accelerometer",
            "motor",
            "foot_force",
            "crc",
        ],
        "formats": [
            ("u1", 2),
            "u1",
            "u1",
            "<u4",
            ("<f4", 4),
            ("<f4", 3),
            ("<f4", 3),
            (_MOTOR_STATE, N_MOTOR_SLOTS),
            ("<f4", 4),
            "<u4",
        ],
        "offsets": [0, 2, 3, 4, 8, 24, 36, 48, 368, 384],
        "itemsize": 388,
    }
)
LOWCMD_BYTES = LOWCMD_DTYPE.itemsize
LOWSTATE_BYTES = LOWSTATE_DTYPE.itemsize


def _slots(name: str, value: np.ndarray | None, dtype: type, size: int = N_MOTOR_SLOTS) -> np.ndarray:
    if value is None:
        return np.zeros(size, dtype=dtype)
    arr = np.array(value, dtype=dtype)  # always a private copy
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class LowCmd:
    """One low-level command for all motor slots (arrays are (20,), slots 12-19 unused)."""

    tick: int = 0
    mode: np.ndarray | None = None  # (20,) uint8: MOTOR_MODE_SERVO or MOTOR_MODE_OFF
    q_rad: np.ndarray | None = None  # (20,) float32 position target
    dq_radps: np.ndarray | None = None  # (20,) float32 velocity target
    tau_nm: np.ndarray | None = None  # (20,) float32 feed-forward torque
    kp: np.ndarray | None = None  # (20,) float32 stiffness, Nm/rad
    kd: np.ndarray | None = None  # (20,) float32 damping, Nm s/rad

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", _slots("mode", self.mode, np.uint8))
        for name in ("q_rad", "dq_radps", "tau_nm", "kp", "kd"):
            object.__setattr__(self, name, _slots(name, getattr(self, name), np.float32))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LowCmd):
            return NotImplemented
        return self.tick == other.tick and all(
            np.array_equal(getattr(self, n), getattr(other, n))
            for n in ("mode", "q_rad", "dq_radps", "tau_nm", "kp", "kd")
        )


@dataclass(frozen=True, eq=False)
class LowState:
    """One low-level state sample."""

    tick: int = 0
    quaternion_wxyz: np.ndarray | None = None  # (4,) float32, body orientation
    gyro_radps: np.ndarray | None = None  # (3,) float32, body angular rate
    accel_mps2: np.ndarray | None = None  # (3,) float32, body specific force
    motor_mode: np.ndarray | None = None  # (20,) uint8
    q_rad: np.ndarray | None = None  # (20,) float32
    dq_radps: np.ndarray | None = None  # (20,) float32
    tau_est_nm: np.ndarray | None = None  # (20,) float32
    foot_force_n: np.ndarray | None = None  # (4,) float32, FR, FL, RR, RL

    def __post_init__(self) -> None:
        quat = self.quaternion_wxyz if self.quaternion_wxyz is not None else np.array([1, 0, 0, 0])
        object.__setattr__(self, "quaternion_wxyz", _slots("quaternion_wxyz", quat, np.float32, 4))
        object.__setattr__(self, "gyro_radps", _slots("gyro_radps", self.gyro_radps, np.float32, 3))
        object.__setattr__(self, "accel_mps2", _slots("accel_mps2", self.accel_mps2, np.float32, 3))
        object.__setattr__(self, "motor_mode", _slots("motor_mode", self.motor_mode, np.uint8))
        for name in ("q_rad", "dq_radps", "tau_est_nm"):
            object.__setattr__(self, name, _slots(name, getattr(self, name), np.float32))
        object.__setattr__(self, "foot_force_n", _slots("foot_force_n", self.foot_force_n, np.float32, 4))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LowState):
            return NotImplemented
        names = (
            "quaternion_wxyz",
            "gyro_radps",
            "accel_mps2",
            "motor_mode",
            "q_rad",
            "dq_radps",
            "tau_est_nm",
            "foot_force_n",
        )
        return self.tick == other.tick and all(
            np.array_equal(getattr(self, n), getattr(other, n)) for n in names
        )


class _Codec:
    """Preallocated buffer + CRC tables for one struct type."""

    def __init__(self, dtype: np.dtype, name: str) -> None:
        self.name = name
        self.dtype = dtype
        self.buf = np.zeros(1, dtype=dtype)  # (1,) struct reused for every pack
        self.crc = FixedLengthCrc32(dtype.itemsize - 4)

    def finish(self) -> bytes:
        self.buf["head"] = HEAD
        self.buf["level_flag"] = LEVEL_LOW
        self.buf["reserved"] = 0
        raw = self.buf.view(np.uint8)  # (itemsize,)
        self.buf["crc"] = self.crc(raw[:-4])
        return self.buf.tobytes()

    def open(self, data: bytes | bytearray | memoryview) -> np.void:
        try:
            raw = np.frombuffer(data, dtype=np.uint8)
        except (TypeError, ValueError) as exc:
            raise LengthError(f"{self.name}: not a byte buffer ({exc})") from exc
        if raw.size != self.dtype.itemsize:
            raise LengthError(f"{self.name}: expected {self.dtype.itemsize} bytes, got {raw.size}")
        rec = raw.view(self.dtype)[0]
        if tuple(rec["head"]) != HEAD or rec["level_flag"] != LEVEL_LOW:
            raise LengthError(f"{self.name}: bad header {bytes(raw[:3]).hex()}")
        expected = self.crc(raw[:-4])
        if int(rec["crc"]) != expected:
            raise ChecksumError(f"{self.name}: crc 0x{int(rec['crc']):08X} != 0x{expected:08X}")
        return rec


_LOWCMD = _Codec(LOWCMD_DTYPE, "LowCmd")
_LOWSTATE = _Codec(LOWSTATE_DTYPE, "LowState")


def _finite(name: str, *arrays: np.ndarray) -> None:
    for arr in arrays:
        if not np.all(np.isfinite(arr)):
            raise RangeError(f"{name}: non-finite value in {np.flatnonzero(~np.isfinite(arr)).tolist()}")


def pack_lowcmd(cmd: LowCmd) -> bytes:
    _finite("LowCmd", cmd.q_rad, cmd.dq_radps, cmd.tau_nm, cmd.kp, cmd.kd)
    buf = _LOWCMD.buf
    buf["tick"] = cmd.tick & 0xFFFFFFFF
    motor = buf["motor"]
    motor["mode"] = cmd.mode
    motor["q"] = cmd.q_rad
    motor["dq"] = cmd.dq_radps
    motor["tau"] = cmd.tau_nm
    motor["kp"] = cmd.kp
    motor["kd"] = cmd.kd
    return _LOWCMD.finish()


def unpack_lowcmd(data: bytes | bytearray | memoryview) -> LowCmd:
    rec = _LOWCMD.open(data)
    motor = rec["motor"]
    if not np.isin(motor["mode"], _MOTOR_MODES).all():
        raise RangeError(f"LowCmd: motor mode must be one of {_MOTOR_MODES}")
    cmd = LowCmd(
        int(rec["tick"]), motor["mode"], motor["q"], motor["dq"], motor["tau"], motor["kp"], motor["kd"]
    )
    _finite("LowCmd", cmd.q_rad, cmd.dq_radps, cmd.tau_nm, cmd.kp, cmd.kd)
    return cmd


def pack_lowstate(state: LowState) -> bytes:
    buf = _LOWSTATE.buf
    buf["tick"] = state.tick & 0xFFFFFFFF
    buf["quaternion"] = state.quaternion_wxyz
    buf["gyroscope"] = state.gyro_radps
    buf["accelerometer"] = state.accel_mps2
    motor = buf["motor"]
    motor["mode"] = state.motor_mode
    motor["q"] = state.q_rad
    motor["dq"] = state.dq_radps
    motor["tau_est"] = state.tau_est_nm
    buf["foot_force"] = state.foot_force_n
    return _LOWSTATE.finish()


def unpack_lowstate(data: bytes | bytearray | memoryview) -> LowState:
    rec = _LOWSTATE.open(data)
    motor = rec["motor"]
    return LowState(
        int(rec["tick"]),
        rec["quaternion"],
        rec["gyroscope"],
        rec["accelerometer"],
        motor["mode"],
        motor["q"],
        motor["dq"],
        motor["tau_est"],
        rec["foot_force"],
    )
