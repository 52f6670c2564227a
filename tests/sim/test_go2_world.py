"""The Go2 world: name-based motor mapping, standing, CRC-checked LowCmd, motor-driver watchdog."""

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from firmware_bridge.firmware.lowlevel import damped_stand_lowcmd  # noqa: E402
from firmware_bridge.protocol.lowlevel_structs import MOTOR_NAMES, N_MOTORS, LowCmd, pack_lowcmd  # noqa: E402
from sim.robot import constants as K  # noqa: E402
from sim.robot.lowlevel import SimLowLevel  # noqa: E402
from sim.robot.world import Go2World  # noqa: E402


@pytest.fixture(scope="module")
def world():
    return Go2World()


def run(ll: SimLowLevel, seconds: float, make_cmd=None) -> None:
    for _ in range(int(round(seconds / ll.control_dt_s))):
        if make_cmd is not None:
            ll.send_lowcmd(make_cmd(ll.tick_ms))
        ll.step_control()


def test_actuators_map_to_joints_by_name(world):
    m = world.model
    for slot, name in enumerate(MOTOR_NAMES):
        act = world.actuator_ids[slot]
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, int(act)) == name
        joint = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{name}_joint")
        assert m.actuator_trnid[act, 0] == joint
        assert world.qpos_adr[slot] == m.jnt_qposadr[joint]
        assert world.dof_adr[slot] == m.jnt_dofadr[joint]
    # qpos is in body-tree order (FL first), slots are FR first: the map is not the identity
    assert not np.array_equal(world.qpos_adr, np.arange(7, 7 + N_MOTORS))
    # a joint moved by name shows up in its slot of LowState, and only there
    world.reset()
    ll = SimLowLevel(world)
    rr_calf = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "RR_calf_joint")
    world.data.qpos[m.jnt_qposadr[rr_calf]] = -1.234
    q = ll.read_lowstate().q_rad
    assert q[MOTOR_NAMES.index("RR_calf")] == pytest.approx(-1.234, abs=1e-6)
    assert np.count_nonzero(np.isclose(q[:N_MOTORS], -1.234, atol=1e-6)) == 1
    # a torque on one slot moves that joint's dof
    world.reset()
    tau = np.zeros(N_MOTORS)
    tau[MOTOR_NAMES.index("FL_hip")] = 5.0
    world.step(tau)
    fl_hip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "FL_hip_joint")
    assert world.data.qfrc_actuator[m.jnt_dofadr[fl_hip]] == pytest.approx(5.0)
    assert np.count_nonzero(world.data.qfrc_actuator) == 1


def test_stands_two_seconds_without_falling(world):
    world.reset()
    ll = SimLowLevel(world)
    assert world.model.opt.timestep <= 0.002
    run(ll, 2.0, damped_stand_lowcmd)
    state = ll.read_lowstate()
    assert not world.fallen()
    assert world.base_pos_m()[2] > 0.25
    assert state.tick == 2000  # ms
    for arr in (state.quaternion_wxyz, state.gyro_radps, state.accel_mps2, state.q_rad, state.foot_force_n):
        assert np.all(np.isfinite(arr))
    weight_n = world.model.body_subtreemass[world.base_body] * 9.81
    assert state.foot_force_n.sum() == pytest.approx(weight_n, rel=0.05)
    assert np.all(state.foot_force_n > 0.1 * weight_n / 4)  # every foot carries load
    assert state.accel_mps2[2] == pytest.approx(9.81, abs=0.3)  # specific force at rest
    np.testing.assert_allclose(state.quaternion_wxyz, world.data.qpos[3:7], atol=1e-6)
    assert np.all(state.motor_mode[:N_MOTORS] == 1)
    np.testing.assert_allclose(state.q_rad[:N_MOTORS], world.joint_q_rad(), atol=1e-6)


def test_lowcmd_with_bad_crc_is_ignored(world):
    world.reset()
    ll = SimLowLevel(world)
    good = damped_stand_lowcmd(1)
    assert ll.receive_lowcmd_bytes(pack_lowcmd(good))
    stiff = LowCmd(tick=2, mode=good.mode, q_rad=good.q_rad, kp=good.kp * 2, kd=good.kd)
    data = bytearray(pack_lowcmd(stiff))
    data[8 + 16] ^= 0x01  # one bit of motor 0's kp, CRC left as it was
    assert not ll.receive_lowcmd_bytes(bytes(data))
    bad_crc = bytearray(pack_lowcmd(stiff))
    bad_crc[-1] ^= 0x80
    assert not ll.receive_lowcmd_bytes(bytes(bad_crc))
    assert ll.drivers.counters.bad_crc == 2 and ll.drivers.counters.accepted == 1
    assert not ll.receive_lowcmd_bytes(bytes(data[:-1]))  # wrong length
    assert ll.drivers.counters.bad_frame == 1
    np.testing.assert_allclose(ll.drivers.kp, good.kp[:N_MOTORS])  # the good command still rules
    assert ll.drivers.last_tick == 1
    # applied torques follow the good command's PD, not the corrupted one
    q, dq = world.joint_q_rad(), world.joint_dq_radps()
    expect = good.kp[:N_MOTORS] * (good.q_rad[:N_MOTORS] - q) + good.kd[:N_MOTORS] * (0 - dq)
    np.testing.assert_allclose(ll.drivers.torque(q, dq, world.time_s), expect, rtol=1e-5, atol=1e-5)


def test_watchdog_damps_joints_when_lowcmd_stops(world):
    world.reset()
    ll = SimLowLevel(world)
    assert ll.drivers.damping  # nothing received yet: passive damping
    run(ll, 0.3, damped_stand_lowcmd)
    assert not ll.drivers.damping
    run(ll, 0.45)  # silent for 0.45 s: still holding
    assert not ll.drivers.damping and ll.read_lowstate().motor_mode[0] == 1
    run(ll, 0.1)  # past 0.5 s
    assert ll.drivers.damping and ll.drivers.counters.watchdog_trips == 1
    state = ll.read_lowstate()
    assert np.all(state.motor_mode[:N_MOTORS] == 0)
    q, dq = world.joint_q_rad(), world.joint_dq_radps()
    np.testing.assert_allclose(ll.drivers.torque(q, dq, world.time_s), -ll.drivers.config.damping_kd * dq, atol=1e-9)
    # damped, not held: the robot sinks
    z0 = world.base_pos_m()[2]
    run(ll, 1.0)
    assert world.base_pos_m()[2] < z0 - 0.02
    # a fresh valid command takes over again
    ll.send_lowcmd(damped_stand_lowcmd(ll.tick_ms))
    assert not ll.drivers.damping


def test_leg_kinematics_match_the_model(world):
    from firmware_bridge.gait.kinematics import LegKinematics

    kin = LegKinematics()
    rng = np.random.default_rng(3)
    m, d = world.model, world.data
    for _ in range(5):
        q = rng.uniform(kin.q_min_rad + 0.2, kin.q_max_rad - 0.2)  # (4, 3)
        q[:, 1] = np.clip(q[:, 1], -0.5, 2.0)
        d.qpos[world.qpos_adr] = q.ravel()
        mujoco.mj_kinematics(m, d)
        rot, base = world.base_rot(), world.base_pos_m()
        feet = np.array([rot.T @ (d.geom_xpos[g] - base) for g in world.foot_geom_ids])  # (4, 3)
        pos, _ = kin.forward(q)
        np.testing.assert_allclose(pos, feet, atol=1e-9)
        mj_geom_names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) for g in world.foot_geom_ids]
        assert tuple(mj_geom_names) == K.FOOT_GEOMS
    world.reset()
