"""The in-process MuJoCo source for `edge-run --sim SCENARIO`, in lockstep on the sim clock.

    result = run_edge_sim(scenario, make_pipeline, EdgeSimConfig(fps=30), can_log_path, stop=event)

Everything but the edge compute runs in simulated time, one thread, deterministic
(the same order of events as `sim.closed_loop`): physics and the firmware every 2 ms
(SimRobot), the host's 50 Hz command stream and 10 Hz heartbeat (CanHost with its stream
thread off, `send_now` on the sim clock) over python-can `virtual` on a private channel,
and a perception frame every 1/fps of sim time. A frame is the firmware's odometry (the
host's latest State: the robot's start frame is the odometry frame) plus, for
ground-truth perception, the people within `sense_range_m` in that frame (and, with
`render`, the head camera's RGB-D). The edge pipeline's compute is measured with
perf_counter_ns and the scheduler applies its overrun policy from those measurements;
the sim clock does not wait for it (the command is applied at the frame's sim time), and a
frame whose measured compute ran past the next frames' capture times drops those frames, as
in real time. Results are deterministic as long as the policy skips and drops nothing.

Metrics are the closed loop's (`sim.episode_metrics`): success, at-fault and other
collisions, robot-caused group splits, group space, minimum distance.

Every episode ends with the same orderly stop as a live edge-run (`firmware_bridge.host.orderly_stop`:
zero speed for STOP_PERIODS host periods, then a latched EStop), in sim time. A stage or the sim
that raises ends the episode there: the robot is stopped in order all the same and the result
carries the error (`EdgeSimResult.error`), so the caller can write its run folder and fail.

The CAN log is stamped on the sim clock (seconds since the sim started): the host stamps what it
sends and the firmware what it sends, with the virtual buses keeping the sender's stamp.
"""

from __future__ import annotations

import colorsys
import itertools
import math
import os
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from edge.pipeline import CommandSink, Frame, FrameResult, Pipeline
from edge.replay.crowd import load_replay
from firmware_bridge.can_log import CanLog
from firmware_bridge.clock import s_to_ns
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError
from firmware_bridge.firmware_link import FirmwareCanLink
from firmware_bridge.host import STOP_PERIODS, HostStats
from firmware_bridge.host_can import CanHost, CanHostConfig
from firmware_bridge.messages import EStopReason
from sim.camera import RgbdCamera
from sim.crowd import CrowdReplay, parked
from sim.crowd_contact import CrowdContact
from sim.episode_metrics import EpisodeMetrics, MetricsRecorder
from sim.go2_world import Go2World
from sim.scenario import Scenario
from sim.sim_robot import ESTIMATORS, SimRobot, sync_host
from sim.topdown import Trace

_CHANNELS = itertools.count()
STOP_TICKS = 50  # 0.1 s of sim after an EStop so the firmware takes it before the bus closes
LOG_CLOCK = "sim"  # what the CAN log's timestamps count: seconds of simulated time since the sim started


@dataclass(frozen=True)
class EdgeSimConfig(FrozenConfig):
    fps: float = 30.0
    host_hz: float = 50.0
    duration_s: float = 0.0  # simulated seconds after the stand-up; 0: the scenario's time limit
    warmup_s: float = 1.0
    goal_radius_m: float = 0.5
    time_limit_factor: float = 3.0
    sense_range_m: float = 10.0
    obs_len: int = 8  # replay context before the start
    render: bool = False  # head camera RGB-D into every frame (the detector needs it)
    estimator: str = "truth"
    bus_channel: str = ""  # python-can virtual channel; "": a private one
    appearance_seed: int = -1  # >= 0: random colour and size per person from this seed (not by group)
    require_feedback: bool = True  # the host refuses to arm until the firmware's state arrives (edge-run)

    def __post_init__(self) -> None:
        require_positive(
            "EdgeSimConfig",
            fps=self.fps,
            host_hz=self.host_hz,
            goal_radius_m=self.goal_radius_m,
            time_limit_factor=self.time_limit_factor,
            sense_range_m=self.sense_range_m,
        )
        if self.duration_s < 0 or self.warmup_s < 0:
            raise ConfigError("EdgeSimConfig: duration_s and warmup_s must be >= 0")
        if self.estimator not in ESTIMATORS:
            raise ConfigError(f"EdgeSimConfig.estimator must be one of {', '.join(ESTIMATORS)}")


@dataclass
class EdgeSimResult:
    metrics: EpisodeMetrics
    trace: Trace
    person_rgb: np.ndarray  # (n, 3) colours for the top-down plot
    host: HostStats
    firmware_trips: int  # failsafe trips before the final EStop
    firmware_accepted: int
    path_odom_m: list[tuple[float, float]] = field(default_factory=list)
    stopped_by_signal: bool = False
    goal_odom_m: tuple[float, float] = (0.0, 0.0)
    channel: str = ""  # the python-can virtual channel the host and the firmware shared
    error: str = ""  # "Type: message" of what ended the episode early ("" when nothing raised)
    error_traceback: str = ""


class SimSource:
    """Builds each frame from the sim: odometry from the host's State, people in the odometry frame."""

    def __init__(
        self, scenario: Scenario, crowd: CrowdReplay, host: CanHost, camera: RgbdCamera | None, range_m: float
    ):
        self.crowd = crowd
        self.host = host
        self.camera = camera
        self.range_m = range_m
        self.x0, self.y0 = scenario.start_m
        yaw0 = scenario.start_yaw_rad
        self.c0, self.s0 = math.cos(yaw0), math.sin(yaw0)
        self.t_s = 0.0
        self.replay_t_s = 0.0
        self._cam = None  # the frame grab() rendered, taken by the next read()

    def to_odom(self, xy_m: np.ndarray) -> np.ndarray:
        """(n, 2) scene (world) frame -> odometry frame (the robot's start pose)."""
        dx, dy = xy_m[:, 0] - self.x0, xy_m[:, 1] - self.y0
        return np.stack([self.c0 * dx + self.s0 * dy, -self.s0 * dx + self.c0 * dy], axis=1)

    def grab(self) -> None:
        """Render the head camera for the next frame: the sensor's work, outside the edge's timing (on a
        robot the camera renders nothing on the board; the capture stage times taking the frame)."""
        if self.camera is not None:
            self._cam = self.camera.render()

    def read(self) -> Frame:
        state = self.host.latest_state()
        x, y, yaw, v = (0.0, 0.0, 0.0, 0.0) if state is None else (state.x_m, state.y_m, state.yaw_rad, state.vx_mps)
        people = self.to_odom(self.crowd.positions_at(self.replay_t_s))  # (n, 2), NaN absent
        d = np.hypot(people[:, 0] - x, people[:, 1] - y)
        seen = np.flatnonzero(~np.isnan(people[:, 0]) & (d <= self.range_m))
        rgb = depth = None
        if self.camera is not None:
            cam = self._cam if self._cam is not None else self.camera.render()
            self._cam = None
            rgb, depth = cam.rgb.copy(), cam.depth_m.copy()
        return Frame(
            self.t_s, x, y, yaw, v, rgb, depth, people[seen], self.crowd.ped_ids[seen], self.crowd.labels[seen]
        )


def run_edge_sim(
    scenario: Scenario,
    make_pipeline: Callable[[CommandSink], Pipeline],
    config: EdgeSimConfig | None = None,
    can_log_path: Path | None = None,
    stop: threading.Event | None = None,
    on_frame: Callable[[FrameResult], None] | None = None,
    speed_max_mps: float = 1.0,
) -> EdgeSimResult:
    """One episode; `speed_max_mps` (the planner's top speed) sets the straight-line time and the limit."""
    cfg = config or EdgeSimConfig()
    stop = stop or threading.Event()
    replay = load_replay(scenario.scene)
    straight_s = scenario.length_m / speed_max_mps
    limit_s = scenario.time_limit_s or cfg.time_limit_factor * straight_s
    run_s = cfg.duration_s if cfg.duration_s > 0 else limit_s
    k0 = scenario.start_step
    if k0 >= replay.n_steps - 1:
        raise ConfigError(f"scenario {scenario.name}: start_step {k0} is past the end of {scenario.scene}")
    t0_replay_s = k0 * replay.dt_s
    last = k0 + int(math.ceil(max(run_s, limit_s) / replay.dt_s)) + 1
    crowd = CrowdReplay.window(replay, max(k0 - cfg.obs_len, 0), last)
    bodies = crowd.person_bodies(*random_appearance(crowd.n_people, cfg.appearance_seed))
    world = Go2World(persons=bodies)
    sx, sy = scenario.start_m
    world.reset(sx, sy, scenario.start_yaw_rad)
    goal = np.array(scenario.goal_m)

    channel = cfg.bus_channel or f"sgnav-edge-sim-{os.getpid()}-{next(_CHANNELS)}"
    # both ends keep the sender's stamp: the host and the firmware stamp their frames on the sim clock
    robot_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    host_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    log = CanLog(can_log_path, clock=LOG_CLOCK) if can_log_path is not None else None
    robot = SimRobot(
        world,
        link_factory=lambda node: FirmwareCanLink(robot_bus, node, bus_clock=node.clock),
        estimator=cfg.estimator,
    )
    host = CanHost(
        host_bus,
        CanHostConfig(stream=False, rate_hz=cfg.host_hz, require_feedback=cfg.require_feedback),
        clock=robot.clock,
        log=log,
        stamp_clock=robot.clock,
    )
    camera = RgbdCamera(world) if cfg.render else None
    source = SimSource(scenario, crowd, host, camera, cfg.sense_range_m)
    goal_odom = source.to_odom(goal[None, :])[0]
    pipeline = make_pipeline(host)
    pipeline.goal_m = goal_odom.copy()

    contact = CrowdContact(world)
    metrics = EpisodeMetrics(scenario.name, scenario.scene, straight_s=straight_s)
    recorder = MetricsRecorder(metrics, crowd.ped_ids, crowd.labels, crowd.seen_from_s)
    trace = Trace()
    path_odom: list[tuple[float, float]] = []

    host_ns = s_to_ns(1.0 / cfg.host_hz)
    frame_ns = s_to_ns(1.0 / cfg.fps)
    warm_ns = s_to_ns(cfg.warmup_s)
    end_ns = warm_ns + s_to_ns(min(run_s, crowd.t_end_s - t0_replay_s))
    next_host = next_frame = 0
    prev_robot = np.array([sx, sy])
    prev_people = crowd.positions_at(t0_replay_s)
    stopped = False
    trips_before_stop = 0
    drop_pending = 0
    error = error_tb = ""

    def run_for(ticks: int) -> None:
        """Physics, firmware and the host's stream on the sim clock, with no new setpoint."""
        nonlocal next_host
        for _ in range(ticks):
            if robot.t_ns >= next_host:
                sync_host(host, robot.link)
                host.send_now()
                next_host += host_ns
            robot.tick()

    wall0 = time.perf_counter()
    try:
        try:
            while robot.t_ns < end_ns:
                if stop.is_set():
                    stopped = True
                    break
                t_ns = robot.t_ns
                ep_t_s = (t_ns - warm_ns) * 1e-9
                replay_t_s = t0_replay_s + max(ep_t_s, 0.0)
                people = crowd.positions_at(replay_t_s)  # (n, 2)
                world.set_person_xy(parked(people))
                if t_ns >= next_host:
                    sync_host(host, robot.link)  # the host hears the firmware as it is now (it arms only on that)
                    host.send_now()
                    next_host += host_ns
                out = robot.tick()
                if world.fallen():
                    metrics.fell = True
                    metrics.events.append(f"t={ep_t_s:5.1f} s FALL")
                    break
                base_xy = np.array(world.base_pos_m()[0:2])
                if ep_t_s >= 0.0:
                    vel_xy = np.array(world.base_vel_world_mps()[0:2])
                    before = metrics.at_fault_collisions + metrics.other_collisions
                    touching = contact.touching(people)
                    recorder.on_tick(
                        replay_t_s, ep_t_s, base_xy, vel_xy, people, touching, out.vx_mps,
                        world.base_yaw_rad() if touching.any() else None,  # the heading only for a contact's event
                    )
                    if metrics.at_fault_collisions + metrics.other_collisions > before:
                        trace.collisions_xy.append(base_xy.copy())
                if t_ns < next_frame:
                    continue
                next_frame += frame_ns
                sync_host(host, robot.link)
                if ep_t_s < 0.0:
                    host.set_setpoint(0.0, 0.0)  # stand up in place; the node arms on these
                    prev_robot, prev_people = base_xy, people
                    continue
                if drop_pending > 0:  # the last frame's compute ran past this frame's capture: never queued
                    drop_pending -= 1
                    pipeline.scheduler.dropped_frames += 1
                    continue
                source.t_s, source.replay_t_s = ep_t_s, replay_t_s
                source.grab()
                result = pipeline.run_frame(source.read)
                drop_pending = int(result.report.e2e_ns // frame_ns)
                if on_frame is not None:
                    on_frame(result)
                speed = result.frame.speed_mps if result.frame is not None else 0.0
                recorder.on_control(ep_t_s, 1.0 / cfg.fps, prev_robot, base_xy, speed, prev_people, people)
                trace.robot_xy.append(base_xy.copy())
                trace.people_xy.append(people.copy())
                if result.frame is not None:
                    path_odom.append((result.frame.x_m, result.frame.y_m))
                prev_robot, prev_people = base_xy, people
                if math.hypot(base_xy[0] - goal[0], base_xy[1] - goal[1]) <= cfg.goal_radius_m:
                    metrics.reached = True
                    metrics.time_s = ep_t_s
                    break
        except Exception as exc:  # noqa: BLE001 - the one place an episode's error is caught: stop, then report
            error = f"{type(exc).__name__}: {exc}"
            error_tb = traceback.format_exc(limit=8)
            metrics.events.append(f"t={(robot.t_ns - warm_ns) * 1e-9:5.1f} s ERROR {error}")
        trips_before_stop = robot.node.counters.trips
        # The orderly stop edge-run makes at exit: zero speed for STOP_PERIODS, then a latched EStop that the
        # firmware takes before the bus closes.
        host.set_setpoint(0.0, 0.0)
        try:
            run_for(STOP_PERIODS * round(host_ns / robot.dt_ns))
        finally:  # whatever happens on the way, the EStop goes out
            host.estop(EStopReason.HOST_FAULT if error else EStopReason.OPERATOR)
        next_host = robot.t_ns + host_ns  # estop() sent one now
        run_for(STOP_TICKS)
    finally:
        wall_s = time.perf_counter() - wall0
        stats = host.stats()
        host.close()
        host_bus.shutdown()
        robot_bus.shutdown()
        if log is not None:
            log.stop()
        if camera is not None:
            camera.close()
    metrics.finish_timing(robot.t_ns * 1e-9, wall_s, warm_ns * 1e-9)
    in_time = metrics.time_s <= limit_s + 1e-9
    if metrics.reached and not in_time:
        metrics.events.append(f"goal reached after the time limit ({metrics.time_s:.1f} s > {limit_s:.1f} s)")
    metrics.success = (
        metrics.reached and in_time and metrics.at_fault_collisions == 0 and not metrics.fell and not error
    )
    rgb = np.array([b.rgba[:3] for b in bodies]).reshape(-1, 3)
    return EdgeSimResult(
        metrics,
        trace,
        rgb,
        stats,
        trips_before_stop,
        robot.node.counters.accepted,
        path_odom,
        stopped,
        (float(goal_odom[0]), float(goal_odom[1])),
        channel,
        error,
        error_tb,
    )


def random_appearance(n: int, seed: int) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """Per-person (rgba (n, 4), radius_m (n,), height_m (n,)) independent of group, or Nones for seed < 0.

    Hue uniform, saturation 0-0.9, value 0.15-0.95, radius 0.17-0.27 m, height 1.5-1.95 m: the ranges
    the detector's training renders draw from, so a camera run never shows a group by its colour."""
    if seed < 0:
        return None, None, None
    rng = np.random.default_rng(seed)
    hsv = np.stack([rng.uniform(0, 1, n), rng.uniform(0.0, 0.9, n), rng.uniform(0.15, 0.95, n)], axis=1)
    rgba = np.ones((n, 4))
    rgba[:, :3] = [colorsys.hsv_to_rgb(*row) for row in hsv.tolist()] if n else np.zeros((0, 3))
    return rgba, rng.uniform(0.17, 0.27, n), rng.uniform(1.50, 1.95, n)
