"""The run folder `edge-run` leaves behind, complete even after SIGINT/SIGTERM.

    runs/edge/<name>/
        summary.json    what ran, per-stage and end-to-end p50/p99/max, deadline misses, skips,
                        dropped frames, commands sent, faults, start-up time, peak RSS
                        (and the episode metrics with --sim)
        can.log         every frame sent and received (candump -L via python-can; `can.LogReader`,
                        can-utils and `cantools decode` read it; absolute time on every line)
        can.meta.json   what the log's timestamps count ("wall": Unix time; "sim": simulated seconds)
        latency.png     per-stage latency histograms         } matplotlib, optional on the robot:
        path.png        top-down robot path (odometry frame) } without it the summary says so

summary.json is written first, atomically (temporary file + rename), so a reader never
sees half of it; plots come after it.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

from edge.runtime.scheduler import STAGES, LatencyLog
from firmware_bridge.host.can_log import DEFAULT_LOG_NAME

SUMMARY = "summary.json"
CAN_LOG = DEFAULT_LOG_NAME
LATENCY_PLOT = "latency.png"
PATH_PLOT = "path.png"


def _clean(value):
    """JSON-safe: non-finite floats -> None, tuples -> lists, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def write_summary(out_dir: Path, summary: dict) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / SUMMARY
    tmp = out_dir / (SUMMARY + ".tmp")
    tmp.write_text(json.dumps(_clean(summary), indent=2) + "\n")
    os.replace(tmp, path)
    return path


def write_plots(
    out_dir: Path,
    log: LatencyLog,
    deadline_ms: float,
    path_xy_m: Sequence[tuple[float, float]],
    goal_m: tuple[float, float] | None,
) -> tuple[list[str], str]:
    """(plot files written, reason they were skipped or ""). matplotlib is imported here, not at load."""
    try:
        import matplotlib  # optional heavy dep (the train extra)

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # optional heavy dep (the train extra)
    except ImportError:
        return [], "matplotlib is not installed (pip install matplotlib): plots skipped"
    written = []
    ran = [s for s in STAGES if log.stage_ms(s).size]
    fig, axes = plt.subplots(len(ran) + 1, 1, figsize=(7, 1.6 * (len(ran) + 1)), squeeze=False)
    for ax, name in zip(axes[:, 0], [*ran, "end-to-end"], strict=True):
        ms = log.e2e_ms() if name == "end-to-end" else log.stage_ms(name)
        ax.hist(ms, bins=60, color="tab:red" if name == "end-to-end" else "tab:blue")
        ax.set_yscale("log")
        ax.set_ylabel(name, rotation=0, ha="right", fontsize=8)
        if name == "end-to-end":
            ax.axvline(deadline_ms, color="k", linestyle="--", linewidth=1)
            ax.set_xlabel("ms per frame (dashed: deadline)")
    fig.tight_layout()
    fig.savefig(out_dir / LATENCY_PLOT, dpi=90)
    plt.close(fig)
    written.append(LATENCY_PLOT)
    if path_xy_m:
        fig, ax = plt.subplots(figsize=(6, 6))
        xs = [p[0] for p in path_xy_m]
        ys = [p[1] for p in path_xy_m]
        ax.plot(xs, ys, "k-", linewidth=2, label="robot")
        ax.plot(xs[0], ys[0], "go", label="start")
        if goal_m is not None:
            ax.plot(goal_m[0], goal_m[1], "r*", markersize=12, label="goal")
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("x (m, odometry frame)")
        ax.set_ylabel("y (m)")
        ax.legend(loc="best", fontsize=8)
        fig.tight_layout()
        fig.savefig(out_dir / PATH_PLOT, dpi=90)
        plt.close(fig)
        written.append(PATH_PLOT)
    return written, ""


def write_run_folder(
    out_dir: Path,
    summary: dict,
    log: LatencyLog,
    deadline_ms: float,
    path_xy_m: Sequence[tuple[float, float]] = (),
    goal_m: tuple[float, float] | None = None,
    plots: bool = True,
) -> dict:
    """summary.json (atomic), then the plots; returns the summary with what was plotted."""
    summary = dict(summary)
    summary["plots"], summary["plots_skipped"] = [], "" if plots else "plots off"
    write_summary(out_dir, summary)
    if plots:
        try:
            summary["plots"], summary["plots_skipped"] = write_plots(out_dir, log, deadline_ms, path_xy_m, goal_m)
        except (OSError, ValueError, RuntimeError) as exc:  # a plot must never cost the summary
            summary["plots_skipped"] = f"plotting failed: {exc}"
        write_summary(out_dir, summary)
    return summary
