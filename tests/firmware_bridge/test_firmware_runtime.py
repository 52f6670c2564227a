"""Firmware runtime: node -> gait or damped stand -> LowLevel, in simulated time."""

import os

import can
import numpy as np

from firmware_bridge.clock import SimClock
from firmware_bridge.firmware.link import FirmwareCanLink
from firmware_bridge.firmware.lowlevel import GO2_STAND_Q_RAD, LowLevel, damped_stand_lowcmd, damping_lowcmd
from firmware_bridge.firmware.node import FirmwareNode
from firmware_bridge.firmware.runtime import FirmwareRuntime
from firmware_bridge.gait.base import Gait, StandGait
from firmware_bridge.protocol.can_codec import encode
from firmware_bridge.protocol.lowlevel_structs import LowCmd, LowState, pack_lowcmd, unpack_lowcmd
from firmware_bridge.protocol.messages import Command, HostHeartbeat, Mode, Odometry, VelocityCommand
from firmware_bridge.protocol.spec import FINGERPRINT, PROTOCOL_VERSION


class BytesLowLevel(LowLevel):
    """A LowLevel that goes through the wire format, as a robot driver would."""

    def __init__(self):
        self.sent: list[LowCmd] = []
        self.tick = 0

    def send_lowcmd(self, cmd):
        self.sent.append(unpack_lowcmd(pack_lowcmd(cmd)))

    def read_lowstate(self):
        self.tick += 1
        return LowState(tick=self.tick)


class RecordingGait(Gait):
    def __init__(self):
        self.commands: list[VelocityCommand] = []

    def step(self, command, lowstate):
        self.commands.append(command)
        return damping_lowcmd(lowstate.tick)


def test_stand_builders():
    cmd = damped_stand_lowcmd(7)
    assert cmd.tick == 7 and np.all(cmd.mode[:12] == 1) and np.all(cmd.mode[12:] == 0)
    assert (
        np.array_equal(cmd.q_rad[:12], GO2_STAND_Q_RAD)
        and np.all(cmd.kp[:12] > 0)
        and np.all(cmd.kd[:12] > 0)
    )
    assert np.all(cmd.dq_radps == 0) and np.all(cmd.tau_nm == 0)
    assert np.all(damping_lowcmd().kp == 0)
    assert StandGait().step(None, LowState(tick=3)) == damped_stand_lowcmd(3)


def test_runtime_stands_until_armed_then_runs_the_gait():
    clock = SimClock()
    node = FirmwareNode(clock=clock)
    bus = can.Bus(interface="virtual", channel=f"runtime-{os.getpid()}")
    link = FirmwareCanLink(bus, node)
    lowlevel = BytesLowLevel()
    gait = RecordingGait()
    runtime = FirmwareRuntime(link, gait, lowlevel)

    def deliver(message):
        can_id, data = encode(message)
        link.handle_message(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    try:
        out = runtime.step(Odometry())
        assert out.mode == Mode.STAND and lowlevel.sent[-1] == damped_stand_lowcmd(1)
        deliver(HostHeartbeat(FINGERPRINT, PROTOCOL_VERSION, 0))
        for seq in range(1, 40):  # 50 Hz commands, 500 Hz runtime
            if seq < 30:
                deliver(Command(0.5, 0.0, seq % 16))
            for _ in range(10):
                runtime.step(Odometry())
                clock.advance(2_000_000)
        modes = [c.mode for c in gait.commands]
        assert Mode.DRIVE in modes and modes[-1] == Mode.STOP  # commands stopped: the gait steps to a halt
        assert gait.commands[-1].vx_mps == 0.0
        assert len(lowlevel.sent) == 1 + 39 * 10
    finally:
        bus.shutdown()
