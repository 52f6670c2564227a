"""The board's own wake-up latency: a process that does nothing but sleep, to tell a late command stream
from a stalled machine.

    mon = WakeMonitor(period_s=0.002)   # forks one child per CPU of ours, pinned to it, at the stream's
    ...                                 #   priority (SCHED_RR 10 if permitted); the work under test runs
    report = mon.stop()                 # {"wakeups", "p50_ms", "p99_ms", "max_ms", "stalls": (k, 2) int64,
                                        #  "per_cpu": {cpu: max_ms}}

Each child sleeps `period_s` at a time and stamps how late each wake-up is; every wake-up later than
`stall_ms` is kept as a stall, (wake time, lateness) in monotonic ns. One per CPU, as cyclictest does: a
stalled virtual CPU freezes what runs on it, and a monitor on the other CPU would not see it.
`explained(gap_start_ns, gap_end_ns, ...)` says whether a gap in some other stream overlaps such a stall:
if even this process could not run, nothing in that process could. On the 2-core dev VM (a Firecracker
microVM) a 3-minute run of exactly this loop, machine otherwise idle, saw wake-ups up to 143 ms late
(12 over 20 ms).
"""

from __future__ import annotations

import os
import time

import numpy as np

from firmware_bridge.host.process_host import child_context, raise_priority
from firmware_bridge.host.stream_check import Column


def _monitor(conn, period_s: float, stall_ns: int, cpu: int | None) -> None:
    if cpu is not None:
        os.sched_setaffinity(0, [cpu])
    raise_priority()  # exactly what the stream process asks for
    period_ns = round(period_s * 1e9)
    late = Column(np.int64)  # every wake-up's lateness, ns (preallocated: the loop measures, not the allocator)
    stalls = []
    next_ns = time.monotonic_ns() + period_ns
    while not conn.poll(0):
        time.sleep(max(next_ns - time.monotonic_ns(), 0) * 1e-9)
        now = time.monotonic_ns()
        d = now - next_ns
        late.append(d)
        if d > stall_ns:
            stalls.append((now, d))
        next_ns += period_ns
        if now - next_ns > period_ns:  # fell behind: start again from now, do not count a burst
            next_ns = now + period_ns
    lat = late.array()
    conn.send(
        {
            "wakeups": int(lat.size),
            "p50_ms": float(np.percentile(lat, 50) / 1e6) if lat.size else None,
            "p99_ms": float(np.percentile(lat, 99) / 1e6) if lat.size else None,
            "max_ms": float(lat.max() / 1e6) if lat.size else None,
            "stalls": np.asarray(stalls, dtype=np.int64).reshape(-1, 2),
        }
    )


class WakeMonitor:
    def __init__(self, period_s: float = 0.002, stall_ms: float = 10.0) -> None:
        ctx = child_context()
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [None]
        self._children = []
        for cpu in cpus:
            conn, child = ctx.Pipe()
            proc = ctx.Process(
                target=_monitor,
                args=(child, period_s, round(stall_ms * 1e6), cpu),
                name=f"sgnav-wake-monitor-{cpu}",
                daemon=True,
            )
            proc.start()
            child.close()
            self._children.append((cpu, conn, proc))

    def stop(self, timeout_s: float = 10.0) -> dict:
        reports = {}
        for _cpu, conn, _proc in self._children:
            conn.send("stop")
        for cpu, conn, proc in self._children:
            report = conn.recv() if conn.poll(timeout_s) else None
            proc.join(timeout_s)
            if proc.is_alive():
                proc.terminate()
            if report is None:
                raise RuntimeError(f"the wake-up monitor on CPU {cpu} did not report")
            reports[cpu] = report
        all_ = list(reports.values())
        stalls = np.concatenate([r["stalls"] for r in all_]) if all_ else np.zeros((0, 2), np.int64)
        return {
            "wakeups": sum(r["wakeups"] for r in all_),
            "p50_ms": max(r["p50_ms"] for r in all_),  # the worse CPU's
            "p99_ms": max(r["p99_ms"] for r in all_),
            "max_ms": max(r["max_ms"] for r in all_),
            "stalls": stalls[np.argsort(stalls[:, 0])] if stalls.size else stalls.reshape(-1, 2),
            "per_cpu": {cpu: r["max_ms"] for cpu, r in reports.items()},
        }


def explained(gap_start_ns: int, gap_end_ns: int, stalls: np.ndarray, min_stall_ns: int) -> bool:
    """Does a machine stall of at least `min_stall_ns` overlap [gap_start_ns, gap_end_ns]?"""
    if stalls.shape[0] == 0:
        return False
    begin = stalls[:, 0] - stalls[:, 1]  # the monitor should have woken here
    big = stalls[:, 1] >= min_stall_ns
    return bool(np.any(big & (begin < gap_end_ns) & (stalls[:, 0] > gap_start_ns)))
