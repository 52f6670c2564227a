"""`sgnav bench gvo`: the GVO controller on real crowd replays, plus its step time.

Scenario suite: each of eth, hotel, zara01, zara02, students03 crossed 20
times (100 episodes; `--episodes N` spreads N over the scenes instead) by a
car-model robot with the speed, steering-rate and 2 m/s^2 braking limits the
planner knows, against pedestrians replayed from the raw obsmat with their
groups (see `sim.crowd.car_loop` for the replay, the tracker model -- 10 Hz
by default, `--observation-hz 2.5` for the annotation rate -- and the exact
metric definitions). The predictor is pluggable by name
(`--predictors cv`, from `edge.predict.registry.PREDICTORS`).

Step time: `Controller.step` wall time (prediction included) on synthetic
scenes of 10, 50 and 100 entities placed uniformly within +-8 m of the robot
(a quarter of them groups of 2-3), new random scene every step; one BLAS
thread (set before NumPy loads when run through `sgnav`). The CPU time of
the same steps (thread time: what a contended machine does not steal) is
printed beside it.

Printed per predictor: success rate, at-fault and other collisions (totals),
robot-caused group splits (total), minimum distance (mean over episodes of
each episode's smallest robot-pedestrian centre distance; the overall
smallest is printed too), time to goal over straight-line time (mean over
successes), the share of steps on which no control cleared the full margins
("blocked": the controller crept, braked or held still), and step p50/p99 ms
per entity count. `--json PATH` writes

    {PREDICTOR: {"episodes", "success_rate", "at_fault_collisions", "other_collisions",
                 "group_splits", "min_distance_m", "time_ratio",
                 "step_ms": {"10": {"p50", "p99"}, "50": {...}, "100": {...}}}}
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # effective only when NumPy is not loaded yet (the `sgnav` path)

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from edge.entities import PERSON_RADIUS_M, Entity, group_entity  # noqa: E402
from edge.paths import model_path  # noqa: E402
from edge.plan.config import GVOConfig  # noqa: E402
from edge.plan.gvo import Controller  # noqa: E402
from edge.plan.kinematics import RobotState  # noqa: E402
from edge.predict.registry import PREDICTORS, make_predictor  # noqa: E402
from edge.replay.crowd import HELD_OUT_SPLIT, SCENES, load_replay, select_episodes  # noqa: E402
from sim.crowd.car_loop import EpisodeResult, RunConfig, run_car_episode  # noqa: E402

EPISODES_PER_SCENE = 20
TIMING_ENTITY_COUNTS: tuple[int, ...] = (10, 50, 100)


def synthetic_scene(rng: np.random.Generator, n: int, obs_len: int, dt_s: float, stamp_s: float) -> list[Entity]:
    """n entities within +-8 m of the origin (>= 1.5 m away), walking 0.3-1.5 m/s; 1 in 4 a group."""
    entities = []
    for i in range(n):
        while True:
            centre = rng.uniform(-8.0, 8.0, 2)
            if math.hypot(*centre) >= 1.5:
                break
        angle = rng.uniform(-math.pi, math.pi)
        vel = rng.uniform(0.3, 1.5) * np.array([math.cos(angle), math.sin(angle)])
        back = (np.arange(obs_len, dtype=np.float64)[::-1] * dt_s)[:, None]  # (obs_len, 1)
        track = centre - back * vel  # (obs_len, 2)
        if rng.random() < 0.25:
            offsets = rng.uniform(-0.7, 0.7, (int(rng.integers(2, 4)), 2))
            entities.append(group_entity(10_000 + i, track[None] + offsets[:, None], stamp_s, dt_s))
        else:
            entities.append(Entity(i, "person", 1, track, PERSON_RADIUS_M, stamp_s, dt_s))
    return entities


def time_steps(controller: Controller, n_entities: int, steps: int, seed: int) -> dict[str, float]:
    """Wall p50/p99 and CPU p50 ms of Controller.step on fresh synthetic scenes of n_entities."""
    rng = np.random.default_rng([seed, n_entities])
    dt_s = controller.predictor.dt_s
    scenes = [synthetic_scene(rng, n_entities, 8, dt_s, 0.0) for _ in range(steps)]
    wall_ns, cpu_ns = [], []
    v_max = controller.config.car.speed_max_mps
    for i, ents in enumerate(scenes):
        state = RobotState(0.0, 0.0, rng.uniform(-math.pi, math.pi), rng.uniform(0.0, v_max), 0.0, 0.1 * (i % 4))
        goal = (10.0 * math.cos(state.heading_rad), 10.0 * math.sin(state.heading_rad))
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        controller.step(state, ents, goal)
        wall_ns.append(time.perf_counter_ns() - t0)
        cpu_ns.append(time.thread_time_ns() - c0)
    warm = min(10, steps // 10)  # the first calls warm caches
    wall = np.asarray(wall_ns[warm:], dtype=np.float64) / 1e6
    cpu = np.asarray(cpu_ns[warm:], dtype=np.float64) / 1e6
    return {
        "p50": round(float(np.percentile(wall, 50)), 3),
        "p99": round(float(np.percentile(wall, 99)), 3),
        "cpu_p50": round(float(np.percentile(cpu, 50)), 3),
    }


def _split_counts(total: int, scenes: list[str]) -> dict[str, int]:
    base, extra = divmod(total, len(scenes))
    return {s: base + (1 if i < extra else 0) for i, s in enumerate(scenes)}


def _summary(results: list[EpisodeResult]) -> dict[str, float]:
    n = len(results)
    ok = [r for r in results if r.success]
    mins = [r.min_distance_m for r in results if math.isfinite(r.min_distance_m)]
    return {
        "episodes": n,
        "success_rate": round(len(ok) / n, 4) if n else 0.0,
        "at_fault_collisions": sum(r.at_fault for r in results),
        "other_collisions": sum(r.other for r in results),
        "group_splits": sum(r.splits for r in results),
        "min_distance_m": round(float(np.mean(mins)), 3) if mins else None,  # None: no one was ever near
        "time_ratio": round(float(np.mean([r.time_s / r.straight_s for r in ok])), 3) if ok else None,
    }


def _row(name: str, s: dict[str, float], results: list[EpisodeResult]) -> str:
    steps = sum(len(r.step_ns) for r in results)
    blocked = sum(r.blocked_steps for r in results)
    overall = min((r.min_distance_m for r in results), default=float("nan"))
    s = {k: (float("nan") if v is None else v) for k, v in s.items()}
    return (
        f"{name:<11} {s['episodes']:>8d} {100 * s['success_rate']:>7.1f}% {s['at_fault_collisions']:>8d} "
        f"{s['other_collisions']:>6d} {s['group_splits']:>6d} {s['min_distance_m']:>10.2f} {overall:>9.2f} "
        f"{s['time_ratio']:>10.2f} {100 * blocked / max(steps, 1):>9.1f}%"
    )


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="sgnav bench gvo", description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=EPISODES_PER_SCENE * len(SCENES),
                   help="episodes in all, spread evenly over the scenes (default 100)")
    p.add_argument("--scenes", default=",".join(SCENES), help=f"comma-separated subset of {','.join(SCENES)}")
    p.add_argument("--predictors", default="cv", help=f"comma-separated, registered: {','.join(PREDICTORS)}")
    p.add_argument("--config", type=Path, help="JSON file of GVOConfig values (nested car, cost); unknown keys: error")
    p.add_argument("--observation-hz", type=float, default=RunConfig.observation_hz,
                   help="tracker rate in the replays: 10 (every sim step, default) down to 2.5 (the annotations)")
    p.add_argument("--timing-steps", type=int, default=400, help="controller steps timed per entity count")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--verbose", action="store_true", help="one line per episode")
    p.add_argument("--json", type=Path, help="write the figures as JSON here")
    args = p.parse_args(argv)
    scenes = [s for s in args.scenes.split(",") if s]
    bad = [s for s in scenes if s not in SCENES]
    if bad or not scenes:
        p.error(f"unknown scene(s) {','.join(bad) or '(none)'}; choose from {','.join(SCENES)}")
    args.scenes = scenes
    args.predictors = [s for s in args.predictors.split(",") if s]
    bad = [s for s in args.predictors if s not in PREDICTORS]
    if bad or not args.predictors:
        p.error(f"unknown predictor(s) {','.join(bad) or '(none)'}; registered: {','.join(PREDICTORS)}")
    if args.episodes < 1 or args.timing_steps < 1:
        p.error("--episodes and --timing-steps must be >= 1")
    if not 2.5 <= args.observation_hz <= 10.0:
        p.error("--observation-hz must be within 2.5 and 10 (the annotation rate and the sim step)")
    return args




def _predictor_for(name: str, scene: str):
    """CV as it is; a learned model from the int8 file trained without this scene (standard protocol)."""
    if name == "cv":
        return make_predictor(name)
    return make_predictor(name, model_path=str(model_path(name, HELD_OUT_SPLIT[scene], "standard")))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(list(argv or []))
    values = json.loads(args.config.read_text()) if args.config else {}
    config = GVOConfig.from_dict(values)
    run_config = RunConfig(observation_hz=args.observation_hz)
    counts = {s: c for s, c in _split_counts(args.episodes, args.scenes).items() if c > 0}
    car = config.car
    print(
        f"GVO bench: {args.episodes} episodes ({', '.join(f'{s} {c}' for s, c in counts.items())}); car v_max "
        f"{car.speed_max_mps} m/s, steer +-{car.steer_max_rad} rad at <= {car.steer_rate_max_radps} rad/s, "
        f"accel {car.accel_max_mps2} / brake {car.brake_max_mps2} m/s^2, radius {car.radius_m} m; "
        f"{config.n_speeds}x{config.n_steers} controls, horizon {config.horizon_s} s; tracker at "
        f"{run_config.observation_hz:g} Hz; OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}"
    )
    replays = {s: load_replay(s) for s in counts}
    episodes = {
        s: select_episodes(replays[s], c, args.seed, car.speed_max_mps, run_config.time_limit_factor)
        for s, c in counts.items()
    }
    report: dict[str, dict] = {}
    for name in args.predictors:
        controllers = {scene: Controller(config, _predictor_for(name, scene)) for scene in episodes}
        controller = next(iter(controllers.values()))
        t0 = time.perf_counter()
        by_scene: dict[str, list[EpisodeResult]] = {}
        for scene, eps in episodes.items():
            by_scene[scene] = [run_car_episode(replays[scene], ep, controllers[scene], run_config) for ep in eps]
            if args.verbose:
                for ep, r in zip(eps, by_scene[scene], strict=True):
                    print(
                        f"  {scene} #{r.index} step {ep.start_step} {ep.length_m:.1f} m: "
                        f"{'ok' if r.success else 'FAIL'} reached={r.reached} t={r.time_s:.1f}/{r.straight_s:.1f} s "
                        f"at_fault={r.at_fault} other={r.other} splits={r.splits} min={r.min_distance_m:.2f} m "
                        f"blocked_steps={r.blocked_steps}"
                    )
                    for line in r.events:
                        print(f"      {line}")
        wall_s = time.perf_counter() - t0
        results = [r for rs in by_scene.values() for r in rs]
        summary = _summary(results)
        timing = {str(n): time_steps(controller, n, args.timing_steps, args.seed) for n in TIMING_ENTITY_COUNTS}
        step_ms = {n: {"p50": v["p50"], "p99": v["p99"]} for n, v in timing.items()}
        report[name] = {**summary, "step_ms": step_ms}

        print(f"\npredictor {name}: {len(results)} episodes in {wall_s:.1f} s")
        print(
            f"{'scene':<11} {'episodes':>8} {'success':>8} {'at_fault':>8} {'other':>6} {'splits':>6} "
            f"{'min_dist_m':>10} {'(overall)':>9} {'time_ratio':>10} {'blocked':>10}"
        )
        for scene, rs in by_scene.items():
            print(_row(scene, _summary(rs), rs))
        print(_row("all", summary, results))
        replay_ms = np.asarray([t for r in results for t in r.step_ns], dtype=np.float64) / 1e6
        replay_n = np.asarray([n for r in results for n in r.n_entities])
        print(
            f"controller step on the replays: p50 {np.percentile(replay_ms, 50):.3f} ms, "
            f"p99 {np.percentile(replay_ms, 99):.3f} ms, entities p50 {np.percentile(replay_n, 50):.0f} "
            f"max {replay_n.max()}"
        )
        print(f"controller step, synthetic scenes (1 BLAS thread), load average {os.getloadavg()[0]:.2f}:")
        for n, v in timing.items():
            print(f"  {n:>3} entities: p50 {v['p50']:.3f} ms, p99 {v['p99']:.3f} ms (CPU p50 {v['cpu_p50']:.3f} ms)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"\nwrote {args.json}")
    return 0
