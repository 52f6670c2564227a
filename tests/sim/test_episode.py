"""Crowd replay, episode metrics and one episode of the closed loop (edge-run's pipeline, SG-LSTM) through CAN."""

import json
import math

import can
import numpy as np
import pytest

from edge.runtime.run_folder import CAN_LOG

mujoco = pytest.importorskip("mujoco")

from edge.replay.crowd import load_replay  # noqa: E402
from firmware_bridge.host.streaming import STOP_PERIODS  # noqa: E402
from firmware_bridge.protocol.can_codec import decode_can_message  # noqa: E402
from firmware_bridge.protocol.messages import Command, StatePose  # noqa: E402
from sim.crowd.replay import CrowdReplay  # noqa: E402
from sim.crowd.scenario import Scenario, load_scenario, scenario_names  # noqa: E402
from sim.episodes.episode import STOP_TICKS  # noqa: E402
from sim.episodes.metrics import EpisodeMetrics, MetricsRecorder, point_hull_distance  # noqa: E402
from sim.episodes.tasks import run_task, suite_task  # noqa: E402


@pytest.fixture(scope="module")
def zara01():
    return load_replay("zara01")


def test_crowd_passes_through_the_annotations_with_continuous_velocity(zara01):
    crowd = CrowdReplay.window(zara01, 100, 200)
    dt = crowd.dt_s
    for k in (110, 150):
        np.testing.assert_array_equal(crowd.positions_at(k * dt), zara01.positions_m[k][_ids(zara01, crowd)])
    both = ~np.isnan(crowd.positions_at(149 * dt)[:, 0]) & ~np.isnan(crowd.positions_at(151 * dt)[:, 0])
    eps = 1e-4
    left = (crowd.positions_at(150 * dt) - crowd.positions_at(150 * dt - eps)) / eps
    right = (crowd.positions_at(150 * dt + eps) - crowd.positions_at(150 * dt)) / eps
    np.testing.assert_allclose(left[both], right[both], atol=1e-2)  # C1 at a knot: no 0.4 s jerk
    assert np.all(np.isnan(crowd.positions_at(1000 * dt)))  # outside the window: nobody


def _ids(replay, crowd):
    """Column of each windowed person in the full replay."""
    column = {int(p): j for j, p in enumerate(replay.ped_ids)}
    return np.array([column[int(p)] for p in crowd.ped_ids])


def test_point_hull_distance():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [1.0, 1.0]])
    assert point_hull_distance(np.array([1.0, 0.5]), square) == 0.0
    assert point_hull_distance(np.array([3.0, 1.0]), square) == pytest.approx(1.0)
    assert point_hull_distance(np.array([3.0, 3.0]), square) == pytest.approx(np.sqrt(2))
    pair = np.array([[0.0, 0.0], [2.0, 0.0]])
    assert point_hull_distance(np.array([1.0, 0.3]), pair) == pytest.approx(0.3)


def test_collisions_are_classified_at_first_contact():
    ids, labels = np.array([1, 2, 3]), np.array([-1, -1, -1])
    seen = np.array([0.0, 0.0, 9.5])  # person 3 appeared 0.5 s before t = 10
    m = EpisodeMetrics("x", "zara01")
    rec = MetricsRecorder(m, ids, labels, seen)
    robot, people = np.array([0.0, 0.0]), np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.5]])
    rec.on_tick(10.0, 1.0, robot, np.array([0.5, 0.0]), people, np.array([True, False, False]), 0.5)  # driving into 1
    rec.on_tick(10.0, 1.0, robot, np.array([0.5, 0.0]), people, np.array([True, True, False]), 0.5)  # 2 is behind
    rec.on_tick(10.0, 1.0, robot, np.array([0.0, 0.5]), people, np.array([True, True, True]), 0.5)  # 3 is new
    rec.on_tick(10.0, 1.0, robot, np.array([0.5, 0.0]), people, np.array([True, True, True]), 0.5)  # no recount
    assert (m.at_fault_collisions, m.other_collisions) == (1, 2)
    assert m.min_distance_m == pytest.approx(0.5)


def test_at_fault_uses_the_trot_cycle_velocity_not_the_sway():
    """A base swaying +-0.1 m/s at zero mean is not moving; a steady 0.1 m/s is (both counts kept)."""
    ids, labels, seen = np.array([1]), np.array([-1]), np.array([0.0])
    robot, person = np.array([0.0, 0.0]), np.array([[0.5, 0.0]])
    for steady, expect in ((False, (0, 1, 1)), (True, (1, 0, 1))):
        m = EpisodeMetrics("x", "zara01")
        rec = MetricsRecorder(m, ids, labels, seen, tick_s=0.002, window_s=0.34)
        for k in range(400):  # 0.8 s of ticks, no contact; sway period = the trot cycle
            vx = 0.1 if steady else 0.1 * np.sin(2 * np.pi * k * 0.002 / 0.34)
            rec.on_tick(10.0, 1.0, robot, np.array([vx, 0.0]), person, np.array([False]), 0.1)
        rec.on_tick(10.0, 1.0, robot, np.array([0.1, 0.0]), person, np.array([True]), 0.1)  # contact at a sway peak
        assert (m.at_fault_collisions, m.other_collisions, m.at_fault_instantaneous) == expect
        assert "over the last trot cycle" in m.events[0]


def _contact_after(drive_of_tick, base_vx=0.1):
    """0.8 s of ticks with the base moving at base_vx toward a person, then contact; the firmware's
    forward output per tick from drive_of_tick(k). -> the metrics."""
    m = EpisodeMetrics("x", "zara01")
    rec = MetricsRecorder(m, np.array([1]), np.array([-1]), np.array([0.0]), tick_s=0.002, window_s=0.34)
    robot, person = np.array([0.0, 0.0]), np.array([[0.5, 0.0]])
    for k in range(400):
        rec.on_tick(10.0, 1.0, robot, np.array([base_vx, 0.0]), person, np.array([False]), drive_of_tick(k))
    rec.on_tick(10.0, 1.0, robot, np.array([base_vx, 0.0]), person, np.array([True]), drive_of_tick(400))
    return m


def test_a_drifting_standing_robot_is_not_at_fault_but_one_braking_into_someone_is():
    """The base drifting toward a person while the firmware outputs zero (a trot in place) is 'other';
    braking from 0.5 m/s to 0 during the last trot cycle is still at fault. The base-only count keeps both."""
    drifting = _contact_after(lambda k: 0.0)
    assert (drifting.at_fault_collisions, drifting.other_collisions, drifting.at_fault_base) == (0, 1, 1)
    assert "not driving (firmware 0.00 m/s)" in drifting.events[0]
    braking = _contact_after(lambda k: max(0.0, 0.5 * (1.0 - (k - 230) / 170)) if k >= 230 else 0.5)
    assert (braking.at_fault_collisions, braking.other_collisions, braking.at_fault_base) == (1, 0, 1)
    stopped = _contact_after(lambda k: 0.5 if k < 200 else 0.0)  # stopped 0.4 s before the contact
    assert (stopped.at_fault_collisions, stopped.at_fault_base) == (0, 1)


def test_scenario_files_load():
    names = scenario_names()
    assert {"eth_00", "hotel_00", "zara01_00", "zara02_00", "students03_00"} <= set(names)
    for name in names:
        assert load_scenario(name).name == name
    with pytest.raises(ValueError, match="unknown key"):
        Scenario.from_json(
            {"name": "x", "scene": "eth", "start_step": 0, "start_m": [0, 0], "goal_m": [5, 0], "speed": 1}
        )


@pytest.mark.slow
def test_ten_second_episode_writes_its_run_folder(tmp_path):
    base = load_scenario("zara01_00")
    scenario = Scenario("zara01_10s", base.scene, base.start_step, base.start_m, base.goal_m, time_limit_s=10.0)
    outcome = run_task(suite_task(scenario, "sg-lstm", "truth", out_dir=str(tmp_path)))
    m = outcome.metrics
    assert not m.fell and outcome.error == ""
    stop_s = STOP_PERIODS / 50.0 + STOP_TICKS * 0.002  # edge-run's orderly stop after the episode
    assert m.reached or m.sim_s == pytest.approx(11.0 + stop_s, abs=0.01)  # 1 s stand-up + 10 s, or the goal first
    t = outcome.timing  # every 1/30 s after the stand-up a frame ran, or was dropped behind an overrun
    assert t["frames"] + t["dropped_frames"] == pytest.approx(30 * (m.sim_s - 1.0 - stop_s), abs=2)
    assert m.controller_ms_p50 > 0
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["predictor"] == "sg-lstm" and doc["model_files"]["model"].endswith("sg-lstm_zara1.sgm")
    for key in (
        "success",
        "at_fault_collisions",
        "other_collisions",
        "group_splits",
        "group_space_s",
        "min_distance_m",
        "time_ratio",
        "fell",
        "realtime_factor",
    ):
        assert key in doc["metrics"], key
    assert doc["scenario"]["name"] == "zara01_10s"
    assert (tmp_path / "topdown.png").stat().st_size > 1000
    frames = [decode_can_message(msg) for msg in can.LogReader(str(tmp_path / CAN_LOG))]
    commands = [f for f in frames if isinstance(f, Command)]
    poses = [f for f in frames if isinstance(f, StatePose)]
    assert len(commands) > 400 and len(poses) > 400  # 50 Hz each way for 11 s
    assert max(c.speed_mps for c in commands) > 0.5  # the controller drove it
    moved_m = max(np.hypot(p.x_m, p.y_m) for p in poses)
    assert moved_m > 5.0  # the odometry the firmware reported: it walked


def test_contact_events_give_the_bearing_from_the_heading():
    m = EpisodeMetrics("x", "zara01")
    rec = MetricsRecorder(m, np.array([1]), np.array([-1]), np.array([0.0]))
    robot, person = np.array([0.0, 0.0]), np.array([[0.0, 0.5]])  # straight to the robot's left ...
    rec.on_tick(10.0, 1.0, robot, np.array([0.0, 0.0]), person, np.array([True]), 0.0, math.pi / 2)  # ... facing +y
    assert "bearing +0 deg" in m.events[0]
    m = EpisodeMetrics("x", "zara01")
    rec = MetricsRecorder(m, np.array([1]), np.array([-1]), np.array([0.0]))
    rec.on_tick(10.0, 1.0, robot, np.array([0.0, 0.0]), person, np.array([True]), 0.0, 0.0)  # facing +x: on the left
    assert "bearing +90 deg" in m.events[0]
