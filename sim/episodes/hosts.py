"""The host end of a lockstep episode: the edge's command stream, on CAN or (serial faults) MAVLink.

A host side owns the host (`CanHost` / `MavlinkHost`, stream thread off: the episode sends on the
sim clock with `send_now`), its end of the link, and what faults do to it: the host's bus fails
sends during bus-off, `host_restart` kills edge-run (the host and its pipeline) and starts a fresh
one. `sync()` waits until the host's receive thread has taken every firmware frame that reached
it, so the lockstep loop's host sees the robot as it is now.

`CommandProxy` is the pipeline's command sink: it forwards to whichever host is alive.
"""

from __future__ import annotations

import time

import can

from firmware_bridge.errors import TransportError
from firmware_bridge.firmware.link import FirmwareCanLink, FirmwareMavlinkLink
from firmware_bridge.host.byte_port import BytePort, SerialPort, open_pty_pair
from firmware_bridge.host.can_host import CanHost, CanHostConfig
from firmware_bridge.host.can_log import CanLog
from firmware_bridge.host.mavlink_host import MavlinkHost, MavlinkHostConfig
from sim.faults.plan import FaultPlan
from sim.faults.serial import FaultyPort
from sim.faults.wire import FaultyBus
from sim.robot.sim_robot import sync_host


class CommandProxy:
    """The edge pipeline's sink: setpoints go to the live host (none while edge-run is down)."""

    def __init__(self, side) -> None:
        self.side = side

    def set_setpoint(self, speed_mps: float, steer_rad: float) -> None:
        if self.side.host is not None:
            self.side.host.set_setpoint(speed_mps, steer_rad)

    def latest_state(self):
        return self.side.host.latest_state() if self.side.host is not None else None


class CanSide:
    """One CanHost at a time on its own virtual bus; killed and restarted by the `host_restart` fault."""

    def __init__(
        self,
        channel: str,
        robot_bus: can.BusABC,
        log: CanLog | None,
        faults: FaultPlan | None,
        warm_ns: int,
        host_config: CanHostConfig,
    ) -> None:
        self.channel, self.robot_bus, self.log, self.faults, self.warm_ns = channel, robot_bus, log, faults, warm_ns
        self.host_config = host_config
        self.clock = None  # the robot's (simulated) clock, set before start()
        self.host: CanHost | None = None
        self.bus: can.BusABC | None = None
        self.done: list[CanHost] = []
        self.restarts = 0
        self._up_base = 0  # firmware frames the faulty robot bus let through before the current host started

    def firmware_link(self, node) -> FirmwareCanLink:
        return FirmwareCanLink(self.robot_bus, node, bus_clock=node.clock)

    def start(self) -> CanHost:
        bus: can.BusABC = can.Bus(interface="virtual", channel=self.channel, preserve_timestamps=True)
        if self.faults is not None and any(i.key == "busoff" for i in self.faults.wire):
            bus = FaultyBus(
                bus, self.faults.wire, self.clock, rng=self.faults.rng("host"), role="host", t0_ns=self.warm_ns
            )
        self.bus = bus
        self.host = CanHost(bus, self.host_config, clock=self.clock, log=self.log, stamp_clock=self.clock)
        if isinstance(self.robot_bus, FaultyBus):
            self._up_base = self.robot_bus.counters.sent
        return self.host

    def kill(self) -> None:
        if self.host is not None:
            self.host.close()
            self.done.append(self.host)
            self.host = None
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def update(self, ep_t_s: float) -> bool:
        """Apply `host_restart` at ep_t_s; True when a fresh host (and edge-run) has just started."""
        item = self.faults.host_restart if self.faults is not None else None
        if item is None:
            return False
        if self.host is not None and self.restarts == 0 and item.active(ep_t_s):
            self.kill()
            self.faults.count("host_kills")
        elif self.host is None and ep_t_s >= item.end_s:
            self.restarts += 1
            self.start()
            return True
        return False

    def sync(self, link, timeout_s: float = 2.0) -> None:
        if not isinstance(self.robot_bus, FaultyBus):
            sync_host(self.host, link, timeout_s)
            return
        host = self.host
        deadline = time.monotonic() + timeout_s
        while True:
            st = host.stats()
            dropped = self.bus.counters.busoff_dropped if isinstance(self.bus, FaultyBus) else 0
            taken = st.frames_received + st.bad_frames + st.foreign_frames + dropped
            if taken >= self.robot_bus.counters.sent - self._up_base:
                return
            if time.monotonic() > deadline:
                raise TransportError(
                    f"host received {st.frames_received} of {self.robot_bus.counters.sent} firmware frames"
                )
            time.sleep(0.0001)

    def all_hosts(self) -> list[CanHost]:
        return self.done + ([self.host] if self.host is not None else [])

    def close(self) -> None:
        self.kill()
        self.robot_bus.shutdown()


class CountingPort(BytePort):
    """Counts bytes written, and bytes read and already handled (a reader handles a chunk before it reads again)."""

    def __init__(self, inner: BytePort) -> None:
        self.inner = inner
        self.written = 0
        self.handled = 0
        self._last = 0

    def write(self, data: bytes) -> None:
        self.inner.write(data)
        self.written += len(data)

    def read(self, timeout_s: float) -> bytes:
        self.handled += self._last
        self._last = 0
        data = self.inner.read(timeout_s)
        self._last = len(data)
        return data

    def close(self) -> None:
        self.inner.close()


class MavSide:
    """Serial faults: MavlinkHost -> FaultyPort -> pty slave | pty master -> the firmware's MAVLink link."""

    def __init__(self, faults: FaultPlan, warm_ns: int, host_config: MavlinkHostConfig) -> None:
        self.faults, self.warm_ns, self.host_config = faults, warm_ns, host_config
        self.clock = None
        self.pty = open_pty_pair()
        self.fw_port = CountingPort(self.pty.master)
        self.faulty: FaultyPort | None = None
        self.port: CountingPort | None = None
        self.host: MavlinkHost | None = None
        self.restarts = 0

    def firmware_link(self, node) -> FirmwareMavlinkLink:
        return FirmwareMavlinkLink(self.fw_port, node)

    def start(self) -> MavlinkHost:
        self.faulty = FaultyPort(
            SerialPort(self.pty.slave_path), self.faults.serial, self.clock, rng=self.faults.rng("serial"),
            t0_ns=self.warm_ns,
        )
        self.port = CountingPort(self.faulty)
        self.host = MavlinkHost(self.port, self.host_config, clock=self.clock)
        return self.host

    def update(self, ep_t_s: float) -> bool:
        return False

    def sync(self, link=None, timeout_s: float = 2.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.port.handled + self.faulty.counters.discarded_bytes < self.fw_port.written:
            if time.monotonic() > deadline:
                raise TransportError(f"host handled {self.port.handled} of {self.fw_port.written} firmware bytes")
            time.sleep(0.0001)

    def all_hosts(self) -> list:
        return []  # nothing is logged on MAVLink (CAN logs only)

    def close(self) -> None:
        if self.host is not None:
            self.host.close()  # a host given a port does not close it
            self.host = None
        if self.port is not None:
            self.port.close()
            self.port = None
        self.pty.close()
