"""`sgnav sim`: MuJoCo hardware-in-the-loop benches, scenarios and suites.

    sgnav sim --bench gait [--minutes 10] [--seed 0] [--estimator truth|legs] [--json PATH]
    sgnav sim --scenario NAME [--out DIR] [--video] [--json PATH]
    sgnav sim --suite [--episodes-per-scene 10] [--scenes a,b] [--out DIR] [--json PATH]
    sgnav sim --suite --faults SPEC|all [...]      the suite per fault class (sim.fault_suite)
    sgnav sim --scenario NAME --faults SPEC          one episode with faults (sim.faults: SPEC grammar)
    sgnav sim --soak MINUTES [--seed 0]              crowd crossings back to back with random faults
    sgnav sim --scenario NAME --record DIR [--camera-hz 30] [--duration S]   an RGB-D sequence (edge.replay.recording)

Scenario and suite runs write run folders under --out (default runs/sim):
metrics.json, can.log, topdown.png (and camera.mp4 with --video).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

BENCHES = ("gait",)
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
        "--faults", metavar="SPEC", default="", help="inject faults: all, or e.g. loss=0.1,delay_ms=50,busoff@5s"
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
    p.add_argument("--predictor", default="cv", help="edge predictor by registered name")
    p.add_argument("--camera-hz", type=float, default=15.0, help="head RGB-D camera rate (0: off)")
    p.add_argument("--video", action="store_true", help="write the camera view to camera.mp4 in each run folder")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="run folders go here (default runs/sim)")
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    p.add_argument("--record", metavar="DIR", type=Path, help="with --scenario: write the run as an RGB-D sequence")
    p.add_argument("--duration", type=float, default=0.0, help="--record: simulated seconds (0: the time limit)")
    p.add_argument(
        "--perception",
        default="",
        help="suite through edge-run's pipeline (30 fps) with these perceptions side by side, e.g. truth,detector",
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
        from sim.scenario import scenario_names

        print("\n".join(scenario_names()))
        return 0
    if args.faults and not (args.suite or args.scenario):
        print("sgnav sim: --faults goes with --suite or --scenario", file=sys.stderr)
        return 2
    if args.group_source != "tracks" and "detector" not in args.perception.split(","):
        print("sgnav sim: --group-source goes with --suite --perception ...,detector", file=sys.stderr)
        return 2
    if args.bench:
        return _bench(args)
    if args.record is not None:
        return _record(args)
    if args.perception:
        return _edge_suite(args)
    if args.soak is not None or args.faults:
        return _faults(args)
    return _closed_loop(args)


def _bench(args: argparse.Namespace) -> int:
    if args.minutes <= 0:
        print("sgnav sim: --minutes must be > 0", file=sys.stderr)
        return 2
    from sim.bench_gait import GaitBenchConfig, print_result, run_gait_bench, write_json

    result = run_gait_bench(GaitBenchConfig(minutes=args.minutes, seed=args.seed, estimator=args.estimator))
    print_result(result)
    if args.json:
        write_json(result, args.json)
    ok = (
        result.falls == 0 and result.rms_vx_mps <= 0.1 and result.rms_yaw_rate_rps <= 0.15 and result.stop_time_s <= 1.0
    )
    return 0 if ok else 1


def _closed_loop(args: argparse.Namespace) -> int:
    from edge.gvo_config import GVOConfig
    from edge.replay.crowd import SCENES
    from firmware_bridge.errors import ConfigError
    from sim.closed_loop import ClosedLoopConfig, run_episode
    from sim.scenario import load_scenario
    from sim.suite import run_suite

    try:
        cfg = ClosedLoopConfig(
            camera_hz=args.camera_hz, predictor=args.predictor, estimator=args.estimator, video=args.video
        )
        gvo = GVOConfig()
        if args.scenario:
            scenario = load_scenario(args.scenario)
            out_dir = args.out / scenario.name
            m = run_episode(scenario, cfg, gvo, out_dir)
            verdict = "ok" if m.success else ("FALL" if m.fell else "FAIL")
            print(
                f"{scenario.name}: {verdict}, {m.time_s:.1f} s (straight line {m.straight_s:.1f} s), "
                f"at-fault {m.at_fault_collisions}, other {m.other_collisions}, splits {m.group_splits}, "
                f"group space {m.group_space_s:.1f} s, min distance {m.min_distance_m:.2f} m, "
                f"controller p50 {m.controller_ms_p50:.2f} ms, realtime {m.realtime_factor:.2f}x "
                f"(camera {cfg.camera_hz:g} Hz)"
            )
            for line in m.events:
                print(f"  {line}")
            print(f"run folder: {out_dir}")
            figures = m.to_json()
        else:
            scenes = tuple(s for s in args.scenes.split(",") if s) or SCENES
            bad = [s for s in scenes if s not in SCENES]
            if bad:
                print(f"sgnav sim: unknown scene(s) {','.join(bad)}; choose from {','.join(SCENES)}", file=sys.stderr)
                return 2
            if args.episodes_per_scene < 1:
                print("sgnav sim: --episodes-per-scene must be >= 1", file=sys.stderr)
                return 2
            print(
                f"sim suite: {len(scenes)} scenes x {args.episodes_per_scene} episodes, predictor {cfg.predictor}, "
                f"ground-truth perception, camera {cfg.camera_hz:g} Hz, gait estimator {cfg.estimator}"
            )
            figures = run_suite(scenes, args.episodes_per_scene, args.seed, cfg, gvo, args.out / "suite")
    except ConfigError as exc:
        print(f"sgnav sim: {exc}", file=sys.stderr)
        return 2
    if args.json:
        _write_json(args.json, figures)
    return 0


def _faults(args: argparse.Namespace) -> int:
    from edge.gvo_config import GVOConfig
    from firmware_bridge.errors import ConfigError
    from sim.closed_loop import ClosedLoopConfig

    try:
        cfg = ClosedLoopConfig(camera_hz=args.camera_hz, predictor=args.predictor, estimator=args.estimator)
        gvo = GVOConfig()
        if args.soak is not None:
            from sim.soak import SoakConfig, run_soak

            if args.faults:
                print("sgnav sim: --soak draws its own faults; drop --faults", file=sys.stderr)
                return 2
            result = run_soak(SoakConfig(minutes=args.soak, seed=args.seed), cfg, gvo, args.out / "soak")
            figures, ok = result, not result["broken"]
        elif args.suite:
            from edge.replay.crowd import SCENES
            from sim.fault_suite import run_fault_suite

            scenes = tuple(s for s in args.scenes.split(",") if s) or SCENES
            bad = [s for s in scenes if s not in SCENES]
            if bad or args.episodes_per_scene < 1:
                print(
                    f"sgnav sim: scenes must be among {','.join(SCENES)} and --episodes-per-scene >= 1", file=sys.stderr
                )
                return 2
            figures = run_fault_suite(
                args.faults, scenes, args.episodes_per_scene, args.seed, cfg, gvo, args.out / "faults"
            )
            ok = not any(r["broken"] for r in figures["rows"])
        elif args.scenario:
            from sim.closed_loop import run_episode
            from sim.faults import FaultPlan, parse_fault_spec
            from sim.scenario import load_scenario

            scenario = load_scenario(args.scenario)
            plan = FaultPlan(parse_fault_spec(args.faults), seed=args.seed)
            out_dir = args.out / scenario.name
            m = run_episode(scenario, cfg, gvo, out_dir, faults=plan)
            figures = {"metrics": m.to_json(), "faults": plan.report}
            print(json.dumps(figures, indent=2))
            ok = not m.fell and plan.report["frames_logged"] == plan.report["frames_sent"]
        else:
            print("sgnav sim: --faults goes with --suite or --scenario", file=sys.stderr)
            return 2
    except ConfigError as exc:
        print(f"sgnav sim: {exc}", file=sys.stderr)
        return 2
    if args.json:
        _write_json(args.json, figures)
    return 0 if ok else 1


def _record(args: argparse.Namespace) -> int:
    from firmware_bridge.errors import ConfigError
    from sim.record import record_scenario
    from sim.scenario import load_scenario

    if not args.scenario or args.camera_hz <= 0 or args.duration < 0:
        print("sgnav sim: --record needs --scenario NAME, --camera-hz > 0 and --duration >= 0", file=sys.stderr)
        return 2
    try:
        result = record_scenario(load_scenario(args.scenario), args.record, args.camera_hz, args.duration)
    except ConfigError as exc:
        print(f"sgnav sim: {exc}", file=sys.stderr)
        return 2
    print(f"recorded {result.frames} frames ({result.sim_s:.1f} s simulated) to {result.out_dir}")
    return 0


def _edge_suite(args: argparse.Namespace) -> int:
    from edge.cli import StartupError
    from edge.replay.crowd import SCENES
    from sim.edge_suite import PERCEPTIONS, run_edge_suite

    perceptions = tuple(p for p in args.perception.split(",") if p)
    scenes = tuple(s for s in args.scenes.split(",") if s) or SCENES
    problems = []
    if not args.suite:
        problems.append("--perception runs the suite: add --suite")
    if args.faults:
        problems.append("--perception and --faults do not combine")
    if any(p not in PERCEPTIONS for p in perceptions):
        problems.append(f"--perception takes a comma list of {','.join(PERCEPTIONS)}")
    if any(s not in SCENES for s in scenes) or args.episodes_per_scene < 1:
        problems.append(f"scenes must be among {','.join(SCENES)} and --episodes-per-scene >= 1")
    if problems:
        print(f"sgnav sim: {'; '.join(problems)}", file=sys.stderr)
        return 2
    print(
        f"sim suite through the edge pipeline: {len(scenes)} scenes x {args.episodes_per_scene} episodes, "
        f"perception {', '.join(perceptions)}, detector groups from {args.group_source}"
    )
    try:
        figures = run_edge_suite(
            scenes,
            args.episodes_per_scene,
            args.seed,
            perceptions,
            30.0,
            args.out / "edge_suite",
            group_source=args.group_source,
        )
    except StartupError as exc:
        print(f"sgnav sim: {exc}", file=sys.stderr)
        return 2
    if args.json:
        _write_json(args.json, figures)
    return 0


def _write_json(path: str | Path, figures: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(figures, indent=2) + "\n")
