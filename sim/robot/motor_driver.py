"""Simulated motor drivers: what the Go2's 12 motor controllers do with LowCmd bytes.

Each driver keeps the latest valid command and, at every physics step, applies

    tau = kp (q_des - q) + kd (dq_des - dq) + tau_ff      (servo mode; off: 0)

Received bytes are checked like hardware would: a wrong length, header or
CRC-32, a non-finite value or an unknown motor mode -> the frame is ignored
and counted, the previous command stays. Watchdog: when no valid LowCmd has
arrived for `watchdog_s` (or none ever), the drivers fall back to pure
damping (kp = 0, kd = `damping_kd`, no feed-forward), so a robot whose
controller died sinks slowly instead of holding the last torque.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ChecksumError, FrameError
from firmware_bridge.protocol.lowlevel_structs import MOTOR_MODE_OFF, MOTOR_MODE_SERVO, N_MOTORS, unpack_lowcmd


@dataclass(frozen=True)
class MotorDriverConfig(FrozenConfig):
    watchdog_s: float = 0.5
    damping_kd: float = 3.0  # Nm s/rad once the watchdog has tripped

    def __post_init__(self) -> None:
        require_positive("MotorDriverConfig", watchdog_s=self.watchdog_s, damping_kd=self.damping_kd)


@dataclass
class DriverCounters:
    accepted: int = 0
    bad_crc: int = 0
    bad_frame: int = 0  # length, header, range
    watchdog_trips: int = 0


class MotorDrivers:
    def __init__(self, config: MotorDriverConfig | None = None) -> None:
        self.config = config or MotorDriverConfig()
        self.counters = DriverCounters()
        self.q_des = np.zeros(N_MOTORS)  # (12,) slot order
        self.dq_des = np.zeros(N_MOTORS)
        self.tau_ff = np.zeros(N_MOTORS)
        self.kp = np.zeros(N_MOTORS)
        self.kd = np.zeros(N_MOTORS)
        self.servo = np.zeros(N_MOTORS, dtype=bool)
        self.last_tick = -1
        self._last_rx_s: float | None = None
        self._damping = True

    @property
    def damping(self) -> bool:
        """True while the watchdog holds the motors in pure damping."""
        return self._damping

    def receive(self, data: bytes, t_s: float) -> bool:
        """Take one LowCmd off the wire at time `t_s`; returns False (and keeps the old command) if rejected."""
        try:
            cmd = unpack_lowcmd(data)
        except ChecksumError:
            self.counters.bad_crc += 1
            return False
        except FrameError:
            self.counters.bad_frame += 1
            return False
        mode = cmd.mode[:N_MOTORS]
        self.servo[:] = mode == MOTOR_MODE_SERVO
        off = mode == MOTOR_MODE_OFF
        self.q_des[:] = cmd.q_rad[:N_MOTORS]
        self.dq_des[:] = cmd.dq_radps[:N_MOTORS]
        self.tau_ff[:] = np.where(off, 0.0, cmd.tau_nm[:N_MOTORS])
        self.kp[:] = np.where(off, 0.0, cmd.kp[:N_MOTORS])
        self.kd[:] = np.where(off, 0.0, cmd.kd[:N_MOTORS])
        self.last_tick = cmd.tick
        self._last_rx_s = t_s
        self._damping = False
        self.counters.accepted += 1
        return True

    def torque(self, q_rad: np.ndarray, dq_radps: np.ndarray, t_s: float) -> np.ndarray:
        """Motor torques (12,) for measured `q_rad`, `dq_radps` (12,) at time `t_s`."""
        if not self._damping and (self._last_rx_s is None or t_s - self._last_rx_s >= self.config.watchdog_s):
            self._damping = True
            self.counters.watchdog_trips += 1
        if self._damping:
            return -self.config.damping_kd * dq_radps
        return self.kp * (self.q_des - q_rad) + self.kd * (self.dq_des - dq_radps) + self.tau_ff

    def motor_mode(self) -> np.ndarray:
        """Per-motor mode for LowState (12,): servo while commanded, off under the watchdog."""
        if self._damping:
            return np.zeros(N_MOTORS, dtype=np.uint8)
        return np.where(self.servo, MOTOR_MODE_SERVO, MOTOR_MODE_OFF).astype(np.uint8)
