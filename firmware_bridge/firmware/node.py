"""The robot-side firmware logic: validated commands in, a safe velocity command out.

Transport-independent: a link (`firmware.link`) decodes frames and calls the
`on_*` methods; the control loop calls `tick()` once per control period and
hands its `VelocityCommand` (vx, yaw rate, mode) to the gait controller.

Failsafe (the firmware owns it; the host cannot override it). While driving,
any of these trips the node into STOP (zero velocity at once, no ramp) and,
after `stop_to_stand_s`, into STAND (damped stand):
- no valid command for `command_timeout_periods` command periods,
- no host heartbeat for `heartbeat_timeout_s`, or a heartbeat with a foreign fingerprint,
- `fault_streak` invalid frames in a row (checksum, length, range),
- `fault_streak` sequence errors in a row (gaps, repeats, reordering),
- an EStop.
It drives again only after the hold time (`hold_s`, or `estop_hold_s` after an
EStop) has passed since the last trip and then `rearm_commands` fresh valid
in-sequence commands with drive_enable have arrived while the host heartbeat
is alive. Time is whatever the injected clock (or the caller) says.

Command age. Every command comes with its arrival time on this node's clock
(`arrival_ns`; the link works it out, see `firmware.link`) besides the time it
is handled (`t_ns`); its age is `t_ns - arrival_ns`. A command whose age has
reached the command timeout is never applied (counted in `stale_commands`) and
breaks the re-arm count; freshness for the watchdog is the applied command's
arrival, so a command that waited in a queue times out on schedule, counted
from when it arrived. A link that drains several commands at once applies only
the newest and reports the ones before it with `on_superseded_command`
(counted in `superseded_commands`): their counters still go through the
sequence check, so a real gap is still an error, and a superseded
drive_enable = 0 still stops. Heartbeats count from their arrival too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_bridge.carlike import carlike_to_velocity
from firmware_bridge.clock import Clock, MonotonicClock, s_to_ns
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError, FrameError
from firmware_bridge.protocol.messages import Fault, Mode, VelocityCommand
from firmware_bridge.robot import WHEELBASE_M


@dataclass(frozen=True)
class FirmwareConfig(FrozenConfig):
    wheelbase_m: float = WHEELBASE_M  # car-like model: yaw_rate = u_s tan(u_phi) / L
    command_period_s: float = 0.02  # the host's stream period
    command_timeout_periods: int = 3
    heartbeat_timeout_s: float = 0.5
    fault_streak: int = 3
    hold_s: float = 1.0
    estop_hold_s: float = 2.0
    rearm_commands: int = 3
    stop_to_stand_s: float = 1.0
    vx_min_mps: float = -1.0
    vx_max_mps: float = 1.5
    yaw_rate_max_rps: float = 2.0
    accel_mps2: float = 1.0  # speeding up
    decel_mps2: float = 2.0  # slowing down while driving (a trip is immediate)
    yaw_accel_rps2: float = 4.0

    def __post_init__(self) -> None:
        require_positive(
            "FirmwareConfig",
            wheelbase_m=self.wheelbase_m,
            command_period_s=self.command_period_s,
            command_timeout_periods=self.command_timeout_periods,
            heartbeat_timeout_s=self.heartbeat_timeout_s,
            fault_streak=self.fault_streak,
            rearm_commands=self.rearm_commands,
            stop_to_stand_s=self.stop_to_stand_s,
            vx_max_mps=self.vx_max_mps,
            yaw_rate_max_rps=self.yaw_rate_max_rps,
            accel_mps2=self.accel_mps2,
            decel_mps2=self.decel_mps2,
            yaw_accel_rps2=self.yaw_accel_rps2,
        )
        if self.hold_s < 0 or self.estop_hold_s < 0:
            raise ConfigError("FirmwareConfig: hold_s and estop_hold_s must be >= 0")
        if self.vx_min_mps > 0:
            raise ConfigError(f"FirmwareConfig.vx_min_mps must be <= 0, got {self.vx_min_mps}")

    @property
    def command_timeout_s(self) -> float:
        return self.command_timeout_periods * self.command_period_s


@dataclass
class NodeCounters:
    accepted: int = 0  # valid commands applied
    stale_commands: int = 0  # commands at or past the command timeout when handled: never applied
    superseded_commands: int = 0  # valid commands drained past to a newer one: never applied
    invalid_frames: int = 0
    sequence_errors: int = 0
    heartbeats: int = 0
    estops: int = 0
    trips: int = 0


@dataclass(frozen=True, slots=True)
class AcceptedCommand:
    """The newest command the node applied (before clamping), for telemetry and tests."""

    t_ns: int  # when it was handled (node clock)
    count: int  # counters.accepted after this one
    vx_mps: float
    yaw_rate_rps: float
    drive_enable: bool
    arrival_ns: int  # when it arrived (node clock); age = t_ns - arrival_ns < the command timeout

    @property
    def age_ns(self) -> int:
        return self.t_ns - self.arrival_ns


class FirmwareNode:
    def __init__(self, config: FirmwareConfig | None = None, clock: Clock | None = None) -> None:
        self.config = config or FirmwareConfig()
        self.clock = clock or MonotonicClock()
        c = self.config
        self._cmd_timeout_ns = s_to_ns(c.command_timeout_s)
        self._hb_timeout_ns = s_to_ns(c.heartbeat_timeout_s)
        self._hold_ns = s_to_ns(c.hold_s)
        self._estop_hold_ns = s_to_ns(c.estop_hold_s)
        self._stand_ns = s_to_ns(c.stop_to_stand_s)
        self.counters = NodeCounters()
        self.last_command: AcceptedCommand | None = None
        self._mode = Mode.STAND
        self._faults = Fault.HEARTBEAT_LOST  # no host yet
        self._trip_t_ns: int | None = None
        self._stop_t_ns = 0
        self._last_cmd_t_ns: int | None = None
        self._last_hb_t_ns: int | None = None
        self._host_compatible = False
        self._target_vx_mps = 0.0
        self._target_yaw_rps = 0.0
        self._out_vx_mps = 0.0
        self._out_yaw_rps = 0.0
        self._last_tick_t_ns: int | None = None
        self._bad_streak = 0
        self._seq_streak = 0
        self._fresh = 0

    # ---- state ------------------------------------------------------------------------------------
    @property
    def mode(self) -> Mode:
        return self._mode

    @property
    def faults(self) -> Fault:
        return self._faults

    def _now(self, t_ns: int | None) -> int:
        return self.clock.now_ns() if t_ns is None else t_ns

    # ---- inputs (called by a link with already-decoded, checksum-valid frames) ----------------------
    def on_carlike_command(
        self,
        speed_mps: float,
        steer_rad: float,
        seq_delta: int,
        drive_enable: bool = True,
        t_ns: int | None = None,
        arrival_ns: int | None = None,
    ) -> None:
        """A Command frame: (u_s, u_phi) converted with this node's wheelbase."""
        vx, yaw = carlike_to_velocity(speed_mps, steer_rad, self.config.wheelbase_m)
        self.on_velocity_command(vx, yaw, seq_delta, drive_enable, t_ns, arrival_ns)

    def on_velocity_command(
        self,
        vx_mps: float,
        yaw_rate_rps: float,
        seq_delta: int,
        drive_enable: bool = True,
        t_ns: int | None = None,
        arrival_ns: int | None = None,
    ) -> None:
        """A command already in (vx, yaw rate) form; `seq_delta` from the link's SequenceTracker.

        `t_ns`: when it is handled; `arrival_ns`: when it arrived (None: just now). Never later than t_ns."""
        t = self._now(t_ns)
        arrival = t if arrival_ns is None else min(arrival_ns, t)
        if not (math.isfinite(vx_mps) and math.isfinite(yaw_rate_rps)):
            self.on_invalid_frame(FrameError("non-finite command"), t)
            return
        self._bad_streak = 0
        if not self._sequence_ok(seq_delta, t):  # a repeat or out of order: never applied
            return
        if t - arrival >= self._cmd_timeout_ns:  # too old to act on; the link is lagging: re-arm starts over
            self.counters.stale_commands += 1
            self._fresh = 0
            return
        stale = self._last_cmd_t_ns is None or arrival - self._last_cmd_t_ns >= self._cmd_timeout_ns
        self._last_cmd_t_ns = arrival
        c = self.config
        self._target_vx_mps = min(max(vx_mps, c.vx_min_mps), c.vx_max_mps)
        self._target_yaw_rps = min(max(yaw_rate_rps, -c.yaw_rate_max_rps), c.yaw_rate_max_rps)
        self.counters.accepted += 1
        self.last_command = AcceptedCommand(
            t, self.counters.accepted, vx_mps, yaw_rate_rps, bool(drive_enable), arrival
        )
        if not drive_enable:
            self._fresh = 0
            if self._mode == Mode.DRIVE:
                self._enter_stop(t)
            return
        if self._mode != Mode.DRIVE:
            if seq_delta == 1 and self._hold_over(arrival):
                self._fresh = 1 if stale else self._fresh + 1
            else:
                self._fresh = 0
            self._try_rearm(t)

    def on_superseded_command(
        self, seq_delta: int | None, drive_enable: bool | None = True, t_ns: int | None = None
    ) -> None:
        """A command the link drained past to a newer one in the same poll: never applied.

        Decoded (`seq_delta` from the tracker, which saw it in order): its counter still counts (a gap is an
        error) and a stop (drive_enable = 0) still stops. `seq_delta` None: a frame the link skipped
        undecoded (past its decode budget under a flood), only counted. It neither refreshes the watchdog
        nor counts towards re-arming."""
        t = self._now(t_ns)
        if seq_delta is None:
            self.counters.superseded_commands += 1
            return
        self._bad_streak = 0
        if not self._sequence_ok(seq_delta, t):
            return
        self.counters.superseded_commands += 1
        if not drive_enable:
            self._fresh = 0
            if self._mode == Mode.DRIVE:
                self._enter_stop(t)

    def on_stale_command(self, t_ns: int | None = None) -> None:
        """A frame on the command id the link dropped undecoded because it was already past the timeout."""
        self.counters.stale_commands += 1
        self._fresh = 0

    def on_heartbeat(self, compatible: bool, t_ns: int | None = None, arrival_ns: int | None = None) -> None:
        """A host heartbeat; `compatible` is False when its fingerprint differs from ours."""
        t = self._now(t_ns)
        arrival = t if arrival_ns is None else min(arrival_ns, t)
        self._bad_streak = 0
        self.counters.heartbeats += 1
        self._last_hb_t_ns = arrival
        self._host_compatible = bool(compatible)
        if not compatible:
            self._trip(t, Fault.FINGERPRINT_MISMATCH)

    def on_estop(self, t_ns: int | None = None) -> None:
        t = self._now(t_ns)
        self.counters.estops += 1
        self._trip(t, Fault.ESTOP)

    def on_invalid_frame(self, error: FrameError, t_ns: int | None = None) -> None:
        """A frame on one of our ids that failed validation."""
        t = self._now(t_ns)
        self.counters.invalid_frames += 1
        self._bad_streak += 1
        self._fresh = 0
        if self._bad_streak >= self.config.fault_streak:
            self._trip(t, Fault.CHECKSUM_STREAK)

    # ---- output -------------------------------------------------------------------------------------
    def tick(self, t_ns: int | None = None) -> VelocityCommand:
        """Run the watchdogs and the rate limiter; call once per control period."""
        t = self._now(t_ns)
        if self._mode == Mode.DRIVE:
            # a clock that went backwards (t before the last command) leaves no age to trust: time out
            if self._last_cmd_t_ns is None or not 0 <= t - self._last_cmd_t_ns < self._cmd_timeout_ns:
                self._trip(t, Fault.COMMAND_TIMEOUT)
            elif not self._host_alive(t):
                self._trip(t, Fault.HEARTBEAT_LOST)
        else:
            self._try_rearm(t)
        if self._mode == Mode.STOP and t - self._stop_t_ns >= self._stand_ns:
            self._mode = Mode.STAND
        dt_s = 0.0 if self._last_tick_t_ns is None else max(t - self._last_tick_t_ns, 0) * 1e-9
        self._last_tick_t_ns = t
        if self._mode == Mode.DRIVE:
            c = self.config
            out, target = self._out_vx_mps, self._target_vx_mps
            speeding_up = abs(target) > abs(out) and target * out >= 0.0
            step = (c.accel_mps2 if speeding_up else c.decel_mps2) * dt_s
            self._out_vx_mps = out + min(max(target - out, -step), step)
            step = c.yaw_accel_rps2 * dt_s
            yaw = self._out_yaw_rps
            self._out_yaw_rps = yaw + min(max(self._target_yaw_rps - yaw, -step), step)
        else:
            self._out_vx_mps = 0.0
            self._out_yaw_rps = 0.0
        return VelocityCommand(t, self._out_vx_mps, self._out_yaw_rps, self._mode, self._faults)

    # ---- internals ------------------------------------------------------------------------------------
    def _sequence_ok(self, seq_delta: int, t: int) -> bool:
        """Count a sequence error (a streak trips); False for a repeat or an out-of-order counter."""
        if seq_delta == 1:
            self._seq_streak = 0
            return True
        self.counters.sequence_errors += 1
        self._seq_streak += 1
        self._fresh = 0
        if self._seq_streak >= self.config.fault_streak:
            self._trip(t, Fault.SEQUENCE_STREAK)
        return seq_delta > 0

    def _host_alive(self, t: int) -> bool:
        return (
            self._host_compatible
            and self._last_hb_t_ns is not None
            and 0 <= t - self._last_hb_t_ns < self._hb_timeout_ns
        )

    def _hold_over(self, t: int) -> bool:
        if self._trip_t_ns is None:
            return True
        hold = self._estop_hold_ns if self._faults & Fault.ESTOP else self._hold_ns
        return t - self._trip_t_ns >= hold

    def _try_rearm(self, t: int) -> None:
        if self._mode == Mode.DRIVE or self._fresh < self.config.rearm_commands:
            return
        if self._last_cmd_t_ns is None or not 0 <= t - self._last_cmd_t_ns < self._cmd_timeout_ns:
            self._fresh = 0
            return
        if not (self._host_alive(t) and self._hold_over(t)):
            return
        self._mode = Mode.DRIVE
        self._faults = Fault.NONE
        self._fresh = self._bad_streak = self._seq_streak = 0
        self._out_vx_mps = self._out_yaw_rps = 0.0

    def _enter_stop(self, t: int) -> None:
        self._mode = Mode.STOP
        self._stop_t_ns = t
        self._out_vx_mps = self._out_yaw_rps = 0.0

    def _trip(self, t: int, fault: Fault) -> None:
        self._faults |= fault
        self._trip_t_ns = t
        self._fresh = 0
        self.counters.trips += 1
        if self._mode == Mode.DRIVE:
            self._enter_stop(t)
