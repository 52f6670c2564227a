"""How old a received command is, on the firmware's clock: the two rules the firmware links use.

A command's age is what the failsafe judges it by (`firmware.node`: a command
at or past the command timeout is never applied). Age counts from the
command's ARRIVAL on the robot, not from when the firmware loop got round to
it, so a frame that sat in a receive queue is as old as it really is.

CAN (`can_arrival_ns`). The Command frame has no room for a send time, so the
age starts at the receive timestamp python-can puts on every frame
(`msg.timestamp`, seconds: kernel-stamped on SocketCAN, the send time on the
virtual bus, the sender's own stamp on a virtual bus opened with
`preserve_timestamps=True`). That timestamp is on `bus_clock` (the system
clock unless the link is told otherwise); the firmware clock may be another
one, so the arrival is carried over by the two clocks' current offset:

    arrival_ns = firmware_now_ns - (bus_clock_now_ns - round(msg.timestamp * 1e9))

capped at the handling time (a stamp from the future is read as "just now").
A frame without a timestamp (0) is taken to arrive when it is handled.

MAVLink (`DelayFloor`). SET_POSITION_TARGET_LOCAL_NED carries `time_boot_ms`,
the host's send time on the host's boot clock, whose offset from the firmware
clock is unknown. For every setpoint from one source the firmware forms

    d_ns = arrival_ns - time_boot_ms * 1e6      (offset + this command's delay)

and keeps the smallest d over a sliding window of `window_ns` (two half-window
buckets, so the floor forgets a minimum after one to two half-windows: clock
drift between the two boards cannot build up). The command's extra delay is
`d - floor` (>= 0): how much longer it took than the quickest recent command.
A host restart sets time_boot_ms back to 0 (as does the 32-bit wrap after 49
days): a time_boot_ms below the previous one resets the floor, so the new
host's commands are not all read as late. The link then treats the command as
having arrived `extra` earlier than it was read:

    arrival_ns = read_ns - extra_ns,   age = handling_ns - read_ns + extra_ns

which is at least max(handling - read, extra): the two delays add up, one
before the firmware read the bytes and one after.
"""

from __future__ import annotations

from firmware_bridge.errors import ConfigError

NS_PER_MS = 1_000_000


def can_arrival_ns(timestamp_s: float | None, offset_ns: int) -> int | None:
    """A CAN frame's arrival on the firmware clock; `offset_ns` = firmware_now - bus_clock_now.

    `timestamp_s` is python-can's `msg.timestamp`; 0 or None (no stamp) gives None: the frame counts as
    arriving when it is handled. The node caps an arrival at its handling time."""
    if not timestamp_s:
        return None
    return offset_ns + round(timestamp_s * 1e9)


class DelayFloor:
    """The quickest recent (arrival - send time) of one MAVLink source; `extra_ns` is a command's delay beyond it."""

    def __init__(self, window_ns: int) -> None:
        if window_ns < 2:
            raise ConfigError(f"DelayFloor window must be >= 2 ns, got {window_ns}")
        self._half_ns = window_ns // 2
        self.resets = 0  # host restarts (time_boot_ms went backwards)
        self._last_send_ms: int | None = None
        self._bucket_start_ns = 0
        self._current: int | None = None  # min d_ns in the bucket being filled
        self._previous: int | None = None  # min d_ns in the bucket before it

    def reset(self) -> None:
        self._last_send_ms = None
        self._current = self._previous = None

    def extra_ns(self, arrival_ns: int, send_ms: int) -> int:
        """Feed one command (arrival on the firmware clock, the host's time_boot_ms); its extra delay, >= 0."""
        if self._last_send_ms is not None and send_ms < self._last_send_ms:
            self.reset()
            self.resets += 1
        self._last_send_ms = send_ms
        d_ns = arrival_ns - send_ms * NS_PER_MS
        if self._current is None and self._previous is None:
            self._bucket_start_ns = arrival_ns
        else:
            elapsed = arrival_ns - self._bucket_start_ns
            if elapsed >= 2 * self._half_ns:  # silent for a whole window: nothing recent to compare with
                self._previous, self._current = None, None
                self._bucket_start_ns = arrival_ns
            elif elapsed >= self._half_ns:
                self._previous, self._current = self._current, None
                self._bucket_start_ns += self._half_ns
        self._current = d_ns if self._current is None else min(self._current, d_ns)
        floor = self._current if self._previous is None else min(self._current, self._previous)
        return d_ns - floor
