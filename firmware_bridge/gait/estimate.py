"""What the gait needs beyond LowState: the base's velocity and height (a state estimator's output).

On a real Go2 this comes from the robot's state estimator (leg kinematics +
IMU); against the sim it may come from the sim's odometry channel
(`sim.robot.truth_estimator.TruthBaseEstimator`), which is how the gait bench runs
by default. `LegOdometryEstimator` is such an estimator from LowState alone.
The gait only ever sees a `BaseEstimate`, through this protocol.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError
from firmware_bridge.gait.kinematics import GO2_LEGS, LegGeometry, LegKinematics, cross_rows
from firmware_bridge.protocol.lowlevel_structs import LowState


@dataclass(frozen=True, slots=True)
class BaseEstimate:
    vel_body_mps: np.ndarray  # (3,) base-origin linear velocity in the base frame (x fwd, y left, z up)
    height_m: float  # base origin above the ground


class BaseEstimator(Protocol):
    def estimate(self, lowstate: LowState) -> BaseEstimate:
        """The estimate that goes with `lowstate` (same instant)."""
        ...


def quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) body -> world of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(v) for v in q_wxyz)
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n if n > 0.0 else 0.0
    return np.array(
        [
            [1.0 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
            [s * (x * y + w * z), 1.0 - s * (x * x + z * z), s * (y * z - w * x)],
            [s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class LegOdometryConfig(FrozenConfig):
    control_dt_s: float = 0.002
    contact_force_n: float = 12.0  # a foot pressing harder than this counts as planted (weighted by force^2)
    sink_m: float = 0.018  # soft contact: the base sits this much below the kinematic height
    velocity_blend: float = 0.08  # per period: weight of the leg-kinematic velocity against the IMU-propagated one
    height_blend: float = 0.02
    initial_height_m: float = 0.27

    def __post_init__(self) -> None:
        require_positive(
            "LegOdometryConfig",
            control_dt_s=self.control_dt_s,
            contact_force_n=self.contact_force_n,
            velocity_blend=self.velocity_blend,
            height_blend=self.height_blend,
        )
        if self.velocity_blend > 1.0 or self.height_blend > 1.0:
            raise ConfigError("LegOdometryConfig: blends must be <= 1")


class LegOdometryEstimator:
    """A `BaseEstimator` from LowState alone: planted feet (foot force) + leg kinematics + IMU.

    Each planted foot says the base moves at -(J dq + w x p + w_leg x d) (its contact point is at rest;
    d: foot centre -> contact, the sphere rolls); their force-weighted mean corrects a velocity
    propagated with the accelerometer. Height: planted feet below the base on flat ground.
    Call `estimate` once per control period, in order (it integrates).
    """

    def __init__(self, config: LegOdometryConfig | None = None, legs: LegGeometry = GO2_LEGS) -> None:
        self.config = config or LegOdometryConfig()
        self.kin = LegKinematics(legs)
        self._radius_m = legs.foot_radius_m
        self._vel_b = np.zeros(3)  # (3,)
        self._height_m = self.config.initial_height_m
        self._y_axis = np.array([0.0, 1.0, 0.0])

    def estimate(self, lowstate: LowState) -> BaseEstimate:
        c = self.config
        rot = quat_to_matrix(lowstate.quaternion_wxyz)  # (3, 3) body -> world
        w = lowstate.gyro_radps.astype(float)  # (3,)
        q = lowstate.q_rad[:12].reshape(4, 3).astype(float)  # (4, 3)
        dq = lowstate.dq_radps[:12].reshape(4, 3).astype(float)
        foot, jac = self.kin.forward(q)  # (4, 3), (4, 3, 3)
        # IMU: specific force (body) -> acceleration in the body frame, then dv/dt = a - w x v
        accel_b = lowstate.accel_mps2.astype(float) + rot[2] * -9.81  # rot.T @ (0, 0, -g)
        v = self._vel_b
        v_pred = v + c.control_dt_s * (accel_b - cross_rows(w, v[None, :])[0])
        self._height_m += c.control_dt_s * float(rot[2] @ v)  # climb rate, then corrected by the legs
        force = lowstate.foot_force_n.astype(float)  # (4,)
        planted = force > c.contact_force_n
        if planted.any():
            # leg angular velocity (body frame): base + hip about x + (thigh + calf) about the rotated y axis
            s1, c1 = np.sin(q[:, 0]), np.cos(q[:, 0])
            w_leg = np.tile(w, (4, 1))  # (4, 3)
            w_leg[:, 0] += dq[:, 0]
            knee_rate = dq[:, 1] + dq[:, 2]
            w_leg[:, 1] += c1 * knee_rate
            w_leg[:, 2] += s1 * knee_rate
            d = rot[2] * -self._radius_m  # (3,) foot centre -> contact, body frame
            v_feet = (jac @ dq[:, :, None])[:, :, 0] + cross_rows(w, foot) - cross_rows(d, w_leg)  # (4, 3)
            weight = np.where(planted, force * force, 0.0)  # touchdown / lift-off transients count little
            v_kin = -(weight @ v_feet) / weight.sum()
            self._vel_b = v_pred + c.velocity_blend * (v_kin - v_pred)
            heights = -(foot @ rot[2]) + self._radius_m - c.sink_m  # (4,) base above each contact
            h_kin = float(weight @ heights / weight.sum())
            self._height_m += c.height_blend * (h_kin - self._height_m)
        else:
            self._vel_b = v_pred
        return BaseEstimate(vel_body_mps=self._vel_b.copy(), height_m=self._height_m)
