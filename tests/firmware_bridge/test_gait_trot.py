"""Gait building blocks, NumPy only: leg kinematics, force distribution, the trot's config and output."""

import numpy as np
import pytest

from firmware_bridge.errors import ConfigError
from firmware_bridge.gait.balance import ForceDistributor
from firmware_bridge.gait.base import Gait
from firmware_bridge.gait.estimate import BaseEstimate, LegOdometryEstimator, quat_to_matrix
from firmware_bridge.gait.kinematics import LegKinematics, cross_rows
from firmware_bridge.gait.trot import GaitMode, TrotConfig, TrotGait
from firmware_bridge.protocol.lowlevel_structs import MOTOR_MODE_SERVO, LowState, pack_lowcmd, unpack_lowcmd
from firmware_bridge.protocol.messages import Fault, Mode, VelocityCommand

KIN = LegKinematics()


def random_q(rng, n=1):
    q = rng.uniform(KIN.q_min_rad + 0.15, KIN.q_max_rad - 0.15, size=(n, 4, 3))
    q[..., 1] = rng.uniform(-0.3, 1.8, size=(n, 4))
    q[..., 2] = rng.uniform(-2.5, -1.0, size=(n, 4))
    return q


def test_inverse_kinematics_inverts_forward():
    rng = np.random.default_rng(0)
    for q in random_q(rng, 50):
        pos, _ = KIN.forward(q)
        np.testing.assert_allclose(KIN.inverse(pos), q, atol=1e-7)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    eps = 1e-6
    for q in random_q(rng, 10):
        _, jac = KIN.forward(q)
        for j in range(3):
            dq = np.zeros((4, 3))
            dq[:, j] = eps
            numeric = (KIN.forward(q + dq)[0] - KIN.forward(q - dq)[0]) / (2 * eps)  # (4, 3)
            np.testing.assert_allclose(jac[:, :, j], numeric, atol=1e-7)


def test_larger_thigh_angle_swings_the_foot_backward():
    q = np.tile([0.0, 0.9, -1.8], (4, 1))
    back = q + [0.0, 0.2, 0.0]
    assert np.all(KIN.forward(back)[0][:, 0] < KIN.forward(q)[0][:, 0])


def test_force_distribution_reproduces_the_wrench_and_respects_the_cone():
    fd = ForceDistributor()
    arm = np.array([[0.19, -0.14, -0.3], [0.19, 0.14, -0.3], [-0.19, -0.14, -0.3], [-0.19, 0.14, -0.3]])
    wrench = np.array([5.0, -3.0, 150.0, 1.0, -2.0, 0.5])
    f = fd.solve(wrench, arm, np.ones(4, dtype=bool))
    net = np.concatenate([f.sum(axis=0), np.cross(arm, f).sum(axis=0)])
    np.testing.assert_allclose(net, wrench, atol=0.05)
    assert np.all(np.hypot(f[:, 0], f[:, 1]) <= fd.config.friction_mu * f[:, 2] + 1e-9)
    trot = np.array([True, False, False, True])
    f2 = fd.solve(wrench, arm, trot)
    assert np.all(f2[~trot] == 0.0) and np.all(f2[trot, 2] > 0)
    assert f2[:, 2].sum() == pytest.approx(150.0, rel=0.02)
    big = fd.solve(np.array([200.0, 0, 150.0, 0, 0, 0]), arm, trot)  # asks for more than friction allows
    assert np.all(np.hypot(big[:, 0], big[:, 1]) <= fd.config.friction_mu * big[:, 2] + 1e-9)


def test_quaternion_matrix():
    yaw = 0.7
    rot = quat_to_matrix(np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]))
    np.testing.assert_allclose(
        rot, [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]], atol=1e-12
    )


def test_trot_config_rejects_unknown_keys_and_bad_values():
    with pytest.raises(ConfigError, match="unknown key"):
        TrotConfig.from_dict({"period": 0.3})
    with pytest.raises(ConfigError, match="height_m"):
        TrotConfig(height_m=0.6)
    assert TrotConfig.from_dict({"period_s": 0.3}).period_s == 0.3


class FixedEstimate:
    def __init__(self, height_m):
        self.value = BaseEstimate(np.zeros(3), height_m)

    def estimate(self, lowstate):
        return self.value


def standing_state(tick, q, load_n):
    q20 = np.zeros(20, dtype=np.float32)
    q20[:12] = q.ravel()
    return LowState(tick=tick, q_rad=q20, foot_force_n=np.full(4, load_n))


def test_trot_gait_commands_are_wire_valid_and_follow_the_modes():
    gait = TrotGait(FixedEstimate(0.32))
    assert isinstance(gait, Gait)
    q = gait.q_stand_rad
    cmd = VelocityCommand(0, 0.0, 0.0, Mode.DRIVE, Fault.NONE)
    out = gait.step(cmd, standing_state(0, q, 40.0))
    assert gait.mode == GaitMode.STAND  # loaded feet at standing height: balance at once
    assert unpack_lowcmd(pack_lowcmd(out)) == out  # finite, in range, encodable
    assert np.all(out.mode[:12] == MOTOR_MODE_SERVO) and np.all(out.mode[12:] == 0)
    assert np.all(out.kp[:12] == 0)  # all four feet under force control
    assert out.tau_nm[:12].reshape(4, 3)[:, 2].min() > 0  # calves push down (knee torque against gravity)
    walk = VelocityCommand(2_000_000, 0.5, 0.0, Mode.DRIVE, Fault.NONE)
    out = gait.step(walk, standing_state(1, q, 40.0))
    assert gait.mode == GaitMode.TROT
    swing = out.kp[:12].reshape(4, 3)[:, 0] > 0
    assert swing.tolist() == [True, False, False, True]  # FR and RL swing first
    # a pause (no calls for a while) restarts; unloaded and crouched -> joint-space stand-up
    crouch = np.tile([0.0, 1.3, -2.6], (4, 1))
    gait.estimator = FixedEstimate(0.15)
    out = gait.step(VelocityCommand(1_000_000_000, 0.5, 0.0, Mode.DRIVE, Fault.NONE), standing_state(2, crouch, 0.0))
    assert gait.mode == GaitMode.BLEND
    assert np.all(out.kp[:12] > 0) and np.all(out.tau_nm == 0)
    np.testing.assert_allclose(out.q_rad[:12], crouch.ravel(), atol=0.01)  # starts where the joints are


def test_cross_rows_matches_numpy():
    rng = np.random.default_rng(4)
    w, r = rng.normal(size=3), rng.normal(size=(4, 3))
    np.testing.assert_allclose(cross_rows(w, r), np.cross(w, r), atol=1e-12)


def test_leg_odometry_at_rest_and_sliding():
    est = LegOdometryEstimator()
    q = np.tile([0.0, 0.8, -1.6], (4, 1))
    q20 = np.zeros(20, dtype=np.float32)
    q20[:12] = q.ravel()
    still = LowState(q_rad=q20, accel_mps2=np.array([0.0, 0.0, 9.81]), foot_force_n=np.full(4, 37.0))
    for _ in range(500):
        out = est.estimate(still)
    np.testing.assert_allclose(out.vel_body_mps, 0.0, atol=1e-4)
    feet_z = KIN.forward(q)[0][:, 2]
    expect_h = -feet_z.mean() + KIN.geometry.foot_radius_m - est.config.sink_m
    assert out.height_m == pytest.approx(expect_h, abs=1e-3)
    # every planted foot's joints turning so the feet sweep backward at 0.4 m/s: the base moves forward
    _, jac = KIN.forward(q)
    dq = np.linalg.solve(jac, np.tile([-0.4, 0.0, 0.0], (4, 1))[:, :, None])[:, :, 0]
    dq20 = np.zeros(20, dtype=np.float32)
    dq20[:12] = dq.ravel()
    moving = LowState(q_rad=q20, dq_radps=dq20, accel_mps2=np.array([0.0, 0.0, 9.81]), foot_force_n=np.full(4, 37.0))
    for _ in range(500):
        out = est.estimate(moving)
    # the foot sphere rolls with the calf (rate dq_thigh + dq_calf about y): its contact point moves too
    rolling = KIN.geometry.foot_radius_m * (dq[:, 1] + dq[:, 2]).mean()
    assert out.vel_body_mps[0] == pytest.approx(0.4 + rolling, abs=1e-3)
    # no planted foot: only the IMU carries the estimate (free fall: zero specific force)
    flying = LowState(q_rad=q20, foot_force_n=np.zeros(4))
    v0 = est.estimate(flying).vel_body_mps[2]
    v1 = est.estimate(flying).vel_body_mps[2]
    assert v1 - v0 == pytest.approx(-9.81 * 0.002, rel=1e-3)


def test_a_restart_mid_trot_leaves_the_shared_pair_masks_alone():
    from firmware_bridge.gait import trot as gait_trot

    gait = TrotGait(FixedEstimate(0.32))
    q = gait.q_stand_rad
    for i in range(30):  # into the first half period: FR and RL swinging
        gait.step(VelocityCommand(i * 2_000_000, 0.5, 0.0, Mode.DRIVE, Fault.NONE), standing_state(i, q, 40.0))
    gait.step(VelocityCommand(10**9, 0.5, 0.0, Mode.DRIVE, Fault.NONE), standing_state(99, q, 40.0))  # pause: reset
    assert gait_trot.PAIR_A.tolist() == [True, False, False, True]
    other = TrotGait(FixedEstimate(0.32))
    other.step(VelocityCommand(0, 0.5, 0.0, Mode.DRIVE, Fault.NONE), standing_state(0, q, 40.0))
    out = other.step(VelocityCommand(2_000_000, 0.5, 0.0, Mode.DRIVE, Fault.NONE), standing_state(1, q, 40.0))
    assert (out.kp[:12].reshape(4, 3)[:, 0] > 0).tolist() == [True, False, False, True]
