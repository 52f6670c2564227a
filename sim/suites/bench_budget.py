"""`sgnav bench budget`: does this board hold the frame budget? A pass/fail check with numbers.

    sgnav bench budget [--cores 2] [--fps 30] [--minutes 10] [--scenario students03_00]
                       [--replay DIR] [--perception truth|detector|lidar|sensors] [--json PATH]

Runs the whole edge pipeline (edge.runtime.pipeline) in REAL time, frames at --fps on the wall
clock, pinned to --cores CPUs with BLAS capped at that many threads, for --minutes:

- frames: by default simulated dense-crowd frames, computed once before the timed loop:
  the real crowd of the scenario's scene (students03 by default, the densest) at the frame
  rate, people within 10 m of the robot through ground-truth perception (the capture stage
  selects them), and a car-model robot crossing the scene back and forth under the
  pipeline's own commands; the crowd loops with new identities. With --replay DIR, a
  recorded sequence (sgnav sim --record) played in a loop, images decoded in the capture
  stage (the camera's detector needs them: --perception detector and sensors), each frame
  carrying the LiDAR sweep it carried when recorded (--perception lidar and sensors need a
  recording made with --lidar), stamps moved on with each loop.
- commands: the host's 50 Hz stream, as edge-run runs it: by default in its own process
  (`firmware_bridge.host.process_host.ProcessHost`, CanHost inside, stream=True), with a firmware
  node (`firmware_bridge.host.stream_check.CommandReceiver`: FirmwareCanLink + FirmwareNode on its
  own thread) on a python-can virtual bus in that same child process, stamping every command
  it receives; `--stream thread` puts the host's stream thread and the receiver in this process
  instead (the pre-process design, for comparison). The largest gap between two commands is
  reported in stream periods, at the receiver and as sent.

Prints per-stage and end-to-end p50/p99/max, deadline misses and the miss rate, dropped
frames, the command gap and the load average; exits 1 when the end-to-end p99 exceeds the
frame budget (1000 / fps ms). With --perception lidar or sensors the detector stage holds the
range detector (on each new sweep) and, with sensors, the camera's detector (on the frames the
perception runs it): each call of either is timed on its own too (the sub-stages), and the range
detector's p50 is read against its 1 ms target; the projection stage holds the camera's boxes to
positions and the camera-LiDAR fusion, the tracker stage the one tracker over both sensors.
--json writes

    {"fps", "cores", "frames", "e2e_ms": {"p50", "p99", "max"}, "stages_ms": {STAGE: {"p50", "p99"}},
     "miss_rate", "max_command_gap_periods", "load_avg"}

plus, with lidar or sensors, "substages_ms": {"range_detector" (, "camera_detector"): {"p50", "p99",
"max", "calls"}}, "sweeps" (new sweeps the perception took) and "fused" (camera-LiDAR pairs fused).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # effective only when NumPy is not loaded yet

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import can  # noqa: E402
import numpy as np  # noqa: E402

from edge.paths import MODELS_DIR  # noqa: E402
from edge.perception.range_detector import RANGE_DETECTOR_TARGET_MS  # noqa: E402
from edge.plan.config import GVOConfig  # noqa: E402
from edge.plan.kinematics import RobotState, car_step  # noqa: E402
from edge.replay.crowd import load_replay  # noqa: E402
from edge.replay.recording import ReplayError, ReplayReader  # noqa: E402
from edge.runtime.build import (  # noqa: E402
    CAMERA_PERCEPTIONS,
    LIDAR_PERCEPTIONS,
    PERCEPTIONS,
    PipelineConfig,
    build_pipeline,
    load_parts,
)
from edge.runtime.cli import DEFAULT_DETECTOR, apply_cores  # noqa: E402
from edge.runtime.errors import StartupError  # noqa: E402
from edge.runtime.pipeline import Frame  # noqa: E402
from edge.runtime.scheduler import STAGES, FrameTicker, percentiles_ms  # noqa: E402
from edge.runtime.wake_latency import WakeMonitor, explained  # noqa: E402
from firmware_bridge.host.can_host import CanHost, CanHostConfig  # noqa: E402
from firmware_bridge.host.process_host import ProcessHost  # noqa: E402
from firmware_bridge.host.stream_check import (  # noqa: E402
    CommandReceiver,
    arrival_gaps_ns,
    max_gap_periods,
    max_send_gap_periods,
)
from firmware_bridge.protocol.messages import EStopReason  # noqa: E402
from sim.crowd.replay import CrowdReplay  # noqa: E402
from sim.crowd.scenario import load_scenario  # noqa: E402

HOST_RATE_HZ = 50.0  # the command stream under test
TARGET_E2E_P99_MS = 20.0
TARGET_MISS_RATE = 0.001
TARGET_GAP_PERIODS = 2.0
SENSE_RANGE_M = 10.0
ID_STRIDE = 1_000_000  # identities of a crowd loop: ids + loop * stride


class CrowdFrames:
    """A real crowd at the frame rate, precomputed: (n_frames, n_people, 2) positions, NaN absent."""

    def __init__(self, scenario_name: str, fps: float) -> None:
        self.scenario = load_scenario(scenario_name)
        replay = load_replay(self.scenario.scene)
        crowd = CrowdReplay.window(replay, 0, replay.n_steps - 1)
        t0, t1 = crowd.first_step * crowd.dt_s, crowd.t_end_s
        times = np.arange(t0, t1, 1.0 / fps)
        self.xy_m = np.stack([crowd.positions_at(t) for t in times]).astype(np.float64)  # (n_frames, n, 2)
        self.ids = crowd.ped_ids.astype(np.int64)  # (n,)
        self.labels = crowd.labels.astype(np.int64)
        self.fps = fps
        self.start_k = int(round((self.scenario.start_step * crowd.dt_s - t0) * fps))

    def people(self, k: int, robot_xy: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.xy_m.shape[0]
        loop, i = divmod(self.start_k + k, n)
        xy = self.xy_m[i]
        d = np.hypot(xy[:, 0] - robot_xy[0], xy[:, 1] - robot_xy[1])
        seen = np.flatnonzero(d <= SENSE_RANGE_M)  # NaN compares False
        return xy[seen], self.ids[seen] + loop * ID_STRIDE, self.labels[seen]


class CarRobot:
    """The car model the planner assumes, crossing start -> goal -> start under the pipeline's commands."""

    def __init__(self, start_m, goal_m, fps: float, time_limit_s: float = 40.0) -> None:
        self.car = GVOConfig().car
        self.start, self.goal = np.array(start_m, float), np.array(goal_m, float)
        self.dt_s = 1.0 / fps
        self.limit_s = time_limit_s
        yaw = math.atan2(*(self.goal - self.start)[::-1])
        self.state = RobotState(float(self.start[0]), float(self.start[1]), yaw, 0.0, 0.0, 0.0)
        self.leg_s = 0.0
        self.crossings = 0

    def step(self, speed_mps: float, steer_rad: float) -> bool:
        """Advance one frame; True when a crossing ended and the goal flipped."""
        self.state = car_step(self.state, speed_mps, steer_rad, self.dt_s, self.car)
        self.leg_s += self.dt_s
        here = np.array([self.state.x_m, self.state.y_m])
        if np.hypot(*(here - self.goal)) <= 0.5 or self.leg_s >= self.limit_s:
            self.start, self.goal = self.goal, self.start
            self.leg_s = 0.0
            self.crossings += 1
            return True
        return False


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sgnav bench budget", description="real-time frame budget check")
    p.add_argument("--cores", type=int, default=2)
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--scenario", default="students03_00", help="the crowd (its scene) and the crossing")
    p.add_argument("--replay", type=Path, default=None, help="a recorded sequence instead of simulated frames")
    p.add_argument("--perception", choices=PERCEPTIONS, default="truth",
                   help="truth (an oracle), or the robot's senses: detector (camera), lidar, sensors (both); "
                        "all but truth need --replay")
    p.add_argument("--model", type=Path, default=None, help="SG-LSTM model file")
    p.add_argument("--detector-model", type=Path, default=None, help="detector file (default models/detector.sgm)")
    p.add_argument(
        "--stream",
        choices=("process", "thread"),
        default="process",
        help="the 50 Hz command stream in its own process (edge-run's default) or a thread of this one",
    )
    p.add_argument("--json", metavar="PATH")
    return p


def _limit_threads(cores: int) -> str:
    """Cap BLAS pools at `cores` threads now that NumPy is loaded; says how."""
    try:
        from threadpoolctl import threadpool_limits  # optional dep (the dev extra)
    except ImportError:
        return f"env {os.environ.get('OPENBLAS_NUM_THREADS')}"
    threadpool_limits(min(cores, int(os.environ.get("OPENBLAS_NUM_THREADS", cores) or cores)))
    return f"threadpoolctl, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}"


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    if args.fps <= 0 or args.minutes <= 0 or args.cores < 1:
        print("sgnav bench budget: --fps and --minutes must be > 0 and --cores >= 1", file=sys.stderr)
        return 2

    try:
        cpus = apply_cores(args.cores)
    except ValueError as exc:
        print(f"sgnav bench budget: {exc}", file=sys.stderr)
        return 2
    threads = _limit_threads(args.cores)
    try:
        result = run_budget(args, cpus, threads, MODELS_DIR, args.detector_model or DEFAULT_DETECTOR)
    except StartupError as exc:
        print(f"sgnav bench budget: {exc}", file=sys.stderr)
        return 2
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2) + "\n")
    return 0 if result["e2e_ms"]["p99"] is not None and result["e2e_ms"]["p99"] <= 1000.0 / args.fps else 1


def _prepare_frames(args):
    """The input, once, outside the timed loop: a recording, or the simulated crowd and a car robot."""
    reader = crowd = robot = None
    if args.replay is not None:
        try:
            reader = ReplayReader(args.replay)
        except ReplayError as exc:
            raise StartupError(str(exc)) from exc
        if args.perception in CAMERA_PERCEPTIONS and not reader.rows[0][6]:
            raise StartupError(f"{args.replay}: frames have no RGB images for --perception {args.perception}")
        if args.perception in LIDAR_PERCEPTIONS and not reader.has_scans:
            raise StartupError(
                f"{args.replay}: no LiDAR sweeps for --perception {args.perception} (record with sgnav sim --lidar)"
            )
        sweeps = f", {len(reader.scans)} LiDAR sweeps" if reader.has_scans else ""
        frames = ReplayFrames(reader, args.fps, images=args.perception in CAMERA_PERCEPTIONS)
        return frames, crowd, robot, f"replay {args.replay} ({len(reader)} frames{sweeps}, looped)"
    if args.perception != "truth":
        raise StartupError(
            f"--perception {args.perception} needs recorded sensor frames: record them (sgnav sim --record DIR, "
            "with --lidar for lidar and sensors) and pass --replay DIR"
        )
    crowd = CrowdFrames(args.scenario, args.fps)
    sc = crowd.scenario
    robot = CarRobot(sc.start_m, sc.goal_m, args.fps)
    source = (
        f"simulated {sc.scene} crowd ({crowd.xy_m.shape[1]} people over "
        f"{crowd.xy_m.shape[0] / args.fps:.0f} s, looped), car robot crossing {sc.name}"
    )
    return reader, crowd, robot, source


class _Stream:
    """The command stream under test: in its own process with a firmware stand-in, or a thread here."""

    def __init__(self, mode: str) -> None:
        channel = f"sgnav-bench-budget-{os.getpid()}"
        self.receiver = self.buses = None
        if mode == "process":  # the stream and a firmware stand-in share a child process and its bus
            self.host = ProcessHost(
                can=f"virtual:{channel}",
                config={"rate_hz": HOST_RATE_HZ},
                probe="firmware_bridge.host.stream_check:receiver_probe",
            )
            self.host.wait_ready(10.0)
        else:
            self.buses = (can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel))
            self.receiver = CommandReceiver(self.buses[1])
            self.host = CanHost(self.buses[0], CanHostConfig(stream=True, rate_hz=HOST_RATE_HZ))

    def close(self):
        """Zero speed, an EStop, then the host's stats and the receiver's report (None: none came back)."""
        self.host.set_setpoint(0.0, 0.0)
        self.host.estop(EStopReason.OPERATOR)
        time.sleep(0.05)
        stats = self.host.stats()
        self.host.close()
        if self.receiver is None:
            return stats, self.host.probe_report
        report = self.receiver.stop()
        for bus in self.buses:
            bus.shutdown()
        return stats, report


class ReplayFrames:
    """A recording played in a loop: frame k of the `loop`-th pass, its time, identities and LiDAR sweep
    moved on so the tracker sees new people and the perception a new sweep."""

    def __init__(self, reader: ReplayReader, fps: float, images: bool) -> None:
        self.reader, self.images = reader, images
        self.loop_s = reader.duration_s + 1.0 / fps  # one pass, and the gap to the next
        self._key: tuple[int, float] | None = None  # (pass, recorded stamp) of the sweep restamped last
        self._scan = None

    def __len__(self) -> int:
        return len(self.reader)

    @property
    def goal_m(self):
        return self.reader.goal_m

    def index_at(self, t_rel_s: float, tolerance_s: float = 0.0) -> int:
        return self.reader.index_at(t_rel_s, tolerance_s)

    def frame(self, k: int, loop: int) -> Frame:
        f = self.reader.frame(k, load_images=self.images)
        shift_s = loop * self.loop_s
        ids = None if f.truth_ids is None else f.truth_ids + loop * ID_STRIDE
        return Frame(f.t_s + shift_s, f.x_m, f.y_m, f.yaw_rad, f.speed_mps, f.rgb, f.depth_m, f.truth_xy_m, ids,
                     f.truth_labels, scan=self._sweep(f.scan, loop, shift_s))

    def _sweep(self, scan, loop: int, shift_s: float):
        """The recorded sweep a frame carries, restamped for this pass (once per sweep: the frames between
        share it)."""
        if scan is None or loop == 0:
            return scan
        if self._key != (loop, scan.stamp_s):
            self._key, self._scan = (loop, scan.stamp_s), dataclasses.replace(scan, stamp_s=scan.stamp_s + shift_s)
        return self._scan


class CallTimer:
    """Wraps a callable and keeps the perf_counter_ns duration of every call: a stage's part, on its own."""

    def __init__(self, fn) -> None:
        self.fn = fn
        self.ns: list[int] = []

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter_ns()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.ns.append(time.perf_counter_ns() - t0)

    def figures(self) -> dict:
        return {**percentiles_ms(np.asarray(self.ns, dtype=np.float64) / 1e6), "calls": len(self.ns)}


def substage_timers(perception) -> dict[str, CallTimer]:
    """Time the detectors inside the detector stage of the lidar and sensors perceptions (none for others)."""
    timers: dict[str, CallTimer] = {}
    ranged = getattr(perception, "range_detector", None)
    if ranged is not None:
        timers["range_detector"] = ranged.detect = CallTimer(ranged.detect)
    camera = getattr(perception, "camera", None)
    if ranged is not None and camera is not None:
        timers["camera_detector"] = camera.detect = CallTimer(camera.detect)
    return timers


def _timed_loop(args, pipeline, reader, crowd, robot, n_ticks: int) -> tuple[list[int], int | None, object]:
    """Frames at the ticker's rate through the pipeline: per-frame thread CPU ns, the first frame's time."""
    period_ns = round(1e9 / args.fps)
    ticker = FrameTicker(period_ns)
    t0_ns = t_first_ns = None
    last_key = (0, -1)
    cpu_ns: list[int] = []  # CPU time of this thread per frame: wall >> CPU means the OS ran something else
    while True:
        tick = ticker.wait()
        t0_ns = tick if t0_ns is None else t0_ns
        k_tick = int((tick - t0_ns) // period_ns)
        if k_tick >= n_ticks:
            return cpu_ns, t_first_ns, ticker
        if reader is not None:
            loop, k_rel = divmod(k_tick, len(reader))
            k = reader.index_at(k_rel / args.fps, 0.5 / args.fps)
            if (loop, k) <= last_key:
                continue  # no new frame yet
            last_key = (loop, k)

            def read(k=k, loop=loop):
                return reader.frame(k, loop)
        else:
            st = robot.state

            def read(k=k_tick, st=st):
                xy, ids, labels = crowd.people(k, (st.x_m, st.y_m))
                return Frame(k / args.fps, st.x_m, st.y_m, st.heading_rad, st.speed_mps, None, None, xy, ids, labels)

        c0 = time.thread_time_ns()
        result = pipeline.run_frame(read)
        cpu_ns.append(time.thread_time_ns() - c0)
        if t_first_ns is None:
            t_first_ns = time.monotonic_ns()
        if robot is not None and result.command is not None:
            if robot.step(result.command.speed_mps, result.command.steer_rad):
                pipeline.goal_m = robot.goal.copy()
                pipeline.controller.reset()


def run_budget(args, cpus: list[int], threads: str, models_dir: Path, detector_path: Path) -> dict:
    t_prep = time.perf_counter()
    reader, crowd, robot, source = _prepare_frames(args)
    prep_s = time.perf_counter() - t_prep
    config = PipelineConfig(
        predictor="sg-lstm", split="univ", model_file=str(args.model or ""), perception=args.perception,
        detector_file=str(detector_path), fps=args.fps,
    )
    parts = load_parts(config)  # the model files are checked before the stream starts
    stream = _Stream(args.stream)
    goal = robot.goal if robot is not None else (reader.goal_m or (10.0, 0.0))
    pipeline = build_pipeline(config, stream.host, goal, parts)
    timers = substage_timers(pipeline.perception)
    scheduler = pipeline.scheduler
    n_ticks = int(round(args.minutes * 60.0 * args.fps))
    print(
        f"bench budget: {args.minutes:g} min at {args.fps:g} fps on CPUs {cpus} (BLAS: {threads}); {source}; "
        f"frames prepared in {prep_s:.1f} s; model {parts.model_file}",
        flush=True,
    )
    load_start = os.getloadavg()[0]
    monitor = WakeMonitor()  # the machine's own wake-up stalls, to read the command gaps against
    try:
        cpu_ns, t_first_ns, ticker = _timed_loop(args, pipeline, reader, crowd, robot, n_ticks)
    finally:
        t_stop_ns = time.monotonic_ns()  # failsafe trips from here on are the final EStop's
        host_stats, report = stream.close()
        wake = monitor.stop()
    if report is None:
        raise StartupError("the command stream process returned no receiver report (it did not close cleanly)")
    trips = int(np.count_nonzero(report["trip_ns"] < t_stop_ns))
    scheduler.dropped_frames = ticker.dropped
    summary = scheduler.summary()
    host = stream.host
    gap = max_gap_periods(report, 1.0 / host.config.rate_hz, t_first_ns or 0)
    out = {
        "fps": args.fps,
        "cores": args.cores,
        "frames": summary["frames"],
        "e2e_ms": summary["e2e_ms"],
        "stages_ms": {
            s: {"p50": summary["stages_ms"][s]["p50"], "p99": summary["stages_ms"][s]["p99"]} for s in STAGES
        },
        "miss_rate": summary["miss_rate"],
        "max_command_gap_periods": round(gap, 3) if math.isfinite(gap) else None,
        "load_avg": round(os.getloadavg()[0], 2),
    }
    if timers:
        out["substages_ms"] = {name: t.figures() for name, t in timers.items()}
        out["sweeps"], out["fused"] = int(pipeline.perception.sweeps), int(pipeline.perception.fused)
    wall_ms = scheduler.log.e2e_ms()
    cpu_ms = np.asarray(cpu_ns, dtype=np.float64)[: wall_ms.size] / 1e6
    _print(out, summary, args, host_stats, report, load_start, robot, trips, getattr(host, "priority", ""))
    c = percentiles_ms(cpu_ms)
    preempted = int(np.count_nonzero(wall_ms - cpu_ms > 5.0))
    print(
        f"end-to-end CPU time of the pipeline thread: p50 {c['p50']} ms, p99 {c['p99']} ms, max {c['max']} ms; "
        f"{preempted} frames spent > 5 ms waiting (off-CPU: other load, or the GIL held by another thread)"
    )
    _print_gaps(report, wake, 1.0 / host.config.rate_hz, t_first_ns or 0)
    return out


def _print_gaps(report: dict, wake: dict, period_s: float, after_ns: int) -> None:
    """Every command gap over the target, read against the machine's own wake-up stalls."""
    arrivals, d = arrival_gaps_ns(report, after_ns)
    period_ns = period_s * 1e9
    over = np.flatnonzero(d > TARGET_GAP_PERIODS * period_ns)
    # a gap is the machine's when a process that only sleeps was itself stalled for at least the gap's excess
    mine = [
        int(i)
        for i in over.tolist()
        if not explained(
            int(arrivals[i]), int(arrivals[i + 1]), wake["stalls"], int(d[i] - TARGET_GAP_PERIODS * period_ns)
        )
    ]
    worst = max((d[i] / period_ns for i in mine), default=None)
    print(
        f"machine wake-up latency (per CPU, a process at the stream's priority that only sleeps 2 ms): p50 "
        f"{wake['p50_ms']:.3f} ms, p99 {wake['p99_ms']:.3f} ms, max {wake['max_ms']:.1f} ms "
        f"({', '.join(f'CPU {c}: {m:.1f}' for c, m in wake['per_cpu'].items())}), "
        f"{wake['stalls'].shape[0]} stalls over 10 ms"
    )
    print(
        f"command gaps over {TARGET_GAP_PERIODS:g} periods at the firmware: {over.size}; "
        f"{over.size - len(mine)} of them overlap a machine stall at least as long as their excess; "
        f"the largest one that does not: {f'{worst:.3f} periods' if worst is not None else 'none'}"
    )


def _print_substages(out: dict) -> None:
    """The detectors inside the detector stage, call by call, and what the other sensor stages hold."""
    sub = out["substages_ms"]
    print("inside the detector stage, per call:")
    for name, label in (("range_detector", "range detector (per new sweep)"), ("camera_detector", "camera detector")):
        v = sub.get(name)
        if v is None:
            continue
        if v["p50"] is None:
            print(f"  {label:<31} no calls")
            continue
        target = (f"; target p50 <= {RANGE_DETECTOR_TARGET_MS:g} ms: x{v['p50'] / RANGE_DETECTOR_TARGET_MS:.2f} "
                  f"{'ok' if v['p50'] <= RANGE_DETECTOR_TARGET_MS else 'MISSED'}") if name == "range_detector" else ""
        print(f"  {label:<31} p50 {v['p50']:.3f}  p99 {v['p99']:.3f}  max {v['max']:.3f} ms, {v['calls']} calls"
              f"{target}")
    if "camera_detector" in sub:
        print(f"projection = the camera's boxes to positions + camera-LiDAR fusion ({out['fused']} pairs fused); "
              f"tracker = one tracker over both sensors; {out['sweeps']} sweeps taken")
    else:
        print(f"projection = the LiDAR's people handed on; tracker = the LiDAR tracks; {out['sweeps']} sweeps taken")


def _print(out, summary, args, host_stats, report: dict, load_start, robot, trips: int, priority: str) -> None:
    print(f"{'stage':<11} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'budget':>7}")
    for s in STAGES:
        v = summary["stages_ms"][s]
        if v["p50"] is None:
            print(f"{s:<11} {'-':>8} {'-':>8} {'-':>8} {v['budget']:>7.1f}")
        else:
            print(f"{s:<11} {v['p50']:>8.3f} {v['p99']:>8.3f} {v['max']:>8.3f} {v['budget']:>7.1f}")
    e = out["e2e_ms"]
    budget_ms = 1000.0 / args.fps
    print(f"{'end-to-end':<11} {e['p50']:>8.3f} {e['p99']:>8.3f} {e['max']:>8.3f} {budget_ms:>7.1f}")
    if "substages_ms" in out:
        _print_substages(out)
    gap = out["max_command_gap_periods"]
    print(
        f"frames {out['frames']}, deadline misses {summary['deadline_misses']} ({100 * out['miss_rate']:.3f}%), "
        f"skips {summary['skips']}, dropped frames {summary['dropped_frames']}"
    )
    where = args.stream + (", " + priority if priority else "")
    print(
        f"command stream ({where}) at the firmware: {report['arrivals_ns'].size} commands, max gap "
        f"{gap if gap is not None else 'n/a'} periods (as sent by the host: "
        f"{max_send_gap_periods(report, 1.0 / HOST_RATE_HZ):.3f}); host overruns {host_stats.overruns}, "
        f"firmware failsafe trips before the final EStop {trips}"
    )
    if robot is not None:
        print(f"robot crossings completed: {robot.crossings}")
    print(f"load average: {load_start:.2f} at start, {out['load_avg']:.2f} at end ({os.cpu_count()} CPUs)")
    ok_p99 = e["p99"] <= TARGET_E2E_P99_MS
    ok_miss = out["miss_rate"] <= TARGET_MISS_RATE
    ok_gap = gap is not None and gap <= TARGET_GAP_PERIODS
    print(
        f"targets: e2e p99 <= {TARGET_E2E_P99_MS:g} ms {'ok' if ok_p99 else 'MISSED'}; misses <= "
        f"{100 * TARGET_MISS_RATE:g}% {'ok' if ok_miss else 'MISSED'}; command gap <= {TARGET_GAP_PERIODS:g} "
        f"periods {'ok' if ok_gap else 'MISSED'}; pass/fail (e2e p99 <= frame budget {budget_ms:.1f} ms): "
        f"{'PASS' if e['p99'] <= budget_ms else 'FAIL'}"
    )
