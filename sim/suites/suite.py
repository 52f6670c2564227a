"""`sgnav sim --suite`: crossings of the real scenes through edge-run's pipeline, one run folder each.

Scenes eth, hotel, zara01, zara02, students03 x `per_scene` crossings (drawn as the GVO bench draws
them, with clutter where nobody walks: sim.crowd.clutter), each an episode of the one closed loop
(sim.episodes.episode): edge-run's pipeline at `fps` with its scheduler, the predictor held out
from the scene (SG-LSTM by default), GVO, the CAN host, the firmware, the trot gait, MuJoCo.
Perception `truth` (the sim's people into the tracker and grouping stages) by default; several
perceptions run side by side on the same crossings. Episodes are independent tasks
(sim.episodes.tasks): `workers` local processes or a Ray cluster.

Prints one row per scene and the total per perception; the JSON is

    {"loop": "edge-run", "predictor", "perception", "episodes", "success_rate", "at_fault_collisions",
     "other_collisions", "clutter_contacts", "group_splits", "falls", "time_ratio", "realtime_factor",
     "min_distance_m", "group_space_s", "controller_ms_p50", "per_scene": {SCENE: {...}}, "stages_ms_p99",
     "deadline_misses", "frames", "episodes_with_errors", "episodes_overrun_acted",
     "perceptions": {NAME: {the same, per perception}}, "per_episode": [...]}

with the top-level figures those of the first perception.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.plan.config import GVOConfig
from edge.provenance import provenance
from edge.runtime.build import PERCEPTIONS, PREDICTOR_NAMES
from sim.crowd.scenario import suite_scenarios
from sim.episodes.episode import VISIBLE_S
from sim.episodes.metrics import EpisodeMetrics
from sim.episodes.tasks import Outcome, run_tasks, suite_task, verdict
from sim.episodes.tracking import TRACK_RADIUS_M, group_score, score

LOOP = "edge-run"  # what every suite episode runs: edge-run's pipeline (sim.episodes.episode)


@dataclass(frozen=True)
class SuiteConfig:
    predictor: str = "sg-lstm"
    perceptions: tuple[str, ...] = ("sensors",)  # the robot's own senses; "truth" is an oracle for comparison
    fps: float = 30.0
    group_source: str = "tracks"  # detector perception: groups from the tracks' motion or the boxes
    estimator: str = "truth"
    time_limit_factor: float = 3.0
    workers: int = 1
    ray: str = ""  # "local", "auto" or a cluster address: episodes on Ray
    random_appearance: bool = True  # random colour and size per person (never a colour per group)

    def __post_init__(self) -> None:
        if self.predictor not in PREDICTOR_NAMES:
            raise ValueError(f"unknown predictor {self.predictor!r}; choose from {', '.join(PREDICTOR_NAMES)}")
        bad = [p for p in self.perceptions if p not in PERCEPTIONS]
        if bad or not self.perceptions:
            raise ValueError(f"perceptions must be a non-empty list of {', '.join(PERCEPTIONS)}: {self.perceptions}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")


def summarise(results: list[EpisodeMetrics]) -> dict:
    n = len(results)
    ok = [r for r in results if r.success]
    mins = [r.min_distance_m for r in results if math.isfinite(r.min_distance_m)]
    sim_s = sum(r.sim_s for r in results)
    wall_s = sum(r.wall_s for r in results)
    p50 = [r.controller_ms_p50 for r in results if math.isfinite(r.controller_ms_p50)]
    return {
        "episodes": n,
        "success_rate": round(len(ok) / n, 4) if n else 0.0,
        "at_fault_collisions": sum(r.at_fault_collisions for r in results),
        "at_fault_base": sum(r.at_fault_base for r in results),
        "at_fault_instantaneous": sum(r.at_fault_instantaneous for r in results),
        "other_collisions": sum(r.other_collisions for r in results),
        "clutter_contacts": sum(r.clutter_contacts for r in results),
        "group_splits": sum(r.group_splits for r in results),
        "falls": sum(int(r.fell) for r in results),
        "time_ratio": round(float(np.mean([r.time_ratio for r in ok])), 3) if ok else None,
        "realtime_factor": round(sim_s / wall_s, 3) if wall_s > 0 else None,
        "min_distance_m": round(float(np.mean(mins)), 3) if mins else None,
        "group_space_s": round(sum(r.group_space_s for r in results), 2),
        "controller_ms_p50": round(float(np.median(p50)), 3) if p50 else None,
    }


HEADER = (
    f"{'scene':<11} {'episodes':>8} {'success':>8} {'at_fault':>8} {'other':>6} {'clutter':>7} {'splits':>6} "
    f"{'falls':>5} "
    f"{'min_dist_m':>10} {'time_ratio':>10} {'grp_sp_s':>8} {'rt':>8}"
)


def row(name: str, s: dict) -> str:
    def f(v, fmt):
        return format(v, fmt) if v is not None else "-"

    return (
        f"{name:<11} {s['episodes']:>8d} {100 * s['success_rate']:>7.1f}% {s['at_fault_collisions']:>8d} "
        f"{s['other_collisions']:>6d} {s['clutter_contacts']:>7d} {s['group_splits']:>6d} {s['falls']:>5d} "
        f"{f(s['min_distance_m'], '>10.2f')} "
        f"{f(s['time_ratio'], '>10.2f')} {s['group_space_s']:>8.1f} {f(s['realtime_factor'], '>8.2f')}"
    )


def episode_line(o: Outcome) -> str:
    m = o.metrics
    e2e = o.timing["e2e_ms"].get("p99")
    return (
        f"  {o.perception:<8} {o.name:<14} {verdict(m, o.error):<4} t={m.time_s:5.1f}/{m.straight_s:4.1f} s "
        f"at_fault={m.at_fault_collisions} other={m.other_collisions} clutter={m.clutter_contacts} "
        f"splits={m.group_splits} "
        f"min={m.min_distance_m:.2f} m rt={m.realtime_factor:.2f}x e2e_p99={e2e} ms"
        + (" overrun-policy-acted" if o.overrun_acted else "")
        + (f" error: {o.error}" if o.error else "")
    )


def perception_summary(outcomes: list[Outcome], scenes: tuple[str, ...]) -> dict:
    """The suite's figures over one perception's episodes, per scene and in total, with the timing."""
    by_scene = {s: [o.metrics for o in outcomes if o.metrics.scene == s] for s in scenes}
    summary = summarise([o.metrics for o in outcomes])
    summary["per_scene"] = {s: summarise(ms) for s, ms in by_scene.items()}
    stage_p99: dict[str, float] = {}
    for o in outcomes:
        for stage, r in o.timing["stages_ms"].items():
            if r.get("p99") is not None:
                stage_p99[stage] = max(stage_p99.get(stage, 0.0), r["p99"])
    summary["stages_ms_p99"] = {s: round(v, 3) for s, v in stage_p99.items()}
    summary["deadline_misses"] = sum(o.timing["deadline_misses"] for o in outcomes)
    summary["frames"] = sum(o.timing["frames"] for o in outcomes)
    summary["episodes_with_errors"] = sum(bool(o.error) for o in outcomes)
    summary["episodes_overrun_acted"] = sum(o.overrun_acted for o in outcomes)
    logs = [o.tracking for o in outcomes if o.tracking is not None]
    summary["tracking"] = score(logs) if logs else None  # within TRACK_RADIUS_M of the robot
    if summary["tracking"] is not None and any(log.visible_frames for log in logs):
        summary["tracking"]["visible"] = score(logs, visible=True)  # the people the LiDAR saw lately
    groups = group_score({s: [o.tracking for o in outcomes if o.tracking is not None and o.metrics.scene == s]
                          for s in scenes})
    summary["group_f1"] = groups["mean_f1"]  # pairwise, on the tracked people, the mean over the scenes
    summary["group_f1_per_scene"] = groups["per_scene"]
    return summary


def run_suite(
    scenes: tuple[str, ...],
    per_scene: int,
    seed: int,
    config: SuiteConfig | None = None,
    out_root: Path | None = None,
    log=print,
) -> dict:
    config = config or SuiteConfig()
    gvo = GVOConfig()
    scenarios = suite_scenarios(scenes, per_scene, seed, gvo.car.speed_max_mps, config.time_limit_factor)
    tasks = []
    for k, sc in enumerate(scenarios):
        for perception in config.perceptions:
            out_dir = str(out_root / perception / sc.name) if out_root is not None else ""
            tasks.append(
                suite_task(
                    sc, config.predictor, perception, config.fps, config.group_source, out_dir,
                    estimator=config.estimator, time_limit_factor=config.time_limit_factor,
                    appearance_seed=seed * 1000 + k if config.random_appearance else -1,
                )
            )
    outcomes = run_tasks(tasks, config.workers, config.ray, on_done=lambda i, o: log(episode_line(o)))
    out: dict = {"loop": LOOP, "predictor": config.predictor, "perception": config.perceptions[0], **provenance()}
    per = {p: perception_summary([o for o in outcomes if o.perception == p], scenes) for p in config.perceptions}
    out.update(per[config.perceptions[0]])
    out["perceptions"] = per
    out["group_source"] = config.group_source
    out["fps"] = config.fps
    out["per_episode"] = [o.per_episode() for o in outcomes]
    for perception, summary in per.items():
        oracle = " (an oracle: the sim's true positions)" if perception == "truth" else ""
        log(f"\n{perception} perception{oracle}, {config.predictor} held out from each scene, edge-run's pipeline at "
            f"{config.fps:g} fps")
        log(HEADER)
        for s in scenes:
            log(row(s, summary["per_scene"][s]))
        log(row("all", summary))
        stages = ", ".join(f"{s} {v:.2f}" for s, v in summary["stages_ms_p99"].items())
        log(
            f"per-stage p99 ms (worst episode): {stages}; deadline misses {summary['deadline_misses']} of "
            f"{summary['frames']}; episodes where the overrun policy acted: {summary['episodes_overrun_acted']}"
        )
        tr = summary["tracking"]
        if tr and tr["mota"] is not None:
            log(
                f"person tracks within {TRACK_RADIUS_M:g} m (py-motmetrics): MOTA {tr['mota']:.3f}, IDF1 "
                f"{tr['idf1']:.3f}; {tr['num_objects']} truth rows, {tr['num_misses']} missed, "
                f"{tr['num_false_positives']} false, {tr['num_switches']} id switches"
            )
            vis = tr.get("visible")
            if vis and vis["mota"] is not None:
                log(
                    f"  on the people the LiDAR saw in the last {VISIBLE_S:g} s: MOTA {vis['mota']:.3f}, IDF1 "
                    f"{vis['idf1']:.3f}; {vis['num_objects']} truth rows, {vis['num_misses']} missed, "
                    f"{vis['num_false_positives']} false, {vis['num_switches']} id switches"
                )
        if summary["group_f1"] is not None:
            scenes_f1 = ", ".join(f"{s} {v['f1']:.2f}" for s, v in summary["group_f1_per_scene"].items()
                                  if v["f1"] is not None)
            log(f"groups on the tracked people (pairwise F1): mean {summary['group_f1']:.3f} ({scenes_f1})")
    if out_root is not None:
        out_root.mkdir(parents=True, exist_ok=True)
        (out_root / "suite.json").write_text(json.dumps(out, indent=2) + "\n")
    return out
