"""One closed-loop episode: edge logic -> host -> CAN -> firmware -> gait -> MuJoCo, in sim time.

    edge (10 Hz)   ground-truth tracker (sim positions) -> entities, groups
                   -> predictor -> GVO Controller.step -> (u_s, u_phi)
    host           firmware_bridge CanHost: setpoint, 50 Hz command + 10 Hz heartbeat
                   (sent in sim time with send_now; the stream thread is off)
    CAN            python-can `virtual`, in this process; the host logs every frame
    firmware       FirmwareCanLink -> FirmwareNode -> FirmwareRuntime -> TrotGait (500 Hz)
    hardware       SimLowLevel (LowCmd bytes, CRC, motor PD) + Go2World (physics, people)
    camera         RgbdCamera rendered at `camera_hz` (perception uses ground truth until the
                   detector lands; the frames cost what they cost, and can go to an MP4)

The robot reports its odometry over CAN (start frame); the host side turns it
into the scene frame with the scenario's start pose, the frame entities and
goal are in. Before setting off the robot stands up for `warmup_s` with the
crowd held at the start instant. Deterministic: one thread drives everything;
before each controller step it waits until the host's receive thread has
taken every frame the firmware sent.

Run folder: metrics.json (metrics, scenario, configs), can.blf, topdown.png,
camera.mp4 (with `video`).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import can
import cv2
import numpy as np

from edge.gvo import Controller
from edge.gvo_config import GVOConfig
from edge.gvo_kinematics import RobotState
from edge.gvo_predict import PREDICTORS, make_predictor
from firmware_bridge.can_log import CanLog
from firmware_bridge.clock import s_to_ns
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError, TransportError
from firmware_bridge.firmware_link import FirmwareCanLink
from firmware_bridge.host_can import CanHost, CanHostConfig
from sim.camera import RgbdCamera
from sim.crowd import CrowdReplay, parked
from sim.crowd_contact import CrowdContact
from sim.crowd_perception import GroundTruthTracker
from sim.episode_metrics import EpisodeMetrics, MetricsRecorder
from sim.go2_world import Go2World
from sim.scenario import Scenario
from sim.sim_robot import ESTIMATORS, SimRobot
from sim.topdown import Trace, draw_topdown
from training.replay_crowd import Replay, load_replay

_CHANNELS = itertools.count()


@dataclass(frozen=True)
class ClosedLoopConfig(FrozenConfig):
    control_hz: float = 10.0  # edge rate: tracker, predictor, GVO
    host_hz: float = 50.0  # host command stream
    camera_hz: float = 15.0  # 0: no camera
    warmup_s: float = 1.0
    goal_radius_m: float = 0.5
    time_limit_factor: float = 3.0  # x straight-line time at the planner's top speed
    sense_range_m: float = 10.0
    obs_len: int = 8
    predictor: str = "cv"
    estimator: str = "truth"  # the gait's base velocity: "truth" (sim odometry) or "legs"
    video: bool = False
    prediction_plot_hz: float = 1.0

    def __post_init__(self) -> None:
        require_positive(
            "ClosedLoopConfig",
            control_hz=self.control_hz,
            host_hz=self.host_hz,
            goal_radius_m=self.goal_radius_m,
            time_limit_factor=self.time_limit_factor,
            sense_range_m=self.sense_range_m,
            prediction_plot_hz=self.prediction_plot_hz,
        )
        if self.camera_hz < 0 or self.warmup_s < 0:
            raise ConfigError("ClosedLoopConfig: camera_hz and warmup_s must be >= 0")
        if self.predictor not in PREDICTORS:
            raise ConfigError(f"ClosedLoopConfig.predictor must be one of {', '.join(PREDICTORS)}")
        if self.estimator not in ESTIMATORS:
            raise ConfigError(f"ClosedLoopConfig.estimator must be one of {', '.join(ESTIMATORS)}")
        if self.video and self.camera_hz <= 0:
            raise ConfigError("ClosedLoopConfig: video needs camera_hz > 0")


def run_episode(
    scenario: Scenario,
    config: ClosedLoopConfig | None = None,
    gvo: GVOConfig | None = None,
    out_dir: Path | None = None,
    replay: Replay | None = None,
) -> EpisodeMetrics:
    cfg = config or ClosedLoopConfig()
    gvo = gvo or GVOConfig()
    replay = replay if replay is not None else load_replay(scenario.scene)
    car = gvo.car
    straight_s = scenario.length_m / car.speed_max_mps
    limit_s = scenario.time_limit_s or cfg.time_limit_factor * straight_s
    k0 = scenario.start_step
    if k0 >= replay.n_steps - 1:
        raise ConfigError(f"scenario {scenario.name}: start_step {k0} is past the end of {scenario.scene}")
    t0_replay_s = k0 * replay.dt_s
    crowd = CrowdReplay.window(replay, max(k0 - cfg.obs_len, 0), k0 + int(math.ceil(limit_s / replay.dt_s)) + 1)
    bodies = crowd.person_bodies()
    world = Go2World(persons=bodies)
    sx, sy = scenario.start_m
    yaw0 = scenario.start_yaw_rad
    world.reset(sx, sy, yaw0)
    c0, s0 = math.cos(yaw0), math.sin(yaw0)
    goal = np.array(scenario.goal_m)

    channel = f"sgnav-sim-{os.getpid()}-{next(_CHANNELS)}"
    robot_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel)
    log = CanLog(out_dir / "can.blf") if out_dir is not None else None
    robot = SimRobot(world, link_factory=lambda node: FirmwareCanLink(robot_bus, node), estimator=cfg.estimator)
    host = CanHost(host_bus, CanHostConfig(stream=False), clock=robot.clock, log=log)
    camera = RgbdCamera(world) if cfg.camera_hz > 0 else None
    video = None
    if cfg.video and out_dir is not None:
        k = world.camera_config
        video = cv2.VideoWriter(
            str(out_dir / "camera.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), cfg.camera_hz, (k.width_px, k.height_px)
        )
    tracker = GroundTruthTracker(crowd, cfg.sense_range_m, cfg.obs_len)
    controller = Controller(gvo, make_predictor(cfg.predictor))
    contact = CrowdContact(world)
    metrics = EpisodeMetrics(scenario.name, scenario.scene, straight_s=straight_s)
    recorder = MetricsRecorder(metrics, crowd.ped_ids, crowd.labels, crowd.seen_from_s)
    trace = Trace()
    step_ns: list[int] = []

    host_ns = s_to_ns(1.0 / cfg.host_hz)
    control_ns = s_to_ns(1.0 / cfg.control_hz)
    camera_ns = s_to_ns(1.0 / cfg.camera_hz) if camera is not None else 0
    plot_every = max(1, round(cfg.control_hz / cfg.prediction_plot_hz))
    warm_ns = s_to_ns(cfg.warmup_s)
    end_ns = warm_ns + s_to_ns(min(limit_s, crowd.t_end_s - t0_replay_s))
    next_host = next_control = next_frame = 0
    steer_cmd = 0.0
    control_count = 0
    prev_robot = np.array([sx, sy])
    prev_people = crowd.positions_at(t0_replay_s)
    wall0 = time.perf_counter()
    try:
        while robot.t_ns < end_ns:
            t_ns = robot.t_ns
            ep_t_s = (t_ns - warm_ns) * 1e-9
            replay_t_s = t0_replay_s + max(ep_t_s, 0.0)
            people = crowd.positions_at(replay_t_s)  # (n, 2)
            world.set_person_xy(parked(people))
            if t_ns >= next_host:
                host.send_now()
                next_host += host_ns
            robot.tick()
            if world.fallen():
                metrics.fell = True
                metrics.events.append(f"t={ep_t_s:5.1f} s FALL")
                break
            base = world.base_pos_m()
            base_xy = np.array(base[0:2])
            if ep_t_s >= 0.0:
                vel_xy = np.array(world.base_vel_world_mps()[0:2])
                touching = contact.touching(people)
                before = metrics.at_fault_collisions + metrics.other_collisions
                recorder.on_tick(replay_t_s, ep_t_s, base_xy, vel_xy, people, touching)
                if metrics.at_fault_collisions + metrics.other_collisions > before:
                    trace.collisions_xy.append(base_xy.copy())
            if t_ns >= next_control:
                next_control += control_ns
                _sync_host(host, robot.link)
                state = host.latest_state()
                if state is None:
                    pose = RobotState(sx, sy, yaw0, 0.0, steer_cmd, replay_t_s)
                else:
                    pose = RobotState(
                        sx + c0 * state.x_m - s0 * state.y_m,
                        sy + s0 * state.x_m + c0 * state.y_m,
                        math.remainder(yaw0 + state.yaw_rad, math.tau),
                        max(state.vx_mps, 0.0),
                        steer_cmd,
                        replay_t_s,
                    )
                if ep_t_s < 0.0:
                    host.set_setpoint(0.0, 0.0)  # stand up in place; the node arms on these
                else:
                    entities = tracker.observe(replay_t_s, np.array([pose.x_m, pose.y_m]))
                    t_step = time.perf_counter_ns()
                    cmd = controller.step(pose, entities, goal)
                    step_ns.append(time.perf_counter_ns() - t_step)
                    steer_cmd = cmd.steer_rad
                    host.set_setpoint(cmd.speed_mps, cmd.steer_rad)
                    recorder.on_control(
                        ep_t_s, 1.0 / cfg.control_hz, prev_robot, base_xy, pose.speed_mps, prev_people, people
                    )
                    trace.robot_xy.append(base_xy.copy())
                    trace.people_xy.append(people.copy())
                    dbg = controller.debug
                    if dbg is not None and control_count % plot_every == 0 and dbg.chosen >= 0:
                        trace.predictions.append((dbg.obstacle_centres_m.copy(), dbg.path_m.copy()))
                    control_count += 1
                    if math.hypot(base_xy[0] - goal[0], base_xy[1] - goal[1]) <= cfg.goal_radius_m:
                        metrics.reached = True
                        metrics.time_s = ep_t_s
                        break
                prev_robot, prev_people = base_xy, people
            if camera is not None and t_ns >= next_frame:
                next_frame += camera_ns
                frame = camera.render()
                metrics.camera_frames += 1
                if video is not None:
                    video.write(np.ascontiguousarray(frame.rgb[:, :, ::-1]))
    finally:
        wall_s = time.perf_counter() - wall0
        host.close()
        host_bus.shutdown()
        robot_bus.shutdown()
        if log is not None:
            log.stop()
        if camera is not None:
            camera.close()
        if video is not None:
            video.release()
    metrics.sim_s = robot.t_ns * 1e-9
    metrics.wall_s = wall_s
    metrics.realtime_factor = metrics.sim_s / max(wall_s, 1e-9)
    if not metrics.reached:
        metrics.time_s = max((robot.t_ns - warm_ns) * 1e-9, 0.0)
    metrics.success = metrics.reached and metrics.at_fault_collisions == 0 and not metrics.fell
    if step_ns:
        ms = np.asarray(step_ns, dtype=np.float64) / 1e6
        metrics.controller_ms_p50 = float(np.percentile(ms, 50))
        metrics.controller_ms_p99 = float(np.percentile(ms, 99))
    if out_dir is not None:
        write_run_folder(out_dir, scenario, cfg, gvo, metrics, trace, bodies)
    return metrics


def _sync_host(host: CanHost, link: FirmwareCanLink, timeout_s: float = 2.0) -> None:
    """Wait until the host's receive thread has taken every frame the firmware has sent."""
    sent = 2 * link.counters.states_sent + link.counters.heartbeats_sent
    deadline = time.monotonic() + timeout_s
    while host.stats().frames_received < sent:
        if time.monotonic() > deadline:
            raise TransportError(f"host received {host.stats().frames_received} of {sent} firmware frames")
        time.sleep(0.0001)


def write_run_folder(
    out_dir: Path,
    scenario: Scenario,
    cfg: ClosedLoopConfig,
    gvo: GVOConfig,
    metrics: EpisodeMetrics,
    trace: Trace,
    bodies: list,
) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {
        "metrics": metrics.to_json(),
        "scenario": scenario.to_json(),
        "closed_loop": cfg.to_dict(),
        "gvo": gvo.to_dict(),
    }
    (out_dir / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
    rgb = np.array([b.rgba[:3] for b in bodies]).reshape(-1, 3)
    verdict = "ok" if metrics.success else ("FALL" if metrics.fell else "FAIL")
    title = (
        f"{scenario.name}: {verdict}  t={metrics.time_s:.1f}/{metrics.straight_s:.1f} s  "
        f"at-fault {metrics.at_fault_collisions} other {metrics.other_collisions} "
        f"splits {metrics.group_splits}  min {metrics.min_distance_m:.2f} m"
    )
    draw_topdown(out_dir / "topdown.png", trace, scenario.start_m, scenario.goal_m, rgb, title)
