"""The robot's low-level interface: what the firmware drives and what a sim or robot implements.

`LowLevel` is the seam between firmware and hardware: the MuJoCo sim
implements it (issue: MuJoCo Go2), a real robot driver could too. Commands
and states are the Unitree-style structs of `protocol.lowlevel_structs`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.protocol.lowlevel_structs import MOTOR_MODE_SERVO, N_MOTOR_SLOTS, N_MOTORS, LowCmd, LowState

# Go2 standing joint angles per leg (hip, thigh, calf), in slot order FR, FL, RR, RL.
GO2_STAND_Q_RAD = np.tile(np.array([0.0, 0.67, -1.3], dtype=np.float32), 4)  # (12,)


class LowLevel(ABC):
    """Motors and sensors: send one LowCmd, read the latest LowState."""

    @abstractmethod
    def send_lowcmd(self, cmd: LowCmd) -> None:
        """Apply `cmd` to the motors (returns without waiting for the next control period)."""

    @abstractmethod
    def read_lowstate(self) -> LowState:
        """The newest state sample."""


@dataclass(frozen=True)
class DampedStandConfig(FrozenConfig):
    """Soft position hold of the stand pose: stiff enough to stand, damped enough not to bounce."""

    kp: float = 40.0  # Nm/rad
    kd: float = 5.0  # Nm s/rad

    def __post_init__(self) -> None:
        require_positive("DampedStandConfig", kp=self.kp, kd=self.kd)


DEFAULT_STAND = DampedStandConfig()


def _pad(values: np.ndarray) -> np.ndarray:
    out = np.zeros(N_MOTOR_SLOTS, dtype=np.float32)  # (20,)
    out[:N_MOTORS] = values
    return out


def damped_stand_lowcmd(
    tick: int = 0,
    q_stand_rad: np.ndarray = GO2_STAND_Q_RAD,
    config: DampedStandConfig = DEFAULT_STAND,
) -> LowCmd:
    """LowCmd that holds the 12 used motors at `q_stand_rad` (12,) with soft PD, zero velocity and torque."""
    q_stand_rad = np.asarray(q_stand_rad, dtype=np.float32)
    if q_stand_rad.shape != (N_MOTORS,):
        raise ValueError(f"q_stand_rad must have shape ({N_MOTORS},), got {q_stand_rad.shape}")
    mode = np.zeros(N_MOTOR_SLOTS, dtype=np.uint8)
    mode[:N_MOTORS] = MOTOR_MODE_SERVO
    return LowCmd(
        tick=tick,
        mode=mode,
        q_rad=_pad(q_stand_rad),
        kp=_pad(np.full(N_MOTORS, config.kp)),
        kd=_pad(np.full(N_MOTORS, config.kd)),
    )


def damping_lowcmd(tick: int = 0, kd: float = 5.0) -> LowCmd:
    """Pure damping (kp = 0): the robot sinks slowly to the ground; the last resort."""
    mode = np.zeros(N_MOTOR_SLOTS, dtype=np.uint8)
    mode[:N_MOTORS] = MOTOR_MODE_SERVO
    return LowCmd(tick=tick, mode=mode, kd=_pad(np.full(N_MOTORS, kd)))
