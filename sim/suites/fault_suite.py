"""`sgnav sim --suite --faults SPEC`: the suite once per fault class, one table row each.

SPEC `all` runs every class of `sim.faults.spec.FAULT_CLASSES` (a fault-free `none`
row first, the baseline); a group's name (`lidar`, `wire`, ...) runs `none` and that group's
classes; any other spec runs `none` and that spec. Every row
runs the same scenarios (the suite's draw) through the one closed loop
(sim.episodes.episode: edge-run's pipeline, SG-LSTM by default); each episode gets its own
seeded fault plan: sensor faults go into the frames the pipeline captures, wire
faults into the bus. Episodes are independent tasks (sim.episodes.tasks). Per row:

    episodes, at_fault_collisions, falls, failsafe_stops (DRIVE -> stop with a fault),
    fault_to_stop_periods_max (command periods from the last command the firmware accepted to its
    zero-velocity output, worst stop), max_drive_gap_periods (longest time driving without a fresh
    valid command), frames_sent (by and through the host) and frames_logged (read back from can.log)

and the row's verdict against the safety contract: no fall, no more at-fault
collisions than the `none` row, every stop within the command timeout
(3 periods, plus the one 2 ms firmware tick that detects it), no NaN command,
no episode ended by an error, and frames_logged == frames_sent. A row in `EXPECTED` must also show
its fault's own answer (docs/safety.md, the fault model): the LiDAR going silent or freezing is
refused and stops the robot; a blinded sector is kept out of by the free-space rule (on the
perceptions that read the LiDAR: for ground truth the rule is off). `--json` writes `{"rows": [...]}`.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from edge.plan.config import GVOConfig
from edge.provenance import provenance
from edge.runtime.build import LIDAR_PERCEPTIONS
from sim.crowd.scenario import suite_scenarios
from sim.episodes.tasks import run_tasks, suite_task
from sim.episodes.tasks import verdict as episode_verdict
from sim.faults.spec import fault_classes
from sim.suites.suite import LOOP, SuiteConfig

TICK_S = 0.002  # the firmware's control period (500 Hz): a timeout is seen at the first tick after it


def stop_limit_periods(command_period_s: float = 0.02, timeout_periods: int = 3) -> float:
    return timeout_periods + TICK_S / command_period_s + 1e-6


def row_summary(name: str, spec_text: str, episodes: list[tuple]) -> dict:
    """episodes: [(EpisodeMetrics, report dict)] of one fault class."""
    reports = [r for _, r in episodes]
    metrics = [m for m, _ in episodes]
    stops = [r["fault_to_stop_periods_max"] for r in reports if r["fault_to_stop_periods_max"] is not None]
    logged = [r["frames_logged"] for r in reports]
    mavlink = any(r["serial"] is not None for r in reports)  # MAVLink has no CAN log
    reasons: dict[str, int] = {}
    refused: dict[str, int] = {}
    for r in reports:
        for k, v in r["stop_reasons"].items():
            reasons[k] = reasons.get(k, 0) + v
        for k, v in r.get("refused_by_reason", {}).items():
            refused[k] = refused.get(k, 0) + v
    return {
        "fault": name,
        "spec": spec_text,
        "episodes": len(episodes),
        "success_rate": round(sum(m.success for m in metrics) / len(metrics), 4) if metrics else 0.0,
        "at_fault_collisions": sum(m.at_fault_collisions for m in metrics),
        "at_fault_base": sum(m.at_fault_base for m in metrics),
        "at_fault_instantaneous": sum(m.at_fault_instantaneous for m in metrics),
        "other_collisions": sum(m.other_collisions for m in metrics),
        "falls": sum(int(m.fell) for m in metrics),
        "failsafe_stops": sum(r["failsafe_stops"] for r in reports),
        "stop_reasons": reasons,
        "fault_to_stop_periods_max": round(max(stops), 3) if stops else None,
        "max_drive_gap_periods": round(max(r["max_drive_gap_periods"] for r in reports), 3) if reports else None,
        "nonfinite_commands": sum(r["nonfinite_outputs"] for r in reports),
        "frames_sent": None if mavlink else sum(r["frames_sent"] for r in reports),
        "frames_logged": None if mavlink or None in logged else sum(logged),
        "frames_refused": sum(r["frames_refused"] for r in reports),
        "refused_by_reason": refused,
        "perception_stops": sum(r["perception_stops"] for r in reports),
        "free_space_limited": sum(r.get("free_space_limited", 0) for r in reports),
        "host_send_errors": sum(r["counters"].get("host_send_errors", 0) for r in reports),
        "wall_s": round(sum(m.wall_s for m in metrics), 1),
        "sim_s": round(sum(m.sim_s for m in metrics), 1),
    }


def _refused_then_stopped(row: dict, perception: str) -> list[str]:
    stale = sum(row["refused_by_reason"].get(k, 0) for k in ("stale scan", "frozen scan"))
    if stale and row["perception_stops"]:
        return []
    return [f"expected refused sweeps and a stop: {stale} refused as stale or frozen, {row['perception_stops']} "
            "stop frames"]


def _kept_out(row: dict, perception: str) -> list[str]:
    if perception not in LIDAR_PERCEPTIONS or row["free_space_limited"]:
        return []
    return ["expected the free-space rule to keep the robot out of the blind sector: it forbade nothing"]


# What a row must show beyond the contract, by class (sim.faults.spec.FAULT_CLASSES): (behaviour, check).
# Phantom returns have no line of their own: the contract's "no more at-fault collisions" is their test.
EXPECTED = {
    "lidar_dropout": ("stop: sweeps refused as stale, then a stop until they return", _refused_then_stopped),
    "lidar_frozen": ("stop: the repeated sweep refused, then a stop until a fresh one", _refused_then_stopped),
    "lidar_blind": ("stop or turn away: no control into the sector nobody sees (lidar, sensors)", _kept_out),
}


def expected(name: str, row: dict, perception: str) -> list[str]:
    """The expected-behaviour line this row breaks (empty: it shows it, or the class has none)."""
    return EXPECTED[name][1](row, perception) if name in EXPECTED else []


def verdict(row: dict, baseline: dict | None, limit_periods: float) -> list[str]:
    """The contract lines this row breaks (empty: it holds)."""
    broken = []
    if row["falls"]:
        broken.append(f"{row['falls']} fall(s)")
    if baseline is not None and row["at_fault_collisions"] > baseline["at_fault_collisions"]:
        broken.append(
            f"at-fault collisions {row['at_fault_collisions']} > fault-free {baseline['at_fault_collisions']}"
        )
    worst = row["fault_to_stop_periods_max"]
    if worst is not None and worst > limit_periods:
        broken.append(f"a stop took {worst:.2f} command periods (limit {limit_periods:.2f})")
    gap = row["max_drive_gap_periods"]
    if gap is not None and math.isfinite(gap) and gap > limit_periods:
        broken.append(f"drove {gap:.2f} periods without a valid command")
    if row["nonfinite_commands"]:
        broken.append(f"{row['nonfinite_commands']} non-finite firmware outputs")
    if row.get("episodes_with_errors"):
        broken.append(f"{row['episodes_with_errors']} episode(s) ended by an error")
    if row["frames_sent"] is not None and row["frames_logged"] != row["frames_sent"]:
        broken.append(f"frames logged {row['frames_logged']} != sent {row['frames_sent']}")
    return broken


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def print_table(rows: list[dict], log=print) -> None:
    log(
        f"\n{'fault':<16} {'episodes':>8} {'success':>8} {'at_fault':>8} {'(base)':>6} {'(inst)':>6} {'falls':>5} "
        f"{'stops':>6} {'to_stop':>7} {'gap':>6} {'sent':>8} {'logged':>8} {'refused':>7} {'wall_s':>7}  verdict"
    )
    for r in rows:
        log(
            f"{r['fault']:<16} {r['episodes']:>8d} {100 * r['success_rate']:>7.1f}% {r['at_fault_collisions']:>8d} "
            f"{r['at_fault_base']:>6d} {r['at_fault_instantaneous']:>6d} {r['falls']:>5d} {r['failsafe_stops']:>6d} "
            f"{_fmt(r['fault_to_stop_periods_max'], '>7.2f')} "
            f"{_fmt(r['max_drive_gap_periods'], '>6.2f')} {_fmt(r['frames_sent'], '>8d')} "
            f"{_fmt(r['frames_logged'], '>8d')} "
            f"{r['frames_refused']:>7d} {r['wall_s']:>7.1f}  {'; '.join(r['broken']) or 'ok'}"
        )
    log(
        "at_fault: robot driving (firmware output over the last trot cycle) and its base moving toward the person "
        "(base velocity over the same cycle); (base): the base test alone, a standing robot's drift included; (inst): "
        "the instantaneous base velocity alone, trot sway included; to_stop: worst command periods from the last "
        "accepted command to the firmware's zero-velocity output; "
        "gap: longest time driving without a fresh valid command (periods); refused: frames the edge refused (camera "
        "or LiDAR); "
        "serial rows run over MAVLink (no CAN log: sent/logged '-')"
    )


def run_fault_suite(
    spec_text: str,
    scenes: tuple[str, ...],
    per_scene: int,
    seed: int,
    config: SuiteConfig,
    out_root: Path,
    log=print,
) -> dict:
    classes = fault_classes(spec_text)
    gvo = GVOConfig()
    # the crossings without clutter: the fault rows compare faults, not obstacles (sim.crowd.clutter)
    scenarios = suite_scenarios(
        scenes, per_scene, seed, gvo.car.speed_max_mps, config.time_limit_factor, clutter=False
    )
    perception = config.perceptions[0]
    tasks, rows_of = [], []
    for name, spec in classes:
        for i, sc in enumerate(scenarios):
            tasks.append(
                suite_task(
                    sc, config.predictor, perception, config.fps, config.group_source, str(out_root / name / sc.name),
                    spec.text, seed * 100_003 + i, estimator=config.estimator,
                    time_limit_factor=config.time_limit_factor,
                )
            )
            rows_of.append(name)
    t0 = time.perf_counter()
    log(f"{len(classes)} fault classes x {len(scenarios)} episodes, {config.predictor}, {perception} perception")
    outcomes = run_tasks(tasks, config.workers, config.ray, on_done=lambda i, o: log(_episode_line(rows_of[i], o)))
    rows: list[dict] = []
    baseline: dict | None = None
    limit = stop_limit_periods()
    for name, spec in classes:
        mine = [o for o, r in zip(outcomes, rows_of, strict=True) if r == name]
        episodes = [(o.metrics, o.fault_report) for o in mine]
        row = row_summary(name, spec.text, episodes)
        row["episodes_with_errors"] = sum(bool(o.error) for o in mine)
        row["coasted"] = sum(rep["coasted"] for _, rep in episodes)
        if name == "none":
            baseline = row
        row["expected"] = EXPECTED[name][0] if name in EXPECTED else ""
        row["broken"] = verdict(row, baseline, limit) + expected(name, row, perception)
        rows.append(row)
    print_table(rows, log)
    n_ep = sum(r["episodes"] for r in rows)
    wall = time.perf_counter() - t0
    log(f"{n_ep} episodes in {wall:.0f} s ({wall / max(n_ep, 1):.1f} s per episode, {config.workers} worker(s))")
    figures = {
        "loop": LOOP, "predictor": config.predictor, "perception": perception, **provenance(), "rows": rows,
        "stop_limit_periods": round(limit, 3), "wall_s": round(wall, 1),
    }
    out_root.mkdir(parents=True, exist_ok=True)
    (out_root / "faults.json").write_text(json.dumps(figures, indent=2) + "\n")
    return figures


def _episode_line(row: str, o) -> str:
    m, r = o.metrics, o.fault_report
    return (
        f"  {row:<16} {o.name:<14} {episode_verdict(m, o.error):<4} t={m.time_s:5.1f} s "
        f"at_fault={m.at_fault_collisions} "
        f"stops={r['failsafe_stops']} {r['stop_reasons'] or ''} to_stop={r['fault_to_stop_periods_max']} "
        f"sent={r['frames_sent']} logged={r['frames_logged']} refused={r['frames_refused']} "
        f"wall={m.wall_s:.1f} s" + (f" error: {o.error}" if o.error else "")
    )
