"""Host transport over MAVLink 2: a serial device (`--mavlink /dev/ttyUSB0@921600`) or UDP."""

from __future__ import annotations

import threading
from dataclasses import dataclass

from firmware_bridge.carlike import carlike_to_velocity
from firmware_bridge.clock import Clock
from firmware_bridge.errors import BridgeError, FrameError, UnknownFrameError
from firmware_bridge.host.byte_port import BytePort, open_port
from firmware_bridge.host.streaming import HostConfig, StreamingHost
from firmware_bridge.protocol.mavlink_codec import (
    FIRMWARE_COMPONENT_ID,
    FIRMWARE_SYSTEM_ID,
    HOST_COMPONENT_ID,
    HOST_SYSTEM_ID,
    MAVLINK_FINGERPRINT,
    MavAttitude,
    MavHeartbeat,
    MavlinkCodec,
    MavPosition,
    forward_speed,
)
from firmware_bridge.protocol.messages import EStopReason, Fault, Mode
from firmware_bridge.protocol.spec import YAW_RATE_RANGE_RPS


@dataclass(frozen=True)
class MavlinkHostConfig(HostConfig):
    device: str = "udpout:127.0.0.1:14550"  # see byte_port.open_port
    system_id: int = HOST_SYSTEM_ID
    component_id: int = HOST_COMPONENT_ID
    target_system: int = FIRMWARE_SYSTEM_ID
    target_component: int = FIRMWARE_COMPONENT_ID


class MavlinkHost(StreamingHost):
    def __init__(
        self,
        device: str | BytePort | None = None,
        config: MavlinkHostConfig | None = None,
        *,
        clock: Clock | None = None,
    ) -> None:
        config = config or MavlinkHostConfig()
        super().__init__(config, clock)
        spec = config.device if device is None else device
        self._own_port = isinstance(spec, str)
        self._port = open_port(spec) if isinstance(spec, str) else spec
        self._codec = MavlinkCodec(config.system_id, config.component_id)
        self._target = (config.target_system, config.target_component)
        self._t0_ns = self.clock.now_ns()
        self._position: MavPosition | None = None
        self._attitude: MavAttitude | None = None
        self._mode_faults: tuple[Mode, Fault] | None = None  # from the newest firmware heartbeat
        self._reader = threading.Thread(target=self._read_loop, name="mavlink-host-rx", daemon=True)
        self._reader.start()
        self._start_stream()

    def _boot_ms(self) -> int:
        return (self.clock.now_ns() - self._t0_ns) // 1_000_000

    # ---- sending ------------------------------------------------------------------------------------
    def _send_command(self, speed_mps: float, steer_rad: float, drive_enable: bool) -> None:
        vx, yaw_rate = carlike_to_velocity(speed_mps, steer_rad, self.config.wheelbase_m)
        if not drive_enable:
            vx = yaw_rate = 0.0
        yaw_rate = min(max(yaw_rate, YAW_RATE_RANGE_RPS[0]), YAW_RATE_RANGE_RPS[1])
        self._port.write(self._codec.encode_setpoint(vx, yaw_rate, self._boot_ms(), self._target))

    def _send_estop(self, reason: EStopReason) -> None:
        self._port.write(self._codec.encode_estop(self._target))

    def _send_heartbeat(self) -> None:
        self._port.write(self._codec.encode_host_heartbeat())

    # ---- receiving ----------------------------------------------------------------------------------
    def _read_loop(self) -> None:
        while not self._stop_event.is_set():
            try:
                data = self._port.read(0.05)
            except BridgeError as exc:  # the port died: record it, keep trying until closed
                self._on_bad_frame(exc)
                self._stop_event.wait(0.05)
                continue
            if data:
                self.handle_bytes(data)

    def handle_bytes(self, data: bytes) -> None:
        """Decode received bytes and update the state (mode and faults come with the heartbeat)."""
        t = self.clock.now_ns()
        for event in self._codec.decode(data):
            if isinstance(event, UnknownFrameError):
                self._on_foreign_frame()
            elif isinstance(event, FrameError):
                self._on_bad_frame(event)
            elif isinstance(event, MavHeartbeat) and event.from_firmware:
                self._on_firmware_heartbeat(event.fingerprint == MAVLINK_FINGERPRINT, event.mode)
                self._mode_faults = (event.mode, event.faults)
                self._refresh(t)
            elif isinstance(event, MavPosition):
                self._position = event
            elif isinstance(event, MavAttitude):
                self._attitude = event
                self._refresh(t)
            else:
                self._on_foreign_frame()

    def _refresh(self, t_ns: int) -> None:
        pos, att = self._position, self._attitude
        if pos is None or att is None:
            return
        self._on_pose(t_ns, pos.x_m, pos.y_m, att.yaw_rad)
        if self._mode_faults is not None:
            mode, faults = self._mode_faults
            self._on_twist(t_ns, forward_speed(pos, att.yaw_rad), att.yaw_rate_rps, mode, faults)

    def _close_wire(self) -> None:
        self._reader.join()
        if self._own_port:
            self._port.close()
