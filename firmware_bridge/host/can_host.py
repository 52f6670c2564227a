"""Host transport over any python-can bus (`--can virtual:ch0`, `socketcan:can0`, ...)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import can

from firmware_bridge.clock import Clock
from firmware_bridge.errors import ConfigError, FrameError, UnknownFrameError
from firmware_bridge.host.can_bus import open_bus, parse_bus_spec, send_logged
from firmware_bridge.host.can_log import CanLog
from firmware_bridge.host.streaming import HostConfig, StreamingHost
from firmware_bridge.protocol.can_codec import Message, decode_can_message, encode
from firmware_bridge.protocol.messages import (
    Command,
    EStop,
    EStopReason,
    FirmwareHeartbeat,
    HostHeartbeat,
    StatePose,
    StateTwist,
)
from firmware_bridge.protocol.spec import COMMAND_SEQ_MODULUS, FINGERPRINT, PROTOCOL_VERSION


@dataclass(frozen=True)
class CanHostConfig(HostConfig):
    bus: str = "virtual:ch0"  # see can_bus.parse_bus_spec
    bitrate: int = 0  # 0: leave the interface's own setting
    log_path: str = ""  # "": no log; the suffix picks the format (.asc .blf .log .csv)
    log_max_bytes: int = 64 << 20  # rotate log files at this size (0: never)

    def __post_init__(self) -> None:
        super().__post_init__()
        parse_bus_spec(self.bus)
        if self.bitrate < 0 or self.log_max_bytes < 0:
            raise ConfigError("CanHostConfig: bitrate and log_max_bytes must be >= 0")


class _Tap(can.Listener):
    """Forwards received frames; stopping the Notifier must not stop what it forwards to."""

    def __init__(self, callback) -> None:
        self._callback = callback

    def on_message_received(self, msg: can.Message) -> None:
        self._callback(msg)

    def stop(self) -> None:
        return None


class CanHost(StreamingHost):
    def __init__(
        self,
        bus: str | can.BusABC | None = None,
        config: CanHostConfig | None = None,
        *,
        clock: Clock | None = None,
        log: CanLog | None = None,
        stamp_clock: Clock | None = None,
    ) -> None:
        """`stamp_clock`: the clock sent frames are stamped with (msg.timestamp, seconds), and so the CAN log's
        time; None: the wall clock (time.time(), as SocketCAN stamps what it receives). The sim passes its clock."""
        config = config or CanHostConfig()
        super().__init__(config, clock)
        self._stamp_clock = stamp_clock
        spec = config.bus if bus is None else bus
        if isinstance(spec, str):
            extra = {"bitrate": config.bitrate} if config.bitrate else {}
            self._bus = open_bus(spec, **extra)
            self._own_bus = True
            self._channel = parse_bus_spec(spec).get("channel")
        else:
            self._bus, self._own_bus, self._channel = spec, False, None
        self._own_log = log is None and bool(config.log_path)
        self._log = (
            CanLog(config.log_path, max_bytes=config.log_max_bytes, clock="sim" if stamp_clock else "wall")
            if self._own_log
            else log
        )
        self._seq = {"cmd": 0, "hb": 0, "estop": 0}
        listeners: list[can.Listener] = [_Tap(self._on_message)]
        if self._log is not None:
            listeners.append(_Tap(self._log.on_message_received))
        self._notifier = can.Notifier(self._bus, listeners, timeout=0.05)
        self._start_stream()

    @property
    def log(self) -> CanLog | None:
        return self._log

    # ---- sending ------------------------------------------------------------------------------------
    def _next(self, key: str) -> int:
        seq = self._seq[key]
        self._seq[key] = (seq + 1) % COMMAND_SEQ_MODULUS
        return seq

    def _send(self, message: Message) -> None:
        can_id, data = encode(message)
        msg = can.Message(
            timestamp=time.time() if self._stamp_clock is None else self._stamp_clock.now_ns() * 1e-9,
            arbitration_id=can_id,
            data=data,
            is_extended_id=False,
            is_rx=False,
            channel=self._channel,
        )
        send_logged(self._bus, msg, self._log)

    def _send_command(self, speed_mps: float, steer_rad: float, drive_enable: bool) -> None:
        self._send(Command(speed_mps, steer_rad, self._next("cmd"), drive_enable))

    def _send_estop(self, reason: EStopReason) -> None:
        self._send(EStop(reason, self._next("estop")))

    def _send_heartbeat(self) -> None:
        self._send(HostHeartbeat(FINGERPRINT, PROTOCOL_VERSION, self._next("hb")))

    # ---- receiving (Notifier thread) ----------------------------------------------------------------
    def _on_message(self, msg: can.Message) -> None:
        t = self.clock.now_ns()
        try:
            frame = decode_can_message(msg)
        except UnknownFrameError:
            self._on_foreign_frame()
            return
        except FrameError as exc:
            self._on_bad_frame(exc)
            return
        if isinstance(frame, StatePose):
            self._on_pose(t, frame.x_m, frame.y_m, frame.yaw_rad)
        elif isinstance(frame, StateTwist):
            self._on_twist(t, frame.vx_mps, frame.yaw_rate_rps, frame.mode, frame.faults)
        elif isinstance(frame, FirmwareHeartbeat):
            compatible = frame.fingerprint == FINGERPRINT and frame.protocol_version == PROTOCOL_VERSION
            self._on_firmware_heartbeat(compatible, frame.mode)
        else:  # another host's frames
            self._on_foreign_frame()

    def _close_wire(self) -> None:
        self._notifier.stop()
        if self._own_log and self._log is not None:
            self._log.stop()
        if self._own_bus:
            self._bus.shutdown()
