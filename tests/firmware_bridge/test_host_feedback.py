"""The host's side of two findings: heartbeats that lost their rate, and a host that drove with no firmware
answering. Real python-can virtual buses and a real pty; time on a SimClock, so nothing waits on the wall."""

from __future__ import annotations

import time

import can
import numpy as np
import pytest

from firmware_bridge.clock import SimClock
from firmware_bridge.firmware.link import FirmwareCanLink
from firmware_bridge.firmware.node import FirmwareNode
from firmware_bridge.host.byte_port import open_pty_pair
from firmware_bridge.host.can_host import CanHost, CanHostConfig
from firmware_bridge.host.mavlink_host import MavlinkHost, MavlinkHostConfig
from firmware_bridge.protocol.can_codec import decode_can_message
from firmware_bridge.protocol.mavlink_codec import MavHeartbeat, MavlinkCodec
from firmware_bridge.protocol.messages import Command, Odometry
from firmware_bridge.protocol.spec import BY_TYPE

COMMAND_ID = BY_TYPE[Command].can_id
PERIOD_NS = 20_000_000
ODOM = Odometry(0.0, 0.0, 0.0, 0.0, 0.0)


def test_mavlink_heartbeats_keep_10_hz_on_a_jittery_50_hz_stream():
    """Stream steps 20 ms apart +- 0.5 ms: a heartbeat that waited for a full 100 ms since the last one
    slipped to every 6th step whenever its 5th came early (8.9 Hz was seen on a live run)."""
    rng = np.random.default_rng(0)
    clock = SimClock()
    codec = MavlinkCodec(1, 1)  # the firmware's end decodes what the host sent
    beats = 0
    with open_pty_pair() as pty:
        host = MavlinkHost(pty.slave_path, MavlinkHostConfig(stream=False, require_feedback=False), clock=clock)
        try:
            t_ns = 0
            for _ in range(500):  # 10 s of stream
                t_ns += PERIOD_NS + int(rng.uniform(-0.5e6, 0.5e6))
                clock.set(t_ns)
                host.send_now()
                while data := pty.master.read(0.0):
                    beats += sum(isinstance(e, MavHeartbeat) for e in codec.decode(data))
        finally:
            host.close()
    assert beats == pytest.approx(100, abs=1)


class Rig:
    """A CanHost and a firmware (FirmwareCanLink + FirmwareNode) on one virtual channel, on one SimClock."""

    def __init__(self, channel: str, **host_config) -> None:
        self.clock = SimClock()
        self.fw_bus = can.Bus(interface="virtual", channel=channel)
        self.tap = can.Bus(interface="virtual", channel=channel)  # what went on the wire
        self.host = CanHost(
            can.Bus(interface="virtual", channel=channel),
            CanHostConfig(stream=False, **host_config),
            clock=self.clock,
        )
        self.link = FirmwareCanLink(self.fw_bus, FirmwareNode(clock=self.clock))

    def step(self, firmware_answers: bool) -> None:
        """One 20 ms period: the host sends, then (if it answers) the firmware publishes its state."""
        self.clock.advance(PERIOD_NS)
        self.host.send_now()
        if firmware_answers:
            before = self.host.stats().frames_received
            self.link.service(ODOM, self.clock.now_ns())
            deadline = time.monotonic() + 5.0
            while self.host.stats().frames_received == before and time.monotonic() < deadline:
                time.sleep(0.0005)  # the host's receive thread takes the state frames
        else:
            self.fw_bus.recv(0.0)

    def commands(self) -> list[Command]:
        out = []
        while (msg := self.tap.recv(0.0)) is not None:
            if msg.arbitration_id == COMMAND_ID:
                out.append(decode_can_message(msg))
        return out

    def close(self) -> None:
        self.host.close()
        for bus in (self.fw_bus, self.tap):
            bus.shutdown()


def test_host_refuses_to_arm_until_the_firmware_answers_and_when_it_falls_silent():
    rig = Rig("host-feedback-test")
    try:
        rig.host.set_setpoint(0.6, 0.1)
        for _ in range(10):
            rig.step(firmware_answers=False)
        silent = rig.commands()
        assert len(silent) == 10 and not any(c.drive_enable for c in silent)
        assert all(c.speed_mps == 0.0 and c.steer_rad == 0.0 for c in silent)
        stats = rig.host.stats()
        assert stats.no_feedback_commands == 10 and stats.firmware_silent
        assert "not arming" in stats.last_error
        for _ in range(10):
            rig.host.set_setpoint(0.6, 0.1)
            rig.step(firmware_answers=True)
        heard = rig.commands()
        assert heard[0].drive_enable is False  # sent before the first state frame arrived
        assert all(c.drive_enable and c.speed_mps == pytest.approx(0.6) for c in heard[1:])
        assert not rig.host.stats().firmware_silent
        for _ in range(30):  # 0.6 s of silence: past the 0.5 s the firmware itself allows a heartbeat
            rig.host.set_setpoint(0.6, 0.1)
            rig.step(firmware_answers=False)
        late = rig.commands()
        assert all(c.drive_enable for c in late[:24]) and not any(c.drive_enable for c in late[25:])
        assert rig.host.stats().firmware_silent and rig.host.stats().no_feedback_commands >= 15
    finally:
        rig.close()


def test_without_feedback_required_the_host_streams_the_setpoint():
    rig = Rig("host-no-feedback-test", require_feedback=False)
    try:
        rig.host.set_setpoint(0.6, 0.1)
        for _ in range(5):
            rig.step(firmware_answers=False)
        commands = rig.commands()
        assert len(commands) == 5 and all(c.drive_enable and c.speed_mps == pytest.approx(0.6) for c in commands)
        assert rig.host.stats().no_feedback_commands == 0
    finally:
        rig.close()
