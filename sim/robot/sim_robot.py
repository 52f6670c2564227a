"""The simulated robot as a whole: world + motor drivers + the firmware that runs on it.

    robot = SimRobot(Go2World())          # DirectLink by default; the closed loop passes a CAN link
    robot.link.heartbeat(t); robot.link.command(vx, yaw, t)   # (DirectLink) what the host sends
    out = robot.tick()                    # one 500 Hz period: node -> gait -> LowCmd bytes -> physics

The firmware part is exactly `firmware_bridge`: FirmwareNode (failsafe, rate
limits), FirmwareRuntime (damped stand in STAND, the gait otherwise) and
TrotGait; the sim only supplies the LowLevel, the odometry channel and time.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from firmware_bridge.clock import SimClock, s_to_ns
from firmware_bridge.errors import ConfigError, TransportError
from firmware_bridge.firmware.link import FirmwareLink
from firmware_bridge.firmware.node import FirmwareConfig, FirmwareNode
from firmware_bridge.firmware.runtime import FirmwareRuntime
from firmware_bridge.gait.estimate import LegOdometryEstimator
from firmware_bridge.gait.trot import TrotConfig, TrotGait
from firmware_bridge.protocol.messages import VelocityCommand
from sim.robot.direct_link import DirectLink
from sim.robot.lowlevel import CONTROL_DT_S, SimLowLevel
from sim.robot.motor_driver import MotorDriverConfig
from sim.robot.truth_estimator import TruthBaseEstimator
from sim.robot.world import Go2World

ESTIMATORS = ("truth", "legs")


class SimRobot:
    def __init__(
        self,
        world: Go2World,
        link_factory: Callable[[FirmwareNode], FirmwareLink] = DirectLink,
        firmware: FirmwareConfig | None = None,
        trot: TrotConfig | None = None,
        drivers: MotorDriverConfig | None = None,
        estimator: str = "truth",
    ) -> None:
        self.world = world
        self.clock = SimClock()
        self.node = FirmwareNode(firmware, self.clock)
        self.link = link_factory(self.node)
        self.lowlevel = SimLowLevel(world, drivers, CONTROL_DT_S)
        if estimator not in ESTIMATORS:
            raise ConfigError(f"SimRobot: estimator must be one of {ESTIMATORS}, got {estimator!r}")
        # "truth": the sim's odometry channel; "legs": the firmware's own, from LowState alone
        self.estimator = TruthBaseEstimator(world) if estimator == "truth" else LegOdometryEstimator()
        self.gait = TrotGait(self.estimator, trot)
        self.runtime = FirmwareRuntime(self.link, self.gait, self.lowlevel)
        self._dt_ns = s_to_ns(CONTROL_DT_S)

    @property
    def t_ns(self) -> int:
        return self.clock.now_ns()

    @property
    def dt_ns(self) -> int:
        """One firmware control period (2 ms)."""
        return self._dt_ns

    def tick(self) -> VelocityCommand:
        """One control period; the clock moves on by 2 ms afterwards."""
        out = self.runtime.step(self.world.odometry(), self.clock.now_ns())
        self.lowlevel.step_control()
        self.clock.advance(self._dt_ns)
        return out

    def recover(self) -> None:
        """After a fall: put the robot back at the home pose where it lies; the gait starts over."""
        w = self.world
        x, y = w.base_pos_m()[0:2]
        w.rehome(float(x), float(y), w.base_yaw_rad())
        self.gait.reset(self.lowlevel.read_lowstate())


def sync_host(host, link: FirmwareLink, timeout_s: float = 2.0) -> None:
    """Wait until the host's receive thread has taken every frame the firmware link has sent (2 state frames
    per state period plus the heartbeats), so a lockstep loop's host sees the robot as it is now."""
    sent = 2 * link.counters.states_sent + link.counters.heartbeats_sent
    deadline = time.monotonic() + timeout_s
    while host.stats().frames_received < sent:
        if time.monotonic() > deadline:
            raise TransportError(f"host received {host.stats().frames_received} of {sent} firmware frames")
        time.sleep(0.0001)
