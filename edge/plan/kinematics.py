"""Car-like kinematics for GVO (Wilkie, van den Berg, Manocha, IROS 2009).

Controls u = (u_s, u_phi): speed and steering angle of a car with wheelbase L.
Held for a time t from the robot frame's origin, heading +x, the robot drives
an arc of curvature tan(u_phi) / L:

    R(t, u) = ( L sin(u_s tan(u_phi) t / L) / tan(u_phi),
                L (1 - cos(u_s tan(u_phi) t / L)) / tan(u_phi) ),   heading u_s tan(u_phi) t / L.

With a = u_s tan(u_phi) t / L (the heading change) and s = u_s t (the arc
length) this is s * (sin(a) / a, (1 - cos a) / a) = s * (sinc(a/pi),
sin(a/2) sinc(a/(2 pi))), which has no division and is exact in the
straight-line limit u_phi -> 0 (np.sinc(0) == 1).

The car model adds the limits the planner knows: speed moves toward its
command at most `accel_max_mps2` up and `brake_max_mps2` down, steering at
most `steer_rate_max_radps`; each integration step drives the closed-form arc
at the step's mean speed and steering. `car_step` (the simulated robot) and
`Rollout` (the planner) share these formulas, so the planner predicts the
simulated robot to ~1e-6 m (the rollout runs in float32).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.plan.config import CarConfig


@dataclass(frozen=True)
class RobotState:
    """Pose and actuator state in the odometry frame at time stamp_s."""

    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float
    steer_rad: float
    stamp_s: float = 0.0

    def is_finite(self) -> bool:
        return all(
            math.isfinite(v)
            for v in (self.x_m, self.y_m, self.heading_rad, self.speed_mps, self.steer_rad, self.stamp_s)
        )


def arc_displacement(
    speed_mps: np.ndarray | float, steer_rad: np.ndarray | float, t_s: np.ndarray | float, wheelbase_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form displacement under constant controls, in the start frame (broadcasts).

    Returns (dx_m, dy_m, dheading_rad): forward, leftward and heading change after t_s.
    """
    arc_m = np.multiply(speed_mps, t_s)
    turn_rad = arc_m * np.tan(steer_rad) / wheelbase_m
    dx_m = arc_m * np.sinc(turn_rad / np.pi)
    dy_m = arc_m * np.sin(0.5 * turn_rad) * np.sinc(turn_rad / (2.0 * np.pi))
    return dx_m, dy_m, turn_rad


def ramp(value: np.ndarray, target: np.ndarray, rate_up: float, rate_down: float, t_s: np.ndarray) -> np.ndarray:
    """A first-order rate-limited approach: value after t_s moving toward target (broadcasts)."""
    rising = np.minimum(target, value + rate_up * t_s)
    falling = np.maximum(target, value - rate_down * t_s)
    return np.where(target >= value, rising, falling)


def clamp_command(car: CarConfig, speed_mps, steer_rad):
    """The firmware's limits: speed in [0, v_max], steering in [-phi_max, phi_max]."""
    return np.clip(speed_mps, 0.0, car.speed_max_mps), np.clip(steer_rad, -car.steer_max_rad, car.steer_max_rad)


def car_step(state: RobotState, speed_cmd_mps: float, steer_cmd_rad: float, dt_s: float, car: CarConfig) -> RobotState:
    """One integration step of the rate-limited car model (the simulated robot)."""
    speed_cmd, steer_cmd = clamp_command(car, speed_cmd_mps, steer_cmd_rad)
    v0, phi0 = state.speed_mps, state.steer_rad
    v1 = float(ramp(np.float64(v0), speed_cmd, car.accel_max_mps2, car.brake_max_mps2, dt_s))
    phi1 = float(ramp(np.float64(phi0), steer_cmd, car.steer_rate_max_radps, car.steer_rate_max_radps, dt_s))
    dx, dy, dh = arc_displacement(0.5 * (v0 + v1), 0.5 * (phi0 + phi1), dt_s, car.wheelbase_m)
    c, s = math.cos(state.heading_rad), math.sin(state.heading_rad)
    return RobotState(
        x_m=state.x_m + c * float(dx) - s * float(dy),
        y_m=state.y_m + s * float(dx) + c * float(dy),
        heading_rad=math.remainder(state.heading_rad + float(dh), 2.0 * math.pi),
        speed_mps=v1,
        steer_rad=phi1,
        stamp_s=state.stamp_s + dt_s,
    )


class Rollout:
    """Trajectories of K held commands from one state, sampled every dt_s (the planner's model).

    Integrates `substeps` car steps per sample, vectorised over time and
    controls, with the formulas of `car_step`. Each step's closed-form arc is
    applied as its chord, the same displacement written without a rotation:
    an arc of length s turning by a has chord s * sinc(a / (2 pi)) along the
    heading at the arc's middle. Running sums are products with a triangular
    matrix (BLAS), the arithmetic float32 (positions to ~1e-6 m).
    """

    def __init__(self, car: CarConfig, dt_s: float, n_steps: int, substeps: int) -> None:
        self.car = car
        self.dt_s = float(dt_s)
        self.n_steps = int(n_steps)
        self.substeps = int(substeps)
        n = self.n_steps * self.substeps
        h_s = self.dt_s / self.substeps
        self._h_s = h_s
        self._t_s = (np.arange(n + 1, dtype=np.float32) * h_s)[:, None]  # (n+1, 1)
        self._cum = np.tril(np.ones((n, n), dtype=np.float32))  # (n, n) running sum
        self._cum_sampled = np.ascontiguousarray(self._cum[self.substeps - 1 :: self.substeps])  # (S, n)
        # Largest half-turn of one step; below 0.5 rad a degree-8 series of sin(y)/y is exact to 3e-11.
        self._half_turn_max_rad = car.speed_max_mps * h_s * math.tan(car.steer_max_rad) / (2.0 * car.wheelbase_m)

    def _sinc_half(self, turn: np.ndarray) -> np.ndarray:
        """sin(turn / 2) / (turn / 2), exact at 0."""
        if self._half_turn_max_rad > 0.5:
            return np.sinc(turn * np.float32(0.5 / np.pi))
        y2 = turn * turn
        y2 *= np.float32(0.25)
        out = y2 * np.float32(1.0 / 362880.0)
        for coef in (-1.0 / 5040.0, 1.0 / 120.0, -1.0 / 6.0):
            out += np.float32(coef)
            out *= y2
        out += np.float32(1.0)
        return out

    def run(self, state: RobotState, speed_cmd_mps: np.ndarray, steer_cmd_rad: np.ndarray):
        """speed_cmd_mps, steer_cmd_rad: (K,). Returns positions relative to the robot's
        position (S+1, K, 2) float64 and headings (S+1, K) float64."""
        car = self.car
        speed_cmd, steer_cmd = clamp_command(car, np.asarray(speed_cmd_mps, np.float64), np.asarray(steer_cmd_rad))
        k = speed_cmd.size
        t_s = self._t_s
        speed = _ramp_from(state.speed_mps, speed_cmd, car.accel_max_mps2, car.brake_max_mps2, t_s)  # (n+1, K)
        steer = _ramp_from(state.steer_rad, steer_cmd, car.steer_rate_max_radps, car.steer_rate_max_radps, t_s)
        arc_m = (speed[1:] + speed[:-1]) * np.float32(0.5 * self._h_s)  # (n, K)
        turn = arc_m * np.tan(np.float32(0.5) * (steer[1:] + steer[:-1])) * np.float32(1.0 / car.wheelbase_m)
        heading_run = self._cum @ turn  # (n, K) heading change at the end of each step
        mid = heading_run - np.float32(0.5) * turn
        mid += np.float32(state.heading_rad)
        chord_m = arc_m * self._sinc_half(turn)  # (n, K)
        pos = np.zeros((self.n_steps + 1, k, 2))  # (S+1, K, 2)
        pos[1:, :, 0] = self._cum_sampled @ (chord_m * np.cos(mid))
        pos[1:, :, 1] = self._cum_sampled @ (chord_m * np.sin(mid))
        heading = np.empty((self.n_steps + 1, k))
        heading[0] = state.heading_rad
        heading[1:] = heading_run[self.substeps - 1 :: self.substeps]
        heading[1:] += state.heading_rad
        return pos, heading


def _ramp_from(value: float, target: np.ndarray, rate_up: float, rate_down: float, t_s: np.ndarray) -> np.ndarray:
    """`ramp` from one scalar start toward K targets at times t_s (n, 1): (n, K) float32."""
    delta = (target - value).astype(np.float32)  # (K,)
    rate = np.where(delta >= 0.0, rate_up, rate_down).astype(np.float32)  # (K,)
    return np.float32(value) + np.sign(delta) * np.minimum(np.abs(delta), rate * t_s)
