"""One firmware control period: link -> node -> gait (or damped stand) -> LowLevel."""

from __future__ import annotations

import numpy as np

from firmware_bridge.firmware.link import FirmwareLink
from firmware_bridge.firmware.lowlevel import (
    DEFAULT_STAND,
    GO2_STAND_Q_RAD,
    DampedStandConfig,
    LowLevel,
    damped_stand_lowcmd,
)
from firmware_bridge.gait.base import Gait
from firmware_bridge.protocol.lowlevel_structs import LowCmd
from firmware_bridge.protocol.messages import Mode, Odometry, VelocityCommand


class FirmwareRuntime:
    """What runs on the robot (or against the sim) every low-level period."""

    def __init__(
        self,
        link: FirmwareLink,
        gait: Gait,
        lowlevel: LowLevel,
        q_stand_rad: np.ndarray = GO2_STAND_Q_RAD,
        stand: DampedStandConfig = DEFAULT_STAND,
    ) -> None:
        self.link = link
        self.gait = gait
        self.lowlevel = lowlevel
        self._q_stand_rad = q_stand_rad
        self._stand = stand
        self.last_lowcmd: LowCmd | None = None

    def step(self, odom: Odometry, t_ns: int | None = None) -> VelocityCommand:
        out = self.link.service(odom, t_ns)
        state = self.lowlevel.read_lowstate()
        if out.mode == Mode.STAND:
            cmd = damped_stand_lowcmd(state.tick, self._q_stand_rad, self._stand)
        else:
            cmd = self.gait.step(out, state)
        self.lowlevel.send_lowcmd(cmd)
        self.last_lowcmd = cmd
        return out
