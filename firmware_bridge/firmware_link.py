"""Robot-side ends of the wire: decode frames into a FirmwareNode, publish state back.

    link = FirmwareCanLink(bus, node)                 # or FirmwareMavlinkLink(port, node)
    every control period:
        out = link.service(odometry)                  # poll + node.tick + publish when due
        gait(out)                                     # VelocityCommand(vx, yaw rate, mode)

`handle_message` / `handle_bytes` is the one place where decode errors are
caught; the safe action is to count them in the node (a streak trips the
failsafe). Any frame on the EStop id stops the robot, even a corrupted one.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import can

from firmware_bridge.byte_port import BytePort, open_port
from firmware_bridge.can_bus import open_bus, send_logged
from firmware_bridge.can_log import CanLog
from firmware_bridge.clock import s_to_ns
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import FrameError, TransportError, UnknownFrameError
from firmware_bridge.firmware_node import FirmwareNode
from firmware_bridge.messages import (
    Command,
    EStop,
    FirmwareHeartbeat,
    HostHeartbeat,
    Odometry,
    StatePose,
    StateTwist,
    VelocityCommand,
)
from firmware_bridge.protocol_can import Message, decode_can_message, encode
from firmware_bridge.protocol_mavlink import (
    FIRMWARE_COMPONENT_ID,
    FIRMWARE_SYSTEM_ID,
    MAVLINK_FINGERPRINT,
    SEQ_MODULUS,
    MavEStop,
    MavHeartbeat,
    MavlinkCodec,
    MavSetpoint,
)
from firmware_bridge.protocol_spec import (
    BY_TYPE,
    COMMAND_SEQ_MODULUS,
    FINGERPRINT,
    PROTOCOL_VERSION,
    saturate,
    wrap_angle_rad,
)
from firmware_bridge.sequence import SequenceTracker

ESTOP_ID = BY_TYPE[EStop].can_id


@dataclass(frozen=True)
class LinkConfig(FrozenConfig):
    state_period_s: float = 0.02
    heartbeat_period_s: float = 0.1

    def __post_init__(self) -> None:
        require_positive(
            "LinkConfig", state_period_s=self.state_period_s, heartbeat_period_s=self.heartbeat_period_s
        )


@dataclass
class LinkCounters:
    frames: int = 0
    foreign: int = 0  # traffic not addressed to us / not ours
    states_sent: int = 0
    heartbeats_sent: int = 0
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
        self._next_state_ns: int | None = None
        self._next_hb_ns: int | None = None

    @abstractmethod
    def poll(self, timeout_s: float = 0.0, max_items: int = 256) -> int:
        """Handle what has arrived (waiting up to `timeout_s` for the first item); returns the count."""

    @abstractmethod
    def _send_state(self, t_ns: int, odom: Odometry, out: VelocityCommand) -> None: ...

    @abstractmethod
    def _send_heartbeat(self, t_ns: int, out: VelocityCommand) -> None: ...

    @abstractmethod
    def close(self) -> None: ...

    def publish(self, t_ns: int, odom: Odometry, out: VelocityCommand) -> None:
        """Send state and heartbeat frames when their periods are due."""
        if self._next_state_ns is None or t_ns >= self._next_state_ns:
            self._next_state_ns = t_ns + self._state_period_ns
            self._send_state(t_ns, odom, out)
            self.counters.states_sent += 1
        if self._next_hb_ns is None or t_ns >= self._next_hb_ns:
            self._next_hb_ns = t_ns + self._hb_period_ns
            self._send_heartbeat(t_ns, out)
            self.counters.heartbeats_sent += 1

    def service(self, odom: Odometry, t_ns: int | None = None) -> VelocityCommand:
        """One control period: drain input, run the node, publish.

        Without `t_ns` the period is stamped AFTER the input is drained: frames are stamped as they are
        handled, and a tick stamped before them would see its newest command in the future (the node reads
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
    def __init__(
        self,
        bus: str | can.BusABC,
        node: FirmwareNode,
        config: LinkConfig | None = None,
        *,
        log: CanLog | None = None,
    ) -> None:
        super().__init__(node, config)
        self._own_bus = isinstance(bus, str)
        self._bus = open_bus(bus) if isinstance(bus, str) else bus
        self._log = log
        self._cmd_seq = SequenceTracker(COMMAND_SEQ_MODULUS)
        self._hb_seq = 0
        self._state_counter = 0

    def handle_message(self, msg: can.Message, t_ns: int | None = None) -> None:
        t = self.clock.now_ns() if t_ns is None else t_ns
        self.counters.frames += 1
        if self._log is not None:
            self._log.on_message_received(msg)
        try:
            frame = decode_can_message(msg)
        except UnknownFrameError:
            self.counters.foreign += 1
            return
        except FrameError as exc:
            if msg.arbitration_id == ESTOP_ID:  # stopping is always safe
                self.node.on_estop(t)
            self.node.on_invalid_frame(exc, t)
            return
        if isinstance(frame, Command):
            delta = self._cmd_seq.update(frame.seq)
            self.node.on_carlike_command(frame.speed_mps, frame.steer_rad, delta, frame.drive_enable, t)
        elif isinstance(frame, HostHeartbeat):
            compatible = frame.fingerprint == FINGERPRINT and frame.protocol_version == PROTOCOL_VERSION
            self.node.on_heartbeat(compatible, t)
        elif isinstance(frame, EStop):
            self.node.on_estop(t)
        else:  # another firmware's frames
            self.counters.foreign += 1

    def poll(self, timeout_s: float = 0.0, max_items: int = 256) -> int:
        handled = 0
        wait = timeout_s
        while handled < max_items:
            try:
                msg = self._bus.recv(wait)
            except can.CanError as exc:
                raise TransportError(f"CAN receive failed: {exc}") from exc
            if msg is None:
                break
            self.handle_message(msg)
            handled += 1
            wait = 0.0
        return handled

    def _send(self, message: Message) -> None:
        can_id, data = encode(message)
        msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False, is_rx=False)
        send_logged(self._bus, msg, self._log)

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
        self._seq: dict[tuple[int, int], SequenceTracker] = {}
        self._t0_ns = self.clock.now_ns()

    def handle_bytes(self, data: bytes, t_ns: int | None = None) -> int:
        """Decode stream bytes into the node; returns the number of messages handled."""
        t = self.clock.now_ns() if t_ns is None else t_ns
        events = self._codec.decode(data)
        for event in events:
            self.counters.frames += 1
            if isinstance(event, UnknownFrameError):
                self.counters.foreign += 1
                continue
            if isinstance(event, FrameError):
                self.node.on_invalid_frame(event, t)
                continue
            tracker = self._seq.setdefault(event.src, SequenceTracker(SEQ_MODULUS))
            delta = tracker.update(event.seq)
            if isinstance(event, MavSetpoint):
                self.node.on_velocity_command(event.vx_mps, event.yaw_rate_rps, delta, True, t)
            elif isinstance(event, MavHeartbeat) and not event.from_firmware:
                self.node.on_heartbeat(event.fingerprint == MAVLINK_FINGERPRINT, t)
            elif isinstance(event, MavEStop):
                self.node.on_estop(t)
            else:
                self.counters.foreign += 1
        return len(events)

    def poll(self, timeout_s: float = 0.0, max_items: int = 256) -> int:
        handled = 0
        wait = timeout_s
        while handled < max_items:
            data = self._port.read(wait)
            if not data:
                break
            handled += self.handle_bytes(data)
            wait = 0.0
        return handled

    def _boot_ms(self, t_ns: int) -> int:
        return (t_ns - self._t0_ns) // 1_000_000

    def _send_state(self, t_ns: int, odom: Odometry, out: VelocityCommand) -> None:
        self._port.write(self._codec.encode_state(self._boot_ms(t_ns), odom))

    def _send_heartbeat(self, t_ns: int, out: VelocityCommand) -> None:
        self._port.write(self._codec.encode_firmware_heartbeat(out.mode, out.faults))

    def close(self) -> None:
        if self._own_port:
            self._port.close()
