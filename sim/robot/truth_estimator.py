"""The sim's odometry channel as the gait's state estimator: ground-truth base velocity and height.

A real Go2 gets these from its onboard estimator (leg kinematics + IMU); here
the sim hands over the truth, the way a motion-capture or estimator topic
would. Everything else the gait uses comes from LowState.
"""

from __future__ import annotations

import numpy as np

from firmware_bridge.gait.estimate import BaseEstimate
from firmware_bridge.protocol.lowlevel_structs import LowState
from sim.robot.world import Go2World


class TruthBaseEstimator:
    """Implements `firmware_bridge.gait.estimate.BaseEstimator`."""

    def __init__(self, world: Go2World) -> None:
        self.world = world

    def estimate(self, lowstate: LowState) -> BaseEstimate:
        w = self.world
        return BaseEstimate(vel_body_mps=np.array(w.base_vel_body_mps()), height_m=float(w.base_pos_m()[2]))
