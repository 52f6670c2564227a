"""`sgnav sim --suite --perception truth,detector`: the suite through edge-run's pipeline, perceptions side by side.

Every crossing of the suite (`sim.scenario.suite_scenarios`, as `sgnav sim --suite` draws them) runs
once per perception through the same loop `edge-run --sim` uses (`sim.edge_sim.run_edge_sim`: the
edge pipeline at `fps` with its scheduler, SG-LSTM held out from the scene, GVO, the CAN host, the
firmware, the trot gait, MuJoCo), so the only difference between the columns is perception:

    truth     the sim's people (positions and group labels) into the tracker/grouping stages
    detector  head camera RGB-D -> int8 detector -> projection -> tracker -> grouping from the
              tracks' motion (edge.pipeline.TrackGrouper) -> SG-LSTM -> GVO

People wear random colours and sizes drawn per episode (the same for both perceptions), never a
colour per group. Prints one table per perception and the per-stage p99; `--json` holds
{"perceptions": {NAME: {summary as sgnav sim --suite, "per_scene": .., "stages_ms_p99": ..,
"deadline_misses": .., "frames": ..}}}.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from edge.gvo_config import GVOConfig
from edge.pipeline import DetectorPerception
from edge.run_folder import CAN_LOG
from sim.edge_sim import EdgeSimConfig, run_edge_sim
from sim.episode_metrics import EpisodeMetrics
from sim.scenario import suite_scenarios
from sim.suite import _row, summarise

PERCEPTIONS = ("truth", "detector")
GROUP_SOURCES = DetectorPerception.GROUP_SOURCES


def _pipeline_factory(perception: str, scene: str, fps: float, group_source: str = "tracks"):
    from edge.cli import _make_pipeline, load_predictor, make_perception
    from edge.paths import DETECTOR_FILE, model_path
    from edge.replay.crowd import HELD_OUT_SPLIT

    args = argparse.Namespace(
        predictor="sg-lstm",
        perception=perception,
        fps=fps,
        detector_model=DETECTOR_FILE,
        group_source=group_source,
    )
    predictor, _ = load_predictor(args, model_path("sg-lstm", HELD_OUT_SPLIT[scene], "standard"))
    percept, _ = make_perception(args, predictor.obs_len, predictor.dt_s, None)
    holder: dict = {}

    def make(sink):
        holder["p"] = _make_pipeline(args, percept, predictor, sink, (0.0, 0.0))
        return holder["p"]

    return make, holder


def run_edge_suite(
    scenes: tuple[str, ...],
    per_scene: int,
    seed: int,
    perceptions: tuple[str, ...] = PERCEPTIONS,
    fps: float = 30.0,
    out_root: Path | None = None,
    log=print,
    group_source: str = "tracks",
) -> dict:
    """group_source: where the detector perception's groups come from (edge-run's --group-source)."""
    bad = [p for p in perceptions if p not in PERCEPTIONS]
    if bad:
        raise ValueError(f"unknown perception(s) {', '.join(bad)}; choose from {', '.join(PERCEPTIONS)}")
    if group_source not in GROUP_SOURCES:
        raise ValueError(f"group_source must be one of {', '.join(GROUP_SOURCES)}, got {group_source!r}")
    gvo = GVOConfig()
    scenarios = suite_scenarios(scenes, per_scene, seed, gvo.car.speed_max_mps, 3.0)
    results: dict[str, dict[str, list[EpisodeMetrics]]] = {p: {s: [] for s in scenes} for p in perceptions}
    stage_p99: dict[str, dict[str, list[float]]] = {p: {} for p in perceptions}
    misses = {p: 0 for p in perceptions}
    frames = {p: 0 for p in perceptions}
    errors = {p: 0 for p in perceptions}  # episodes a stage (or the sim) raised in; the robot was stopped in order
    for k, sc in enumerate(scenarios):
        for perception in perceptions:
            make, holder = _pipeline_factory(perception, sc.scene, fps, group_source)
            cfg = EdgeSimConfig(fps=fps, render=perception == "detector", appearance_seed=seed * 1000 + k)
            log_path = out_root / perception / sc.name / CAN_LOG if out_root is not None else None
            if log_path is not None:
                log_path.parent.mkdir(parents=True, exist_ok=True)
            r = run_edge_sim(sc, make, cfg, log_path)
            m = r.metrics
            results[perception][sc.scene].append(m)
            timing = holder["p"].scheduler.summary()
            misses[perception] += timing["deadline_misses"]
            frames[perception] += timing["frames"]
            for stage, row in timing["stages_ms"].items():
                if row.get("p99") is not None:
                    stage_p99[perception].setdefault(stage, []).append(row["p99"])
            verdict = "ok" if m.success else ("ERROR" if r.error else ("FALL" if m.fell else "FAIL"))
            errors[perception] += bool(r.error)
            log(
                f"  {perception:<8} {sc.name:<14} {verdict:<4} t={m.time_s:5.1f}/{m.straight_s:4.1f} s "
                f"at_fault={m.at_fault_collisions} other={m.other_collisions} splits={m.group_splits} "
                f"min={m.min_distance_m:.2f} m rt={m.realtime_factor:.2f}x e2e_p99={timing['e2e_ms']['p99']} ms"
                + (f" error: {r.error}" if r.error else "")
            )
            if out_root is not None:
                doc = {"metrics": m.to_json(), "timing": timing, "scenario": sc.to_json(), "error": r.error}
                (out_root / perception / sc.name / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
    out: dict = {"perceptions": {}, "group_source": group_source}
    header = (
        f"{'scene':<11} {'episodes':>8} {'success':>8} {'at_fault':>8} {'other':>6} {'splits':>6} {'falls':>5} "
        f"{'min_dist_m':>10} {'time_ratio':>10} {'grp_sp_s':>8} {'rt':>8}"
    )
    for perception in perceptions:
        by_scene = results[perception]
        everything = [m for ms in by_scene.values() for m in ms]
        summary = summarise(everything)
        summary["per_scene"] = {s: summarise(ms) for s, ms in by_scene.items()}
        summary["stages_ms_p99"] = {s: round(float(np.max(v)), 3) for s, v in stage_p99[perception].items()}
        summary["deadline_misses"] = misses[perception]
        summary["frames"] = frames[perception]
        summary["episodes_with_errors"] = errors[perception]
        out["perceptions"][perception] = summary
        log(f"\n{perception} perception (edge pipeline at {fps:g} fps, SG-LSTM held out from each scene)")
        log(header)
        for s in by_scene:
            log(_row(s, summary["per_scene"][s]))
        log(_row("all", summary))
        stages = ", ".join(f"{s} {v:.2f}" for s, v in summary["stages_ms_p99"].items())
        log(f"per-stage p99 ms (worst episode): {stages}; deadline misses {misses[perception]} of {frames[perception]}")
    if out_root is not None:
        out_root.mkdir(parents=True, exist_ok=True)
        (out_root / "edge_suite.json").write_text(json.dumps(out, indent=2) + "\n")
    return out
