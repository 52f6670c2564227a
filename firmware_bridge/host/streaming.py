"""The host side of the bridge: one interface whichever wire is underneath.

`edge-run --can SPEC` builds a `CanHost`, `--mavlink DEVICE` a `MavlinkHost`;
both are `HostTransport`s:

    host.set_setpoint(speed_mps, steer_rad)   # latest car-like setpoint, streamed at rate_hz
    host.estop()                               # latched: EStop every period until clear_estop()
    host.latest_state()                        # State | None, newest odometry + mode + faults
    host.close()

A stream thread sends the latest setpoint at a fixed rate (default 50 Hz) and
heartbeats at `heartbeat_hz`; a receive thread turns what the firmware sends
into `State`. If the firmware announces a different protocol fingerprint the
host streams drive_enable = 0 and zero speed (both sides refuse to drive).

Heartbeats keep their own schedule (every 1 / heartbeat_hz on the host clock) and go out with the
stream step nearest it: a step up to half a stream period early sends it, so a 10 Hz heartbeat on a
50 Hz stream is every 5th step however the steps jitter, not every 6th when a step comes a little early.

The host refuses to arm a firmware it cannot hear. Until a firmware frame (state or heartbeat)
has arrived, and whenever none has arrived for `feedback_timeout_s` (the firmware's own heartbeat
timeout), it streams drive_enable = 0 and zero speed, counts those commands
(`HostStats.no_feedback_commands`) and says so in `last_error` / `firmware_silent`. A link with no
telemetry at all is run with `require_feedback=False` (`edge-run --no-feedback`).
"""

from __future__ import annotations

import math
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, replace

from firmware_bridge.clock import Clock, MonotonicClock, s_to_ns
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import BridgeError, ConfigError, FingerprintError, RangeError, TransportError
from firmware_bridge.protocol.messages import EStopReason, Fault, Mode, State
from firmware_bridge.protocol.spec import SPEED_RANGE_MPS, STEER_RANGE_RAD
from firmware_bridge.robot import WHEELBASE_M


@dataclass(frozen=True)
class HostConfig(FrozenConfig):
    rate_hz: float = 50.0  # command stream rate
    heartbeat_hz: float = 10.0
    stream: bool = True  # False: nothing is sent except by send_now() (tests, benches)
    wheelbase_m: float = WHEELBASE_M  # used where the wire carries a yaw rate (MAVLink)
    # A setpoint older than this is streamed as zero speed (the planner stalled: the stream stays alive
    # with a safe command instead of repeating a stale one). 0: off.
    setpoint_timeout_s: float = 0.5
    # No firmware frame for this long (the firmware's heartbeat timeout): stream drive_enable = 0.
    require_feedback: bool = True
    feedback_timeout_s: float = 0.5

    def __post_init__(self) -> None:
        require_positive(
            "HostConfig",
            rate_hz=self.rate_hz,
            heartbeat_hz=self.heartbeat_hz,
            wheelbase_m=self.wheelbase_m,
            feedback_timeout_s=self.feedback_timeout_s,
        )
        if not (math.isfinite(self.setpoint_timeout_s) and self.setpoint_timeout_s >= 0):
            raise ConfigError(f"HostConfig.setpoint_timeout_s must be >= 0 (0: off), got {self.setpoint_timeout_s!r}")


@dataclass
class HostStats:
    commands_sent: int = 0
    estops_sent: int = 0
    heartbeats_sent: int = 0
    frames_received: int = 0
    bad_frames: int = 0  # frames on our ids that failed to decode
    foreign_frames: int = 0  # other traffic on the bus/link
    overruns: int = 0  # stream periods that started late by more than one period
    stale_setpoints: int = 0  # commands streamed as zero speed because the setpoint was too old
    no_feedback_commands: int = 0  # commands streamed with drive_enable = 0: no firmware frame heard lately
    firmware_silent: bool = True  # no firmware frame within feedback_timeout_s (as of the last stream step)
    firmware_compatible: bool | None = None  # None until a firmware heartbeat arrives
    firmware_mode: Mode | None = None
    last_error: str = ""


def check_setpoint(speed_mps: float, steer_rad: float) -> tuple[float, float]:
    """(speed, steer) as floats, or RangeError naming the one outside the wire's range."""
    speed_mps, steer_rad = float(speed_mps), float(steer_rad)
    for name, value, (lo, hi) in (
        ("speed_mps", speed_mps, SPEED_RANGE_MPS),
        ("steer_rad", steer_rad, STEER_RANGE_RAD),
    ):
        if not (math.isfinite(value) and lo <= value <= hi):
            raise RangeError(f"{name} = {value!r} is outside [{lo}, {hi}]")
    return speed_mps, steer_rad


STOP_PERIODS = 3  # zero-speed periods streamed before the EStop of an orderly stop


def orderly_stop(host: HostTransport, reason: EStopReason, period_s: float) -> None:
    """Stop the robot in order through a streaming host: zero speed for STOP_PERIODS, then a latched EStop,
    and two more periods for it to go out (edge-run at exit; the stream process when its parent is gone)."""
    host.set_setpoint(0.0, 0.0)
    time.sleep(STOP_PERIODS * period_s)
    host.estop(reason)
    time.sleep(2.0 * period_s)


class HostTransport(ABC):
    """What `edge-run` talks to."""

    @abstractmethod
    def set_setpoint(self, speed_mps: float, steer_rad: float) -> None: ...

    @abstractmethod
    def estop(self, reason: EStopReason = EStopReason.OPERATOR) -> None: ...

    @abstractmethod
    def clear_estop(self) -> None: ...

    @abstractmethod
    def latest_state(self) -> State | None: ...

    @abstractmethod
    def stats(self) -> HostStats: ...

    @abstractmethod
    def close(self) -> None: ...

    def wait_for_firmware(self, timeout_s: float) -> None:
        """Wait for a compatible firmware heartbeat; FingerprintError / TransportError otherwise."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            compatible = self.stats().firmware_compatible
            if compatible is True:
                return
            if compatible is False:
                raise FingerprintError("the firmware announced a different protocol fingerprint")
            time.sleep(0.01)
        raise TransportError(f"no firmware heartbeat within {timeout_s} s")

    def __enter__(self) -> HostTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class StreamingHost(HostTransport):
    """The shared machinery: setpoint store, fixed-rate stream thread, state assembly.

    Subclasses implement the wire: `_send_command`, `_send_estop`, `_send_heartbeat`,
    and call `_on_pose` / `_on_twist` / `_on_firmware_heartbeat` from their receiver.
    """

    def __init__(self, config: HostConfig, clock: Clock | None) -> None:
        self.config = config
        self.clock = clock or MonotonicClock()
        self._lock = threading.Lock()  # setpoint, estop flag, state
        self._send_lock = threading.Lock()  # one sender at a time (stream thread, send_now, estop)
        self._speed_mps = 0.0
        self._steer_rad = 0.0
        self._setpoint_ns: int | None = None  # when the planner last set it (host clock)
        self._setpoint_timeout_ns = s_to_ns(config.setpoint_timeout_s)
        self._estop: EStopReason | None = None
        self._stats = HostStats()
        self._pose: tuple[int, float, float, float] | None = None  # (t_ns, x_m, y_m, yaw_rad)
        self._twist: tuple[int, float, float, Mode, Fault] | None = None  # (t_ns, vx, yaw_rate, mode, faults)
        self._hb_period_ns = s_to_ns(1.0 / config.heartbeat_hz)
        self._hb_early_ns = s_to_ns(0.5 / config.rate_hz)  # a step this early still carries the heartbeat
        self._next_hb_ns: int | None = None
        self._feedback_timeout_ns = s_to_ns(config.feedback_timeout_s)
        self._last_feedback_ns: int | None = None  # host clock of the newest firmware frame
        self._stop_event = threading.Event()
        self._stream_thread: threading.Thread | None = None
        self._closed = False

    # ---- HostTransport ----------------------------------------------------------------------------
    def set_setpoint(self, speed_mps: float, steer_rad: float) -> None:
        speed_mps, steer_rad = check_setpoint(speed_mps, steer_rad)
        with self._lock:
            self._speed_mps, self._steer_rad = speed_mps, steer_rad
            self._setpoint_ns = self.clock.now_ns()

    def estop(self, reason: EStopReason = EStopReason.OPERATOR) -> None:
        with self._lock:
            self._estop = reason
        self.send_now()  # do not wait for the next period

    def clear_estop(self) -> None:
        with self._lock:
            self._estop = None

    def latest_state(self) -> State | None:
        with self._lock:
            pose, twist = self._pose, self._twist
        if pose is None or twist is None:
            return None
        return State(max(pose[0], twist[0]), pose[1], pose[2], pose[3], twist[1], twist[2], twist[3], twist[4])

    def stats(self) -> HostStats:
        with self._lock:
            return replace(self._stats)

    def send_now(self) -> None:
        """Send one stream step now (heartbeat if due, then the command or EStop)."""
        with self._send_lock:
            t = self.clock.now_ns()
            if self._heartbeat_due(t):
                self._send_heartbeat()
                with self._lock:
                    self._stats.heartbeats_sent += 1
            with self._lock:
                estop, speed, steer = self._estop, self._speed_mps, self._steer_rad
                enable = self._stats.firmware_compatible is not False
                stale = (
                    self._setpoint_timeout_ns > 0
                    and self._setpoint_ns is not None
                    and t - self._setpoint_ns > self._setpoint_timeout_ns
                )
                if stale and estop is None and speed != 0.0:
                    self._stats.stale_setpoints += 1
                heard = (
                    self._last_feedback_ns is not None and 0 <= t - self._last_feedback_ns < self._feedback_timeout_ns
                )
                self._stats.firmware_silent = not heard
                deaf = self.config.require_feedback and not heard
                if deaf and estop is None:
                    self._stats.no_feedback_commands += 1
                    waited_s = (
                        "ever" if self._last_feedback_ns is None else f"{(t - self._last_feedback_ns) * 1e-9:.2f} s"
                    )
                    self._stats.last_error = (
                        f"no firmware state or heartbeat for {waited_s}: not arming (drive_enable = 0)"
                    )
            if stale:
                speed = 0.0  # the planner went quiet: stop, keep the stream (and the steering) alive
            if estop is not None:
                self._send_estop(estop)
                with self._lock:
                    self._stats.estops_sent += 1
                return
            if not enable or deaf:
                speed = steer = 0.0
                enable = False
            self._send_command(speed, steer, enable)
            with self._lock:
                self._stats.commands_sent += 1

    def _heartbeat_due(self, t_ns: int) -> bool:
        """On its own schedule; a step up to half a stream period early takes it (no drift to the next step)."""
        if self._next_hb_ns is None or t_ns >= self._next_hb_ns - self._hb_early_ns:
            due = self._next_hb_ns
            self._next_hb_ns = (
                t_ns + self._hb_period_ns
                if due is None or t_ns - due > self._hb_period_ns
                else due + self._hb_period_ns
            )
            return True
        return False

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop_event.set()
        if self._stream_thread is not None:
            self._stream_thread.join()
        self._close_wire()

    # ---- for subclasses -----------------------------------------------------------------------------
    def _start_stream(self) -> None:
        if self.config.stream:
            self._stream_thread = threading.Thread(target=self._stream_loop, name="host-stream", daemon=True)
            self._stream_thread.start()

    def _stream_loop(self) -> None:
        period_ns = s_to_ns(1.0 / self.config.rate_hz)
        next_ns = time.monotonic_ns()
        while not self._stop_event.is_set():
            try:
                self.send_now()
            except BridgeError as exc:  # the one place stream errors are caught: record, keep the rate
                with self._lock:
                    self._stats.last_error = str(exc)
            next_ns += period_ns
            now = time.monotonic_ns()
            if now - next_ns > period_ns:  # fell behind by more than a period: skip, do not burst
                with self._lock:
                    self._stats.overruns += 1
                next_ns = now
            self._stop_event.wait(max(next_ns - now, 0) * 1e-9)

    def _on_pose(self, t_ns: int, x_m: float, y_m: float, yaw_rad: float) -> None:
        with self._lock:
            self._pose = (t_ns, x_m, y_m, yaw_rad)
            self._stats.frames_received += 1
            self._last_feedback_ns = self.clock.now_ns()

    def _on_twist(self, t_ns: int, vx_mps: float, yaw_rate_rps: float, mode: Mode, faults: Fault) -> None:
        with self._lock:
            self._twist = (t_ns, vx_mps, yaw_rate_rps, mode, faults)
            self._stats.frames_received += 1
            self._last_feedback_ns = self.clock.now_ns()

    def _on_firmware_heartbeat(self, compatible: bool, mode: Mode) -> None:
        with self._lock:
            self._stats.firmware_compatible = compatible
            self._stats.firmware_mode = mode
            self._stats.frames_received += 1
            self._last_feedback_ns = self.clock.now_ns()

    def _on_bad_frame(self, error: BridgeError) -> None:
        with self._lock:
            self._stats.bad_frames += 1
            self._stats.last_error = str(error)

    def _on_foreign_frame(self) -> None:
        with self._lock:
            self._stats.foreign_frames += 1

    @abstractmethod
    def _send_command(self, speed_mps: float, steer_rad: float, drive_enable: bool) -> None: ...

    @abstractmethod
    def _send_estop(self, reason: EStopReason) -> None: ...

    @abstractmethod
    def _send_heartbeat(self) -> None: ...

    @abstractmethod
    def _close_wire(self) -> None: ...
