"""`sgnav sim --suite`: closed-loop episodes over the real scenes, one run folder each, one summary.

Scenes eth, hotel, zara01, zara02, students03 x `per_scene` crossings (drawn
as the GVO bench draws them), the GVO controller on ground-truth perception,
the whole firmware and the MuJoCo Go2 with its camera at 15 Hz. Prints one
row per scene and the total; `--json` holds

    {"episodes", "success_rate", "at_fault_collisions", "other_collisions", "group_splits",
     "falls", "time_ratio", "realtime_factor", "min_distance_m", "group_space_s",
     "controller_ms_p50", "per_scene": {SCENE: {...}}}
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from edge.gvo_config import GVOConfig
from edge.replay.crowd import load_replay
from sim.closed_loop import ClosedLoopConfig, run_episode
from sim.episode_metrics import EpisodeMetrics
from sim.scenario import suite_scenarios


def summarise(results: list[EpisodeMetrics]) -> dict:
    n = len(results)
    ok = [r for r in results if r.success]
    mins = [r.min_distance_m for r in results if math.isfinite(r.min_distance_m)]
    sim_s = sum(r.sim_s for r in results)
    wall_s = sum(r.wall_s for r in results)
    return {
        "episodes": n,
        "success_rate": round(len(ok) / n, 4) if n else 0.0,
        "at_fault_collisions": sum(r.at_fault_collisions for r in results),
        "at_fault_base": sum(r.at_fault_base for r in results),
        "at_fault_instantaneous": sum(r.at_fault_instantaneous for r in results),
        "other_collisions": sum(r.other_collisions for r in results),
        "group_splits": sum(r.group_splits for r in results),
        "falls": sum(int(r.fell) for r in results),
        "time_ratio": round(float(np.mean([r.time_ratio for r in ok])), 3) if ok else None,
        "realtime_factor": round(sim_s / wall_s, 3) if wall_s > 0 else None,
        "min_distance_m": round(float(np.mean(mins)), 3) if mins else None,
        "group_space_s": round(sum(r.group_space_s for r in results), 2),
        "controller_ms_p50": round(float(np.median([r.controller_ms_p50 for r in results])), 3) if n else None,
    }


def _row(name: str, s: dict) -> str:
    def f(v, fmt):
        return format(v, fmt) if v is not None else "-"

    return (
        f"{name:<11} {s['episodes']:>8d} {100 * s['success_rate']:>7.1f}% {s['at_fault_collisions']:>8d} "
        f"{s['other_collisions']:>6d} {s['group_splits']:>6d} {s['falls']:>5d} {f(s['min_distance_m'], '>10.2f')} "
        f"{f(s['time_ratio'], '>10.2f')} {s['group_space_s']:>8.1f} {f(s['realtime_factor'], '>8.2f')}"
    )


def run_suite(
    scenes: tuple[str, ...],
    per_scene: int,
    seed: int,
    config: ClosedLoopConfig,
    gvo: GVOConfig,
    out_root: Path | None,
    log=print,
) -> dict:
    scenarios = suite_scenarios(scenes, per_scene, seed, gvo.car.speed_max_mps, config.time_limit_factor)
    replays = {s: load_replay(s) for s in scenes}
    by_scene: dict[str, list[EpisodeMetrics]] = {s: [] for s in scenes}
    for sc in scenarios:
        out_dir = out_root / sc.name if out_root is not None else None
        m = run_episode(sc, config, gvo, out_dir, replays[sc.scene])
        by_scene[sc.scene].append(m)
        verdict = "ok" if m.success else ("FALL" if m.fell else "FAIL")
        log(
            f"  {sc.name:<14} {verdict:<4} t={m.time_s:5.1f}/{m.straight_s:4.1f} s at_fault={m.at_fault_collisions} "
            f"other={m.other_collisions} splits={m.group_splits} min={m.min_distance_m:.2f} m "
            f"group_space={m.group_space_s:.1f} s rt={m.realtime_factor:.2f}x"
        )
        for line in m.events:
            log(f"      {line}")
    results = [r for rs in by_scene.values() for r in rs]
    summary = summarise(results)
    summary["per_scene"] = {s: summarise(rs) for s, rs in by_scene.items()}
    log(
        f"\n{'scene':<11} {'episodes':>8} {'success':>8} {'at_fault':>8} {'other':>6} {'splits':>6} {'falls':>5} "
        f"{'min_dist_m':>10} {'time_ratio':>10} {'grp_sp_s':>8} {'rt':>8}"
    )
    for s in by_scene:
        log(_row(s, summary["per_scene"][s]))
    log(_row("all", summary))
    log(f"realtime factor (camera {config.camera_hz:g} Hz): {summary['realtime_factor']}x")
    if out_root is not None:
        out_root.mkdir(parents=True, exist_ok=True)
        (out_root / "suite.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
