"""`sgnav sim`: MuJoCo hardware-in-the-loop benches, scenarios and suites.

    sgnav sim --bench gait [--minutes 10] [--seed 0] [--estimator truth|legs] [--json PATH]
    sgnav sim --bench lidar [--json PATH]            what one LiDAR sweep costs, per beam pattern
    sgnav sim --scenario NAME [--out DIR] [--video] [--json PATH]
    sgnav sim --suite [--episodes-per-scene 10] [--scenes a,b] [--workers N | --ray auto] [--json PATH]
    sgnav sim --suite --perception truth,detector    perceptions side by side on the same crossings
    sgnav sim --suite --faults SPEC|all|GROUP       the suite per fault class (sim.suites.fault_suite)
    sgnav sim --scenario NAME [--faults SPEC]        one episode (with faults: sim.faults.spec SPEC grammar)
    sgnav sim --soak MINUTES [--seed 0]              crowd crossings back to back with random faults

Every episode runs edge-run's pipeline against the Go2 (sim.episodes.episode): `--predictor` (default
sg-lstm, held out from the scene; cv and the other learned models by name), `--perception`
(default truth), `--fps` (default 30).
    sgnav sim --scenario NAME --record DIR [--camera-hz 30] [--duration S] [--lidar]
                                                     an RGB-D sequence (edge.replay.recording), with the LiDAR's sweeps

Scenario and suite runs write run folders under --out (default runs/sim):
metrics.json, can.log, topdown.png (and camera.mp4 with --video).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from edge.runtime.errors import StartupError
from firmware_bridge.errors import ConfigError

BENCHES = ("gait", "lidar")
DEFAULT_OUT = Path("runs") / "sim"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sgnav sim", description="MuJoCo Go2 hardware-in-the-loop")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--bench", choices=BENCHES, help="a bench")
    what.add_argument("--scenario", metavar="NAME", help="one closed-loop scenario (sim/scenarios/NAME.json)")
    what.add_argument("--suite", action="store_true", help="closed-loop episodes over the five scenes")
    what.add_argument("--list", action="store_true", help="list the scenario files")
    what.add_argument("--soak", type=float, metavar="MINUTES", help="simulated minutes of crossings with faults")
    p.add_argument(
        "--faults", metavar="SPEC", default="",
        help="inject faults: all, a group's rows with --suite (e.g. lidar), or e.g. loss=0.1,delay_ms=50,busoff@5s",
    )
    p.add_argument("--minutes", type=float, default=10.0, help="gait bench: simulated minutes of random steps")
    p.add_argument("--seed", type=int, default=0, help="gait commands / suite episode draw")
    p.add_argument(
        "--estimator",
        choices=("truth", "legs"),
        default="truth",
        help="gait's base velocity: the sim's odometry channel (default) or leg kinematics + IMU",
    )
    p.add_argument("--episodes-per-scene", type=int, default=10, help="suite: crossings per scene")
    p.add_argument("--scenes", default="", help="suite: comma-separated subset of the five scenes")
    p.add_argument("--predictor", default="sg-lstm", help="edge-run's predictor: sg-lstm (default), cv, lstm, ...")
    p.add_argument("--fps", type=float, default=30.0, help="edge-run's perception frame rate (default 30)")
    p.add_argument("--workers", type=int, default=1, help="suites: episodes in N local processes")
    p.add_argument("--ray", default="", metavar="ADDRESS", help="suites: episodes on Ray (local, auto or ADDRESS)")
    p.add_argument("--camera-hz", type=float, default=30.0, help="--record: head RGB-D camera rate")
    p.add_argument("--video", action="store_true", help="write the camera view to camera.mp4 in each run folder")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="run folders go here (default runs/sim)")
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    p.add_argument("--record", metavar="DIR", type=Path, help="with --scenario: write the run as an RGB-D sequence")
    p.add_argument("--duration", type=float, default=0.0, help="--record: simulated seconds (0: the time limit)")
    p.add_argument("--lidar", action="store_true", help="--record: the head LiDAR's sweeps too (10 Hz)")
    p.add_argument(
        "--perception",
        default="sensors",
        help="edge-run's perception: sensors (camera + LiDAR, the default), detector (camera), lidar, truth (an "
        "oracle, for comparison), or for --suite a comma list side by side",
    )
    p.add_argument(
        "--group-source",
        choices=("tracks", "boxes"),
        default="tracks",
        help="with --perception detector: groups from the tracks' motion (edge-run's default) or the detector's boxes",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    if args.list:
        from sim.crowd.scenario import scenario_names  # deferred: pulls NumPy (light start-up)

        print("\n".join(scenario_names()))
        return 0
    if args.faults and not (args.suite or args.scenario):
        print("sgnav sim: --faults goes with --suite or --scenario", file=sys.stderr)
        return 2
    if args.group_source != "tracks" and "detector" not in args.perception.split(","):
        print("sgnav sim: --group-source goes with --perception ...,detector", file=sys.stderr)
        return 2
    if args.bench:
        return _bench(args)
    if args.record is not None:
        return _record(args)
    try:
        config, scenes = _suite_config(args)
    except ValueError as exc:
        print(f"sgnav sim: {exc}", file=sys.stderr)
        return 2

    try:
        if args.soak is not None:
            return _soak(args, config)
        if args.suite:
            return _suite(args, config, scenes)
        return _scenario(args, config)
    except (ConfigError, StartupError) as exc:
        print(f"sgnav sim: {exc}", file=sys.stderr)
        return 2


def _bench(args: argparse.Namespace) -> int:
    if args.bench == "lidar":
        from sim.sensors.range_check import run_range_check  # deferred: pulls mujoco
        from sim.suites.bench_lidar import (  # deferred: pulls mujoco
            print_quality,
            print_rows,
            run_lidar_bench,
            write_json,
        )

        rows = run_lidar_bench()
        print_rows(rows)
        quality = run_range_check(seed=args.seed)
        print_quality(quality)
        if args.json:
            write_json(rows, args.json, quality)
        return 0
    if args.minutes <= 0:
        print("sgnav sim: --minutes must be > 0", file=sys.stderr)
        return 2
    from sim.suites.bench_gait import (  # deferred: pulls mujoco
        GaitBenchConfig,
        print_result,
        run_gait_bench,
        write_json,
    )

    result = run_gait_bench(GaitBenchConfig(minutes=args.minutes, seed=args.seed, estimator=args.estimator))
    print_result(result)
    if args.json:
        write_json(result, args.json)
    ok = (
        result.falls == 0 and result.rms_vx_mps <= 0.1 and result.rms_yaw_rate_rps <= 0.15 and result.stop_time_s <= 1.0
    )
    return 0 if ok else 1


def _suite_config(args: argparse.Namespace):
    """The suites' settings from the flags; ValueError naming the flag that is wrong."""
    from edge.replay.crowd import SCENES  # deferred: pulls NumPy (light start-up)
    from sim.suites.suite import SuiteConfig  # deferred: pulls mujoco, cv2

    scenes = tuple(s for s in args.scenes.split(",") if s) or SCENES
    bad = [s for s in scenes if s not in SCENES]
    if bad:
        raise ValueError(f"unknown scene(s) {','.join(bad)}; choose from {','.join(SCENES)}")
    if args.episodes_per_scene < 1:
        raise ValueError("--episodes-per-scene must be >= 1")
    if args.fps <= 0:
        raise ValueError("--fps must be > 0")
    perceptions = tuple(p for p in args.perception.split(",") if p)
    if len(perceptions) > 1 and not args.suite:
        raise ValueError("several perceptions side by side need --suite")
    if len(perceptions) > 1 and args.faults:
        raise ValueError("--faults runs one perception; give --perception NAME")
    if (args.workers != 1 or args.ray) and not args.suite:
        raise ValueError("--workers and --ray fan out the suite's episodes: add --suite")
    if args.soak is not None and args.faults:
        raise ValueError("--soak draws its own faults; drop --faults")
    config = SuiteConfig(
        predictor=args.predictor, perceptions=perceptions, fps=args.fps, group_source=args.group_source,
        estimator=args.estimator, workers=args.workers, ray=args.ray,
    )
    return config, scenes


def _suite(args: argparse.Namespace, config, scenes: tuple[str, ...]) -> int:
    where = f"Ray {config.ray}" if config.ray else f"{config.workers} worker(s)"
    print(
        f"sim suite: {len(scenes)} scenes x {args.episodes_per_scene} episodes, edge-run's pipeline at "
        f"{config.fps:g} fps, predictor {config.predictor}, perception {', '.join(config.perceptions)}, {where}"
    )
    if args.faults:
        from sim.suites.fault_suite import run_fault_suite  # deferred: pulls mujoco, cv2

        figures = run_fault_suite(
            args.faults, scenes, args.episodes_per_scene, args.seed, config, args.out / "faults"
        )
        ok = not any(r["broken"] for r in figures["rows"])
    else:
        from sim.suites.suite import run_suite  # deferred: pulls mujoco, cv2

        figures = run_suite(scenes, args.episodes_per_scene, args.seed, config, args.out / "suite")
        ok = True
    if args.json:
        _write_json(args.json, figures)
    return 0 if ok else 1


def _soak(args: argparse.Namespace, config) -> int:
    from sim.suites.soak import SoakConfig, run_soak  # deferred: pulls mujoco, cv2

    result = run_soak(SoakConfig(minutes=args.soak, seed=args.seed), config, args.out / "soak")
    if args.json:
        _write_json(args.json, result)
    return 0 if not result["broken"] else 1


def _scenario(args: argparse.Namespace, config) -> int:
    from sim.crowd.scenario import load_scenario  # deferred: pulls NumPy (light start-up)
    from sim.episodes.tasks import run_task, suite_task, verdict  # deferred: pulls mujoco, cv2

    if not args.scenario:
        print("sgnav sim: give --scenario NAME, --suite or --soak MINUTES", file=sys.stderr)
        return 2
    scenario = load_scenario(args.scenario)
    out_dir = args.out / scenario.name
    task = suite_task(
        scenario, config.predictor, config.perceptions[0], config.fps, config.group_source, str(out_dir),
        args.faults, args.seed, args.video, estimator=config.estimator,
    )
    o = run_task(task)
    m = o.metrics
    print(
        f"{scenario.name}: {verdict(m, o.error)}, {m.time_s:.1f} s (straight line {m.straight_s:.1f} s), "
        f"at-fault {m.at_fault_collisions}, other {m.other_collisions}, clutter {m.clutter_contacts}, "
        f"splits {m.group_splits}, "
        f"group space {m.group_space_s:.1f} s, min distance {m.min_distance_m:.2f} m, "
        f"GVO p50 {m.controller_ms_p50:.2f} ms, realtime {m.realtime_factor:.2f}x "
        f"({config.predictor}, {config.perceptions[0]} perception, {config.fps:g} fps)"
    )
    for line in m.events:
        print(f"  {line}")
    print(f"run folder: {out_dir}")
    figures = {"loop": "edge-run", "predictor": config.predictor, "perception": config.perceptions[0],
               "metrics": m.to_json(), "timing": o.timing, "error": o.error}
    if args.faults:
        figures["faults"] = o.fault_report
        print(json.dumps(o.fault_report, indent=2))
    if args.json:
        _write_json(args.json, figures)
    if args.faults:
        r = o.fault_report
        return 0 if not m.fell and not o.error and r["frames_logged"] == r["frames_sent"] else 1
    return 1 if o.error else 0


def _record(args: argparse.Namespace) -> int:
    from sim.crowd.scenario import load_scenario  # deferred: pulls NumPy (light start-up)
    from sim.sensors.record import record_scenario  # deferred: pulls mujoco, cv2

    if not args.scenario or args.camera_hz <= 0 or args.duration < 0:
        print("sgnav sim: --record needs --scenario NAME, --camera-hz > 0 and --duration >= 0", file=sys.stderr)
        return 2
    try:
        result = record_scenario(load_scenario(args.scenario), args.record, args.camera_hz, args.duration,
                                 lidar=args.lidar)
    except ConfigError as exc:
        print(f"sgnav sim: {exc}", file=sys.stderr)
        return 2
    sweeps = f" and {result.sweeps} LiDAR sweeps" if args.lidar else ""
    print(f"recorded {result.frames} frames{sweeps} ({result.sim_s:.1f} s simulated) to {result.out_dir}")
    return 0


def _write_json(path: str | Path, figures: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(figures, indent=2) + "\n")
