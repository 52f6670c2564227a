"""Go2 leg kinematics for the gait: forward kinematics, Jacobians and analytic inverse kinematics.

All four legs at once, in motor-slot order FR, FL, RR, RL; joints per leg hip
(abduction, about body x), thigh and calf (both about the leg's y axis). Foot
positions are the centre of the foot sphere in the base (body) frame, x forward,
y left, z up. A larger thigh angle swings the foot backward; the calf angle is
negative (the knee bends backward).

    p_foot = hip + Rx(q_hip) [ (0, d, 0) + Ry(q_thigh) ((0, 0, -l_thigh) + Ry(q_calf) foot_offset) ]

with d = +-thigh_offset (left +, right -). The calf's foot offset (-0.002, 0,
-0.213) is folded into an effective length and angle offset, so the inverse is
exact. These are facts of the robot (menagerie go2.xml), which the firmware
of a real Go2 also carries; the sim's tests check them against MuJoCo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_bridge.config import FrozenConfig, require_positive

# Slot-order leg signs: front/rear along x, left/right along y.
LEG_X_SIGN = np.array([1.0, 1.0, -1.0, -1.0])  # (4,) FR, FL, RR, RL
LEG_Y_SIGN = np.array([-1.0, 1.0, -1.0, 1.0])  # (4,)


@dataclass(frozen=True)
class LegGeometry(FrozenConfig):
    hip_x_m: float = 0.1934  # base origin -> hip joint, |x|
    hip_y_m: float = 0.0465  # base origin -> hip joint, |y|
    thigh_offset_m: float = 0.0955  # hip joint -> thigh joint, |y|
    thigh_length_m: float = 0.213
    calf_foot_x_m: float = -0.002  # foot centre in the calf frame
    calf_foot_z_m: float = -0.213
    foot_radius_m: float = 0.022
    hip_range_rad: tuple[float, float] = (-1.0472, 1.0472)
    front_thigh_range_rad: tuple[float, float] = (-1.5708, 3.4907)
    rear_thigh_range_rad: tuple[float, float] = (-0.5236, 4.5379)
    calf_range_rad: tuple[float, float] = (-2.7227, -0.83776)

    def __post_init__(self) -> None:
        require_positive(
            "LegGeometry",
            hip_x_m=self.hip_x_m,
            hip_y_m=self.hip_y_m,
            thigh_offset_m=self.thigh_offset_m,
            thigh_length_m=self.thigh_length_m,
            foot_radius_m=self.foot_radius_m,
        )


GO2_LEGS = LegGeometry()


class LegKinematics:
    """Vectorised FK / Jacobian / IK for four legs; constants precomputed once."""

    def __init__(self, geometry: LegGeometry = GO2_LEGS) -> None:
        g = geometry
        self.geometry = g
        self.hip_body_m = np.stack(
            [LEG_X_SIGN * g.hip_x_m, LEG_Y_SIGN * g.hip_y_m, np.zeros(4)], axis=1
        )  # (4, 3) hip joint in the base frame
        self.offset_m = LEG_Y_SIGN * g.thigh_offset_m  # (4,) signed d
        # the point straight below the thigh joint: where a foot stands by default
        self.shoulder_body_m = self.hip_body_m + np.stack([np.zeros(4), self.offset_m, np.zeros(4)], axis=1)  # (4, 3)
        self.l1_m = g.thigh_length_m
        self.l2_m = math.hypot(g.calf_foot_x_m, g.calf_foot_z_m)
        self.calf_offset_rad = math.atan2(-g.calf_foot_x_m, -g.calf_foot_z_m)
        thigh = np.array(
            [g.front_thigh_range_rad, g.front_thigh_range_rad, g.rear_thigh_range_rad, g.rear_thigh_range_rad]
        )  # (4, 2)
        self.q_min_rad = np.stack(
            [np.full(4, g.hip_range_rad[0]), thigh[:, 0], np.full(4, g.calf_range_rad[0])], axis=1
        )  # (4, 3)
        self.q_max_rad = np.stack(
            [np.full(4, g.hip_range_rad[1]), thigh[:, 1], np.full(4, g.calf_range_rad[1])], axis=1
        )  # (4, 3)

    def forward(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Foot positions (4, 3) and Jacobians d p_foot / d q (4, 3, 3) for joint angles `q_rad` (4, 3)."""
        q1, q2 = q_rad[:, 0], q_rad[:, 1]
        q23 = q2 + q_rad[:, 2] + self.calf_offset_rad
        s1, c1 = np.sin(q1), np.cos(q1)
        s2, c2 = np.sin(q2), np.cos(q2)
        s23, c23 = np.sin(q23), np.cos(q23)
        vx = -self.l1_m * s2 - self.l2_m * s23  # (4,) sagittal foot offset from the thigh joint
        vz = -self.l1_m * c2 - self.l2_m * c23
        d = self.offset_m
        rel_y = c1 * d - s1 * vz
        rel_z = s1 * d + c1 * vz
        pos = np.empty((4, 3))
        pos[:, 0] = self.hip_body_m[:, 0] + vx
        pos[:, 1] = self.hip_body_m[:, 1] + rel_y
        pos[:, 2] = rel_z
        jac = np.empty((4, 3, 3))
        jac[:, 0, 0] = 0.0
        jac[:, 1, 0] = -rel_z
        jac[:, 2, 0] = rel_y
        jac[:, 0, 1] = vz
        jac[:, 1, 1] = s1 * vx
        jac[:, 2, 1] = -c1 * vx
        l2c, l2s = self.l2_m * c23, self.l2_m * s23
        jac[:, 0, 2] = -l2c
        jac[:, 1, 2] = -s1 * l2s
        jac[:, 2, 2] = c1 * l2s
        return pos, jac

    def inverse(self, foot_body_m: np.ndarray) -> np.ndarray:
        """Joint angles (4, 3) that put the feet at `foot_body_m` (4, 3); unreachable targets are clipped
        to the nearest reachable leg length, then angles to the joint ranges."""
        rel = foot_body_m - self.hip_body_m  # (4, 3)
        x, y, z = rel[:, 0], rel[:, 1], rel[:, 2]
        d = self.offset_m
        leg = np.sqrt(np.maximum(y * y + z * z - d * d, 1e-6))  # (4,) length in the leg plane
        q1 = np.arctan2(y * leg + z * d, y * d - z * leg)
        l1, l2 = self.l1_m, self.l2_m
        cos_knee = (x * x + leg * leg - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        knee = -np.arccos(np.minimum(np.maximum(cos_knee, -1.0), 0.9999))  # the knee always bends backward
        a = l1 + l2 * np.cos(knee)
        b = l2 * np.sin(knee)
        q2 = np.arctan2(-x, leg) - np.arctan2(b, a)
        q = np.stack([q1, q2, knee - self.calf_offset_rad], axis=1)  # (4, 3)
        return np.minimum(np.maximum(q, self.q_min_rad), self.q_max_rad)


def cross_rows(w: np.ndarray, r: np.ndarray) -> np.ndarray:
    """w x r for one vector w (3,) and rows r (n, 3), as one small matmul (np.cross is slow for this)."""
    wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
    skew_t = np.array([[0.0, wz, -wy], [-wz, 0.0, wx], [wy, -wx, 0.0]])  # (3, 3) = skew(w)^T
    return r @ skew_t
