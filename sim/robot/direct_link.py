"""An in-process `FirmwareLink` for benches: the host's frames arrive already decoded.

The gait bench needs the firmware node's real behaviour (arming, rate limits,
command timeout -> STOP -> STAND) but not the wire; `DirectLink` calls the
node's `on_*` inputs the way a link does after decoding, with correct
sequence deltas, and keeps the last published state instead of sending it.
The closed loop uses the CAN link instead.
"""

from __future__ import annotations

from firmware_bridge.firmware.link import FirmwareLink, LinkConfig
from firmware_bridge.firmware.node import FirmwareNode
from firmware_bridge.protocol.messages import Odometry, VelocityCommand


class DirectLink(FirmwareLink):
    def __init__(self, node: FirmwareNode, config: LinkConfig | None = None) -> None:
        super().__init__(node, config)
        self.last_state: tuple[int, Odometry, VelocityCommand] | None = None

    # host side
    def command(self, vx_mps: float, yaw_rate_rps: float, t_ns: int, drive_enable: bool = True) -> None:
        self.node.on_velocity_command(vx_mps, yaw_rate_rps, 1, drive_enable, t_ns)

    def heartbeat(self, t_ns: int) -> None:
        self.node.on_heartbeat(True, t_ns)

    # FirmwareLink
    def poll(self, timeout_s: float = 0.0, max_items: int = 256) -> int:
        return 0

    def _send_state(self, t_ns: int, odom: Odometry, out: VelocityCommand) -> None:
        self.last_state = (t_ns, odom, out)

    def _send_heartbeat(self, t_ns: int, out: VelocityCommand) -> None:
        pass

    def close(self) -> None:
        pass
