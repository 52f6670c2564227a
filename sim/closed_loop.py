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

Run folder: metrics.json (metrics, scenario, configs), can.log (sim clock), topdown.png,
camera.mp4 (with `video`).

Faults (`faults=FaultPlan(...)`, see sim.faults; None: the clean loop above,
unchanged): the firmware's bus injects the wire faults, the host's bus fails
sends during bus-off, camera frames and the tracker's entities are corrupted
(a frame the edge refuses is dropped and counted: the controller plans on the
last entities while they are under 0.5 s old, else it commands a stop; when the
detector sees nobody the last entities coast for 0.8 s, as edge.tracker's
confirmed tracks do), the
host is killed and a fresh one started, the edge pipeline stalls while the host
keeps streaming, the firmware's clock jumps. What happened goes to
`faults.report`: failsafe stops, command periods from the last valid command to
the stop, frames sent by / through the host vs frames read back from can.log.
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

from edge.entities import PERSON_RADIUS_M, Entity
from edge.gvo import Controller
from edge.gvo_config import GVOConfig
from edge.gvo_kinematics import RobotState
from edge.gvo_predict import PREDICTORS, make_predictor
from edge.replay.crowd import Replay, load_replay
from firmware_bridge.byte_port import BytePort, SerialPort, open_pty_pair
from firmware_bridge.can_log import DEFAULT_LOG_NAME, CanLog
from firmware_bridge.clock import SimClock, s_to_ns
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import BridgeError, ConfigError, TransportError
from firmware_bridge.firmware_link import FirmwareCanLink, FirmwareMavlinkLink
from firmware_bridge.host_can import CanHost, CanHostConfig
from firmware_bridge.host_mavlink import MavlinkHost, MavlinkHostConfig
from sim.camera import RgbdCamera
from sim.crowd import CrowdReplay, parked
from sim.crowd_contact import CrowdContact
from sim.crowd_perception import GroundTruthTracker
from sim.episode_metrics import EpisodeMetrics, MetricsRecorder
from sim.faults import FaultPlan, FaultyBus, FaultyPort, JumpClock, StopMonitor, frame_problem
from sim.go2_world import Go2World
from sim.scenario import Scenario
from sim.sim_robot import ESTIMATORS, SimRobot, sync_host
from sim.topdown import Trace, draw_topdown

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
    faults: FaultPlan | None = None,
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
    warm_ns = s_to_ns(cfg.warmup_s)
    # every frame is stamped on the sim clock by its sender (the host, the firmware) and the buses keep it
    robot_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    if faults is not None:
        robot_bus = FaultyBus(robot_bus, faults.wire, SimClock(), rng=faults.rng("wire"), t0_ns=warm_ns)
    log = CanLog(out_dir / DEFAULT_LOG_NAME, clock="sim") if out_dir is not None else None
    if faults is not None and faults.spec.needs_mavlink():  # serial faults: the MAVLink link over a pty
        hosts: _Hosts | _MavHosts = _MavHosts(faults, warm_ns)
        link_factory = hosts.firmware_link
    else:
        hosts = _Hosts(channel, log, faults, warm_ns)
        link_factory = lambda node: FirmwareCanLink(robot_bus, node, bus_clock=node.clock)  # noqa: E731
    robot = SimRobot(world, link_factory=link_factory, estimator=cfg.estimator)
    hosts.clock = robot.clock
    host = hosts.start()
    monitor = StopMonitor(robot.node.config.command_period_s) if faults is not None else None
    if faults is not None:
        robot_bus.clock = robot.clock
        if faults.clock_jump is not None:
            _jump_firmware_clock(robot, warm_ns + s_to_ns(faults.clock_jump.start_s), faults.clock_jump.value)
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
    end_ns = warm_ns + s_to_ns(min(limit_s, crowd.t_end_s - t0_replay_s))
    next_host = next_control = next_frame = 0
    steer_cmd = 0.0
    control_count = 0
    prev_robot = np.array([sx, sy])
    prev_people = crowd.positions_at(t0_replay_s)
    perception = _PerceptionGate(faults, crowd.dt_s) if faults is not None else None
    wall0 = time.perf_counter()
    try:
        while robot.t_ns < end_ns:
            t_ns = robot.t_ns
            ep_t_s = (t_ns - warm_ns) * 1e-9
            replay_t_s = t0_replay_s + max(ep_t_s, 0.0)
            people = crowd.positions_at(replay_t_s)  # (n, 2)
            world.set_person_xy(parked(people))
            if faults is not None:
                host = hosts.update(ep_t_s)
            if t_ns >= next_host:
                next_host += host_ns
                if faults is None:
                    sync_host(host, robot.link)  # the host hears the firmware as it is now (it arms only on that)
                    host.send_now()
                elif host is not None:
                    hosts.sync(robot_bus)
                    try:
                        host.send_now()
                    except BridgeError:  # the one place the sim's host catches its wire errors, as its stream does
                        faults.count("host_send_errors")
            out = robot.tick()
            if monitor is not None:
                monitor.on_tick(t_ns, robot.node, out)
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
                recorder.on_tick(
                    replay_t_s, ep_t_s, base_xy, vel_xy, people, touching, out.vx_mps,
                    world.base_yaw_rad() if touching.any() else None,  # the heading only for a contact's event
                )
                if metrics.at_fault_collisions + metrics.other_collisions > before:
                    trace.collisions_xy.append(base_xy.copy())
            if camera is not None and t_ns >= next_frame:
                next_frame += camera_ns
                frame = camera.render()
                metrics.camera_frames += 1
                if perception is not None and ep_t_s >= 0.0:
                    frame = perception.on_frame(frame, ep_t_s)
                if video is not None and frame is not None:
                    video.write(np.ascontiguousarray(frame.rgb[:, :, ::-1]))
            if t_ns >= next_control:
                next_control += control_ns
                if faults is not None and (host is None or _stalled(faults, ep_t_s)):
                    prev_robot, prev_people = base_xy, people
                    continue  # edge-run is dead, or its pipeline is stuck (the host streams the last setpoint)
                if faults is None:
                    sync_host(host, robot.link)
                else:
                    hosts.sync(robot_bus)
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
                if ep_t_s < 0.0 or (faults is not None and state is None):
                    host.set_setpoint(0.0, 0.0)  # stand up in place (the node arms on these); no odometry yet
                else:
                    entities = tracker.observe(replay_t_s, np.array([pose.x_m, pose.y_m]))
                    if perception is not None:
                        entities = perception.filter(entities, ep_t_s, replay_t_s, np.array([pose.x_m, pose.y_m]))
                    if entities is None:  # perception has been refused for too long: stop and wait
                        host.set_setpoint(0.0, 0.0)
                        prev_robot, prev_people = base_xy, people
                        continue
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
    finally:
        wall_s = time.perf_counter() - wall0
        hosts.close()
        robot_bus.shutdown()
        if log is not None:
            log.stop()
        if camera is not None:
            camera.close()
        if video is not None:
            video.release()
    metrics.finish_timing(robot.t_ns * 1e-9, wall_s, warm_ns * 1e-9)
    metrics.success = metrics.reached and metrics.at_fault_collisions == 0 and not metrics.fell
    if step_ns:
        ms = np.asarray(step_ns, dtype=np.float64) / 1e6
        metrics.controller_ms_p50 = float(np.percentile(ms, 50))
        metrics.controller_ms_p99 = float(np.percentile(ms, 99))
    if faults is not None:
        _fault_report(faults, hosts, robot, robot_bus, monitor, perception, log)
    if out_dir is not None:
        write_run_folder(out_dir, scenario, cfg, gvo, metrics, trace, bodies)
    return metrics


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


# ---- faults (only with a FaultPlan) ---------------------------------------------------------------------

PERCEPTION_HOLD_S = 0.5  # refused frames: plan on the last entities this long, then stop
TRACKER_COAST_S = 0.8  # a detector miss: the edge tracker coasts confirmed tracks this long (edge.tracker)
GHOST_ID_BASE = 2_000_000


class _Hosts:
    """The host side: one CanHost at a time on its own virtual bus; killed and restarted by `host_restart`."""

    def __init__(self, channel: str, log: CanLog | None, faults: FaultPlan | None, warm_ns: int) -> None:
        self.channel, self.log, self.faults, self.warm_ns = channel, log, faults, warm_ns
        self.clock = None  # the robot's (simulated) clock, set before start()
        self.host: CanHost | None = None
        self.bus: can.BusABC | None = None
        self.done: list[CanHost] = []
        self.restarts = 0
        self._up_base = 0  # firmware frames forwarded before the current host started
        self._robot_bus: FaultyBus | None = None

    def start(self) -> CanHost:
        bus: can.BusABC = can.Bus(interface="virtual", channel=self.channel, preserve_timestamps=True)
        if self.faults is not None and any(i.key == "busoff" for i in self.faults.wire):
            bus = FaultyBus(
                bus, self.faults.wire, self.clock, rng=self.faults.rng("host"), role="host", t0_ns=self.warm_ns
            )
        self.bus = bus
        self.host = CanHost(bus, CanHostConfig(stream=False), clock=self.clock, log=self.log, stamp_clock=self.clock)
        if self._robot_bus is not None:
            self._up_base = self._robot_bus.counters.sent
        return self.host

    def kill(self) -> None:
        if self.host is not None:
            self.host.close()
            self.done.append(self.host)
            self.host = None
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def update(self, ep_t_s: float) -> CanHost | None:
        item = self.faults.host_restart if self.faults is not None else None
        if item is not None:
            if self.host is not None and self.restarts == 0 and item.active(ep_t_s):
                self.kill()
                self.faults.count("host_kills")
            elif self.host is None and ep_t_s >= item.end_s:
                self.restarts += 1
                self.start()
        return self.host

    def sync(self, robot_bus: FaultyBus, timeout_s: float = 2.0) -> None:
        """Wait until the host's receive thread has taken every firmware frame the faulty bus let through."""
        self._robot_bus = robot_bus
        host = self.host
        assert host is not None
        deadline = time.monotonic() + timeout_s
        while True:
            st = host.stats()
            dropped = self.bus.counters.busoff_dropped if isinstance(self.bus, FaultyBus) else 0
            if (
                st.frames_received + st.bad_frames + st.foreign_frames + dropped
                >= robot_bus.counters.sent - self._up_base
            ):
                return
            if time.monotonic() > deadline:
                raise TransportError(f"host received {st.frames_received} of {robot_bus.counters.sent} firmware frames")
            time.sleep(0.0001)

    def all_hosts(self) -> list[CanHost]:
        return self.done + ([self.host] if self.host is not None else [])

    def close(self) -> None:
        self.kill()


class _CountingPort(BytePort):
    """Counts bytes written, and bytes read and already handled (a reader handles a chunk before it reads again)."""

    def __init__(self, inner: BytePort) -> None:
        self.inner = inner
        self.written = 0
        self.handled = 0
        self._last = 0

    def write(self, data: bytes) -> None:
        self.inner.write(data)
        self.written += len(data)

    def read(self, timeout_s: float) -> bytes:
        self.handled += self._last
        self._last = 0
        data = self.inner.read(timeout_s)
        self._last = len(data)
        return data

    def close(self) -> None:
        self.inner.close()


class _MavHosts:
    """The MAVLink variant of _Hosts: MavlinkHost -> FaultyPort -> pty slave | pty master -> firmware link."""

    def __init__(self, faults: FaultPlan, warm_ns: int) -> None:
        self.faults, self.warm_ns = faults, warm_ns
        self.clock = None
        self.pty = open_pty_pair()
        self.fw_port = _CountingPort(self.pty.master)
        self.faulty: FaultyPort | None = None
        self.port: _CountingPort | None = None
        self.host: MavlinkHost | None = None
        self.restarts = 0

    def firmware_link(self, node) -> FirmwareMavlinkLink:
        return FirmwareMavlinkLink(self.fw_port, node)

    def start(self) -> MavlinkHost:
        self.faulty = FaultyPort(
            SerialPort(self.pty.slave_path),
            self.faults.serial,
            self.clock,
            rng=self.faults.rng("serial"),
            t0_ns=self.warm_ns,
        )
        self.port = _CountingPort(self.faulty)
        self.host = MavlinkHost(self.port, MavlinkHostConfig(stream=False), clock=self.clock)
        return self.host

    def update(self, ep_t_s: float) -> MavlinkHost | None:
        return self.host

    def sync(self, robot_bus=None, timeout_s: float = 2.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.port.handled + self.faulty.counters.discarded_bytes < self.fw_port.written:
            if time.monotonic() > deadline:
                raise TransportError(f"host handled {self.port.handled} of {self.fw_port.written} firmware bytes")
            time.sleep(0.0001)

    def all_hosts(self) -> list:
        return []  # nothing is logged on MAVLink (CAN logs only)

    def close(self) -> None:
        if self.host is not None:
            self.host.close()  # a host given a port does not close it
            self.host = None
        if self.port is not None:
            self.port.close()
            self.port = None
        self.pty.close()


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


def _stalled(faults: FaultPlan, ep_t_s: float) -> bool:
    return faults.stall is not None and faults.stall.active(ep_t_s)


class _PerceptionGate:
    """What edge-run does with bad sensor input: refuse the frame, count it, plan on what it had."""

    def __init__(self, faults: FaultPlan, dt_s: float) -> None:
        self.faults = faults
        self.dt_s = dt_s
        self.frame_state = "fresh"  # of the newest camera frame: fresh | frozen | refused
        self.last_good: list[Entity] | None = None
        self.last_good_s = -math.inf
        self.refused = 0
        self.stops = 0
        self.coasted = 0

    def on_frame(self, frame, ep_t_s: float):
        before = self.faults.perception.counters.frozen
        got = self.faults.perception.frame(frame, ep_t_s)
        problem = frame_problem(got)
        if problem:
            self.refused += 1
            self.faults.count(f"frames_refused: {problem}")
            self.frame_state = "refused"
        else:
            self.frame_state = "frozen" if self.faults.perception.counters.frozen > before else "fresh"
        return got

    def filter(self, entities: list[Entity], ep_t_s: float, replay_t_s: float, robot_xy: np.ndarray):
        """Entities to plan on; None: nothing trustworthy for PERCEPTION_HOLD_S (command a stop)."""
        if self.frame_state != "fresh":
            if self.last_good is not None and ep_t_s - self.last_good_s <= PERCEPTION_HOLD_S:
                return self.last_good
            self.stops += 1
            return None

        def ghost(k: int, xy: np.ndarray) -> Entity:
            return Entity(GHOST_ID_BASE + k, "person", 1, xy[None, :], PERSON_RADIUS_M, replay_t_s, self.dt_s)

        misses = self.faults.perception.counters.no_detections
        got = self.faults.perception.entities(entities, ep_t_s, robot_xy, ghost)
        if self.faults.perception.counters.no_detections > misses and self.last_good is not None:
            # the detector saw nobody: the tracker keeps its confirmed tracks, extrapolated, for a while
            if ep_t_s - self.last_good_s <= TRACKER_COAST_S:
                self.coasted += 1
                return self.last_good
            return got
        self.last_good, self.last_good_s = got, ep_t_s
        return got


def _fault_report(faults, hosts: _Hosts, robot: SimRobot, robot_bus, monitor, perception, log) -> None:
    sent = 0
    for h in hosts.all_hosts():
        st = h.stats()
        sent += st.commands_sent + st.heartbeats_sent + st.estops_sent  # what it put on the wire
        sent += st.frames_received + st.bad_frames + st.foreign_frames  # what it took off the wire
    logged = None
    if isinstance(hosts, _MavHosts):
        sent = None
    elif log is not None:
        logged = sum(1 for path in log.paths for _ in can.LogReader(str(path)))
    c = robot.node.counters
    periods = monitor.fault_to_stop_periods
    faults.report = {
        "failsafe_stops": monitor.failsafe_stops,
        "fault_to_stop_periods_max": round(max(periods), 3) if periods else None,
        "max_drive_gap_periods": round(monitor.max_drive_gap_periods, 3),
        "nonfinite_outputs": monitor.nonfinite_outputs,
        "stop_reasons": dict(monitor.stop_reasons),
        "frames_sent": sent,
        "frames_logged": logged,
        "host_restarts": hosts.restarts,
        "node": {
            "accepted": c.accepted,
            "invalid_frames": c.invalid_frames,
            "sequence_errors": c.sequence_errors,
            "trips": c.trips,
        },
        "wire": vars(robot_bus.counters).copy(),
        "serial": vars(hosts.faulty.counters).copy() if isinstance(hosts, _MavHosts) else None,
        "perception": vars(faults.perception.counters).copy(),
        "frames_refused": perception.refused if perception is not None else 0,
        "perception_stops": perception.stops if perception is not None else 0,
        "coasted": perception.coasted if perception is not None else 0,
        "counters": dict(faults.counters),
    }
