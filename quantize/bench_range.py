"""The range detector in `sgnav bench runtime`: one LiDAR sweep -> people and clutter, on one thread.

One call = `edge.perception.range_detector.RangeDetector.detect` on one sweep (NumPy only, the
robot's code as it runs). The sweeps are real sim sweeps of the range detector's worst case:
students03's busiest step (every person then present around a robot at the crowd's centre,
with the LiDAR bench's clutter: `sim.suites.bench_lidar.busiest_sweeps`), the default pattern
(5 rings x 432 beams) with its noise and dropouts, a few different sweeps cycled. They are cast
by MuJoCo when the bench starts (about a second), not read from a stored file, so they follow
the sim's LiDAR and world as they are; without MuJoCo (the sim extra) the stage is skipped and
says so.

Prints p50 / p99 / max per sweep and the p50 over the 1 ms target (RANGE_DETECTOR_TARGET_MS).
Timed with perf_counter_ns after a warm-up; BLAS capped at one thread (the detector uses none,
so this only rules out pools spinning). Benchmarks print; tests never assert times.
"""

from __future__ import annotations

import time

import numpy as np

from edge.perception.range_detector import RANGE_DETECTOR_TARGET_MS, RangeDetector

WARMUP = 20
SCENE = "students03-busiest"


def run_range_bench(reps: int = 1000, n_sweeps: int = 20, seed: int = 0) -> dict:
    """{"scene", "people", "sweeps", "pattern", "returns", "people_found", "clutter", "threads", "reps", "p50_ms",
    "p99_ms", "max_ms", "target_ms", "ratio_to_target"}, or {"skipped": why} without MuJoCo."""
    try:
        from sim.suites.bench_lidar import busiest_sweeps  # deferred: pulls mujoco
    except ImportError as exc:
        return {"skipped": f"no MuJoCo to cast the sweeps ({exc}); install the sim extra"}
    from threadpoolctl import threadpool_limits  # optional dep (the dev extra)

    sweeps, people = busiest_sweeps(n_sweeps, seed)
    detector = RangeDetector()
    found = [detector.detect(s) for s in sweeps]
    t_ns = np.empty(reps, dtype=np.int64)
    with threadpool_limits(limits=1, user_api="blas"):
        for i in range(WARMUP):
            detector.detect(sweeps[i % len(sweeps)])
        for i in range(reps):
            scan = sweeps[i % len(sweeps)]
            t0 = time.perf_counter_ns()
            detector.detect(scan)
            t_ns[i] = time.perf_counter_ns() - t0
    t_ms = t_ns / 1e6
    p50 = float(np.median(t_ms))
    return {
        "scene": SCENE, "people": people, "sweeps": len(sweeps),
        "pattern": f"{sweeps[0].n_rings} x {sweeps[0].n_beams}",
        "returns": int(np.median([np.count_nonzero(s.valid()) for s in sweeps])),
        "people_found": float(np.mean([d.is_person.sum() for d in found])),
        "clutter": float(np.mean([(~d.is_person).sum() for d in found])),
        "threads": 1, "reps": reps, "p50_ms": p50, "p99_ms": float(np.percentile(t_ms, 99)),
        "max_ms": float(t_ms.max()), "target_ms": RANGE_DETECTOR_TARGET_MS,
        "ratio_to_target": p50 / RANGE_DETECTOR_TARGET_MS,
    }


def format_range_report(doc: dict) -> str:
    if "skipped" in doc:
        return f"range detector: skipped ({doc['skipped']})"
    ok = "ok" if doc["p50_ms"] <= doc["target_ms"] else "MISSED"
    return "\n".join([
        f"range detector (edge.perception.range_detector, NumPy), {doc['threads']} thread: {doc['sweeps']} sim sweeps "
        f"of {doc['scene']} ({doc['people']} people + clutter, {doc['pattern']} beams, {doc['returns']} returns), "
        "cycled",
        f"{'':2s}{'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s} {'target':>7s} {'ratio':>6s}",
        f"{'':2s}{doc['p50_ms']:8.3f} {doc['p99_ms']:8.3f} {doc['max_ms']:8.3f} {doc['target_ms']:7.1f} "
        f"x{doc['ratio_to_target']:5.2f}  {ok} (p50 <= target; {doc['reps']} sweeps timed)",
        f"  per sweep: {doc['people_found']:.1f} people, {doc['clutter']:.1f} clutter blobs",
    ])
