"""`edge-run`: the robot-side runtime (DESIGN.md section 1).

    edge-run --sim SCENARIO [--duration S]        MuJoCo Go2 in this process, lockstep in sim time
    edge-run --replay DIR                         a recorded RGB-D sequence, in real time
    edge-run --camera N                           OpenCV camera N, in real time (depth optional)
    outputs:  --can INTERFACE:CHANNEL | --mavlink DEVICE | --dry-run
    options:  --perception truth|detector  --predictor sg-lstm|cv  --model PATH  --detector-model PATH
              --fps 30  --threads 1  --cores N  --goal X,Y  --out DIR  --no-plots  --no-feedback

Model files are loaded and validated before anything moves (a bad file: refuse, exit 2,
with the reason). SIGINT/SIGTERM stop cleanly: zero setpoint, then an EStop (the firmware
latches it), logs flushed, the whole run folder written. A stage that raises (any exception)
ends the run the same way: the robot is stopped in order, the run folder is written with the
error in summary.json (`error`), and edge-run exits 1. Without --sim nothing imports torch
or mujoco.

Threads: edge-run sets its own BLAS/OpenMP pool size before NumPy loads, whatever the
environment says: `--threads` (default 1, what suits a 2-core board: spin-waiting pools on a
shared board cost far more than they give at these sizes) in OPENBLAS/OMP/MKL_NUM_THREADS; it is
printed at start-up and recorded in summary.json. --cores N also pins the process to N CPUs.
"""

from __future__ import annotations

import argparse
import os
import resource
import signal
import sys
import threading
import time
import traceback
from pathlib import Path

from edge.paths import DETECTOR_FILE, model_path
from edge.runtime.errors import StartupError
from edge.runtime.sim_backend import BackendError, SimRun, load_backend
from firmware_bridge.errors import BridgeError, ConfigError
from firmware_bridge.host.streaming import orderly_stop
from firmware_bridge.protocol.messages import EStopReason

BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
DEFAULT_THREADS = 1  # BLAS/OpenMP threads per process on a 2-core board (see the module docstring)
DEFAULT_OUT = Path("runs") / "edge"
DEFAULT_SPLIT = "univ"  # a model with no scene to hold out (--replay, --camera): the one trained without univ
DEFAULT_MODEL = model_path("sg-lstm", DEFAULT_SPLIT, "standard")
DEFAULT_DETECTOR = DETECTOR_FILE
EXIT_ERROR = 1  # a stage raised: the robot was stopped in order and the run folder holds the error


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="edge-run", description="SG-LSTM + GVO edge runtime")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", metavar="SCENARIO", help="MuJoCo scenario (sim/scenarios/NAME.json), in-process")
    src.add_argument("--replay", metavar="DIR", type=Path, help="recorded RGB-D sequence (edge.replay.recording)")
    src.add_argument("--camera", metavar="N", type=int, help="OpenCV camera index")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--can", metavar="INTERFACE:CHANNEL", help="python-can bus, e.g. virtual:ch0, socketcan:can0")
    out.add_argument("--mavlink", metavar="DEVICE", help="serial device or pymavlink connection string")
    out.add_argument("--dry-run", action="store_true", help="compute commands, send nothing")
    p.add_argument(
        "--perception",
        choices=("truth", "detector", "lidar", "sensors"),
        default=None,
        help="sensors: the head camera and LiDAR into one tracker (the default with --sim, and with a --replay "
        "that has both); detector: the camera's detector stages alone (the default with --camera); lidar: "
        "the head LiDAR's range detector alone; truth: ground-truth people (sim, annotated replay), an oracle "
        "for comparison",
    )
    p.add_argument(
        "--group-source",
        choices=("tracks", "boxes"),
        default="tracks",
        help="detector perception: groups from the tracks' motion (default) or from the detector's group boxes",
    )
    p.add_argument(
        "--stream",
        choices=("process", "thread"),
        default="process",
        help="--can/--mavlink: the 50 Hz command stream in its own process (default: perception cannot "
        "delay it) or in a thread of edge-run",
    )
    p.add_argument(
        "--predictor",
        choices=("sg-lstm", "cv", "lstm", "o-lstm", "s-lstm"),
        default="sg-lstm",
        help="trajectory predictor (learned ones load models/standard/NAME_SPLIT.sgm unless --model)",
    )
    p.add_argument("--model", type=Path, default=None, help="SG-LSTM model file (default: models/standard/...)")
    p.add_argument("--detector-model", type=Path, default=DEFAULT_DETECTOR)
    p.add_argument("--fps", type=float, default=30.0, help="perception frame rate (default 30)")
    p.add_argument("--duration", type=float, default=0.0, help="seconds to run (sim: simulated; 0: to the end)")
    p.add_argument(
        "--threads",
        type=int,
        default=DEFAULT_THREADS,
        help=f"BLAS/OpenMP threads, set before NumPy loads whatever the environment says (default {DEFAULT_THREADS})",
    )
    p.add_argument("--cores", type=int, default=0, help="pin to N CPUs (threads are capped at N)")
    p.add_argument(
        "--no-feedback",
        action="store_true",
        help="--can/--mavlink: stream commands even when no firmware state arrives (a link without telemetry); "
        "by default the host refuses to arm (drive_enable = 0) until the firmware answers",
    )
    p.add_argument("--goal", default="10,0", help="replay/camera goal X,Y in the odometry frame (m)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="run folders go under here (default runs/edge)")
    p.add_argument("--name", default="", help="run folder name (default: scenario or input + time)")
    p.add_argument("--no-plots", action="store_true", help="skip latency/path plots")
    return p


def apply_cores(n: int) -> list[int]:
    """Pin this process to the first n allowed CPUs and cap BLAS threads at n; returns the CPUs."""
    allowed = sorted(os.sched_getaffinity(0))
    if n > len(allowed):
        raise ValueError(f"--cores {n}: only {len(allowed)} CPU(s) are available to this process")
    cpus = allowed[:n]
    os.sched_setaffinity(0, cpus)
    for var in BLAS_VARS:
        current = os.environ.get(var, "")
        os.environ[var] = str(min(int(current), n)) if current.isdigit() and int(current) > 0 else str(n)
    return cpus


def apply_thread_policy(threads: int) -> dict:
    """Set the BLAS/OpenMP pool size to `threads` for this process, whatever the environment said.

    Set before NumPy loads (edge-run's entry point imports nothing numerical first), the variables
    size the pools. Where NumPy is loaded already (edge-run called in-process), threadpoolctl
    resizes the live pools if it is installed; the returned dict says which way it went."""
    before = {var: os.environ.get(var) for var in BLAS_VARS}
    for var in BLAS_VARS:
        os.environ[var] = str(threads)
    how = "environment, before NumPy loaded"
    if "numpy" in sys.modules:
        try:
            from threadpoolctl import threadpool_limits  # optional dep (the dev extra)
        except ImportError:
            how = "NumPy was loaded already and threadpoolctl is not installed: the pools keep their size"
        else:
            threadpool_limits(threads)
            how = "threadpoolctl (NumPy was loaded already)"
    return {"threads": threads, "set_by": how, "environment_before": before}


def thread_pools() -> list[dict] | None:
    """The BLAS/OpenMP pools this process runs, as threadpoolctl sees them (None without threadpoolctl)."""
    try:
        from threadpoolctl import threadpool_info  # optional dep (the dev extra)
    except ImportError:
        return None
    return [
        {"api": p.get("internal_api"), "num_threads": p.get("num_threads"), "library": Path(p.get("filepath", "")).name}
        for p in threadpool_info()
    ]


def process_age_s() -> float | None:
    """Seconds since this process started (from /proc; 10 ms resolution), None where unavailable."""
    try:
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        with open("/proc/uptime") as f:
            uptime_s = float(f.read().split()[0])
        return uptime_s - int(fields[19]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def peak_rss_mb() -> float:
    """Peak resident set size of this process (Linux ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class StopFlag:
    """SIGINT/SIGTERM set it; the loops poll it once per frame."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal_name = ""

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)

    def _handler(self, signum, _frame) -> None:
        self.signal_name = signal.Signals(signum).name
        self.event.set()


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return _main(args)
    except KeyboardInterrupt:
        return 130


def _fail(message: str) -> int:
    print(f"edge-run: {message}", file=sys.stderr)
    return 2


def _main(args: argparse.Namespace) -> int:
    t_main = time.perf_counter()
    stop = StopFlag()
    stop.install()
    if args.fps <= 0 or args.duration < 0:
        return _fail("--fps must be > 0 and --duration >= 0")
    if args.threads < 1:
        return _fail(f"--threads must be >= 1, got {args.threads}")
    cpus: list[int] = []
    threads = args.threads
    if args.cores:
        if args.cores < 1:
            return _fail("--cores must be >= 1")
        try:
            cpus = apply_cores(args.cores)
        except ValueError as exc:
            return _fail(str(exc))
        threads = min(threads, args.cores)
    args.thread_policy = apply_thread_policy(threads)
    print(
        f"edge-run: {threads} BLAS/OpenMP thread{'s' if threads > 1 else ''} ({', '.join(BLAS_VARS)}; --threads), "
        f"CPUs {cpus or sorted(os.sched_getaffinity(0))}",
        flush=True,
    )
    if args.sim is None and not (args.can or args.mavlink or args.dry_run):
        return _fail("give an output: --can INTERFACE:CHANNEL, --mavlink DEVICE or --dry-run")
    if args.sim is not None and (args.mavlink or args.dry_run):
        return _fail(
            "--sim runs the firmware in this process on a python-can virtual bus: give --can virtual:NAME or no output"
        )
    if args.sim is not None and args.can and not args.can.startswith("virtual:"):
        return _fail(f"--sim needs a virtual bus (the firmware runs in this process), got --can {args.can}")
    # the robot's own senses by default; a replay's are read from the recording (_open_replay)
    perception = args.perception or ("detector" if args.camera is not None else "sensors" if args.sim is not None
                                     else None)
    if args.camera is not None and perception == "truth":
        return _fail("--camera has no ground truth: use --perception detector")
    if perception in ("lidar", "sensors") and args.camera is not None:
        return _fail(f"--perception {perception} reads the head LiDAR: --sim, or --replay a recording made with it")
    try:
        goal = tuple(float(v) for v in args.goal.split(","))
        if len(goal) != 2:
            raise ValueError
    except ValueError:
        return _fail(f"--goal must be X,Y in metres, got {args.goal!r}")
    args.goal_m = goal
    args.perception = perception
    try:
        if args.sim is not None:
            return _run_sim(args, stop, cpus, t_main)
        return _run_live(args, stop, cpus, t_main)
    except StartupError as exc:
        return _fail(f"refusing to start: {exc}")


# ---- start-up: models, perception, scheduler ---------------------------------------------------------
def pipeline_config(args: argparse.Namespace, split: str):
    """edge-run's flags as the typed config edge.runtime.build assembles the pipeline from."""
    from edge.runtime.build import PipelineConfig  # deferred: pulls NumPy, after the thread policy

    return PipelineConfig(
        predictor=args.predictor,
        split=split,
        model_file=str(args.model or ""),
        perception=args.perception,
        detector_file=str(args.detector_model),
        group_source=args.group_source,
        fps=args.fps,
    )


def _output_label(args: argparse.Namespace, sim_channel: str = "") -> str:
    """What the commands went out on. --sim always streams CAN to the in-process firmware."""
    if args.sim is not None:
        return f"can:virtual:{sim_channel} (the in-process firmware)"
    return f"can:{args.can}" if args.can else (f"mavlink:{args.mavlink}" if args.mavlink else "dry-run")


def _summary(args, pipeline, cpus, model_path, detector_path, extra: dict, output: str) -> dict:
    from edge.runtime.scheduler import FALLBACKS, SKIP_ORDER  # deferred: pulls NumPy, after the thread policy

    timing = pipeline.scheduler.summary()
    return {
        "edge_run": {
            "input": f"sim:{args.sim}"
            if args.sim
            else (f"replay:{args.replay}" if args.replay else f"camera:{args.camera}"),
            "output": output,
            "perception": args.perception,
            "predictor": args.predictor,
            "model": model_path,
            "detector_model": detector_path,
            "fps": args.fps,
            "cores": args.cores or None,
            "cpus": cpus,
            "threads": {**args.thread_policy, "pools": thread_pools()},
            "require_feedback": not args.no_feedback,
        },
        "timing": timing,
        "overrun_policy": {"skip_order": list(SKIP_ORDER), "fallbacks": FALLBACKS},
        "commands_planned": pipeline.commands_sent,
        "crowd": {
            "people_max": pipeline.people_max,
            "entities_max": pipeline.entities_max,
            "groups_max": pipeline.groups_max,
        },
        "predictions_mismatched": pipeline.planned.mismatches,
        "peak_rss_mb": round(peak_rss_mb(), 1),
        **extra,
    }


def _print_timing(summary: dict, out_dir: Path) -> None:
    t = summary["timing"]
    p99 = ", ".join(f"{name} {v['p99']:.2f}" for name, v in t["stages_ms"].items() if v["p99"] is not None)
    e2e = t["e2e_ms"]
    if e2e["p99"] is not None:
        print(
            f"end-to-end ms: p50 {e2e['p50']:.2f}, p99 {e2e['p99']:.2f}, max {e2e['max']:.2f} "
            f"(deadline {t['deadline_ms']:.1f} ms)"
        )
    print(f"per-stage p99 ms: {p99}")
    print(
        f"deadline misses: {t['deadline_misses']} of {t['frames']} frames ({100 * t['miss_rate']:.2f}%), "
        f"skips {t['skips']}, dropped frames {t['dropped_frames']}"
    )
    child = summary.get("stream_process_peak_rss_mb")
    print(f"peak RSS {summary['peak_rss_mb']:.0f} MB" + (f" (command stream process: {child:.0f} MB)" if child else ""))
    if summary.get("plots_skipped"):
        print(f"plots: {summary['plots_skipped']}")
    print(f"run folder: {out_dir}")


def _note_rss_after_plots(out_dir: Path, summary: dict) -> dict:
    """peak_rss_mb is the runtime's (taken before plotting); matplotlib adds its own on top."""
    from edge.runtime.run_folder import write_summary  # deferred: pulls NumPy, after the thread policy

    if summary.get("plots"):
        summary = {**summary, "peak_rss_mb_with_plots": round(peak_rss_mb(), 1)}
        write_summary(out_dir, summary)
    return summary


def _run_name(args: argparse.Namespace) -> str:
    if args.name:
        return args.name
    if args.sim:
        return args.sim
    return ("replay" if args.replay else f"camera{args.camera}") + time.strftime("-%Y%m%d-%H%M%S")


# ---- --sim: lockstep in simulated time -----------------------------------------------------------------
def _sim_episode(args: argparse.Namespace, backend, scenario, config, parts, out_dir: Path, stop: StopFlag):
    """The episode on the simulator backend, with the status line; a refused setting is a StartupError."""
    from edge.runtime.build import (  # deferred: pulls NumPy, after the thread policy
        CAMERA_PERCEPTIONS,
        LIDAR_PERCEPTIONS,
        build_pipeline,
    )
    from edge.runtime.run_folder import CAN_LOG  # deferred: pulls NumPy, after the thread policy
    from edge.runtime.status_line import StatusLine, format_status  # deferred: pulls NumPy, after the thread policy

    status = StatusLine()
    holder: dict = {}

    def make(sink):
        holder["p"] = build_pipeline(config, sink, parts=parts)
        return holder["p"]

    def on_frame(result) -> None:
        if result.command is not None:
            misses = holder["p"].scheduler.log.misses()
            status.update(
                format_status(
                    status.note_frame(), result.report, misses, len(result.entities), result.command.speed_mps,
                    result.command.steer_rad,
                )
            )

    run = SimRun(
        fps=args.fps,
        duration_s=args.duration,
        render=args.perception in CAMERA_PERCEPTIONS,
        bus_channel=args.can.partition(":")[2] if args.can else "",
        require_feedback=not args.no_feedback,
        can_log_path=out_dir / CAN_LOG,
        lidar=args.perception in LIDAR_PERCEPTIONS,
    )
    try:
        return backend.run(scenario, make, run, stop.event, on_frame)
    except ConfigError as exc:  # the episode's settings were refused before anything moved
        raise StartupError(str(exc)) from exc
    finally:
        status.finish()


def _sim_extra(result, scenario, stopped_by: str, loaded_s: float) -> dict:
    """The sim run's part of summary.json."""
    from edge.runtime.run_folder import CAN_LOG  # deferred: pulls NumPy, after the thread policy

    m = result.metrics
    return {
        "stopped_by": stopped_by,
        "error": _error_json(result.error, result.error_traceback),
        "commands_sent": result.host.commands_sent,
        "command_stream": _stream_json(result.host, "sim clock, in this process"),
        "faults": {"firmware_trips": result.firmware_trips, "host_last_error": result.host.last_error, "fell": m.fell},
        "models_loaded_s": round(loaded_s, 3),
        "episode": m.to_json(),
        "can_log": CAN_LOG,
        "can_log_clock": "sim",
        "scenario": scenario.to_json(),
    }


def _run_sim(args: argparse.Namespace, stop: StopFlag, cpus: list[int], t_main: float) -> int:
    from edge.replay.crowd import HELD_OUT_SPLIT  # deferred: pulls NumPy, after the thread policy
    from edge.runtime.build import load_parts  # deferred: pulls NumPy, after the thread policy
    from edge.runtime.run_folder import write_run_folder  # deferred: pulls NumPy, after the thread policy

    try:
        backend = load_backend()
        scenario = backend.load_scenario(args.sim)
    except (BackendError, ConfigError) as exc:
        raise StartupError(str(exc)) from exc
    config = pipeline_config(args, HELD_OUT_SPLIT[scenario.scene])
    parts = load_parts(config)  # the model files are checked before the episode starts
    out_dir = args.out / _run_name(args)
    out_dir.mkdir(parents=True, exist_ok=True)
    loaded_s = time.perf_counter() - t_main
    result = _sim_episode(args, backend, scenario, config, parts, out_dir, stop)
    pipeline, m = result.pipeline, result.metrics
    title = (
        f"{scenario.name}: {'ok' if m.success else 'FAIL'} t={m.time_s:.1f} s at-fault {m.at_fault_collisions} "
        f"other {m.other_collisions} splits {m.group_splits}"
    )
    backend.draw_topdown(out_dir / "topdown.png", result, scenario, title)
    if result.error:
        stopped_by = f"error: {result.error}"
    else:
        stopped_by = stop.signal_name or ("goal" if m.reached else ("fall" if m.fell else "time"))
    extra = _sim_extra(result, scenario, stopped_by, loaded_s)
    summary = _summary(
        args, pipeline, cpus, parts.model_file, parts.detector_file, extra, _output_label(args, result.channel)
    )
    summary = write_run_folder(
        out_dir, summary, pipeline.scheduler.log, pipeline.scheduler.config.frame_deadline_ms, result.path_odom_m,
        result.goal_odom_m, plots=not args.no_plots,
    )
    summary = _note_rss_after_plots(out_dir, summary)
    verdict = "success" if m.success else ("FALL" if m.fell else "no success")
    print(
        f"{scenario.name} ({scenario.scene}, {args.perception} perception, {args.predictor}): {verdict}; "
        f"{m.time_s:.1f} s simulated (straight line {m.straight_s:.1f} s), reached goal: {m.reached}, "
        f"stopped by {stopped_by}"
    )
    print(
        f"collisions: at-fault {m.at_fault_collisions}, other {m.other_collisions}; "
        f"clutter contacts {getattr(m, 'clutter_contacts', 0)}; "
        f"group splits {m.group_splits}; min distance {m.min_distance_m:.2f} m; "
        f"commands sent {result.host.commands_sent}, firmware trips {result.firmware_trips}"
    )
    for line in m.events:
        print(f"  {line}")
    _print_timing(summary, out_dir)
    if result.error:
        print(f"edge-run: stopped the robot after an error: {result.error}", file=sys.stderr)
        return EXIT_ERROR
    return 0


def _error_json(error: str, tb: str) -> dict | None:
    """summary.json's `error`: what raised (None when nothing did)."""
    return {"message": error, "traceback": tb} if error else None


def _stream_json(stats, runs_in: str) -> dict:
    """The command stream's counters, as the host counted them (after its last frame went out)."""
    return {
        "in": runs_in,
        "commands_sent": stats.commands_sent,
        "estops_sent": stats.estops_sent,
        "heartbeats_sent": stats.heartbeats_sent,
        "overruns": stats.overruns,
        "frames_received": stats.frames_received,
        "bad_frames": stats.bad_frames,
        "stale_setpoints": stats.stale_setpoints,
        "no_feedback_commands": stats.no_feedback_commands,
        "firmware_silent_at_end": stats.firmware_silent,
    }


# ---- --replay / --camera: real time ---------------------------------------------------------------------
class _CameraSource:
    """OpenCV capture: RGB only (depth-less cameras: the projection gets no range and reports nothing);
    odometry from the firmware's State frames."""

    def __init__(self, index: int, host) -> None:
        import cv2  # heavy dep: only for --camera

        self._cv2 = cv2
        self.cap = cv2.VideoCapture(index)
        if not self.cap.isOpened():
            raise StartupError(f"camera {index} cannot be opened")
        self.host = host
        self.t0 = time.monotonic()

    def read(self):
        from edge.runtime.pipeline import Frame  # deferred: pulls NumPy, after the thread policy

        ok, bgr = self.cap.read()
        if not ok:
            return None
        state = self.host.latest_state() if hasattr(self.host, "latest_state") else None
        x, y, yaw, v = (0.0, 0.0, 0.0, 0.0) if state is None else (state.x_m, state.y_m, state.yaw_rad, state.vx_mps)
        return Frame(time.monotonic() - self.t0, x, y, yaw, v, bgr[:, :, ::-1].copy(), None)

    def close(self) -> None:
        self.cap.release()


def _open_sink(args: argparse.Namespace, out_dir: Path):
    from edge.runtime.pipeline import DryRunSink  # deferred: pulls NumPy, after the thread policy
    from edge.runtime.run_folder import CAN_LOG  # deferred: pulls NumPy, after the thread policy
    from firmware_bridge.host.process_host import ProcessHost  # deferred: pulls NumPy, after the thread policy
    from firmware_bridge.host.transport import open_host_transport  # deferred: pulls NumPy, after the thread policy

    if args.dry_run:
        return DryRunSink(), ""
    config = {"log_path": str(out_dir / CAN_LOG)} if args.can else {}
    config["require_feedback"] = not args.no_feedback
    log = CAN_LOG if args.can else ""
    try:
        if args.stream == "thread":
            return open_host_transport(can=args.can, mavlink=args.mavlink, config=config), log
        host = ProcessHost(can=args.can, mavlink=args.mavlink, config=config)
        try:
            host.wait_ready(10.0)
        except BridgeError:
            host.close()
            raise
        return host, log
    except BridgeError as exc:
        raise StartupError(str(exc)) from exc


STARTUP_GRACE_S = 0.5  # the firmware's heartbeat timeout: silence this long after the first frame is a fault


class SilenceWatch:
    """Warns on stderr when the firmware falls silent (the host then refuses to arm) and when it is heard again."""

    def __init__(self, no_feedback: bool) -> None:
        self.no_feedback = no_feedback
        self.silent: bool | None = None
        self.events: list[str] = []

    def check(self, stats, t_s: float) -> None:
        if stats.firmware_silent == self.silent:
            return
        first = self.silent is None
        if first and stats.firmware_silent and t_s < STARTUP_GRACE_S:
            return  # the firmware's first frames may still be on their way
        self.silent = stats.firmware_silent
        if self.silent:
            what = (
                "streaming anyway (--no-feedback)"
                if self.no_feedback
                else "the host streams drive_enable = 0 and will not arm the robot until it answers"
            )
            line = f"t={t_s:.2f} s: no firmware state or heartbeat: {what}"
        elif first:
            return
        else:
            line = f"t={t_s:.2f} s: firmware heard again"
        self.events.append(line)
        print(f"edge-run: WARNING {line}" if self.silent else f"edge-run: {line}", file=sys.stderr, flush=True)


def _open_replay(args: argparse.Namespace):
    """The recording for --replay (None for --camera), checked against the perception asked for."""
    from edge.replay.recording import ReplayError, ReplayReader  # deferred: pulls NumPy, after the thread policy

    if args.replay is None:
        return None
    try:
        reader = ReplayReader(args.replay)
    except ReplayError as exc:
        raise StartupError(str(exc)) from exc
    if args.perception is None:  # the robot's own senses the recording has; ground truth only without any
        has_images = bool(reader.rows[0][6])
        args.perception = ("sensors" if has_images else "lidar") if reader.has_scans else (
            "detector" if has_images else "truth")
    if args.perception == "truth" and not reader.has_people:
        raise StartupError(f"{args.replay}: no people.csv, so no ground truth: use --perception detector")
    if args.perception in ("lidar", "sensors") and not reader.has_scans:
        raise StartupError(f"{args.replay}: no LiDAR sweeps for --perception {args.perception} (sgnav sim --lidar)")
    if args.perception in ("detector", "sensors") and not reader.rows[0][6]:
        raise StartupError(f"{args.replay}: frames have no RGB images for the detector")
    return reader


class _LiveRun:
    """edge-run on a recording or a camera in real time: frames at --fps, commands to CAN/MAVLink/dry-run."""

    def __init__(self, args: argparse.Namespace, reader) -> None:
        from edge.runtime.build import build_pipeline, load_parts  # deferred: pulls NumPy, after the thread policy
        from edge.runtime.scheduler import FrameTicker  # deferred: pulls NumPy, after the thread policy
        from edge.runtime.status_line import StatusLine  # deferred: pulls NumPy, after the thread policy

        self.args, self.reader = args, reader
        config = pipeline_config(args, DEFAULT_SPLIT)
        self.parts = load_parts(config)  # the model files are checked before the output is opened
        self.out_dir = args.out / _run_name(args)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.sink, self.can_log = _open_sink(args, self.out_dir)
        self.goal = reader.goal_m if reader is not None and reader.goal_m is not None else args.goal_m
        self.pipeline = build_pipeline(config, self.sink, self.goal, self.parts)
        self.camera = _CameraSource(args.camera, self.sink) if args.camera is not None else None
        self.status = StatusLine()
        self.ticker = FrameTicker(round(1e9 / args.fps))
        self.stats = getattr(self.sink, "stats", None)
        self.silent = SilenceWatch(args.no_feedback)
        self.sent_before = self.startup_s = self.first_command_s = None
        self.path: list[tuple[float, float]] = []
        self.last_k = -1
        self.stale = 0  # recorded frames that arrived while a frame was being processed: never processed
        self.error = self.error_tb = ""
        self.stopped_by = "end"

    def _reader(self, t_rel_s: float):
        """The read for the recording's frame due at t_rel_s; None: no new frame yet; "end": the recording ended."""
        reader = self.reader
        k = reader.index_at(t_rel_s, 0.5 / self.args.fps)
        if k >= len(reader) - 1 and self.last_k >= len(reader) - 1:
            return "end"
        if k <= self.last_k:
            return None
        self.stale += max(k - self.last_k - 1, 0)
        self.last_k = k
        return lambda: reader.frame(k, load_images=self.args.perception in ("detector", "sensors"))

    def _after_frame(self, result, t_rel_s: float) -> None:
        """Firmware silence, start-up time (process start to the first planned command on the wire), status."""
        from edge.runtime.status_line import format_status  # deferred: pulls NumPy, after the thread policy

        self.path.append((result.frame.x_m, result.frame.y_m))
        now = self.stats() if self.stats is not None else None
        if now is not None:
            self.silent.check(now, t_rel_s)
        if self.first_command_s is None:
            self.first_command_s = process_age_s()
            self.sent_before = now.commands_sent if now is not None else None
        if self.startup_s is None and self.sent_before is not None and now.commands_sent > self.sent_before:
            self.startup_s = process_age_s()  # the stream put a planned command on the wire
        if self.startup_s is None and self.stats is None:
            self.startup_s = self.first_command_s
        self.status.update(
            format_status(
                self.status.note_frame(), result.report, self.pipeline.scheduler.log.misses(), len(result.entities),
                result.command.speed_mps, result.command.steer_rad,
            )
        )

    def drive(self, stop: StopFlag) -> None:
        """Frames until the input ends, --duration, a signal or a stage error (kept in self.error)."""
        t0_ns = None
        try:
            while True:
                if stop.event.is_set():
                    self.stopped_by = stop.signal_name
                    return
                tick = self.ticker.wait()
                t0_ns = tick if t0_ns is None else t0_ns
                t_rel_s = (tick - t0_ns) * 1e-9
                if self.args.duration and t_rel_s >= self.args.duration:
                    self.stopped_by = "duration"
                    return
                read = self._reader(t_rel_s) if self.reader is not None else self.camera.read
                if read == "end":
                    return
                if read is None:
                    continue  # no new frame yet
                result = self.pipeline.run_frame(read)
                if result.frame is None:
                    return
                self._after_frame(result, t_rel_s)
        except Exception as exc:  # noqa: BLE001 - the one place frame errors are caught: stop the robot, report
            self.error = f"{type(exc).__name__}: {exc}"
            self.error_tb = traceback.format_exc(limit=8)
            self.stopped_by = f"error: {self.error}"

    def stop_robot(self):
        """Zero setpoint, then a latched EStop; the host's stats after close (every frame it sent counted)."""
        self.status.finish()
        self.pipeline.scheduler.dropped_frames = self.ticker.dropped + self.stale
        host_stats = None
        try:
            if self.stats is not None:
                reason = EStopReason.HOST_FAULT if self.error else EStopReason.OPERATOR
                try:
                    orderly_stop(self.sink, reason, 1.0 / self.sink.config.rate_hz)
                finally:
                    self.sink.close()
                host_stats = self.stats()
        finally:
            if self.camera is not None:
                self.camera.close()
        return host_stats

    def extra(self, host_stats) -> dict:
        """The live run's part of summary.json."""
        sink = self.sink
        in_process = hasattr(sink, "child_pid")  # a ProcessHost: the stream runs in its own process
        stream = {}
        if host_stats is not None:
            stream = {
                **_stream_json(host_stats, "process" if in_process else "thread"),
                "priority": getattr(sink, "priority", "edge-run's own"),
                "firmware_silences": self.silent.events,
            }
        return {
            "stopped_by": self.stopped_by,
            "error": _error_json(self.error, self.error_tb),
            "commands_sent": host_stats.commands_sent if host_stats is not None else getattr(sink, "count", 0),
            "command_stream": stream,
            "faults": {
                "aborted_frames": self.pipeline.scheduler.aborted_frames,
                "host_last_error": host_stats.last_error if host_stats is not None else "",
            },
            # the forked stream process's peak (pages shared copy-on-write with edge-run count in both)
            "stream_process_peak_rss_mb": (
                round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0, 1) if in_process else None
            ),
            "startup_s": None if self.startup_s is None else round(self.startup_s, 3),
            "first_command_planned_s": None if self.first_command_s is None else round(self.first_command_s, 3),
            "can_log": self.can_log,
            "can_log_clock": "wall" if self.can_log else None,
        }


def _run_live(args: argparse.Namespace, stop: StopFlag, cpus: list[int], t_main: float) -> int:
    from edge.runtime.run_folder import write_run_folder  # deferred: pulls NumPy, after the thread policy

    run = _LiveRun(args, _open_replay(args))
    print(
        f"edge-run: running ({args.perception} perception, {args.predictor}, {args.fps:g} fps); "
        f"run folder {run.out_dir}",
        flush=True,
    )
    try:
        run.drive(stop)
    finally:
        host_stats = run.stop_robot()
    extra = run.extra(host_stats)
    pipeline = run.pipeline
    summary = _summary(
        args, pipeline, cpus, run.parts.model_file, run.parts.detector_file, extra, _output_label(args)
    )
    summary = write_run_folder(
        run.out_dir, summary, pipeline.scheduler.log, pipeline.scheduler.config.frame_deadline_ms, run.path,
        tuple(run.goal), plots=not args.no_plots,
    )
    summary = _note_rss_after_plots(run.out_dir, summary)
    print(
        f"stopped by {run.stopped_by}; {pipeline.scheduler.frames} frames, commands sent {extra['commands_sent']}, "
        f"start-up {extra['startup_s']} s (process start to first planned command on the wire)"
    )
    _print_timing(summary, run.out_dir)
    if run.error:
        print(f"edge-run: stopped the robot after an error: {run.error}", file=sys.stderr)
        return EXIT_ERROR
    return 0
