"""edge.runtime.wake_latency: the machine-stall monitor the budget bench reads command gaps against."""

import os
import time

import numpy as np

from edge.runtime.wake_latency import WakeMonitor, explained


def test_a_gap_is_explained_only_by_an_overlapping_stall_long_enough():
    ms = 1_000_000
    stalls = np.array([[1000 * ms, 80 * ms]], dtype=np.int64)  # the monitor woke at 1000 ms, 80 ms late
    assert explained(930 * ms, 1010 * ms, stalls, 60 * ms)  # overlaps [920, 1000] and the stall covers the excess
    assert not explained(930 * ms, 1010 * ms, stalls, 90 * ms)  # a stall shorter than the gap's excess
    assert not explained(1100 * ms, 1200 * ms, stalls, 10 * ms)  # after it
    assert not explained(800 * ms, 900 * ms, stalls, 10 * ms)  # before it
    assert not explained(0, 10**12, np.zeros((0, 2), np.int64), 0)


def test_the_monitor_reports_its_wakeups():
    mon = WakeMonitor(period_s=0.002, stall_ms=10.0)
    time.sleep(0.3)
    report = mon.stop()
    assert report["wakeups"] > 20  # ~150 per CPU at 2 ms, fewer on a loaded machine
    assert set(report["per_cpu"]) == set(os.sched_getaffinity(0))
    assert 0 <= report["p50_ms"] <= report["p99_ms"] <= report["max_ms"]
    assert report["stalls"].ndim == 2 and report["stalls"].shape[1] == 2
