"""`make readme`: write results/RESULTS.md whole, and the headline block of README.md.

Every figure in results/RESULTS.md comes from a command in this repository:

- quick commands (the ADE/FDE tables, the trajectory group detector, the GVO car bench) run here, now;
  each one's printed table and JSON are kept under runs/readme/ with the commit and machine they ran on;
- long runs (make run, the MuJoCo suites, faults, fuzz, soak, the benches, the detector) are read from
  the JSON file their own command writes under runs/; a file that is not there is reported with the
  command that makes it, never filled in.

README.md keeps one generated block, between `<!-- BEGIN headline -->` and `<!-- END headline -->`:
a few of those figures and a link to results/RESULTS.md. Nothing else in README.md is touched.

    python -m training.readme_tables --models static,cv,linear,lstm,o-lstm,s-lstm,sg-lstm
    python -m training.readme_tables --reuse     # rewrite from runs/readme/ without rerunning
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from edge.paths import REPO_ROOT
from edge.provenance import git_commit, machine

ROOT = REPO_ROOT
CLASSICAL = ("static", "cv", "linear")
HEADLINE = "headline"
LIVE_DIR = Path("runs") / "readme"  # the quick commands' own outputs, relative to the root
RESULTS = Path("results") / "RESULTS.md"


# ---- provenance ----------------------------------------------------------------------------------


def utc_now() -> str:
    return dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")


def file_time(path: Path) -> str:
    stamp = dt.datetime.fromtimestamp(path.stat().st_mtime, dt.UTC)
    return stamp.strftime("%Y-%m-%d %H:%M UTC")


# ---- small formatting helpers ----------------------------------------------------------------------


def fmt(value: Any, spec: str = "") -> str:
    """A number (or None) as table text; None reads "-"."""
    if value is None:
        return "-"
    try:
        return format(value, spec)
    except (TypeError, ValueError):
        return str(value)


def pct(fraction: Any, digits: int = 1) -> str:
    return "-" if fraction is None else f"{100 * fraction:.{digits}f} %"


def table(head: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def ade_fde(cell: dict | None, digits: int = 3) -> str:
    if not cell:
        return "-"
    return f"{cell['ade']:.{digits}f} / {cell['fde']:.{digits}f}"


# ---- the quick commands, run now -----------------------------------------------------------------


@dataclass(frozen=True)
class Live:
    key: str  # file stem under runs/readme/
    title: str
    argv: tuple[str, ...]  # sgnav arguments
    fenced: bool = False  # plain-text output: shown in a code block

    @property
    def json_path(self) -> Path:
        return LIVE_DIR / f"{self.key}.json"

    @property
    def command(self) -> str:
        return "sgnav " + " ".join([*self.argv, "--json", str(self.json_path)])


def live_commands(models: list[str]) -> list[Live]:
    learned = [m for m in models if m not in CLASSICAL]
    names = ",".join(models)
    out = [
        Live("eval_standard", "Standard protocol (observe 8, predict 12), PyTorch",
             ("eval", "--protocol", "standard", "--models", names, "--markdown")),
        Live("eval_paper", "Paper protocol (observe 5, predict 5), PyTorch",
             ("eval", "--protocol", "paper", "--models", names, "--markdown")),
    ]
    if learned:
        edge_names = ",".join(["cv", *learned])
        out += [
            Live("eval_edge_standard", "Standard protocol, int8 edge runtime (the files in models/)",
                 ("eval", "--protocol", "standard", "--models", edge_names, "--runtime", "edge", "--markdown")),
            Live("eval_edge_paper", "Paper protocol, int8 edge runtime",
                 ("eval", "--protocol", "paper", "--models", edge_names, "--runtime", "edge", "--markdown")),
        ]
    out.append(Live("groups", "Trajectory group detector, leave one scene out", ("groups", "--markdown")))
    if "sg-lstm" in learned:
        out.append(Live("bench_gvo", "GVO on real crowd replays (car model, no physics)",
                        ("bench", "gvo", "--predictors", "cv,sg-lstm"), fenced=True))
    return out


def run_live(item: Live, root: Path, log=print) -> str:
    """Run one quick command; its stdout is returned and kept beside its JSON."""
    (root / LIVE_DIR).mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, "-m", "training.cli", *item.argv, "--json", str(root / item.json_path)]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, cwd=root, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"`{item.command}` failed (exit {proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    text = proc.stdout.strip()
    text = "\n".join(line for line in text.splitlines() if not line.startswith("wrote ")).strip()
    (root / LIVE_DIR / f"{item.key}.txt").write_text(text + "\n")
    log(f"  {item.command}: {time.perf_counter() - t0:.0f} s", flush=True)
    return text


@dataclass
class LiveResult:
    item: Live
    text: str
    doc: dict | None


def live_results(models: list[str], root: Path, reuse: bool, log=print) -> tuple[list[LiveResult], dict]:
    """Run (or with reuse, read back) the quick commands; returns them and their provenance."""
    stamp_path = root / LIVE_DIR / "provenance.json"
    items = live_commands(models)
    if reuse:
        if not stamp_path.is_file():
            raise SystemExit(f"--reuse: {stamp_path} is missing; run without --reuse first")
        stamp = json.loads(stamp_path.read_text())
        if stamp.get("models") != models:
            raise SystemExit(f"--reuse: {stamp_path} was made with --models {','.join(stamp.get('models', []))}")
    else:
        stamp = {"commit": git_commit(root), "machine": machine(), "date": utc_now(), "models": models}
        for item in items:
            run_live(item, root, log)
        stamp_path.write_text(json.dumps(stamp, indent=2) + "\n")
    results = []
    for item in items:
        text_path = root / LIVE_DIR / f"{item.key}.txt"
        if not text_path.is_file():
            raise SystemExit(f"{text_path} is missing; run without --reuse")
        doc_path = root / item.json_path
        doc = json.loads(doc_path.read_text()) if doc_path.is_file() else None
        results.append(LiveResult(item, text_path.read_text().strip(), doc))
    return results, stamp


# ---- the long runs, read from their JSON files -----------------------------------------------------


@dataclass(frozen=True)
class Stored:
    key: str
    title: str
    path: str  # relative to the root
    command: str  # what writes it
    make: str  # the Make target that runs that command ("" when none does)
    render: Callable[[Any], str]

    def how(self) -> str:
        """How to make the file: the Make target and the command, or the command alone."""
        return f"`make {self.make}` (`{self.command}`)" if self.make else f"`{self.command}`"


def render_make_run(doc: dict) -> str:
    ep, tm, crowd = doc["episode"], doc["timing"], doc.get("crowd", {})
    run = doc.get("edge_run", {})
    rows = [
        ["input / perception / predictor", f"{run.get('input', '-')} / {run.get('perception', '-')} / "
                                           f"{run.get('predictor', '-')}"],
        ["outcome", f"{'success' if ep['success'] else 'no success'}; reached goal: {ep['reached']}; "
                    f"stopped by {doc.get('stopped_by', '-')}"],
        ["time (simulated) / straight line", f"{ep['time_s']:.1f} s / {ep['straight_s']:.1f} s"],
        ["collisions at fault / other", f"{ep['at_fault_collisions']} / {ep['other_collisions']}"],
        ["group splits", ep["group_splits"]],
        ["min distance", f"{ep['min_distance_m']:.2f} m"],
        ["crowd in range (max people / entities / groups)",
         f"{crowd.get('people_max', '-')} / {crowd.get('entities_max', '-')} / {crowd.get('groups_max', '-')}"],
        ["end-to-end p50 / p99 / max", f"{tm['e2e_ms']['p50']} / {tm['e2e_ms']['p99']} / {tm['e2e_ms']['max']} ms "
                                       f"(deadline {tm['deadline_ms']} ms)"],
        ["per-stage p99", ", ".join(f"{s} {v['p99']}" for s, v in tm["stages_ms"].items()) + " ms"],
        ["deadline misses", f"{tm['deadline_misses']} of {tm['frames']} frames; skips "
                            + ", ".join(f"{k} {v}" for k, v in tm.get("skips", {}).items())],
        ["commands sent / firmware trips", f"{doc.get('commands_sent', '-')} / "
                                           f"{doc.get('faults', {}).get('firmware_trips', '-')}"],
        ["peak RSS", f"{doc.get('peak_rss_mb', '-')} MB"],
    ]
    if doc.get("error"):
        rows.append(["error", doc["error"]])
    return table(["figure", "value"], rows)


def _suite_rows(summary: dict) -> list[list[Any]]:
    rows = []
    for name, s in [*summary.get("per_scene", {}).items(), ("all", summary)]:
        rows.append([name, s["episodes"], pct(s["success_rate"]), s["at_fault_collisions"],
                     s.get("at_fault_base", "-"), s["other_collisions"], s["group_splits"], s["falls"],
                     fmt(s["min_distance_m"], ".2f"), fmt(s["time_ratio"], ".2f"), fmt(s["group_space_s"], ".1f")])
    return rows


SUITE_HEAD = ["scene", "episodes", "success", "at fault", "(base)", "other", "splits", "falls", "min dist m",
              "time ratio", "group space s"]


def _stage_line(s: dict) -> str:
    stages = ", ".join(f"{k} {v:.2f}" for k, v in s.get("stages_ms_p99", {}).items())
    if not stages:
        return ""
    return (f"Per-stage p99 (worst episode, ms): {stages}; deadline misses {s.get('deadline_misses', '-')} of "
            f"{s.get('frames', '-')} frames; episodes with a stage error {s.get('episodes_with_errors', '-')}.")


def _tracking_line(s: dict) -> str:
    """Person-track and group scores of one perception's suite run ("" when it has none)."""
    tr, out = s.get("tracking") or {}, []
    if tr.get("mota") is not None:
        out.append(f"Person tracks within 8 m (py-motmetrics): MOTA {tr['mota']:.3f}, IDF1 {tr['idf1']:.3f} "
                   f"({tr['num_misses']} missed, {tr['num_false_positives']} false, {tr['num_switches']} id switches "
                   f"of {tr['num_objects']} truth rows).")
    vis = tr.get("visible") or {}
    if vis.get("mota") is not None:
        out.append(f"On the people a LiDAR beam returned from in the last 1.6 s (tracks on the others ignored): "
                   f"MOTA {vis['mota']:.3f}, IDF1 {vis['idf1']:.3f} ({vis['num_objects']} truth rows).")
    if s.get("group_f1") is not None:
        out.append(f"Groups on the tracked people: pairwise F1 {s['group_f1']:.3f}, the mean over the scenes.")
    return " ".join(out)


def render_suite(doc: dict) -> str:
    """A suite's JSON: one table per perception when it ran several, else one table."""
    facts = [f"{k.replace('_', ' ')} {doc[k]}" for k in ("loop", "predictor", "fps", "group_source") if k in doc]
    parts = [("Run: " + ", ".join(facts) + ".") if facts else ""]
    perceptions = doc.get("perceptions") or {}
    if len(perceptions) > 1 or (perceptions and "per_scene" not in doc):
        for name, s in perceptions.items():
            oracle = " (an oracle: the sim's true positions, for comparison)" if name == "truth" else ""
            parts += [f"**{name} perception{oracle}**", table(SUITE_HEAD, _suite_rows(s)), _stage_line(s),
                      _tracking_line(s)]
    else:
        parts += [table(SUITE_HEAD, _suite_rows(doc)), _stage_line(doc)]
    rt = doc.get("realtime_factor")
    parts.append((f"Realtime factor {rt:.2f}x. " if isinstance(rt, int | float) else "")
                 + "At fault: the robot driving (firmware forward output over the last trot cycle above 0.05 m/s) "
                 "with its base moving toward the person; (base): the base test alone.")
    return "\n\n".join(p for p in parts if p)


def render_gait(doc: dict) -> str:
    rows = [["estimator", doc["estimator"]], ["simulated minutes", fmt(doc["sim_minutes"], ".1f")],
            ["falls", doc["falls"]], ["RMS forward speed error", f"{fmt(doc['rms_vx_mps'], '.3f')} m/s"],
            ["RMS yaw-rate error", f"{fmt(doc['rms_yaw_rate_rps'], '.3f')} rad/s"],
            ["RMS errors of stride-averaged velocity", f"{fmt(doc.get('rms_vx_stride_mps'), '.3f')} m/s, "
                                                        f"{fmt(doc.get('rms_yaw_rate_stride_rps'), '.3f')} rad/s"],
            ["worst stop time after the stream stops", f"{fmt(doc['stop_time_s'], '.2f')} s"],
            ["realtime factor", f"{fmt(doc['realtime_factor'], '.2f')}x"]]
    return table(["figure", "value"], rows) + (
        "\n\nPass marks of the command: 0 falls, RMS speed error <= 0.1 m/s, yaw rate <= 0.15 rad/s, stop <= 1 s.")


def render_faults(doc: dict) -> str:
    rows = []
    for r in doc["rows"]:
        rows.append([r["fault"], r["episodes"], pct(r["success_rate"], 0), r["at_fault_collisions"],
                     r["at_fault_base"], r["at_fault_instantaneous"], r["falls"], r["failsafe_stops"],
                     fmt(r["fault_to_stop_periods_max"], ".2f"), fmt(r["max_drive_gap_periods"], ".2f"),
                     fmt(r["frames_sent"]), fmt(r["frames_logged"]), r["frames_refused"],
                     "; ".join(r.get("broken", [])) or "holds"])
    head = ["fault", "episodes", "success", "at fault", "(base)", "(inst)", "falls", "stops", "to stop",
            "gap", "sent", "logged", "refused", "contract"]
    held = sum(not r.get("broken") for r in doc["rows"])
    return table(head, rows) + (
        f"\n\n{held} of {len(doc['rows'])} rows hold the contract; stop limit "
        f"{fmt(doc.get('stop_limit_periods'), '.2f')} command periods; {fmt(doc.get('wall_s'), '.0f')} s wall. "
        "to stop: worst command periods from the last accepted command to zero velocity; gap: longest time "
        "driving without a fresh valid command; sent / logged: CAN frames (\"-\" on the MAVLink rows).")


def render_fuzz(doc: dict) -> str:
    rows = []
    for t in doc["targets"]:
        if "skipped" in t:
            rows.append([t["target"], "skipped: " + t["skipped"], "", "", "", "", "", ""])
            continue
        rows.append([t["target"], t["tried"], t["refused"], t["accepted"], t["accepted_corrupted"], t["errors"],
                     fmt(t.get("max_input_ms"), ".1f"), fmt(t.get("wall_s"), ".1f")])
    head = ["target", "tried", "refused", "accepted", "corrupted accepted", "unhandled errors", "slowest ms",
            "wall s"]
    return table(head, rows) + f"\n\n{doc.get('n', '-')} inputs per target, seed {doc.get('seed', '-')}."


def render_soak(doc: dict) -> str:
    rss = doc.get("rss_mb") or []
    rows = [["simulated minutes", doc["minutes"]], ["episodes", doc["episodes"]],
            ["wall time", f"{fmt(doc.get('wall_s'), '.0f')} s"], ["crashes", doc["crashes"]],
            ["falls", doc["falls"]], ["at-fault collisions", doc["at_fault_collisions"]],
            ["failsafe stops", doc["failsafe_stops"]],
            ["CAN frames logged / sent", f"{doc['frames_logged']} / {doc['frames_sent']}"],
            ["incomplete logs", doc["logs_incomplete"]],
            ["RSS first -> last", f"{rss[0]} -> {rss[-1]} MiB" if rss else "-"],
            ["RSS growth after the first minute (limit 10 %)", pct(doc.get("rss_growth_after_first_minute"))],
            ["verdict", "; ".join(doc.get("broken", [])) or "holds"]]
    return table(["figure", "value"], rows)


def _frame_budget_text(doc: dict) -> str:
    from sim.suites.bench_budget import (  # deferred: importing it sets the BLAS thread variables
        TARGET_E2E_P99_MS,
        TARGET_GAP_PERIODS,
        TARGET_MISS_RATE,
    )

    e = doc["e2e_ms"]
    budget = 1000.0 / doc["fps"]
    gap = doc.get("max_command_gap_periods")
    rows = [[s, fmt(v.get("p50"), ".3f"), fmt(v.get("p99"), ".3f")] for s, v in doc["stages_ms"].items()]
    for name, v in doc.get("substages_ms", {}).items():  # lidar, sensors: each detector's calls
        rows.append([f"({name.replace('_', ' ')}, per call, inside detector)", fmt(v.get("p50"), ".3f"),
                     fmt(v.get("p99"), ".3f")])
    rows.append(["**end-to-end**", fmt(e["p50"], ".3f"), fmt(e["p99"], ".3f")])
    checks = [
        f"frames {doc['frames']} at {doc['fps']:g} fps on {doc.get('cores', '-')} cores; load average at the end "
        f"{doc.get('load_avg', '-')}",
        f"end-to-end max {fmt(e.get('max'), '.1f')} ms; pass/fail (p99 <= frame budget {budget:.1f} ms): "
        f"**{'PASS' if e['p99'] <= budget else 'FAIL'}**",
        f"target e2e p99 <= {TARGET_E2E_P99_MS:g} ms: {'met' if e['p99'] <= TARGET_E2E_P99_MS else 'missed'}",
        f"deadline misses {pct(doc['miss_rate'], 3)} (target <= {100 * TARGET_MISS_RATE:g} %): "
        f"{'met' if doc['miss_rate'] <= TARGET_MISS_RATE else 'missed'}",
        f"largest command gap at the firmware {fmt(gap, '.2f')} periods (target <= {TARGET_GAP_PERIODS:g}): "
        f"{'met' if gap is not None and gap <= TARGET_GAP_PERIODS else 'missed'}",
    ]
    return table(["stage", "p50 ms", "p99 ms"], rows) + "\n\n" + "\n".join(f"- {c}" for c in checks)


def render_budget(doc: dict) -> str:
    return _frame_budget_text(doc) + (
        "\n\nThe command prints more (wake-up stalls of the machine itself, command gaps read against them); "
        "rerun it to see them.")


def render_bridge(doc: dict) -> str:
    lat, per, log, fz, fl = (doc["latency_us"], doc["stream_period_ms"], doc["logging"], doc["fuzz"],
                             doc["flood"])
    rows = [
        ["latency, virtual CAN bus, p50 / p99", f"{lat['virtual']['p50']} / {lat['virtual']['p99']} us"],
        ["latency, MAVLink 2 over a pty, p50 / p99", f"{lat['mavlink_pty']['p50']} / {lat['mavlink_pty']['p99']} us"],
        ["50 Hz stream period, p50 / p99 / max", f"{per['p50']} / {per['p99']} / {per['max']} ms"],
        ["logging: rate, sent / logged / lost", f"{log['rate_hz']} frames/s, {log['sent']} / {log['logged']} / "
                                                 f"{log['lost']}"],
        ["decoder fuzz: tried / invalid accepted", f"{fz['tried']} / {fz['accepted_invalid']}"],
        ["flood: applied command age p99 / max", f"{fl['applied_age_ms']['p99']} / {fl['applied_age_ms']['max']} ms "
                                                  f"at {fl['rate_hz']:g} frames/s; {fl['stale_dropped']} stale "
                                                  "commands refused"],
    ]
    return table(["figure", "value"], rows)


def render_predictors(doc: dict) -> str:
    rows = [r for r in doc["rows"] if r["threads"] == 1] or doc["rows"]
    models = [m for m in ("lstm", "o-lstm", "s-lstm", "sg-lstm") if any(r["model"] == m for r in rows)]
    scenes: dict[tuple, dict] = {}
    for r in rows:
        scenes.setdefault((r["scene"], r["n"]), {})[r["model"]] = r["p50_ms"]
    out = []
    for (scene, n), by_model in scenes.items():
        ratio = by_model["sg-lstm"] / by_model["s-lstm"] if {"sg-lstm", "s-lstm"} <= set(by_model) else None
        out.append([f"{scene}, {n} people", *[fmt(by_model.get(m), ".2f") for m in models], fmt(ratio, ".2f")])
    text = table(["scene", *models, "SG / S"], out)
    fs = doc.get("floor_study")
    if fs:
        m = fs["p50_ms"]
        text += (f"\n\nFloor study (1 thread, {fs['reps']} round-robin rounds, p50 per window): S-LSTM "
                 f"{m['s-lstm']:.2f} ms, SG-LSTM {m['sg-lstm']:.2f} ms (SG / S {fs['sg_over_s']:.2f}); per-call "
                 f"floor (2 people) S-LSTM {m['s-lstm floor']:.2f}, SG-LSTM {m['sg-lstm floor']:.2f}, plain LSTM "
                 f"{m['lstm floor']:.2f} ms; SG / S above the floor {fs['sg_over_s_above_floor']:.2f}; a common "
                 f"floor of {fs['common_floor_for_0.6_ms']:.2f} ms would give SG / S = 0.6.")
    return "p50 ms of one full prediction (entities, observe, predict), PyTorch eager, 1 thread.\n\n" + text


def render_runtime(doc: dict) -> str:
    rows = [r for r in doc["rows"] if r["model"] != "detector"]
    groups: dict[tuple, dict[str, dict]] = {}
    for r in rows:
        groups.setdefault((r["scene"], r["n"], r["threads"]), {}).setdefault(r["model"], {})[r["runtime"]] = r
    out = []
    for (scene, n, threads), by_model in groups.items():
        sg, s = by_model.get("sg-lstm", {}), by_model.get("s-lstm", {})
        peers = {k: v for k, v in sg.items() if not k.startswith("edge")}
        best = min(peers.items(), key=lambda kv: kv[1]["p50_ms"]) if peers else None
        sg_e, s_e = sg.get("edge-int8"), s.get("edge-int8")
        ratio = sg_e["p50_ms"] / s_e["p50_ms"] if sg_e and s_e else None
        out.append([f"{scene}, {n} people", threads, fmt(sg_e and sg_e["p50_ms"], ".2f"),
                    fmt(s_e and s_e["p50_ms"], ".2f"), f"{best[0]} {best[1]['p50_ms']:.2f}" if best else "-",
                    fmt(ratio, ".2f")])
    text = table(["scene", "threads", "SG-LSTM edge int8", "S-LSTM edge int8", "fastest peer on SG-LSTM",
                  "SG / S (edge)"], out)
    es = doc.get("entity_study")
    if es:
        text += (f"\n\nDensest univ windows ({es['windows']} windows, {es['pedestrians']} people): SG-LSTM forms "
                 f"{es['entities_model_rule']} entities; per-call floor (2 people, 1 thread) S-LSTM "
                 f"{es['floor_ms']['s-lstm']:.2f} ms, SG-LSTM {es['floor_ms']['sg-lstm']:.2f} ms"
                 + (f", plain LSTM {es['floor_ms']['lstm']:.2f} ms" if "lstm" in es["floor_ms"] else "")
                 + f"; SG / S of the time above the floor {es['sg_over_s_above_floor']:.2f}.")
    rd = doc.get("range_detector")
    if rd and "p50_ms" in rd:
        text += (f"\n\nRange detector (NumPy, {rd['threads']} thread) on {rd['sweeps']} sim LiDAR sweeps of "
                 f"{rd['scene']} ({rd['people']} people, {rd['pattern']} beams): p50 {rd['p50_ms']:.3f} ms, p99 "
                 f"{rd['p99_ms']:.3f} ms, x{rd['ratio_to_target']:.2f} of its {rd['target_ms']:g} ms target.")
    return ("p50 ms of one full prediction of one scene (entities, observe, predict); peers are PyTorch and ONNX "
            f"Runtime on the same weights (protocol {doc.get('protocol', '-')}, weights of split "
            f"{doc.get('split', '-')}).\n\n" + text)


def render_runtime_detector(doc: dict) -> str:
    rows = [r for r in doc["rows"] if r["model"] == "detector"]
    if not rows:
        return "The file holds no detector rows (run the command with `--detector`)."
    out = [[r["threads"], r["runtime"], f"{r['p50_ms']:.2f}", f"{r['p99_ms']:.2f}", fmt(r.get("min_ms"), ".2f"),
            fmt(r.get("ratio_to_fastest_peer"), ".2f")] for r in rows]
    decode = doc.get("detector", {}).get("decode_ms_p50", {})
    text = table(["threads", "runtime", "p50 ms", "p99 ms", "min ms", "x fastest peer"], out)
    if decode:
        text += "\n\nDecode + NMS alone (edge, p50): " + ", ".join(f"{v:.3f} ms on {t} thread(s)"
                                                                   for t, v in decode.items()) + "."
    return "One 320x240 RGB-D frame to detections; the runtimes are timed round-robin.\n\n" + text


def render_detector_eval(doc: dict) -> str:
    det = doc["details"]
    rows = [["group", fmt(doc["group_ap50"]["float"], ".3f"), fmt(doc["group_ap50"]["int8"], ".3f")],
            ["person", fmt(doc["person_ap50"]["float"], ".3f"), fmt(doc["person_ap50"]["int8"], ".3f")]]
    parts = [f"AP@0.5 on {det['frames']} held-out {det['part']} frames (scenes {', '.join(det['scenes'])}).",
             table(["class", "float", "int8"], rows)]
    per_scene = det.get("runs", {}).get("float", {}).get("per_scene", {})
    if per_scene:
        parts.append("Float, per scene: " + "; ".join(
            f"{s} group {r['group']['ap']:.3f}, person {r['person']['ap']:.3f}" for s, r in per_scene.items()) + ".")
    oracle = det.get("proximity_oracle")
    if oracle:
        parts.append("Group AP@0.5 of the true positions linked by distance (no detector, no labels): "
                     + ", ".join(f"{m} m {r['ap']:.3f}" for m, r in oracle.items()) + ".")
    for key, label in (("position_error_m", "int8 detector boxes"),
                       ("position_error_ground_truth_boxes_m", "ground-truth boxes")):
        r = doc.get(key)
        if r:
            parts.append(f"Position error, {label} (robot frame, within {r.get('max_range_m', '-')} m): median "
                         f"{r['median']:.3f} m, p90 {r['p90']:.3f} m; persons {r['person']['median']:.3f} / "
                         f"{r['person']['p90']:.3f} m (n {r['person']['n']}); groups {r['group']['median']:.3f} / "
                         f"{r['group']['p90']:.3f} m (n {r['group']['n']}).")
    tracks = doc.get("group_ap50_tracks")
    if tracks:
        single = doc.get("single_frame_ap50_on_tracks_frames", {}).get("group", {})
        parts.append(f"Group AP@0.5 through the runtime path (detector persons -> tracker -> trajectory grouping, "
                     f"{tracks.get('clips', '-')} clips, {tracks.get('frames', '-')} frames): float "
                     f"{fmt(tracks.get('float'), '.3f')}, int8 {fmt(tracks.get('int8'), '.3f')}; the detector's own "
                     f"single-frame group boxes on the same frames: float {fmt(single.get('float'), '.3f')}, int8 "
                     f"{fmt(single.get('int8'), '.3f')}.")
        truth = doc.get("group_ap50_tracks_truth_boxes")
        if truth:
            parts.append(f"The same path from ground-truth person boxes: group AP {truth['ap']:.3f}.")
    return "\n\n".join(parts)


def render_parity(doc: dict) -> str:
    rows = doc["rows"]
    by_protocol: dict[str, list[dict]] = {}
    for r in rows:
        by_protocol.setdefault(r["protocol"], []).append(r)
    out = [[p, len(rs), f"{max(r['max_abs_vs_reference_m'] for r in rs):.1e}",
            f"{100 * max(r['ade_rel'] for r in rs):.3f} %", f"{100 * max(r['fde_rel'] for r in rs):.3f} %",
            sum(not r["ok"] for r in rs)] for p, rs in by_protocol.items()]
    lim = doc.get("limits", {})
    return table(["protocol", "files", "max abs int8 - reference (m)", "max rel. ADE diff", "max rel. FDE diff",
                  "files over a limit"], out) + (
        f"\n\nLimits: {fmt(lim.get('parity_m'), 'g')} m against the PyTorch fake-quant reference, "
        f"{pct(lim.get('relative'), 0)} ADE/FDE against the float checkpoint. Verdict: "
        f"**{'PASS' if doc.get('ok') else 'FAIL'}**.")


def render_ceiling(doc: dict) -> str:
    rows = [[r["kind"], r["model"], r["variant"], r["samples"], f"{r['ade']:.3f} / {r['fde']:.3f}",
             f"{r['cv_ade']:.3f} / {r['cv_fde']:.3f}", f"{r['ade_over_cv']:.3f}"] for r in doc["rows"]]
    claim = doc.get("paper_claim")
    if claim:
        rows.append(["the paper's claim", "SG-LSTM", "", "", f"{claim['ade']:.3f} / {claim['fde']:.3f}",
                     f"{doc['cv']['ade']:.3f} / {doc['cv']['fde']:.3f}", f"{claim['ade_over_cv']:.3f}"])
    return (f"eth test file, protocol {doc['protocol']}, seed {doc.get('seed', '-')}. Held-out rows: each half of "
            "biwi_eth tested after training on the named data, with the epoch chosen on the test half itself "
            "(optimistic on purpose); linear fits: fitted and scored on the same test samples.\n\n"
            + table(["line", "model", "trained / fitted on", "samples", "ADE / FDE", "CV, same samples",
                     "ADE / CV"], rows))


def render_train(doc: list) -> str:
    seconds = [r.get("seconds") for r in doc if isinstance(r.get("seconds"), int | float)]
    by_proto: dict[str, int] = {}
    for r in doc:
        by_proto[r.get("protocol", "-")] = by_proto.get(r.get("protocol", "-"), 0) + 1
    return (f"{len(doc)} training runs ({', '.join(f'{p} {n}' for p, n in by_proto.items())}); the runs' own "
            f"times add up to {sum(seconds):.0f} s (the longest {max(seconds, default=0):.0f} s). With `--jobs 2` "
            "two run side by side.")


STORED: tuple[Stored, ...] = (
    Stored("make-run", "`make run`: one episode through edge-run", "runs/edge/students03_00/summary.json",
           "edge-run --sim students03_00 --duration 35", "run", render_make_run),
    Stored("parity", "int8 files against their reference and float models", "runs/parity.json",
           "sgnav quantize parity --json runs/parity.json", "quantize", render_parity),
    Stored("ceiling", "How far below constant velocity the eth test file allows", "runs/eth_ceiling_paper.json",
           "sgnav ceiling --models sg-lstm,s-lstm --json runs/eth_ceiling_paper.json", "", render_ceiling),
    Stored("training", "Training time", "runs/train_summary.json",
           "sgnav train --model all --split all --protocol all --jobs 2 --json runs/train_summary.json", "train",
           render_train),
    Stored("detector-ap", "Camera detector: AP, position error, groups through the runtime path",
           "runs/eval_detector.json", "sgnav eval --detector --json runs/eval_detector.json", "eval-detector",
           render_detector_eval),
    Stored("gait", "Trot gait tracking", "runs/sim_gait.json", "sgnav sim --bench gait --json runs/sim_gait.json",
           "sim", render_gait),
    Stored("sim-suite", "Closed-loop suite, camera + LiDAR (sensors), ground truth (an oracle) beside it",
           "runs/sim_suite.json",
           "sgnav sim --suite --perception truth,sensors --episodes-per-scene 10 --json runs/sim_suite.json", "sim",
           render_suite),
    Stored("edge-suite", "Closed-loop suite, the camera and the LiDAR alone side by side", "runs/sim_edge_suite.json",
           "sgnav sim --suite --perception detector,lidar --episodes-per-scene 2 --json runs/sim_edge_suite.json",
           "sim", render_suite),
    Stored("budget", "Latency budget, ground-truth perception", "runs/bench_budget.json",
           "sgnav bench budget --cores 2 --fps 30 --minutes 10 --json runs/bench_budget.json", "bench",
           render_budget),
    Stored("budget-detector", "Latency budget, camera detector on a recorded sequence",
           "runs/bench_budget_detector.json",
           "sgnav bench budget --cores 2 --fps 30 --minutes 10 --replay runs/rec_students03 --perception "
           "detector --json runs/bench_budget_detector.json", "bench", render_budget),
    Stored("budget-sensors", "Latency budget, camera and LiDAR into one tracker on a recorded sequence",
           "runs/bench_budget_sensors.json",
           "sgnav bench budget --cores 2 --fps 30 --minutes 5 --replay runs/rec_students03 --perception "
           "sensors --json runs/bench_budget_sensors.json", "bench", render_budget),
    Stored("runtime", "Edge predictor runtime against its peers", "runs/bench_runtime.json",
           "sgnav bench runtime --json runs/bench_runtime.json", "bench", render_runtime),
    Stored("runtime-detector", "Edge detector runtime against its peers", "runs/bench_runtime_detector.json",
           "sgnav bench runtime --detector --json runs/bench_runtime_detector.json", "bench",
           render_runtime_detector),
    Stored("predictors", "Learned predictors in PyTorch eager", "runs/bench_predictors.json",
           "sgnav bench predictors --json runs/bench_predictors.json", "bench", render_predictors),
    Stored("bridge", "Firmware bridge", "runs/bench_bridge.json", "sgnav bench bridge --json runs/bench_bridge.json",
           "bench", render_bridge),
    Stored("faults", "Fault suite, one row per fault class", "runs/sim_faults.json",
           "sgnav sim --suite --faults all --episodes-per-scene 2 --json runs/sim_faults.json", "faults",
           render_faults),
    Stored("fuzz", "Fuzzing every parser of outside input", "runs/bench_fuzz.json",
           "sgnav bench fuzz --json runs/bench_fuzz.json", "fuzz", render_fuzz),
    Stored("soak", "Soak: simulated hour of crossings with random faults", "runs/sim_soak.json",
           "sgnav sim --soak 60 --json runs/sim_soak.json", "soak", render_soak),
)
STORED_BY_KEY = {item.key: item for item in STORED}


def makefile_commands(root: Path) -> dict[str, tuple[str, str]]:
    """{JSON path: (Make target, command)} for every recipe line of the Makefile that writes `--json PATH`,
    with `$(BIN)/` dropped and the Makefile's own variables put in, so this page names what `make` runs."""
    try:
        text = (root / "Makefile").read_text()
    except OSError:
        return {}
    text = re.sub(r"\\\n\s*", " ", text)  # line continuations
    values: dict[str, str] = {}
    target = ""
    recipes: dict[str, list[str]] = {}
    found: list[tuple[str, str, str]] = []
    out: dict[str, tuple[str, str]] = {}
    for line in text.splitlines():
        var = re.match(r"^(?:export\s+)?([A-Z_]+)\s*[?:]?=\s*(.*?)\s*$", line)
        if var:
            values[var.group(1)] = var.group(2)
            continue
        rule = re.match(r"^([\w./$()-]+)\s*:(?!=)", line)
        if rule:
            target = rule.group(1)
            continue
        if not line.startswith("\t") or not target:
            continue
        recipes.setdefault(target, []).append(line)
        command = line.strip()
        for _ in range(3):  # variables may name variables
            command = re.sub(r"\$\((\w+)\)", lambda m: values.get(m.group(1), m.group(0)), command)
        command = re.sub(r"\s+", " ", re.sub(r"^\.venv/bin/", "", command.replace("$(BIN)/", "")))
        path = re.search(r"--json\s+(\S+)", command)
        sim = re.match(r"edge-run --sim (\S+)", command)
        if path:
            found.append((path.group(1), target, command))
        elif sim:  # edge-run writes its run folder under runs/edge/NAME/, the scenario's name by default
            found.append((f"runs/edge/{sim.group(1)}/summary.json", target, command))
    # a file two targets make is named with the target that does least else (`make fuzz`, not `make faults`)
    for path, target, command in sorted(found, key=lambda f: len(recipes[f[1]])):
        out.setdefault(path, (target, command))
    return out


def with_makefile(item: Stored, root: Path) -> Stored:
    """The item with the Make target and command the Makefile has for its file, where it has one."""
    commands = makefile_commands(root)
    path = item.path
    if item.make == "run":  # the run folder follows the Makefile's RUN_SCENARIO
        path = next((p for p, (target, _) in commands.items() if target == "run"), path)
    found = commands.get(path)
    if found is None:
        return item
    return Stored(item.key, item.title, path, found[1], found[0], item.render)


def load_stored(item: Stored, root: Path) -> tuple[Any | None, str]:
    """(the document or None, the provenance/absence line)."""
    path = root / item.path
    if not path.is_file():
        return None, (f"*Not measured here yet:* `{item.path}` is missing. Make it with {item.how()}, then run "
                      "`make readme`.")
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        return None, f"*Unreadable:* `{item.path}` ({exc}). Make it again with {item.how()}, then `make readme`."
    made = (
        f"made on {doc['machine']} at commit {doc['commit']}"
        if isinstance(doc, dict) and doc.get("machine") and doc.get("commit")
        else "the file does not record the machine or commit it was made on"
    )
    return doc, f"Source: `{item.path}`, written {file_time(path)} by {item.how()}; {made}."


def render_stored(item: Stored, root: Path) -> tuple[str, Any | None]:
    item = with_makefile(item, root)
    doc, line = load_stored(item, root)
    body = ""
    if doc is not None:
        try:
            body = item.render(doc)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, ZeroDivisionError) as exc:
            body = (f"*The file does not have the layout this page expects* ({type(exc).__name__}: {exc}); "
                    f"make it again with {item.how()}.")
            doc = None
    return "\n\n".join(p for p in (f"### {item.title}", line, body) if p), doc


# ---- figures read from the committed checkpoints ----------------------------------------------------


def residual_scales(root: Path) -> str:
    """The residual scale each learned checkpoint chose on validation (its JSON's residual_calibration)."""
    base = root / "checkpoints"
    out = []
    for protocol in ("standard", "paper"):
        for model in ("lstm", "o-lstm", "s-lstm", "sg-lstm"):
            cells = []
            for split in ("eth", "hotel", "univ", "zara1", "zara2"):
                path = base / protocol / f"{model}_{split}.json"
                try:
                    cal = json.loads(path.read_text()).get("residual_calibration") or {}
                    cells.append(fmt(cal.get("scale"), "g"))
                except (OSError, json.JSONDecodeError):
                    cells.append("-")
            if any(c != "-" for c in cells):
                out.append([protocol, model, *cells])
    if not out:
        return "*No learned checkpoints:* `make train` writes them."
    return ("Source: `checkpoints/<protocol>/<model>_<split>.json` (written by `sgnav train`, `make train`): the "
            "factor, of 0 / 0.25 / 0.5 / 0.75 / 1, that multiplies the learned residual over constant velocity, "
            "chosen on validation ADE.\n\n"
            + table(["protocol", "model", "eth", "hotel", "univ", "zara1", "zara2"], out))


# ---- the page and the headline ---------------------------------------------------------------------


def _anchor(title: str) -> str:
    return re.sub(r"[^a-z0-9 -]", "", title.lower()).strip().replace(" ", "-")


def live_section(r: LiveResult, stamp: dict) -> str:
    body = f"```\n{r.text}\n```" if r.item.fenced else r.text
    return (f"### {r.item.title}\n\n`{r.item.command}`, run by `make readme` on {stamp['machine']}, commit "
            f"{stamp['commit']}, {stamp['date']}.\n\n{body}")


PAGE: tuple[tuple[str, tuple[str, ...]], ...] = (  # heading, its parts: live keys, stored keys, "residual"
    ("The main job", ("make-run",)),
    ("Prediction", ("eval_standard", "eval_paper", "eval_edge_standard", "eval_edge_paper", "residual", "parity",
                    "ceiling", "training")),
    ("Groups and perception", ("groups", "detector-ap")),
    ("Navigation", ("bench_gvo", "gait", "sim-suite", "edge-suite")),
    ("Speed", ("budget", "budget-detector", "budget-sensors", "runtime", "runtime-detector", "predictors", "bridge")),
    ("Faults, fuzzing, soak", ("faults", "fuzz", "soak")),
)


def build_results(live: list[LiveResult], stamp: dict, root: Path) -> tuple[str, dict[str, Any]]:
    """The whole of results/RESULTS.md, and the stored documents that loaded (for the headline)."""
    by_key = {r.item.key: r for r in live}
    stored_docs: dict[str, Any] = {}
    sections: list[tuple[str, list[str]]] = []
    for heading, keys in PAGE:
        texts = []
        for key in keys:
            if key == "residual":
                texts.append("### Residual scale chosen on validation\n\n" + residual_scales(root))
            elif key in by_key:
                texts.append(live_section(by_key[key], stamp))
            elif key == "bench_gvo":
                texts.append("### GVO on real crowd replays (car model, no physics)\n\n*Not run:* the bench needs "
                             "the learned models (`make train`, then `make readme`).")
            elif key in STORED_BY_KEY:
                text, doc = render_stored(STORED_BY_KEY[key], root)
                texts.append(text)
                if doc is not None:
                    stored_docs[key] = doc
        if not texts:
            continue
        sections.append((heading, texts))
    lines = [
        "# Results",
        "",
        "Generated whole by `make readme` (`training/readme_tables.py`); edits by hand are overwritten. Every "
        "figure comes from a command in this repository. The quick ones are run by `make readme` itself and "
        "name the machine and commit they ran on. The long runs are read from the JSON file their command "
        "writes under `runs/` (not committed); a missing file is named with the command that makes it.",
        "",
        f"Page generated {utc_now()} at commit {git_commit(root)}.",
        "",
        "Contents: " + ", ".join(f"[{h}](#{_anchor(h)})" for h, _ in sections) + ".",
    ]
    for heading, texts in sections:
        lines += ["", f"## {heading}", ""]
        lines.append("\n\n".join(texts))
    return "\n".join(lines).rstrip() + "\n", stored_docs


def _mean(doc: dict | None, model: str) -> dict | None:
    if not doc:
        return None
    return doc.get("results", {}).get(model, {}).get("mean")


def headline(live: list[LiveResult], stored: dict[str, Any], results_link: str, root: Path = ROOT) -> str:
    """A handful of figures for README.md: the quick commands' and, where their files exist, the long runs'."""
    docs = {r.item.key: r.doc for r in live}

    def when(key: str) -> str:
        return file_time(root / with_makefile(STORED_BY_KEY[key], root).path).split(" ")[0]

    lines = []
    for proto, key in (("standard protocol (observe 8, predict 12)", "standard"),
                       ("paper protocol (observe 5, predict 5)", "paper")):
        doc = docs.get(f"eval_{key}")
        sg, cv = _mean(doc, "sg-lstm"), _mean(doc, "cv")
        edge = _mean(docs.get(f"eval_edge_{key}"), "sg-lstm")
        if sg and cv:
            lines.append(f"- Prediction, {proto}, mean ADE / FDE of the five leave-one-out splits: SG-LSTM "
                         f"{ade_fde(sg)} m (int8 edge runtime {ade_fde(edge)}), constant velocity {ade_fde(cv)}.")
        elif cv:
            lines.append(f"- Prediction, {proto}: constant velocity {ade_fde(cv)} m; learned models need "
                         "`make train`.")
    groups = docs.get("groups")
    if groups and "mean" in groups:
        lines.append(f"- Trajectory group detector, leave one scene out: mean F1 {groups['mean']['f1']:.3f}.")
    gvo = (docs.get("bench_gvo") or {}).get("sg-lstm")
    if gvo:
        lines.append(f"- GVO with SG-LSTM on {gvo['episodes']} crossings of real crowd replays (car model): success "
                     f"{pct(gvo['success_rate'], 0)}, {gvo['at_fault_collisions']} at-fault collisions, "
                     f"{gvo['group_splits']} group splits.")
    run = stored.get("make-run")
    if run:
        ep, tm = run["episode"], run["timing"]
        lines.append(f"- `make run` (run folder of {when('make-run')}): "
                     f"{'success' if ep['success'] else 'no success'} in {ep['time_s']:.1f} s simulated, "
                     f"{ep['at_fault_collisions']} at-fault collisions, end-to-end p99 {tm['e2e_ms']['p99']} ms, "
                     f"{tm['deadline_misses']} deadline misses in {tm['frames']} frames.")
    else:
        lines.append("- `make run`: not run here yet.")
    suite = stored.get("sim-suite")
    if suite:
        per = suite.get("perceptions") or {suite.get("perception", "truth"): suite}
        parts = []
        for name, s in sorted(per.items(), key=lambda kv: kv[0] == "truth"):  # the robot's senses first
            label = "ground truth, an oracle" if name == "truth" else f"{name} perception"
            tr = s.get("tracking") or {}
            vis = tr.get("visible") or {}
            seen = (f" (on the people its LiDAR saw: {vis['mota']:.2f} / {vis['idf1']:.2f})"
                    if vis.get("mota") is not None else "")
            tracks = (f", person tracks MOTA {tr['mota']:.2f} / IDF1 {tr['idf1']:.2f}{seen}"
                      if name != "truth" and tr.get("mota") is not None else "")
            parts.append(f"{label}: success {pct(s['success_rate'], 0)} of {s['episodes']}, "
                         f"{s['at_fault_collisions']} at-fault collisions, {s['falls']} falls{tracks}")
        lines.append(f"- MuJoCo suite ({when('sim-suite')}): " + "; ".join(parts) + ".")
    else:
        lines.append("- MuJoCo closed-loop suite: not measured here yet (`make sim`).")
    faults = stored.get("faults")
    if faults:
        held = sum(not r.get("broken") for r in faults["rows"])
        lines.append(f"- Fault suite ({when('faults')}): {held} of {len(faults['rows'])} fault classes hold the "
                     "safety contract.")
    else:
        lines.append("- Fault suite: not measured here yet (`make faults`).")
    budget = stored.get("budget")
    if budget:
        limit = 1000.0 / budget["fps"]
        lines.append(f"- Latency budget ({when('budget')}) on {budget.get('cores', '-')} cores at "
                     f"{budget['fps']:g} fps: end-to-end p99 {budget['e2e_ms']['p99']:.1f} ms against "
                     f"{limit:.1f} ms ({'PASS' if budget['e2e_ms']['p99'] <= limit else 'FAIL'}).")
    else:
        lines.append("- Latency budget: not measured here yet (`make bench`).")
    lines += ["", f"Every table, with the command, machine and commit behind it: [{results_link}]({results_link})."]
    return "\n".join(lines)


def rewrite_block(text: str, name: str, body: str) -> str:
    pattern = re.compile(rf"(<!-- BEGIN {re.escape(name)} -->\n).*?(<!-- END {re.escape(name)} -->)", re.S)
    if not pattern.search(text):
        raise SystemExit(f"README.md has no <!-- BEGIN {name} --> ... <!-- END {name} --> block")
    return pattern.sub(lambda m: m.group(1) + body + "\n" + m.group(2), text, count=1)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m training.readme_tables", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", default=",".join(CLASSICAL), help="predictors of the ADE/FDE tables")
    p.add_argument("--readme", type=Path, default=ROOT / "README.md")
    p.add_argument("--results", type=Path, default=ROOT / RESULTS)
    p.add_argument("--root", type=Path, default=ROOT, help="repository root (runs/, checkpoints/)")
    p.add_argument("--reuse", action="store_true",
                   help="do not rerun the quick commands: reuse their outputs under runs/readme/")
    args = p.parse_args(argv)
    models = [m for m in args.models.split(",") if m]
    t0 = time.perf_counter()
    if not args.reuse:
        print("make readme: running the quick commands", flush=True)
    live, stamp = live_results(models, args.root, args.reuse)
    page, stored = build_results(live, stamp, args.root)
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(page)
    link = os.path.relpath(args.results, args.readme.parent)
    args.readme.write_text(rewrite_block(args.readme.read_text(), HEADLINE, headline(live, stored, link, args.root)))
    print(f"wrote {args.results} and the headline block of {args.readme} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
