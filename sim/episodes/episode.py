"""The one closed loop: edge-run's pipeline against the MuJoCo Go2, in lockstep on the sim clock.

    result = run_episode(scenario, make_pipeline, EpisodeConfig(fps=30), can_log_path, faults=plan)

`edge-run --sim`, `sgnav sim --scenario/--suite` (clean and `--faults`), the soak and the
perception comparison all run their episodes here. Everything but the edge compute runs in
simulated time, one thread, deterministic:

    edge (fps)     the pipeline `make_pipeline(sink)` returns (edge.runtime.build.build_pipeline): capture ->
                   detector -> projection -> tracker -> grouping -> predictor -> GVO -> command
    host           CanHost (or MavlinkHost for serial faults), stream thread off: its 50 Hz command
                   and 10 Hz heartbeat go out with send_now on the sim clock
    CAN            python-can `virtual` on a private channel; every frame stamped by its sender on
                   the sim clock and logged (candump .log)
    firmware       FirmwareCanLink -> FirmwareNode -> FirmwareRuntime -> TrotGait (500 Hz)
    hardware       SimLowLevel (LowCmd bytes, CRC, motor PD) + Go2World (physics, the replayed crowd)

A frame is the firmware's odometry (the host's latest State: the robot's start pose is the
odometry frame) plus the people within `sense_range_m` in that frame, the scenario's clutter
(static boxes, sim.crowd.clutter) within that range as disks, and, with `render`, the head
camera's RGB-D. The clutter stands in the world as solid boxes (the LiDAR and the camera see
them); a robot geom touching one is a clutter contact (`EpisodeMetrics.clutter_contacts`).

The pipeline's compute is measured with perf_counter_ns and its scheduler
applies the overrun policy from those measurements; the sim clock does not wait (the command is
applied at the frame's sim time) and a frame whose compute ran past the next frames' capture
times drops them, as in real time. Results are deterministic while the policy skips and drops
nothing (`EpisodeResult.overrun_acted` says when it did).

Faults (`faults=FaultPlan(...)`, sim.faults) go where they happen: wire faults into the robot's
bus, bus-off into the host's, serial faults into the MAVLink pty, sensor faults into the frame the
pipeline captures (the camera image: dropped, frozen, corrupted; the detector's people: nobody,
a jump, ghosts; the LiDAR's sweeps: dropped, frozen, phantoms, a blinded sector), `host_restart`
kills edge-run (host and pipeline) and starts a fresh one, `stall` stops the pipeline while the
host streams its last setpoint, `clock_jump` moves the firmware's clock. What happened goes to
`EpisodeResult.fault_report` (the fault suite's row keys).

Every episode ends with edge-run's orderly stop (zero speed for STOP_PERIODS host periods, then a
latched EStop). A stage or the sim that raises ends the episode there: the robot is stopped in
order all the same and the result carries the error.
"""

from __future__ import annotations

import colorsys
import itertools
import math
import os
import threading
import time
import traceback
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from edge.replay.crowd import load_replay
from edge.runtime.pipeline import CommandSink, Frame, FrameResult, Pipeline
from firmware_bridge.clock import SimClock, s_to_ns
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import BridgeError, ConfigError
from firmware_bridge.host.can_host import CanHostConfig
from firmware_bridge.host.can_log import CanLog
from firmware_bridge.host.mavlink_host import MavlinkHostConfig
from firmware_bridge.host.streaming import STOP_PERIODS, HostStats
from firmware_bridge.protocol.messages import EStopReason
from sim.crowd.clutter import clutter_boxes, clutter_disks, corners_m
from sim.crowd.contact import ClutterContact, CrowdContact
from sim.crowd.replay import CrowdReplay, parked
from sim.crowd.scenario import Scenario
from sim.episodes.hosts import CanSide, CommandProxy, MavSide
from sim.episodes.metrics import EpisodeMetrics, MetricsRecorder
from sim.episodes.topdown import Trace
from sim.episodes.tracking import TrackingLog
from sim.faults.clock import JumpClock, StopMonitor
from sim.faults.plan import FaultPlan
from sim.faults.wire import FaultyBus
from sim.robot.sim_robot import ESTIMATORS, SimRobot
from sim.robot.world import Go2World
from sim.sensors.camera import RgbdCamera
from sim.sensors.lidar import Lidar

_CHANNELS = itertools.count()
STOP_TICKS = 50  # 0.1 s of sim after an EStop so the firmware takes it before the bus closes
LOG_CLOCK = "sim"  # what the CAN log's timestamps count: seconds of simulated time since the sim started
VISIBLE_S = 1.6  # a person the LiDAR returned from this recently is one the sensors could track (scoring)
PREDICTION_PLOT_S = 1.0  # one GVO prediction snapshot per this much sim time in the top-down plot


@dataclass(frozen=True)
class EpisodeConfig(FrozenConfig):
    fps: float = 30.0
    host_hz: float = 50.0
    duration_s: float = 0.0  # simulated seconds after the stand-up; 0: the scenario's time limit
    warmup_s: float = 1.0
    goal_radius_m: float = 0.5
    time_limit_factor: float = 3.0
    sense_range_m: float = 10.0
    obs_len: int = 8  # replay context before the start
    render: bool = False  # head camera RGB-D into every frame (the detector needs it)
    lidar: bool = False  # the head LiDAR's sweeps (sim.sensors.lidar, 10 Hz) into the frames
    estimator: str = "truth"
    bus_channel: str = ""  # python-can virtual channel; "": a private one
    appearance_seed: int = -1  # >= 0: random colour and size per person from this seed (not by group)
    require_feedback: bool = True  # the host refuses to arm until the firmware's state arrives (edge-run)

    def __post_init__(self) -> None:
        require_positive(
            "EpisodeConfig",
            fps=self.fps,
            host_hz=self.host_hz,
            goal_radius_m=self.goal_radius_m,
            time_limit_factor=self.time_limit_factor,
            sense_range_m=self.sense_range_m,
        )
        if self.duration_s < 0 or self.warmup_s < 0:
            raise ConfigError("EpisodeConfig: duration_s and warmup_s must be >= 0")
        if self.estimator not in ESTIMATORS:
            raise ConfigError(f"EpisodeConfig.estimator must be one of {', '.join(ESTIMATORS)}")


@dataclass
class EpisodeResult:
    metrics: EpisodeMetrics
    trace: Trace
    person_rgb: np.ndarray  # (n, 3) colours for the top-down plot
    host: HostStats | None  # the last host's (None: no host was alive at the end)
    firmware_trips: int  # failsafe trips before the final EStop
    firmware_accepted: int
    pipeline: Pipeline  # the last one (a host_restart builds a fresh one)
    timing: dict  # pipeline.scheduler.summary() of the last pipeline
    path_odom_m: list[tuple[float, float]] = field(default_factory=list)
    stopped_by_signal: bool = False
    goal_odom_m: tuple[float, float] = (0.0, 0.0)
    channel: str = ""  # the python-can virtual channel the host and the firmware shared
    error: str = ""  # "Type: message" of what ended the episode early ("" when nothing raised)
    error_traceback: str = ""
    fault_report: dict | None = None  # with a FaultPlan: what the faults did and how the robot answered
    overrun_acted: bool = False  # the scheduler skipped a stage or dropped a frame (timing-dependent)
    tracking: TrackingLog | None = None  # truth against the person tracks, for MOTA / IDF1 (sim.episodes.tracking)


class SimSource:
    """Builds each frame from the sim: odometry from the host's State, people in the odometry frame,
    the head camera's image with its own stamp; sensor faults applied to what the edge receives."""

    def __init__(
        self, scenario: Scenario, crowd: CrowdReplay, state_of, camera, range_m: float, faults=None, lidar=None
    ):
        self.crowd = crowd
        self.lidar = lidar  # sim.sensors.lidar.Lidar or None
        self._scan = None  # the latest sweep, handed to every frame until the next
        self._next_scan_s = 0.0
        # when the LiDAR last returned from each person (crowd index), for scoring tracks on the people it saw
        self._lidar_saw_s = np.full(crowd.n_people, -np.inf)
        self.state_of = state_of  # () -> the host's latest firmware State (None before any)
        self.camera = camera
        self.range_m = range_m
        self.faults = faults
        self.x0, self.y0 = scenario.start_m
        self.yaw0 = scenario.start_yaw_rad
        self.c0, self.s0 = math.cos(self.yaw0), math.sin(self.yaw0)
        self.t_s = 0.0
        self.replay_t_s = 0.0
        self._cam = None  # the frame grab() rendered, taken by the next read()
        disk_xy, self.static_radius_m = clutter_disks(scenario.clutter)  # (k, 2) scene frame, (k,)
        self.static_xy_m = self.to_odom(disk_xy)  # (k, 2) the clutter's disks, odometry frame (static)

    def to_odom(self, xy_m: np.ndarray) -> np.ndarray:
        """(n, 2) scene (world) frame -> odometry frame (the robot's start pose)."""
        dx, dy = xy_m[:, 0] - self.x0, xy_m[:, 1] - self.y0
        return np.stack([self.c0 * dx + self.s0 * dy, -self.s0 * dx + self.c0 * dy], axis=1)

    def to_world(self, xy_m: np.ndarray) -> np.ndarray:
        """(..., 2) odometry frame -> scene frame."""
        x, y = xy_m[..., 0], xy_m[..., 1]
        return np.stack([self.x0 + self.c0 * x - self.s0 * y, self.y0 + self.s0 * x + self.c0 * y], axis=-1)

    def grab(self) -> None:
        """Render the head camera for the next frame: the sensor's work, outside the edge's timing (on a
        robot the camera renders nothing on the board; the capture stage times taking the frame)."""
        if self.camera is not None:
            self._cam = self.camera.render()
        if self.lidar is not None and self.t_s >= self._next_scan_s - 1e-9:
            scan = self.lidar.scan(self.t_s)
            if self.faults is not None and self.faults.lidar.active:
                scan = self.faults.lidar.scan(scan, self.t_s)  # None: it never arrived (the last one stays)
            self._scan = scan if scan is not None else self._scan
            if scan is not None:
                self._lidar_saw_s[self.lidar.persons_hit()] = self.t_s
            self._next_scan_s = self.t_s + 1.0 / self.lidar.config.rate_hz

    def _image(self):
        cam = self._cam if self._cam is not None else self.camera.render()
        self._cam = None
        if self.faults is not None and self.faults.perception.active:
            cam = self.faults.perception.frame(cam, self.t_s)  # None: the camera frame never arrived
        if cam is None:
            return None, None, None
        return cam.rgb.copy(), cam.depth_m.copy(), float(cam.t_s)

    def read(self) -> Frame:
        state = self.state_of()
        x, y, yaw, v = (0.0, 0.0, 0.0, 0.0) if state is None else (state.x_m, state.y_m, state.yaw_rad, state.vx_mps)
        people = self.to_odom(self.crowd.positions_at(self.replay_t_s))  # (n, 2), NaN absent
        d = np.hypot(people[:, 0] - x, people[:, 1] - y)
        seen = np.flatnonzero(~np.isnan(people[:, 0]) & (d <= self.range_m))
        xy, ids, labels = people[seen], self.crowd.ped_ids[seen], self.crowd.labels[seen]
        visible = self.t_s - self._lidar_saw_s[seen] <= VISIBLE_S if self.lidar is not None else None
        if self.faults is not None and self.faults.perception.active:
            xy, ids, labels = self.faults.perception.people(xy, ids, labels, self.t_s, np.array([x, y]))
            visible = None  # the faulted truth no longer lines up with the crowd
        rgb = depth = stamp = None
        if self.camera is not None:
            rgb, depth, stamp = self._image()
        sxy, sr = self.static_xy_m, self.static_radius_m
        near = np.hypot(sxy[:, 0] - x, sxy[:, 1] - y) - sr <= self.range_m  # the clutter within sensing range
        return Frame(
            self.t_s, x, y, yaw, v, rgb, depth, xy, ids, labels, stamp, self._scan,
            truth_static_xy_m=sxy[near], truth_static_radius_m=sr[near], truth_visible=visible,
        )


def run_episode(
    scenario: Scenario,
    make_pipeline: Callable[[CommandSink], Pipeline],
    config: EpisodeConfig | None = None,
    can_log_path: Path | None = None,
    stop: threading.Event | None = None,
    on_frame: Callable[[FrameResult], None] | None = None,
    speed_max_mps: float = 1.0,
    faults: FaultPlan | None = None,
) -> EpisodeResult:
    """One episode; `speed_max_mps` (the planner's top speed) sets the straight-line time and the limit."""
    episode = _Episode(scenario, make_pipeline, config or EpisodeConfig(), can_log_path, faults, speed_max_mps)
    return episode.run(stop or threading.Event(), on_frame)


class _Episode:
    """The state of one episode; `run` drives it: stand-up, drive to the goal, the orderly stop."""

    def __init__(self, scenario, make_pipeline, cfg: EpisodeConfig, can_log_path, faults, speed_max_mps) -> None:
        self.scenario, self.make_pipeline, self.cfg, self.faults = scenario, make_pipeline, cfg, faults
        replay = load_replay(scenario.scene)
        self.straight_s = scenario.length_m / speed_max_mps
        self.limit_s = scenario.time_limit_s or cfg.time_limit_factor * self.straight_s
        run_s = cfg.duration_s if cfg.duration_s > 0 else self.limit_s
        k0 = scenario.start_step
        if k0 >= replay.n_steps - 1:
            raise ConfigError(f"scenario {scenario.name}: start_step {k0} is past the end of {scenario.scene}")
        self.t0_replay_s = k0 * replay.dt_s
        last = k0 + int(math.ceil(max(run_s, self.limit_s) / replay.dt_s)) + 1
        self.crowd = CrowdReplay.window(replay, max(k0 - cfg.obs_len, 0), last)
        self.bodies = self.crowd.person_bodies(*random_appearance(self.crowd.n_people, cfg.appearance_seed))
        self.boxes = clutter_boxes(scenario.clutter)
        self.world = Go2World(persons=self.bodies, boxes=self.boxes)
        self.world.reset(*scenario.start_m, scenario.start_yaw_rad)
        self.goal = np.array(scenario.goal_m)
        self.host_ns = s_to_ns(1.0 / cfg.host_hz)
        self.frame_ns = s_to_ns(1.0 / cfg.fps)
        self.warm_ns = s_to_ns(cfg.warmup_s)
        self.end_ns = self.warm_ns + s_to_ns(min(run_s, self.crowd.t_end_s - self.t0_replay_s))
        self.log = CanLog(can_log_path, clock=LOG_CLOCK) if can_log_path is not None else None
        self._build_link()
        render = cfg.render or (faults is not None and faults.spec.needs_camera())
        self.camera = RgbdCamera(self.world) if render else None
        self.sink = CommandProxy(self.side)
        self.source = SimSource(
            scenario, self.crowd, self.sink.latest_state, self.camera, cfg.sense_range_m, faults,
            Lidar(self.world, seed=zlib.crc32(scenario.name.encode())) if cfg.lidar or _lidar_faults(faults) else None,
        )
        self.goal_odom = self.source.to_odom(self.goal[None, :])[0]
        self.pipelines: list[Pipeline] = []
        self._new_pipeline()
        self.contact = CrowdContact(self.world)
        self.clutter_contact = ClutterContact(self.world, [b.name for b in self.boxes])
        self.metrics = EpisodeMetrics(scenario.name, scenario.scene, straight_s=self.straight_s)
        self.recorder = MetricsRecorder(
            self.metrics, self.crowd.ped_ids, self.crowd.labels, self.crowd.seen_from_s,
            clutter_names=tuple(b.name for b in self.boxes),
        )
        self.trace = Trace(boxes_xy=[corners_m(c) for c in scenario.clutter])
        self.tracking = TrackingLog()
        self.path_odom: list[tuple[float, float]] = []
        self.next_host = self.next_frame = self.next_plot = 0
        self.prev_robot = np.array(scenario.start_m, dtype=np.float64)
        self.prev_people = self.crowd.positions_at(self.t0_replay_s)
        self.drop_pending = 0
        self.error = self.error_tb = ""

    def _build_link(self) -> None:
        """The bus (or pty), the robot with its firmware, the host side; faults where they act."""
        cfg, faults = self.cfg, self.faults
        self.channel = cfg.bus_channel or f"sgnav-episode-{os.getpid()}-{next(_CHANNELS)}"
        # both ends keep the sender's stamp: the host and the firmware stamp their frames on the sim clock
        robot_bus: can.BusABC = can.Bus(interface="virtual", channel=self.channel, preserve_timestamps=True)
        if faults is not None:
            robot_bus = FaultyBus(robot_bus, faults.wire, SimClock(), rng=faults.rng("wire"), t0_ns=self.warm_ns)
        if faults is not None and faults.spec.needs_mavlink():  # serial faults: the MAVLink link over a pty
            robot_bus.shutdown()
            self.side = MavSide(faults, self.warm_ns, MavlinkHostConfig(stream=False, rate_hz=cfg.host_hz))
        else:
            host_config = CanHostConfig(stream=False, rate_hz=cfg.host_hz, require_feedback=cfg.require_feedback)
            self.side = CanSide(self.channel, robot_bus, self.log, faults, self.warm_ns, host_config)
        self.robot = SimRobot(self.world, link_factory=self.side.firmware_link, estimator=cfg.estimator)
        self.side.clock = self.robot.clock
        self.side.start()
        self.monitor = StopMonitor(self.robot.node.config.command_period_s) if faults is not None else None
        if faults is not None:
            robot_bus.clock = self.robot.clock
            if faults.clock_jump is not None:
                at_ns = self.warm_ns + s_to_ns(faults.clock_jump.start_s)
                _jump_firmware_clock(self.robot, at_ns, faults.clock_jump.value)

    def _new_pipeline(self) -> None:
        pipeline = self.make_pipeline(self.sink)
        pipeline.goal_m = self.goal_odom.copy()
        self.pipelines.append(pipeline)
        self.pipeline = pipeline

    def _send_host(self) -> None:
        """The host's stream on the sim clock: hear the firmware as it is now (it arms only on that), send."""
        host = self.side.host
        if host is None:
            return
        self.side.sync(self.robot.link)
        try:
            host.send_now()
        except BridgeError:  # a faulty bus fails sends; the host's own stream catches these the same way
            if self.faults is None:
                raise
            self.faults.count("host_send_errors")

    def _tick(self, people: np.ndarray, ep_t_s: float, replay_t_s: float) -> bool:
        """One 2 ms physics and firmware tick; False when the robot fell."""
        t_ns = self.robot.t_ns
        if t_ns >= self.next_host:
            self.next_host += self.host_ns
            self._send_host()
        out = self.robot.tick()
        if self.monitor is not None:
            self.monitor.on_tick(t_ns, self.robot.node, out)
        if self.world.fallen():
            self.metrics.fell = True
            self.metrics.events.append(f"t={ep_t_s:5.1f} s FALL")
            return False
        if ep_t_s >= 0.0:
            base_xy = np.array(self.world.base_pos_m()[0:2])
            vel_xy = np.array(self.world.base_vel_world_mps()[0:2])
            before = self.metrics.at_fault_collisions + self.metrics.other_collisions
            touching = self.contact.touching(people)
            self.recorder.on_tick(
                replay_t_s, ep_t_s, base_xy, vel_xy, people, touching, out.vx_mps,
                self.world.base_yaw_rad() if touching.any() else None,  # the heading only for a contact's event
            )
            if self.metrics.at_fault_collisions + self.metrics.other_collisions > before:
                self.trace.collisions_xy.append(base_xy.copy())
            if self.boxes:  # a clutter contact is marked where it happened, as a person's is
                speed_mps = float(np.hypot(vel_xy[0], vel_xy[1]))
                if self.recorder.on_clutter(ep_t_s, self.clutter_contact.touching(), speed_mps):
                    self.trace.collisions_xy.append(base_xy.copy())
        return True

    def _frame(self, people: np.ndarray, ep_t_s: float, replay_t_s: float, on_frame) -> bool:
        """A perception frame is due: the pipeline runs (unless edge-run is down or stalled); True at the goal."""
        base_xy = np.array(self.world.base_pos_m()[0:2])
        alive = self.side.host is not None and not _stalled(self.faults, ep_t_s)
        if alive:
            self.side.sync(self.robot.link)
        if not alive or ep_t_s < 0.0:
            if alive:
                self.side.host.set_setpoint(0.0, 0.0)  # stand up in place; the node arms on these
            self.prev_robot, self.prev_people = base_xy, people
            return False
        if self.drop_pending > 0:  # the last frame's compute ran past this frame's capture: never queued
            self.drop_pending -= 1
            self.pipeline.scheduler.dropped_frames += 1
            return False
        self.source.t_s, self.source.replay_t_s = ep_t_s, replay_t_s
        self.source.grab()
        result = self.pipeline.run_frame(self.source.read)
        self.tracking.add(result.frame, result.tracks, result.partition)
        self.drop_pending = int(result.report.e2e_ns // self.frame_ns)
        if on_frame is not None:
            on_frame(result)
        speed = result.frame.speed_mps if result.frame is not None else 0.0
        self.recorder.on_control(ep_t_s, 1.0 / self.cfg.fps, self.prev_robot, base_xy, speed, self.prev_people, people)
        self._trace(base_xy, people, result, ep_t_s)
        self.prev_robot, self.prev_people = base_xy, people
        if math.hypot(base_xy[0] - self.goal[0], base_xy[1] - self.goal[1]) <= self.cfg.goal_radius_m:
            self.metrics.reached = True
            self.metrics.time_s = ep_t_s
            return True
        return False

    def _trace(self, base_xy: np.ndarray, people: np.ndarray, result: FrameResult, ep_t_s: float) -> None:
        self.trace.robot_xy.append(base_xy.copy())
        self.trace.people_xy.append(people.copy())
        if result.frame is not None:
            self.path_odom.append((result.frame.x_m, result.frame.y_m))
        dbg = self.pipeline.controller.debug
        if ep_t_s >= self.next_plot and dbg is not None and dbg.chosen >= 0 and result.mode != "perception_hold":
            self.next_plot = ep_t_s + PREDICTION_PLOT_S
            centres = self.source.to_world(np.asarray(dbg.obstacle_centres_m))
            self.trace.predictions.append((centres, self.source.to_world(np.asarray(dbg.path_m))))

    def _drive(self, stop: threading.Event, on_frame) -> bool:
        """Stand up, then drive until the goal, a fall, the end of the run or `stop`; True when stopped."""
        while self.robot.t_ns < self.end_ns:
            if stop.is_set():
                return True
            t_ns = self.robot.t_ns
            ep_t_s = (t_ns - self.warm_ns) * 1e-9
            replay_t_s = self.t0_replay_s + max(ep_t_s, 0.0)
            people = self.crowd.positions_at(replay_t_s)  # (n, 2)
            self.world.set_person_xy(parked(people))
            if self.side.update(ep_t_s):  # a fresh edge-run after host_restart: a fresh pipeline
                self._new_pipeline()
            if not self._tick(people, ep_t_s, replay_t_s):
                return False
            if t_ns < self.next_frame:
                continue
            self.next_frame += self.frame_ns
            if self._frame(people, ep_t_s, replay_t_s, on_frame):
                return False
        return False

    def _run_for(self, ticks: int) -> None:
        """Physics, firmware and the host's stream on the sim clock, with no new setpoint."""
        for _ in range(ticks):
            if self.robot.t_ns >= self.next_host:
                self.next_host += self.host_ns
                self._send_host()
            self.robot.tick()

    def _stop_in_order(self) -> int:
        """edge-run's exit: zero speed for STOP_PERIODS, then a latched EStop the firmware takes before the
        bus closes. Returns the firmware's failsafe trips before that stop."""
        trips = self.robot.node.counters.trips
        host = self.side.host
        if host is None:  # edge-run is down: the firmware's own command timeout stops the robot
            return trips
        host.set_setpoint(0.0, 0.0)
        try:
            self._run_for(STOP_PERIODS * round(self.host_ns / self.robot.dt_ns))
        finally:  # whatever happens on the way, the EStop goes out
            host.estop(EStopReason.HOST_FAULT if self.error else EStopReason.OPERATOR)
        self.next_host = self.robot.t_ns + self.host_ns  # estop() sent one now
        self._run_for(STOP_TICKS)
        return trips

    def run(self, stop: threading.Event, on_frame) -> EpisodeResult:
        stopped = False
        trips = 0
        wall0 = time.perf_counter()
        try:
            try:
                stopped = self._drive(stop, on_frame)
            except Exception as exc:  # noqa: BLE001 - the one place an episode's error is caught: stop, then report
                self.error = f"{type(exc).__name__}: {exc}"
                self.error_tb = traceback.format_exc(limit=8)
                t_s = (self.robot.t_ns - self.warm_ns) * 1e-9
                self.metrics.events.append(f"t={t_s:5.1f} s ERROR {self.error}")
            trips = self._stop_in_order()
        finally:
            wall_s = time.perf_counter() - wall0
            host_stats = self.side.host.stats() if self.side.host is not None else None
            self.side.close()
            if self.log is not None:
                self.log.stop()
            if self.camera is not None:
                self.camera.close()
        return self._result(wall_s, stopped, trips, host_stats)

    def _result(self, wall_s: float, stopped: bool, trips: int, host_stats) -> EpisodeResult:
        m = self.metrics
        m.finish_timing(self.robot.t_ns * 1e-9, wall_s, self.warm_ns * 1e-9)
        in_time = m.time_s <= self.limit_s + 1e-9
        if m.reached and not in_time:
            m.events.append(f"goal reached after the time limit ({m.time_s:.1f} s > {self.limit_s:.1f} s)")
        m.success = (
            m.reached and in_time and m.at_fault_collisions == 0 and m.clutter_contacts == 0 and not m.fell
            and not self.error
        )
        timing = self.pipeline.scheduler.summary()
        gvo_ms = timing["stages_ms"].get("gvo", {})
        if gvo_ms.get("p50") is not None:
            m.controller_ms_p50, m.controller_ms_p99 = gvo_ms["p50"], gvo_ms["p99"]
        acted = any(p.scheduler.dropped_frames or sum(p.scheduler.skips.values()) for p in self.pipelines)
        report = fault_report(self) if self.faults is not None else None
        rgb = np.array([b.rgba[:3] for b in self.bodies]).reshape(-1, 3)
        return EpisodeResult(
            m, self.trace, rgb, host_stats, trips, self.robot.node.counters.accepted, self.pipeline, timing,
            self.path_odom, stopped, (float(self.goal_odom[0]), float(self.goal_odom[1])), self.channel,
            self.error, self.error_tb, report, bool(acted), self.tracking,
        )


def fault_report(ep: _Episode) -> dict:
    """What the faults did and how the robot answered (the fault suite's per-episode figures)."""
    faults, side, monitor = ep.faults, ep.side, ep.monitor
    sent = logged = None
    if isinstance(side, CanSide):
        sent = 0
        for h in side.all_hosts():
            st = h.stats()
            sent += st.commands_sent + st.heartbeats_sent + st.estops_sent  # what it put on the wire
            sent += st.frames_received + st.bad_frames + st.foreign_frames  # what it took off the wire
        if ep.log is not None:
            logged = sum(1 for path in ep.log.paths for _ in can.LogReader(str(path)))
    c = ep.robot.node.counters
    periods = monitor.fault_to_stop_periods
    refused: dict[str, int] = {}
    for p in ep.pipelines:
        for why, n in p.gate.refused.items():
            refused[why] = refused.get(why, 0) + n
    return {
        "failsafe_stops": monitor.failsafe_stops,
        "fault_to_stop_periods_max": round(max(periods), 3) if periods else None,
        "max_drive_gap_periods": round(monitor.max_drive_gap_periods, 3),
        "nonfinite_outputs": monitor.nonfinite_outputs,
        "stop_reasons": dict(monitor.stop_reasons),
        "frames_sent": sent,
        "frames_logged": logged,
        "host_restarts": side.restarts,
        "node": {"accepted": c.accepted, "invalid_frames": c.invalid_frames, "sequence_errors": c.sequence_errors,
                 "trips": c.trips},
        "wire": vars(side.robot_bus.counters).copy() if isinstance(side, CanSide) else None,
        "serial": vars(side.faulty.counters).copy() if isinstance(side, MavSide) else None,
        "perception": vars(faults.perception.counters).copy(),
        "frames_refused": sum(refused.values()),
        "refused_by_reason": refused,
        "perception_stops": sum(p.gate.stops for p in ep.pipelines),
        "free_space_limited": sum(p.free_space_limited for p in ep.pipelines),
        "lidar": vars(faults.lidar.counters).copy(),
        "coasted": sum(getattr(p.perception, "coasted", 0) for p in ep.pipelines),
        "counters": dict(faults.counters),
    }


class _ShiftedRuntime:
    """FirmwareRuntime whose time comes from the firmware's own (jumping) clock."""

    def __init__(self, inner, clock: JumpClock) -> None:
        self.inner, self.clock = inner, clock

    def step(self, odom, t_ns: int | None = None):
        return self.inner.step(odom, self.clock.now_ns())

    def __getattr__(self, name: str):
        return getattr(self.inner, name)


def _jump_firmware_clock(robot: SimRobot, at_ns: int, jump_s: float) -> None:
    clock = JumpClock(robot.clock, at_ns, jump_s)
    robot.node.clock = clock
    robot.link.clock = clock
    robot.runtime = _ShiftedRuntime(robot.runtime, clock)


def _lidar_faults(faults: FaultPlan | None) -> bool:
    """LiDAR faults: the LiDAR is cast whatever the perception, and the edge checks its sweeps."""
    return faults is not None and faults.spec.needs_lidar()


def _stalled(faults: FaultPlan | None, ep_t_s: float) -> bool:
    return faults is not None and faults.stall is not None and faults.stall.active(ep_t_s)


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
