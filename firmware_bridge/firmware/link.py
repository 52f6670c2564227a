"""Robot-side ends of the wire: decode frames into a FirmwareNode, publish state back.

    link = FirmwareCanLink(bus, node)                 # or FirmwareMavlinkLink(port, node)
    every control period:
        out = link.service(odometry)                  # poll + node.tick + publish when due
        gait(out)                                     # VelocityCommand(vx, yaw rate, mode)

`handle_message` / `handle_bytes` / `poll` are the one place where decode
errors are caught; the safe action is to count them in the node (a streak
trips the failsafe). Any frame on the EStop id stops the robot, even a
corrupted or an old one.

Drain, then act. `poll` takes what has queued up since the last period into a
batch, then hands the batch to the node in order with only the NEWEST valid
command applied: the ones before it go to `on_superseded_command` (their
counters are sequence-checked in order, so superseding one creates no false
gap and a real gap is still an error; a superseded stop still stops). Every
command carries its arrival time on the firmware clock (the rules, CAN receive
timestamps and MAVLink's time_boot_ms, are in `command_age`); the node never
applies one at or past its timeout. The work per poll is bounded so the
control period holds under a flood: CAN takes at most
`LinkConfig.max_frames_per_poll` frames off the bus (the rest wait for the
next period) and decodes at most `max_items` of them in order; frames on
other ids are counted without decoding; a Command frame already past the
command timeout by its timestamp is dropped undecoded
(`LinkCounters.stale_frames`, `NodeCounters.stale_commands`; a heartbeat is
judged by its own, longer timeout in the node, from its arrival); past
the decode budget only the newest frame of each id is kept and decoded at the
end, the commands before it counted as superseded. After any command frame
went undecoded the sequence tracker starts a new run at the next one rather
than call the counters it did not see a gap. EStop-id frames are never
dropped, never held back.

The loop never waits on output: CAN telemetry is sent with timeout 0 and a
frame the TX queue refuses is dropped; MAVLink ports never block (see
`byte_port`). Both count what was lost in `LinkCounters.telemetry_dropped`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import can

from firmware_bridge.clock import Clock, WallClock, s_to_ns
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError, FrameError, TransportError, UnknownFrameError
from firmware_bridge.firmware.command_age import DelayFloor, can_arrival_ns
from firmware_bridge.firmware.node import FirmwareNode
from firmware_bridge.host.byte_port import BytePort, open_port
from firmware_bridge.host.can_bus import open_bus, send_logged
from firmware_bridge.host.can_log import CanLog
from firmware_bridge.protocol.can_codec import Message, decode_can_message, encode
from firmware_bridge.protocol.mavlink_codec import (
    FIRMWARE_COMPONENT_ID,
    FIRMWARE_SYSTEM_ID,
    MAVLINK_FINGERPRINT,
    SEQ_MODULUS,
    MavEStop,
    MavHeartbeat,
    MavlinkCodec,
    MavSetpoint,
    Source,
)
from firmware_bridge.protocol.messages import (
    Command,
    EStop,
    FirmwareHeartbeat,
    HostHeartbeat,
    Odometry,
    StatePose,
    StateTwist,
    VelocityCommand,
)
from firmware_bridge.protocol.sequence import SequenceTracker
from firmware_bridge.protocol.spec import (
    BY_TYPE,
    COMMAND_SEQ_MODULUS,
    FINGERPRINT,
    FIRMWARE_BOUND_IDS,
    PROTOCOL_VERSION,
    saturate,
    wrap_angle_rad,
)

ESTOP_ID = BY_TYPE[EStop].can_id
COMMAND_ID = BY_TYPE[Command].can_id
_BOUND_IDS = frozenset(FIRMWARE_BOUND_IDS)

# batch item kinds: (kind, arrival_ns | None, payload, seq_delta)
_CMD, _HEARTBEAT, _ESTOP, _BAD, _BAD_ESTOP, _STALE, _SKIPPED = range(7)


@dataclass(frozen=True)
class LinkConfig(FrozenConfig):
    state_period_s: float = 0.02
    heartbeat_period_s: float = 0.1
    max_frames_per_poll: int = 1024  # CAN: frames taken off the bus per poll, cheap ones included
    delay_window_s: float = 4.0  # MAVLink: how long the quickest recent command delay is remembered

    def __post_init__(self) -> None:
        require_positive(
            "LinkConfig",
            state_period_s=self.state_period_s,
            heartbeat_period_s=self.heartbeat_period_s,
            max_frames_per_poll=self.max_frames_per_poll,
            delay_window_s=self.delay_window_s,
        )


@dataclass
class LinkCounters:
    frames: int = 0
    foreign: int = 0  # traffic not addressed to us / not ours
    stale_frames: int = 0  # CAN Command frames dropped undecoded: already past the command timeout
    states_sent: int = 0
    heartbeats_sent: int = 0
    telemetry_dropped: int = 0  # state / heartbeat frames or MAVLink messages the wire did not take
    transport_errors: int = 0  # periods whose receive or send failed (the watchdog kept running)
    last_error: str = ""


class FirmwareLink(ABC):
    def __init__(self, node: FirmwareNode, config: LinkConfig | None) -> None:
        self.node = node
        self.clock = node.clock
        self.config = config or LinkConfig()
        self.counters = LinkCounters()
        self._state_period_ns = s_to_ns(self.config.state_period_s)
        self._hb_period_ns = s_to_ns(self.config.heartbeat_period_s)
        self._cmd_timeout_ns = s_to_ns(node.config.command_timeout_s)
        self._next_state_ns: int | None = None
        self._next_hb_ns: int | None = None
        self._batch: list[tuple[int, int | None, object, int]] = []  # taken, not yet handed to the node
        self._send_error: TransportError | None = None  # the first failed send of this publish

    @abstractmethod
    def poll(self, timeout_s: float = 0.0, max_items: int = 256) -> int:
        """Drain what has arrived (waiting up to `timeout_s` for the first item), then act on it; the count."""

    def _apply(self, payload: object, seq_delta: int, t_ns: int, arrival_ns: int | None) -> None:
        """Hand the newest command of a batch to the node (a link that puts commands in the batch says how)."""
        raise NotImplementedError(f"{type(self).__name__} puts commands in its batch but cannot apply them")

    @abstractmethod
    def _send_state(self, t_ns: int, odom: Odometry, out: VelocityCommand) -> None: ...

    @abstractmethod
    def _send_heartbeat(self, t_ns: int, out: VelocityCommand) -> None: ...

    @abstractmethod
    def close(self) -> None: ...

    def _act(self, t_ns: int) -> None:
        """The batch, in order, to the node: only the newest command with a forward counter is applied."""
        batch = self._batch
        newest = -1
        for k, item in enumerate(batch):
            if item[0] == _CMD and item[3] > 0:
                newest = k
        node = self.node
        try:
            for k, (kind, arrival, payload, delta) in enumerate(batch):
                if kind == _CMD:
                    if k == newest:
                        self._apply(payload, delta, t_ns, arrival)
                    else:
                        node.on_superseded_command(delta, payload[2], t_ns)
                elif kind == _HEARTBEAT:
                    node.on_heartbeat(payload, t_ns, arrival)
                elif kind == _ESTOP:
                    node.on_estop(t_ns)
                elif kind == _BAD_ESTOP:  # stopping is always safe
                    node.on_estop(t_ns)
                    node.on_invalid_frame(payload, t_ns)
                elif kind == _BAD:
                    node.on_invalid_frame(payload, t_ns)
                elif kind == _STALE:
                    node.on_stale_command(t_ns)
                else:  # _SKIPPED: a command frame past the decode budget with a newer one behind it
                    node.on_superseded_command(None, None, t_ns)
        finally:
            batch.clear()

    def _send_failed(self, exc: TransportError) -> None:
        if self._send_error is None:
            self._send_error = exc

    def publish(self, t_ns: int, odom: Odometry, out: VelocityCommand) -> None:
        """Send state and heartbeat frames when their periods are due; never waits on the wire.

        A send that fails is dropped (counted in telemetry_dropped) and the rest still go; the first
        failure is raised at the end, for `service` to count."""
        self._send_error = None
        if self._next_state_ns is None or t_ns >= self._next_state_ns:
            self._next_state_ns = t_ns + self._state_period_ns
            self._send_state(t_ns, odom, out)
            self.counters.states_sent += 1
        if self._next_hb_ns is None or t_ns >= self._next_hb_ns:
            self._next_hb_ns = t_ns + self._hb_period_ns
            self._send_heartbeat(t_ns, out)
            self.counters.heartbeats_sent += 1
        if self._send_error is not None:
            exc, self._send_error = self._send_error, None
            raise exc

    def service(self, odom: Odometry, t_ns: int | None = None) -> VelocityCommand:
        """One control period: drain input, run the node, publish.

        Without `t_ns` the period is stamped AFTER the input is drained: frames are handled at the end of
        the drain, and a tick stamped before them would see its newest command in the future (the node reads
        a clock running backwards as a timeout and stops the robot on every command)."""
        # The one place the firmware loop catches transport errors: a failed bus (bus-off, unplugged device)
        # means no input this period, never a dead loop; the node's watchdog still runs and stops the robot.
        try:
            self.poll(0.0)
        except TransportError as exc:
            self.counters.transport_errors += 1
            self.counters.last_error = str(exc)
        t = self.clock.now_ns() if t_ns is None else t_ns
        out = self.node.tick(t)
        try:
            self.publish(t, odom, out)
        except TransportError as exc:
            self.counters.transport_errors += 1
            self.counters.last_error = str(exc)
        return out

    def __enter__(self) -> FirmwareLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FirmwareCanLink(FirmwareLink):
    """`bus_clock`: the clock the bus's receive timestamps (`msg.timestamp`) are on; default the system
    clock (`WallClock`), right for SocketCAN and for a plain virtual bus. A sim that stamps frames with its
    own clock (virtual bus with preserve_timestamps=True) passes that clock."""

    def __init__(
        self,
        bus: str | can.BusABC,
        node: FirmwareNode,
        config: LinkConfig | None = None,
        *,
        log: CanLog | None = None,
        bus_clock: Clock | None = None,
    ) -> None:
        super().__init__(node, config)
        self._own_bus = isinstance(bus, str)
        self._bus = open_bus(bus) if isinstance(bus, str) else bus
        self._log = log
        self.bus_clock = bus_clock or WallClock()
        self._cmd_seq = SequenceTracker(COMMAND_SEQ_MODULUS)
        self._resync = False  # command frames were dropped undecoded: the next counter starts a new run
        self._held: dict[int, tuple[can.Message, int | None]] = {}  # id -> newest frame past the decode budget
        self._decodes_left = 0
        self._hb_seq = 0
        self._state_counter = 0

    def _take(self, msg: can.Message, t_ns: int, offset_ns: int) -> None:
        """Sort one received frame (counted and logged here, once) into the batch."""
        self.counters.frames += 1
        if self._log is not None:
            self._log.on_message_received(msg)
        can_id = msg.arbitration_id
        if can_id not in _BOUND_IDS:  # another node's traffic: no decoding
            self.counters.foreign += 1
            return
        arrival = can_arrival_ns(msg.timestamp, offset_ns)
        if can_id != ESTOP_ID:  # an EStop-id frame is never dropped, never held back
            if can_id == COMMAND_ID and arrival is not None and t_ns - arrival >= self._cmd_timeout_ns:
                self.counters.stale_frames += 1
                self._batch.append((_STALE, arrival, None, 0))
                self._resync = True
                return
            if self._decodes_left <= 0:  # past the budget: keep only the newest frame of each id
                held = self._held.get(can_id)
                if held is not None and can_id == COMMAND_ID:
                    self._batch.append((_SKIPPED, held[1], None, 0))
                    self._resync = True
                self._held[can_id] = (msg, arrival)
                return
            self._decodes_left -= 1
        self._decode(msg, arrival)

    def _decode(self, msg: can.Message, arrival: int | None) -> None:
        can_id = msg.arbitration_id
        try:
            frame = decode_can_message(msg)
        except UnknownFrameError:  # e.g. a remote or extended frame that shares one of our ids
            self.counters.foreign += 1
            return
        except FrameError as exc:
            self._batch.append((_BAD_ESTOP if can_id == ESTOP_ID else _BAD, arrival, exc, 0))
            return
        if isinstance(frame, Command):
            if self._resync:
                self._cmd_seq.reset()
                self._resync = False
            delta = self._cmd_seq.update(frame.seq)
            self._batch.append((_CMD, arrival, (frame.speed_mps, frame.steer_rad, frame.drive_enable), delta))
        elif isinstance(frame, HostHeartbeat):
            compatible = frame.fingerprint == FINGERPRINT and frame.protocol_version == PROTOCOL_VERSION
            self._batch.append((_HEARTBEAT, arrival, compatible, 0))
        elif isinstance(frame, EStop):
            self._batch.append((_ESTOP, arrival, None, 0))
        else:  # another firmware's frames
            self.counters.foreign += 1

    def _decode_held(self) -> None:
        """The newest frame of each id held back past the decode budget, decoded last (it is the newest)."""
        for msg, arrival in self._held.values():
            self._decode(msg, arrival)
        self._held.clear()

    def _apply(self, payload: object, seq_delta: int, t_ns: int, arrival_ns: int | None) -> None:
        speed_mps, steer_rad, drive_enable = payload
        self.node.on_carlike_command(speed_mps, steer_rad, seq_delta, drive_enable, t_ns, arrival_ns)

    def _offset_ns(self, t_ns: int) -> int:
        """firmware clock - bus clock, now (0 when the bus is stamped on the firmware's own clock)."""
        return t_ns - self.bus_clock.now_ns()

    def handle_message(self, msg: can.Message, t_ns: int | None = None) -> None:
        """Handle one frame now (tests, benches, a receiver thread that stamps its own time)."""
        t = self.clock.now_ns() if t_ns is None else t_ns
        self._decodes_left = 1
        try:
            self._take(msg, t, self._offset_ns(t))
        finally:
            self._act(t)

    def poll(self, timeout_s: float = 0.0, max_items: int = 256) -> int:
        """Drain the bus: at most `config.max_frames_per_poll` frames taken, `max_items` of them decoded
        in arrival order; past that budget only the newest frame of each id is decoded. The count taken."""
        t0 = self.clock.now_ns()
        offset = self._offset_ns(t0)
        self._decodes_left = max_items
        taken = 0
        wait = timeout_s
        try:
            while taken < self.config.max_frames_per_poll:
                try:
                    msg = self._bus.recv(wait)
                except can.CanError as exc:
                    raise TransportError(f"CAN receive failed: {exc}") from exc
                if msg is None:
                    break
                wait = 0.0
                self._take(msg, t0, offset)
                taken += 1
        finally:  # what was taken before a failed receive still counts (an EStop among it above all)
            self._decode_held()
            self._act(self.clock.now_ns())
        return taken

    def _send(self, message: Message) -> None:
        can_id, data = encode(message)
        msg = can.Message(
            timestamp=self.bus_clock.now_ns() * 1e-9,  # a bus that keeps the sender's stamp logs it on this clock
            arbitration_id=can_id,
            data=data,
            is_extended_id=False,
            is_rx=False,
        )
        try:
            send_logged(self._bus, msg, self._log, timeout_s=0.0)  # a full TX queue drops it: never wait
        except TransportError as exc:
            self.counters.telemetry_dropped += 1
            self._send_failed(exc)

    def _send_state(self, t_ns: int, odom: Odometry, out: VelocityCommand) -> None:
        self._send(
            StatePose(
                saturate("StatePose", "x_m", odom.x_m),
                saturate("StatePose", "y_m", odom.y_m),
                saturate("StatePose", "yaw_rad", wrap_angle_rad(odom.yaw_rad)),
            )
        )
        self._send(
            StateTwist(
                saturate("StateTwist", "vx_mps", odom.vx_mps),
                saturate("StateTwist", "yaw_rate_rps", odom.yaw_rate_rps),
                out.mode,
                self._state_counter,
                out.faults,
            )
        )
        self._state_counter = (self._state_counter + 1) % COMMAND_SEQ_MODULUS

    def _send_heartbeat(self, t_ns: int, out: VelocityCommand) -> None:
        self._send(FirmwareHeartbeat(FINGERPRINT, PROTOCOL_VERSION, self._hb_seq, out.mode))
        self._hb_seq = (self._hb_seq + 1) % COMMAND_SEQ_MODULUS

    def close(self) -> None:
        if self._own_bus:
            self._bus.shutdown()


class FirmwareMavlinkLink(FirmwareLink):
    """A setpoint's arrival is when its bytes were read, less its extra delay from time_boot_ms
    (`command_age.DelayFloor`, one per source)."""

    def __init__(
        self,
        port: str | BytePort,
        node: FirmwareNode,
        config: LinkConfig | None = None,
        *,
        system_id: int = FIRMWARE_SYSTEM_ID,
        component_id: int = FIRMWARE_COMPONENT_ID,
    ) -> None:
        super().__init__(node, config)
        self._own_port = isinstance(port, str)
        self._port = open_port(port) if isinstance(port, str) else port
        self._codec = MavlinkCodec(system_id, component_id)
        self._seq: dict[Source, SequenceTracker] = {}
        self._floors: dict[Source, DelayFloor] = {}
        self._window_ns = s_to_ns(self.config.delay_window_s)
        if self._window_ns < 2:
            raise ConfigError(f"LinkConfig.delay_window_s = {self.config.delay_window_s} is below 2 ns")
        self._t0_ns = self.clock.now_ns()

    def delay_floor(self, src: Source) -> DelayFloor | None:
        return self._floors.get(src)

    def _take_bytes(self, data: bytes, read_ns: int) -> int:
        """Decode stream bytes read at `read_ns` into the batch; the number of messages."""
        events = self._codec.decode(data)
        for event in events:
            self.counters.frames += 1
            if isinstance(event, UnknownFrameError):
                self.counters.foreign += 1
                continue
            if isinstance(event, FrameError):
                self._batch.append((_BAD, read_ns, event, 0))
                continue
            tracker = self._seq.setdefault(event.src, SequenceTracker(SEQ_MODULUS))
            delta = tracker.update(event.seq)
            if isinstance(event, MavSetpoint):
                floor = self._floors.get(event.src)
                if floor is None:
                    floor = self._floors[event.src] = DelayFloor(self._window_ns)
                arrival = read_ns - floor.extra_ns(read_ns, event.time_boot_ms)
                self._batch.append((_CMD, arrival, (event.vx_mps, event.yaw_rate_rps, True), delta))
            elif isinstance(event, MavHeartbeat) and not event.from_firmware:
                self._batch.append((_HEARTBEAT, read_ns, event.fingerprint == MAVLINK_FINGERPRINT, 0))
            elif isinstance(event, MavEStop):
                self._batch.append((_ESTOP, read_ns, None, 0))
            else:
                self.counters.foreign += 1
        return len(events)

    def _apply(self, payload: object, seq_delta: int, t_ns: int, arrival_ns: int | None) -> None:
        vx_mps, yaw_rate_rps, drive_enable = payload
        self.node.on_velocity_command(vx_mps, yaw_rate_rps, seq_delta, drive_enable, t_ns, arrival_ns)

    def handle_bytes(self, data: bytes, t_ns: int | None = None) -> int:
        """Decode stream bytes (read at `t_ns`) into the node; returns the number of messages handled."""
        t = self.clock.now_ns() if t_ns is None else t_ns
        try:
            return self._take_bytes(data, t)
        finally:
            self._act(t)

    def poll(self, timeout_s: float = 0.0, max_items: int = 256) -> int:
        handled = reads = 0
        wait = timeout_s
        try:
            while handled < max_items and reads < max_items:
                data = self._port.read(wait)
                if not data:
                    break
                reads += 1
                handled += self._take_bytes(data, self.clock.now_ns())
                wait = 0.0
        finally:
            self._act(self.clock.now_ns())
        return handled

    def _boot_ms(self, t_ns: int) -> int:
        return (t_ns - self._t0_ns) // 1_000_000

    def _write(self, data: bytes) -> None:
        """One unit to the port, which never blocks: what it drops (this or older units) is counted here."""
        port = self._port
        before = getattr(port, "tx_dropped_units", 0)  # a duck-typed port without a queue drops nothing
        try:
            port.write(data)
        except TransportError as exc:
            if getattr(port, "tx_dropped_units", 0) == before:
                self.counters.telemetry_dropped += 1
            self._send_failed(exc)
        self.counters.telemetry_dropped += getattr(port, "tx_dropped_units", 0) - before

    def _send_state(self, t_ns: int, odom: Odometry, out: VelocityCommand) -> None:
        self._write(self._codec.encode_state(self._boot_ms(t_ns), odom))

    def _send_heartbeat(self, t_ns: int, out: VelocityCommand) -> None:
        self._write(self._codec.encode_firmware_heartbeat(out.mode, out.faults))

    def close(self) -> None:
        if self._own_port:
            self._port.close()
