"""Firmware clock faults and the stop monitor: a jumping clock, failsafe stops and drive gaps."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from firmware_bridge.clock import Clock, s_to_ns
from firmware_bridge.protocol.messages import Fault, Mode


class JumpClock:
    """The firmware's view of time: `base` plus `jump_s` once `base` reaches `at_ns` (a clock jump)."""

    def __init__(self, base: Clock, at_ns: int, jump_s: float) -> None:
        self.base = base
        self.at_ns = int(at_ns)
        self.jump_ns = s_to_ns(jump_s)

    def now_ns(self) -> int:
        t = self.base.now_ns()
        return t + self.jump_ns if t >= self.at_ns else t


@dataclass
class StopMonitor:
    """Watches the firmware node's output each tick: failsafe stops and the time since the last valid command.

    fault_to_stop_periods: for every DRIVE -> not DRIVE transition with a fault, command periods since the
    last command the node accepted; max_drive_gap_periods: the longest time spent in DRIVE without a fresh
    valid command (the contract: < command_timeout_periods + one tick)."""

    period_s: float
    failsafe_stops: int = 0
    fault_to_stop_periods: list[float] = field(default_factory=list)
    max_drive_gap_periods: float = 0.0
    nonfinite_outputs: int = 0
    stop_reasons: dict[str, int] = field(default_factory=dict)
    _was_driving: bool = False
    _last_cmd_ns: int | None = None
    _last_count: int = -1

    def on_tick(self, t_ns: int, node, out) -> None:
        """After each firmware tick at true time t_ns (not the node's clock, which may jump)."""
        cmd = node.last_command
        if cmd is not None and cmd.count != self._last_count:
            self._last_count = cmd.count
            self._last_cmd_ns = t_ns
        if not (math.isfinite(out.vx_mps) and math.isfinite(out.yaw_rate_rps)):
            self.nonfinite_outputs += 1
        driving = out.mode == Mode.DRIVE
        gap = math.inf if self._last_cmd_ns is None else (t_ns - self._last_cmd_ns) * 1e-9 / self.period_s
        if driving:
            self.max_drive_gap_periods = max(self.max_drive_gap_periods, gap)
        elif self._was_driving and int(out.faults) != 0:
            self.failsafe_stops += 1
            self.fault_to_stop_periods.append(gap)
            for f in Fault:
                if f and f in out.faults:
                    self.stop_reasons[f.name.lower()] = self.stop_reasons.get(f.name.lower(), 0) + 1
        self._was_driving = driving
