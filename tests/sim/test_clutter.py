"""Clutter in the scenes: placed where nobody walks, solid in the world, seen, avoided and counted."""

import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from edge.perception.range_detector import RangeDetector  # noqa: E402
from edge.plan.config import GVOConfig  # noqa: E402
from edge.plan.gvo import Controller  # noqa: E402
from edge.predict.registry import ConstantVelocityPredictor  # noqa: E402
from edge.replay.crowd import SCENES, load_replay  # noqa: E402
from edge.runtime.build import tracker  # noqa: E402
from edge.runtime.pipeline import DryRunSink, Frame, Pipeline, TruthPerception  # noqa: E402
from edge.runtime.scheduler import Scheduler, SchedulerConfig  # noqa: E402
from edge.runtime.sensor_perception import RangePerception  # noqa: E402
from sim.crowd.clutter import (  # noqa: E402
    ENDS_CLEAR_M,
    GAP_M,
    Clutter,
    clutter_boxes,
    clutter_disks,
    footprint_distance_m,
    footprint_gap_m,
)
from sim.crowd.contact import ClutterContact  # noqa: E402
from sim.crowd.replay import CrowdReplay  # noqa: E402
from sim.crowd.scenario import Scenario, load_scenario, scenario_names, suite_scenarios, time_allowed_s  # noqa: E402
from sim.episodes.episode import EpisodeConfig, SimSource  # noqa: E402
from sim.episodes.metrics import EpisodeMetrics, MetricsRecorder  # noqa: E402
from sim.robot.world import Go2World  # noqa: E402
from sim.sensors.lidar import Lidar  # noqa: E402

MAX_PERSON_RADIUS_M = 0.27  # the largest random appearance (sim.episodes.episode.random_appearance)


@pytest.fixture(scope="module")
def scenarios() -> list[Scenario]:
    """The scenario files and one suite draw per scene (placing their clutter takes a while: once)."""
    cfg = EpisodeConfig()
    suite = suite_scenarios(SCENES, 1, 0, GVOConfig().car.speed_max_mps, cfg.time_limit_factor)
    return [load_scenario(n) for n in scenario_names()] + suite


def test_every_scene_has_clutter_and_no_replayed_pedestrian_walks_through_it(scenarios):
    """Over the episode's whole crowd window (what the sim replays, at 20 ms), every person's capsule
    stays clear of every box; the boxes keep off the start and the goal and apart from each other."""
    cfg = EpisodeConfig()
    for sc in scenarios:
        kinds = {c.kind for c in sc.clutter}
        assert len(sc.clutter) >= 2 and "pole" in kinds, f"{sc.name}: clutter {sc.clutter}"
        replay = load_replay(sc.scene)
        allowed = time_allowed_s(sc, GVOConfig().car.speed_max_mps, cfg.time_limit_factor)
        crowd = CrowdReplay.window(replay, sc.start_step, sc.start_step + math.ceil(allowed / replay.dt_s) + 1)
        t0 = sc.start_step * replay.dt_s
        walked = np.concatenate([crowd.positions_at(t0 + t) for t in np.arange(0.0, allowed, 0.02)])
        walked = walked[~np.isnan(walked[:, 0])]
        ends = np.array([sc.start_m, sc.goal_m])
        for i, item in enumerate(sc.clutter):
            gap = float(footprint_distance_m(walked, item).min())
            assert gap > MAX_PERSON_RADIUS_M + 0.1, f"{sc.name}: someone walks {gap:.2f} m from {item}"
            assert footprint_distance_m(ends, item).min() >= ENDS_CLEAR_M - 1e-9
            for other in sc.clutter[:i]:
                assert footprint_gap_m(item, other) >= GAP_M - 1e-9
    # deterministic: the same draw gives the same clutter
    again = suite_scenarios(SCENES, 1, 0, GVOConfig().car.speed_max_mps, cfg.time_limit_factor)
    assert [s.clutter for s in again] == [s.clutter for s in scenarios[len(scenario_names()):]]


def test_some_clutter_stands_on_the_robots_straight_line(scenarios):
    on_line = 0
    for sc in scenarios:
        s, g = np.array(sc.start_m), np.array(sc.goal_m)
        u = (g - s) / np.linalg.norm(g - s)
        for c in sc.clutter:
            rel = np.array(c.xy_m) - s
            on_line += c.kind == "pole" and abs(rel[0] * u[1] - rel[1] * u[0]) < 0.5 and 0 < rel @ u < sc.length_m
    assert on_line >= 5  # the robot must go round them


def test_scenario_files_carry_their_clutter_and_refuse_unknown_kinds():
    sc = load_scenario("zara01_00")
    assert Scenario.from_json(sc.to_json()) == sc and len(sc.clutter) >= 4
    with pytest.raises(ValueError, match="kind"):
        Scenario.from_json({**sc.to_json(), "clutter": [{"kind": "tree", "xy_m": [0.0, 0.0]}]})
    with pytest.raises(ValueError, match="unknown key"):
        Scenario.from_json({**sc.to_json(), "clutter": [{"kind": "pole", "xy_m": [0.0, 0.0], "size": 1}]})


def test_a_box_the_robot_stands_in_is_a_clutter_contact_counted_once():
    far = Clutter("pole", (5.0, 0.0))
    touching = Clutter("bin", (0.45, 0.0))  # its face 0.2 m ahead of the base origin: in the head
    boxes = clutter_boxes((far, touching))
    world = Go2World(boxes=boxes)
    world.reset(0.0, 0.0, 0.0)  # mj_forward: the contacts of this pose
    contact = ClutterContact(world, [b.name for b in boxes])
    assert contact.touching().tolist() == [False, True]
    m = EpisodeMetrics("x", "zara01")
    rec = MetricsRecorder(m, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0),
                          clutter_names=tuple(b.name for b in boxes))
    assert rec.on_clutter(1.0, contact.touching(), 0.2) == 1
    assert rec.on_clutter(1.1, contact.touching(), 0.2) == 0  # still touching: no recount
    assert m.clutter_contacts == 1 and "CLUTTER contact with clutter_01_bin" in m.events[0]
    world.reset(-2.0, 0.0, 0.0)  # stepped back: nothing touches
    assert not contact.touching().any()
    with pytest.raises(ValueError, match="no geom"):
        ClutterContact(world, ["nothing_here"])


def test_the_truth_path_hands_the_scenes_clutter_to_the_controller():
    sc = load_scenario("zara01_00")
    replay = load_replay(sc.scene)
    crowd = CrowdReplay.window(replay, sc.start_step, sc.start_step + 30)
    source = SimSource(sc, crowd, lambda: None, None, 10.0)
    source.replay_t_s = sc.start_step * replay.dt_s
    frame = source.read()
    disk_xy, disk_r = clutter_disks(sc.clutter)
    near = np.hypot(*(source.to_odom(disk_xy)).T) - disk_r <= 10.0
    assert 0 < near.sum() == len(frame.truth_static_radius_m)
    np.testing.assert_allclose(frame.truth_static_xy_m, source.to_odom(disk_xy)[near])
    predictor = ConstantVelocityPredictor()
    pipeline = Pipeline(
        TruthPerception(predictor.obs_len, predictor.dt_s, 30.0), predictor, Controller(GVOConfig()), DryRunSink(),
        Scheduler(SchedulerConfig(fps=30.0)), source.to_odom(np.array([sc.goal_m]))[0],
    )
    pipeline.run_frame(lambda: frame)
    debug = pipeline.controller.debug
    static = debug.obstacle_entity == -1
    assert static.sum() == near.sum()
    np.testing.assert_allclose(debug.obstacle_centres_m[static, 0], frame.truth_static_xy_m)
    np.testing.assert_allclose(debug.obstacle_centres_m[static, -1], frame.truth_static_xy_m)  # they stay put


def test_the_lidar_path_hands_a_pole_it_sweeps_to_the_controller():
    pole = Clutter("pole", (2.0, 0.5))
    world = Go2World(boxes=clutter_boxes((pole,)))
    world.reset(0.0, 0.0, 0.0)
    perception = RangePerception(RangeDetector(), tracker(8, 0.4, 30.0))
    frame = Frame(0.0, 0.0, 0.0, 0.0, 0.0, scan=Lidar(world, seed=1).scan(0.0))
    perception.track(frame, perception.project(frame, perception.detect(frame)))
    xy, r = perception.static_obstacles(frame)
    assert xy.shape[0] >= 1
    d = np.hypot(xy[:, 0] - 2.0, xy[:, 1] - 0.5)
    k = int(np.argmin(d))
    assert d[k] < 0.15 and 0.04 < r[k] < 0.3  # the post, a body of about its width


@pytest.mark.slow
def test_an_episode_that_touches_clutter_is_no_success():
    """A bin at the robot's shoulder as it sets off (0.45 m to its left, inside what the planner keeps
    clear): its legs brush the bin, and the episode counts the contact once, marks it and fails."""
    from dataclasses import replace

    from sim.episodes.tasks import run_task, suite_task

    base = load_scenario("zara01_00")
    c, s = math.cos(base.start_yaw_rad), math.sin(base.start_yaw_rad)
    at = (base.start_m[0] - 0.1 * c - 0.45 * s, base.start_m[1] - 0.1 * s + 0.45 * c)
    sc = replace(base, name="zara01_bin", time_limit_s=1.5, clutter=(Clutter("bin", at, base.start_yaw_rad),))
    outcome = run_task(suite_task(sc, "cv", "truth", fps=10.0))
    m = outcome.metrics
    assert outcome.error == ""
    assert m.clutter_contacts == 1 and not m.success
    assert any("CLUTTER contact with clutter_00_bin" in e for e in m.events)
    assert outcome.per_episode()["clutter_contacts"] == 1
