"""Car-like command -> legged-robot velocity command."""

from __future__ import annotations

import math


def carlike_to_velocity(speed_mps: float, steer_rad: float, wheelbase_m: float) -> tuple[float, float]:
    """(u_s, u_phi) of a car with wheelbase L -> (vx_mps, yaw_rate_rps) = (u_s, u_s tan(u_phi) / L)."""
    return speed_mps, speed_mps * math.tan(steer_rad) / wheelbase_m
