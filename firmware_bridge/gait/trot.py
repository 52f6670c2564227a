"""A diagonal trot for the Go2: (vx, yaw rate) -> LowCmd at 500 Hz, NumPy only.

Inputs each period: the node's `VelocityCommand`, the robot's `LowState`
(IMU orientation and rate, joint angles and rates, foot forces) and a
`BaseEstimate` (base velocity and height) from whichever `BaseEstimator` the
robot has (the sim's odometry channel, or `LegOdometryEstimator` on LowState).

Modes (`TrotGait.mode`), chosen on the first call and after any pause:
    BLEND  from a crouch (base below `standup_below_m`) or with unloaded feet:
           joint-space PD from wherever the joints are to the stand pose,
           stiffness ramped up; then STAND.
    STAND  all four feet in stance under force control, feet where they are:
           stands up from the home pose to `height_m`, stands still at zero
           command (velocity loop; once at rest, a spring to that spot).
    TROT   diagonal pairs FR+RL / FL+RR alternate, duty 0.5, schedule-based contact.
It trots when a command asks for motion, the base is pushed faster than
`push_speed_mps`, or a standing foot is far from under its hip; it returns to
STAND at a touchdown once the command is zero, both pairs have stepped and the
base has slowed down (the integrals leak while it brakes).

Stance legs: one body wrench (forward force from velocity error + integral +
feed-forward of the commanded acceleration and trotting drag; lateral the
centripetal force; height spring-damper + weight + a per-mode integral;
roll/pitch spring-damper; yaw rate + integral + turning drag), split over the
stance feet (`gait.balance`), tau = -J^T f. Swing legs: PD to the analytic IK
of a world-frame foot trajectory whose foothold is replanned every period
(hip at touchdown + v_cmd T_stance / 2 + k (v - v_cmd), Raibert style), so the
foot lands with zero ground speed. The joints' passive damping and friction
are fed forward along the expected joint rates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError
from firmware_bridge.gait.balance import BalanceConfig, ForceDistributor
from firmware_bridge.gait.base import Gait
from firmware_bridge.gait.estimate import BaseEstimator, quat_to_matrix
from firmware_bridge.gait.kinematics import GO2_LEGS, LegGeometry, LegKinematics, cross_rows
from firmware_bridge.protocol.lowlevel_structs import MOTOR_MODE_SERVO, N_MOTOR_SLOTS, N_MOTORS, LowCmd, LowState
from firmware_bridge.protocol.messages import VelocityCommand

GRAVITY_MPS2 = 9.81
PAIR_A = np.array([True, False, False, True])  # (4,) FR and RL swing in the first half period
PAIR_A.setflags(write=False)
PAIR_B = ~PAIR_A
PAIR_B.setflags(write=False)
NO_SWING = np.zeros(4, dtype=bool)
NO_SWING.setflags(write=False)


class GaitMode(IntEnum):
    BLEND = 0
    STAND = 1
    TROT = 2


@dataclass(frozen=True)
class TrotConfig(FrozenConfig):
    control_dt_s: float = 0.002
    period_s: float = 0.34  # one full trot cycle; each pair swings half of it
    height_m: float = 0.32  # base origin above the ground (the firmware damped stand settles here too)
    apex_m: float = 0.07  # swing foot height over its lift-off/touchdown line
    touchdown_z_m: float = 0.014  # foot-centre height aimed at (just below contact: radius 0.022)
    mass_kg: float = 15.206
    com_body_m: tuple[float, float, float] = (-0.002, 0.0, -0.022)  # whole-robot CoM, base frame, at the stand pose
    # stance wrench: force = m (kv e_v + ki int e_v); heading frame
    kv_xy_ps: float = 4.5
    kv_stand_ps: float = 6.0  # standing: a stiffer velocity loop (no integral) ...
    kp_hold_ps2: float = 10.0  # ... and, once at rest, a spring to where it came to rest
    hold_speed_mps: float = 0.03  # "at rest": the spot is taken when standing this slowly
    ki_xy_ps2: float = 5.0
    int_xy_max_m: float = 0.6
    ff_forward_n: float = 10.0  # trotting forward needs this much extra push (measured): ff tanh(vx / 0.2)
    ff_yaw_nms: float = 2.4  # turning: yaw torque per rad/s of commanded yaw rate (feet twisting)
    accel_ff: float = 1.0  # share of m * d(vx_cmd)/dt fed forward (the node ramps commands)
    accel_filter_s: float = 0.03
    idle_leak_s: float = 0.15  # with a zero command the integrals decay with this time constant
    kp_height_npm: float = 600.0
    kd_height_nspm: float = 60.0
    ki_height_npms: float = 1500.0  # integral, one per mode: the legs' own weight is not modelled
    int_height_max_n: float = 40.0
    kp_tilt_nmprad: float = 120.0
    kd_tilt_nmsprad: float = 8.0
    kp_yaw_nmsprad: float = 50.0
    ki_yaw_nmprad: float = 20.0
    int_yaw_max_rad: float = 0.5
    # swing legs and footholds
    swing_kp: float = 50.0  # Nm/rad
    swing_kd: float = 1.5  # Nm s/rad
    stance_kd: float = 0.0
    foothold_gain_s: float = 0.10  # foothold += k (v - v_cmd)
    foothold_max_m: float = 0.16  # foothold offset from the hip, per axis
    # the joints' own losses, fed forward along expected rates
    joint_damping_nmsprad: float = 2.0
    joint_friction_nm: float = 0.2
    friction_smooth_radps: float = 0.2
    # standing up (BLEND)
    standup_s: float = 0.8
    standup_below_m: float = 0.22  # BLEND only from a crouch lower than this (or feet unloaded)
    loaded_fraction: float = 0.5  # feet carry at least this share of the weight: standing
    standup_kp_start: float = 20.0
    standup_kp_end: float = 50.0
    standup_kd: float = 3.5
    # mode switches
    start_vx_mps: float = 0.02
    start_yaw_rps: float = 0.05
    stop_speed_mps: float = 0.15
    stop_yaw_rps: float = 0.3
    push_speed_mps: float = 0.3
    restep_offset_m: float = 0.07  # a standing foot this far (xy) from under its hip: step to re-centre
    pause_reset_s: float = 0.05  # a longer gap between calls starts over (BLEND or STAND)

    def __post_init__(self) -> None:
        require_positive(
            "TrotConfig",
            control_dt_s=self.control_dt_s,
            period_s=self.period_s,
            height_m=self.height_m,
            mass_kg=self.mass_kg,
            standup_s=self.standup_s,
            pause_reset_s=self.pause_reset_s,
        )
        if not 0.18 <= self.height_m <= 0.38:
            raise ConfigError(f"TrotConfig.height_m must be within 0.18..0.38 m for a Go2, got {self.height_m}")
        if len(self.com_body_m) != 3:
            raise ConfigError(f"TrotConfig.com_body_m must have 3 values, got {self.com_body_m}")


def _slots(values12: np.ndarray) -> np.ndarray:
    out = np.zeros(N_MOTOR_SLOTS, dtype=np.float32)  # (20,)
    out[:N_MOTORS] = values12
    return out


class TrotGait(Gait):
    """Implements `Gait` for `FirmwareRuntime`: call `step` once per 500 Hz period."""

    def __init__(
        self,
        estimator: BaseEstimator,
        config: TrotConfig | None = None,
        balance: BalanceConfig | None = None,
        legs: LegGeometry = GO2_LEGS,
    ) -> None:
        self.estimator = estimator
        self.config = c = config or TrotConfig()
        self.kin = LegKinematics(legs)
        self.forces = ForceDistributor(balance)
        self._radius_m = legs.foot_radius_m
        self._com_body_m = np.asarray(c.com_body_m, dtype=float)  # (3,)
        stand_feet = self.kin.shoulder_body_m.copy()  # (4, 3)
        stand_feet[:, 2] = -(c.height_m - self._radius_m)
        self.q_stand_rad = self.kin.inverse(stand_feet)  # (4, 3)
        self._mode_servo = np.zeros(N_MOTOR_SLOTS, dtype=np.uint8)
        self._mode_servo[:N_MOTORS] = MOTOR_MODE_SERVO
        self._swing_s = 0.5 * c.period_s
        self._last_t_ns: int | None = None
        self.mode = GaitMode.BLEND
        self._blend_t_s = 0.0
        self._q_blend0 = np.zeros((4, 3))
        self._phase = 0.0
        self._touchdowns = 0
        self._swing = np.zeros(4, dtype=bool)  # (4,)
        self._lift_w = np.zeros((4, 3))  # (4, 3) foot position at lift-off, odometry frame
        self._pos_w = np.zeros(3)  # (3,) base position, the gait's own odometry frame (z = height)
        self._int_v = np.zeros(2)  # (2,) integral of heading-frame velocity error, m
        self._int_yaw = 0.0
        self._prev_vx_cmd = 0.0
        self._accel_cmd = 0.0  # filtered d(vx_cmd)/dt, m/s^2
        self._int_height_n = np.zeros(3)  # (3,) per GaitMode: each mode has its own support deficit
        self._hold_xy: np.ndarray | None = None  # (2,) where a standing robot came to rest (odometry frame)
        self.last_forces_w = np.zeros((4, 3))  # (4, 3) for telemetry and tests

    # ---- public --------------------------------------------------------------------------------
    def reset(self, lowstate: LowState) -> None:
        """Start over: BLEND (joint-space stand-up) from a crouch or with unloaded feet, else STAND
        straight away with the feet where they are."""
        c = self.config
        est = self.estimator.estimate(lowstate)
        loaded = float(np.sum(lowstate.foot_force_n)) >= c.loaded_fraction * c.mass_kg * GRAVITY_MPS2
        self.mode = GaitMode.STAND if loaded and est.height_m >= c.standup_below_m else GaitMode.BLEND
        self._blend_t_s = 0.0
        self._q_blend0 = lowstate.q_rad[:N_MOTORS].reshape(4, 3).astype(float)
        self._int_v[:] = 0.0
        self._int_yaw = 0.0
        self._int_height_n[:] = 0.0
        self._swing[:] = False
        self._phase = 0.0
        self._pos_w[:] = 0.0
        self._hold_xy = None

    def step(self, command: VelocityCommand, lowstate: LowState) -> LowCmd:
        c = self.config
        t_ns = command.t_ns
        if self._last_t_ns is None or not 0 <= t_ns - self._last_t_ns <= c.pause_reset_s * 1e9:
            self.reset(lowstate)
        self._last_t_ns = t_ns
        dt = c.control_dt_s
        if self.mode == GaitMode.BLEND:
            return self._blend(lowstate, dt)
        return self._balance(command, lowstate, dt)

    # ---- BLEND ------------------------------------------------------------------------------------
    def _blend(self, lowstate: LowState, dt: float) -> LowCmd:
        c = self.config
        self._blend_t_s += dt
        a = min(self._blend_t_s / c.standup_s, 1.0)
        smooth = a * a * (3.0 - 2.0 * a)
        q_des = self._q_blend0 + (self.q_stand_rad - self._q_blend0) * smooth  # (4, 3)
        kp = c.standup_kp_start + (c.standup_kp_end - c.standup_kp_start) * a
        if a >= 1.0:
            self.mode = GaitMode.STAND
        return LowCmd(
            tick=lowstate.tick,
            mode=self._mode_servo,
            q_rad=_slots(q_des.ravel()),
            kp=_slots(np.full(N_MOTORS, kp)),
            kd=_slots(np.full(N_MOTORS, c.standup_kd)),
        )

    # ---- STAND and TROT ----------------------------------------------------------------------------
    def _balance(self, command: VelocityCommand, lowstate: LowState, dt: float) -> LowCmd:
        """One STAND/TROT period: sense the base, switch modes and schedule contacts, then the swing
        legs' joint references and the stance legs' forces, as one LowCmd."""
        c = self.config
        est = self.estimator.estimate(lowstate)
        rot = quat_to_matrix(lowstate.quaternion_wxyz)  # (3, 3) body -> world
        w_b = lowstate.gyro_radps.astype(float)  # (3,)
        q = lowstate.q_rad[:N_MOTORS].reshape(4, 3).astype(float)  # (4, 3)
        foot_b, jac = self.kin.forward(q)  # (4, 3), (4, 3, 3)
        v_b = np.asarray(est.vel_body_mps, dtype=float)  # (3,)
        v_w = rot @ v_b  # (3,)
        w_w = rot @ w_b  # (3,)
        cy, sy = rot[0, 0], rot[1, 0]
        norm = math.hypot(cy, sy)
        cy, sy = cy / norm, sy / norm
        pos = self._pos_w
        pos[0] += v_w[0] * dt
        pos[1] += v_w[1] * dt
        pos[2] = est.height_m
        vh_x = cy * v_w[0] + sy * v_w[1]  # heading-frame velocity
        vh_y = -sy * v_w[0] + cy * v_w[1]
        vx_cmd, wz_cmd = float(command.vx_mps), float(command.yaw_rate_rps)
        self._filter_accel_cmd(vx_cmd, dt)
        wants_motion = abs(vx_cmd) > c.start_vx_mps or abs(wz_cmd) > c.start_yaw_rps
        speed = math.hypot(vh_x, vh_y)
        self._switch_mode(wants_motion, speed, foot_b, w_w, dt)
        swing, s = self._contact_schedule(foot_b, rot, pos)
        stance = ~swing
        q_des, dq_ref = self._joint_references(q, foot_b, jac, rot, pos, v_b, v_w, w_b, w_w, cy, sy, vx_cmd, wz_cmd,
                                               swing, s)
        fh_x, fh_y = self._heading_force(vx_cmd - vh_x, -vh_y, vx_cmd, wz_cmd, wants_motion, speed, pos, cy, sy, dt)
        wrench = self._wrench(fh_x, fh_y, rot, v_w, w_w, est.height_m, wz_cmd, cy, sy, dt)
        tau_stance = self._stance_torques(wrench, foot_b, rot, jac, stance)
        return self._trot_cmd(lowstate, swing, q_des, dq_ref, tau_stance)

    def _filter_accel_cmd(self, vx_cmd: float, dt: float) -> None:
        """Low-pass d(vx_cmd)/dt into `_accel_cmd` (the commanded-acceleration feed-forward)."""
        raw_accel = (vx_cmd - self._prev_vx_cmd) / dt
        self._prev_vx_cmd = vx_cmd
        self._accel_cmd += (raw_accel - self._accel_cmd) * min(1.0, dt / self.config.accel_filter_s)

    def _switch_mode(self, wants_motion: bool, speed: float, foot_b: np.ndarray, w_w: np.ndarray, dt: float) -> None:
        """STAND -> TROT on a motion command, a push or a foot far from under its hip; in TROT advance the
        phase and return to STAND at a touchdown once stopped."""
        c = self.config
        if self.mode == GaitMode.STAND:
            off = foot_b[:, 0:2] - self.kin.shoulder_body_m[:, 0:2]  # (4, 2)
            off_max = math.sqrt(float(np.max(off[:, 0] ** 2 + off[:, 1] ** 2)))
            if wants_motion or speed > c.push_speed_mps or off_max > c.restep_offset_m:
                self.mode = GaitMode.TROT
                self._phase = 0.0
                self._touchdowns = 0
                self._hold_xy = None
        else:
            prev = self._phase
            self._phase = (prev + dt / c.period_s) % 1.0
            touchdown = (prev < 0.5 <= self._phase) or self._phase < prev
            self._touchdowns += int(touchdown)
            if (
                touchdown
                and self._touchdowns >= 2  # both pairs have stepped since the trot began
                and not wants_motion
                and speed < c.stop_speed_mps
                and abs(w_w[2]) < c.stop_yaw_rps
            ):
                self.mode = GaitMode.STAND
                self._int_v[:] = 0.0  # the velocity integral belongs to trotting

    def _contact_schedule(self, foot_b: np.ndarray, rot: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, float]:
        """The swinging legs (4,) (a shared read-only mask) and the swing progress 0..1; records lift-off
        positions of legs that start swinging."""
        if self.mode == GaitMode.TROT:
            first_half = self._phase < 0.5
            swing = PAIR_A if first_half else PAIR_B  # (4,) read-only
            s = (self._phase if first_half else self._phase - 0.5) * 2.0  # swing progress 0..1
        else:
            swing = NO_SWING
            s = 0.0
        lifting = swing & ~self._swing
        if lifting.any():
            self._lift_w[lifting] = pos + foot_b[lifting] @ rot.T
        self._swing[:] = swing  # our own copy: the pair masks are shared constants
        return swing, s

    def _joint_references(
        self,
        q: np.ndarray,
        foot_b: np.ndarray,
        jac: np.ndarray,
        rot: np.ndarray,
        pos: np.ndarray,
        v_b: np.ndarray,
        v_w: np.ndarray,
        w_b: np.ndarray,
        w_w: np.ndarray,
        cy: float,
        sy: float,
        vx_cmd: float,
        wz_cmd: float,
        swing: np.ndarray,
        s: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Joint position targets (the swing trajectory's IK, else where the joints are) and the expected
        joint rates (4, 3) each: planted feet or the swing trajectory, expressed in the base frame."""
        foot_vel_b = -(v_b + cross_rows(w_b, foot_b))  # (4, 3) a planted foot seen from the base
        q_des = q.copy()
        if swing.any():
            p_des_w, v_des_w = self._swing_targets(rot, pos, v_w, w_w, cy, sy, vx_cmd, wz_cmd, s)
            p_des_b = (p_des_w - pos) @ rot  # (4, 3) world -> base
            v_des_b = (v_des_w - v_w) @ rot - cross_rows(w_b, p_des_b)
            q_ik = self.kin.inverse(p_des_b)
            q_des[swing] = q_ik[swing]
            foot_vel_b[swing] = v_des_b[swing]
        dq_ref = np.linalg.solve(jac, foot_vel_b[:, :, None])[:, :, 0]  # (4, 3)
        return q_des, dq_ref

    def _heading_force(
        self,
        e_vx: float,
        e_vy: float,
        vx_cmd: float,
        wz_cmd: float,
        wants_motion: bool,
        speed: float,
        pos: np.ndarray,
        cy: float,
        sy: float,
        dt: float,
    ) -> tuple[float, float]:
        """The stance wrench's horizontal force in the heading frame: velocity loop with its integral
        (leaking while stopping), feed-forward, centripetal force and, standing at rest, the rest-spot spring."""
        c = self.config
        iv = self._int_v
        if not wants_motion and self.mode == GaitMode.TROT:  # stopping: what the integrals learnt no longer holds
            leak = 1.0 - dt / c.idle_leak_s
            iv *= leak
            self._int_yaw *= leak
        if self.mode == GaitMode.TROT:  # standing: no integral (the rest-spot spring below instead)
            iv[0] = min(max(iv[0] + e_vx * dt, -c.int_xy_max_m), c.int_xy_max_m)
            iv[1] = min(max(iv[1] + e_vy * dt, -c.int_xy_max_m), c.int_xy_max_m)
        else:
            iv[:] = 0.0
        m = c.mass_kg
        ff_x = 0.0
        if self.mode == GaitMode.TROT:
            ff_x = c.ff_forward_n * math.tanh(vx_cmd / 0.2) + c.accel_ff * m * self._accel_cmd
        kv = c.kv_xy_ps if self.mode == GaitMode.TROT else c.kv_stand_ps
        fh_x = m * (kv * e_vx + c.ki_xy_ps2 * iv[0]) + ff_x
        fh_y = m * (kv * e_vy + c.ki_xy_ps2 * iv[1] + vx_cmd * wz_cmd)
        if self.mode == GaitMode.STAND:
            if self._hold_xy is None and speed < c.hold_speed_mps:
                self._hold_xy = pos[0:2].copy()
            if self._hold_xy is not None:  # world-frame spring, turned into the heading frame
                dx, dy = self._hold_xy[0] - pos[0], self._hold_xy[1] - pos[1]
                fh_x += m * c.kp_hold_ps2 * (cy * dx + sy * dy)
                fh_y += m * c.kp_hold_ps2 * (-sy * dx + cy * dy)
        return fh_x, fh_y

    def _wrench(
        self,
        fh_x: float,
        fh_y: float,
        rot: np.ndarray,
        v_w: np.ndarray,
        w_w: np.ndarray,
        height_m: float,
        wz_cmd: float,
        cy: float,
        sy: float,
        dt: float,
    ) -> np.ndarray:
        """The stance wrench (6,) (world frame, about the CoM): the horizontal force turned out of the
        heading frame, height spring-damper + weight + integral, roll/pitch spring-damper, yaw loop."""
        c = self.config
        roll = math.atan2(rot[2, 1], rot[2, 2])
        pitch = math.asin(max(-1.0, min(1.0, -rot[2, 0])))
        wh_x = cy * w_w[0] + sy * w_w[1]
        wh_y = -sy * w_w[0] + cy * w_w[1]
        th_x = -c.kp_tilt_nmprad * roll - c.kd_tilt_nmsprad * wh_x
        th_y = -c.kp_tilt_nmprad * pitch - c.kd_tilt_nmsprad * wh_y
        e_h = c.height_m - height_m
        ih = self._int_height_n
        ih[self.mode] = min(max(ih[self.mode] + c.ki_height_npms * e_h * dt, -c.int_height_max_n), c.int_height_max_n)
        e_wz = wz_cmd - w_w[2]
        self._int_yaw = min(max(self._int_yaw + e_wz * dt, -c.int_yaw_max_rad), c.int_yaw_max_rad)
        return np.array(
            [
                cy * fh_x - sy * fh_y,
                sy * fh_x + cy * fh_y,
                c.kp_height_npm * e_h - c.kd_height_nspm * v_w[2] + ih[self.mode] + c.mass_kg * GRAVITY_MPS2,
                cy * th_x - sy * th_y,
                sy * th_x + cy * th_y,
                c.kp_yaw_nmsprad * e_wz + c.ki_yaw_nmprad * self._int_yaw + c.ff_yaw_nms * wz_cmd,
            ]
        )  # (6,)

    def _stance_torques(
        self, wrench: np.ndarray, foot_b: np.ndarray, rot: np.ndarray, jac: np.ndarray, stance: np.ndarray
    ) -> np.ndarray:
        """The wrench split over the stance feet (kept in `last_forces_w`) as joint torques -J^T f (4, 3)."""
        arm_w = (foot_b - self._com_body_m) @ rot.T  # (4, 3)
        arm_w[:, 2] -= self._radius_m
        f_w = self.forces.solve(wrench, arm_w, stance)  # (4, 3)
        self.last_forces_w = f_w
        f_b = f_w @ rot  # (4, 3) world -> base
        return -(f_b[:, None, :] @ jac)[:, 0, :]  # (4, 3) = -J^T f per leg

    def _trot_cmd(
        self, lowstate: LowState, swing: np.ndarray, q_des: np.ndarray, dq_ref: np.ndarray, tau_stance: np.ndarray
    ) -> LowCmd:
        """The LowCmd: swing legs PD to q_des, stance legs torque-controlled, joint losses fed forward."""
        c = self.config
        comp = c.joint_damping_nmsprad * dq_ref + c.joint_friction_nm * np.tanh(dq_ref / c.friction_smooth_radps)
        swing3 = np.repeat(swing, 3)  # (12,)
        tau = np.where(swing[:, None], comp, tau_stance + comp).ravel()
        return LowCmd(
            tick=lowstate.tick,
            mode=self._mode_servo,
            q_rad=_slots(q_des.ravel()),
            dq_radps=_slots(dq_ref.ravel()),
            tau_nm=_slots(tau),
            kp=_slots(np.where(swing3, c.swing_kp, 0.0)),
            kd=_slots(np.where(swing3, c.swing_kd, c.stance_kd)),
        )

    def _swing_targets(
        self,
        rot: np.ndarray,
        pos: np.ndarray,
        v_w: np.ndarray,
        w_w: np.ndarray,
        cy: float,
        sy: float,
        vx_cmd: float,
        wz_cmd: float,
        s: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Swing-foot position and velocity (4, 3) each, odometry frame, for swing progress `s`."""
        c = self.config
        r_hip = self.kin.shoulder_body_m @ rot.T  # (4, 3) base origin -> hip, world orientation
        v_hip = v_w + cross_rows(w_w, r_hip)  # (4, 3) measured
        v_cmd_x = cy * vx_cmd - wz_cmd * r_hip[:, 1]  # (4,) commanded hip velocity
        v_cmd_y = sy * vx_cmd + wz_cmd * r_hip[:, 0]
        t_rem = (1.0 - s) * self._swing_s
        t_half_stance = 0.5 * self._swing_s
        k = c.foothold_gain_s
        centripetal = 0.5 * pos[2] / GRAVITY_MPS2 * wz_cmd * vx_cmd  # outward of the turn
        off_x = v_cmd_x * t_half_stance + k * (v_hip[:, 0] - v_cmd_x) + centripetal * sy
        off_y = v_cmd_y * t_half_stance + k * (v_hip[:, 1] - v_cmd_y) - centripetal * cy
        lim = c.foothold_max_m
        target_x = pos[0] + r_hip[:, 0] + v_hip[:, 0] * t_rem + np.minimum(np.maximum(off_x, -lim), lim)  # (4,)
        target_y = pos[1] + r_hip[:, 1] + v_hip[:, 1] * t_rem + np.minimum(np.maximum(off_y, -lim), lim)
        lift = self._lift_w
        b = 0.5 * (1.0 - math.cos(math.pi * s))
        db = 0.5 * math.pi * math.sin(math.pi * s) / self._swing_s
        h = 0.5 * (1.0 - math.cos(2.0 * math.pi * s))
        dh = math.pi * math.sin(2.0 * math.pi * s) / self._swing_s
        p = np.empty((4, 3))
        v = np.empty((4, 3))
        p[:, 0] = lift[:, 0] + (target_x - lift[:, 0]) * b
        p[:, 1] = lift[:, 1] + (target_y - lift[:, 1]) * b
        p[:, 2] = lift[:, 2] + (c.touchdown_z_m - lift[:, 2]) * b + c.apex_m * h
        v[:, 0] = (target_x - lift[:, 0]) * db
        v[:, 1] = (target_y - lift[:, 1]) * db
        v[:, 2] = (c.touchdown_z_m - lift[:, 2]) * db + c.apex_m * dh
        return p, v
