"""The gait controller seam: VelocityCommand + LowState -> LowCmd.

Implementations:
    StandGait                 holds the damped stand whatever it is asked (always safe)
    gait.trot.TrotGait        the Go2 trot (foot placement, leg IK, stance forces), which
                              also needs a base-velocity estimate (gait.estimate.BaseEstimator)
Building blocks of the trot: gait.kinematics (leg FK/IK/Jacobians), gait.balance
(stance-force distribution), gait.estimate (what the state estimator provides).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from firmware_bridge.firmware.lowlevel import DEFAULT_STAND, GO2_STAND_Q_RAD, DampedStandConfig, damped_stand_lowcmd
from firmware_bridge.protocol.lowlevel_structs import LowCmd, LowState
from firmware_bridge.protocol.messages import VelocityCommand


class Gait(ABC):
    @abstractmethod
    def step(self, command: VelocityCommand, lowstate: LowState) -> LowCmd:
        """One low-level period (500 Hz on a Go2): motor targets for `command` given the robot's state.

        Called in modes DRIVE (track vx, yaw rate) and STOP (vx = yaw rate = 0: step to a halt);
        in STAND the runtime sends the damped stand instead.
        """


class StandGait(Gait):
    def __init__(self, q_stand_rad: np.ndarray = GO2_STAND_Q_RAD, config: DampedStandConfig = DEFAULT_STAND):
        self._q_stand_rad = q_stand_rad
        self._config = config

    def step(self, command: VelocityCommand, lowstate: LowState) -> LowCmd:
        return damped_stand_lowcmd(lowstate.tick, self._q_stand_rad, self._config)
