"""The trot on the simulated Go2, directly and through the firmware (node -> runtime -> gait -> LowCmd bytes)."""

import json
import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from firmware_bridge.gait.estimate import LegOdometryEstimator  # noqa: E402
from firmware_bridge.gait.trot import GaitMode, TrotGait  # noqa: E402
from firmware_bridge.protocol.messages import Fault, Mode, VelocityCommand  # noqa: E402
from sim.robot.lowlevel import SimLowLevel  # noqa: E402
from sim.robot.sim_robot import SimRobot  # noqa: E402
from sim.robot.truth_estimator import TruthBaseEstimator  # noqa: E402
from sim.robot.world import Go2World  # noqa: E402
from sim.suites.bench_gait import GaitBenchConfig, run_gait_bench, write_json  # noqa: E402

DT_NS = 2_000_000


@pytest.mark.slow
@pytest.mark.parametrize("estimator", ["truth", "legs"])
def test_trot_stands_up_walks_turns_and_stops(estimator):
    world = Go2World()
    ll = SimLowLevel(world)
    gait = TrotGait(TruthBaseEstimator(world) if estimator == "truth" else LegOdometryEstimator())
    plan = [(1.0, 0.0, 0.0), (3.0, 0.6, 0.0), (2.0, 0.3, 0.8), (1.5, 0.0, 0.0)]  # (seconds, vx, yaw rate)
    tick = 0
    trace = {}
    for k, (seconds, vx, yaw) in enumerate(plan):
        x0, yaw0 = world.base_pos_m()[0], world.base_yaw_rad()
        for _ in range(int(seconds * 500)):
            cmd = VelocityCommand(tick * DT_NS, vx, yaw, Mode.DRIVE, Fault.NONE)
            ll.send_lowcmd(gait.step(cmd, ll.read_lowstate()))
            ll.step_control()
            tick += 1
            assert not world.fallen()
        trace[k] = (world.base_pos_m()[0] - x0, math.remainder(world.base_yaw_rad() - yaw0, math.tau))
        if k == 0:
            assert gait.mode == GaitMode.STAND and world.base_pos_m()[2] > 0.28  # stood up from the home crouch
    assert trace[1][0] > 1.2  # 3 s at 0.6 m/s (minus acceleration)
    assert trace[2][1] > 1.0  # 2 s at 0.8 rad/s
    assert gait.mode == GaitMode.STAND  # stopped and standing still at zero command
    v = world.base_vel_world_mps()
    assert math.hypot(v[0], v[1]) < 0.05 and abs(world.base_omega_world_rps()[2]) < 0.05


@pytest.mark.slow
def test_firmware_drives_the_gait_and_the_watchdog_stops_it():
    world = Go2World()
    robot = SimRobot(world)
    t_last = 0
    for i in range(int(3.0 * 500)):  # 50 Hz commands, 10 Hz heartbeats
        t = robot.t_ns
        if i % 50 == 0:
            robot.link.heartbeat(t)
        if i % 10 == 0:
            robot.link.command(0.8, 0.0, t)
            t_last = t
        out = robot.tick()
    assert out.mode == Mode.DRIVE and world.forward_speed_mps() > 0.5
    speeds = []
    for _ in range(int(2.5 * 500)):  # the host goes silent
        out = robot.tick()
        v = world.base_vel_world_mps()
        speeds.append(((robot.t_ns - t_last) * 1e-9, math.hypot(v[0], v[1])))
        assert not world.fallen()
    assert out.mode == Mode.STAND and out.faults & Fault.COMMAND_TIMEOUT
    t_s, speed = np.array(speeds).T
    assert np.all(speed[t_s >= 1.0] < 0.05)  # stopped within 1 s and stayed stopped (damped stand)
    assert world.base_pos_m()[2] > 0.25
    assert robot.lowlevel.drivers.counters.bad_crc == 0 and not robot.lowlevel.drivers.damping


@pytest.mark.slow
def test_gait_bench_reports_every_figure(tmp_path):
    cfg = GaitBenchConfig(minutes=0.05, stop_trials=((0.6, 0.3),), stop_drive_s=1.0, stop_window_s=2.0)
    result = run_gait_bench(cfg, log=lambda *a: None)
    assert result.falls == 0 and result.steps == 1
    assert result.rms_vx_mps < 0.15 and result.rms_yaw_rate_rps < 0.2
    assert result.stop_time_s <= 1.0 and result.stop_trials[0].standing
    path = tmp_path / "gait.json"
    write_json(result, str(path))
    data = json.loads(path.read_text())
    for key in ("falls", "rms_vx_mps", "rms_yaw_rate_rps", "stop_time_s", "realtime_factor"):
        assert isinstance(data[key], int | float), key
