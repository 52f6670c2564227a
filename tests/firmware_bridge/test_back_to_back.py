"""Host <-> firmware over real transports: python-can virtual bus, MAVLink 2 on a pty, MAVLink 2 over UDP.

The firmware here only polls (it sends its state once, at the end), so the hosts stream without waiting to
hear it (`require_feedback=False`); the arming rule itself is tested in test_host_feedback.py."""

import math
import os
import time

import can
import pytest

from firmware_bridge.errors import FingerprintError
from firmware_bridge.firmware.link import FirmwareCanLink, FirmwareMavlinkLink
from firmware_bridge.firmware.node import FirmwareNode
from firmware_bridge.host.byte_port import UdpPort, open_pty_pair
from firmware_bridge.host.can_host import CanHost, CanHostConfig
from firmware_bridge.host.mavlink_host import MavlinkHost, MavlinkHostConfig
from firmware_bridge.protocol.can_codec import decode, encode
from firmware_bridge.protocol.messages import Command, Fault, FirmwareHeartbeat, Mode, Odometry
from firmware_bridge.protocol.spec import PROTOCOL_VERSION, quantize

N = 500
WHEELBASE_M = 0.4


def setpoint(i):
    """Distinct values inside the protocol ranges."""
    return (i % 400) * 0.005 - 1.0, ((i * 7) % 300) * 0.01 - 1.5


def wait_until(predicate, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    return False


def send_500(host, link, node, expected):
    """One command at a time: the firmware must see each, in order, with the right value."""
    for i in range(N):
        host.set_setpoint(*setpoint(i))
        host.send_now()
        deadline = time.monotonic() + 5.0
        while (node.last_command is None or node.last_command.count < i + 1) and time.monotonic() < deadline:
            link.poll(0.05)
        cmd = node.last_command
        assert cmd.count == i + 1, f"command {i} lost"
        vx, yaw = expected(i)
        assert math.isclose(cmd.vx_mps, vx, abs_tol=1e-6) and math.isclose(cmd.yaw_rate_rps, yaw, abs_tol=1e-5), i
    assert node.counters.sequence_errors == 0 and node.counters.invalid_frames == 0
    assert node.counters.accepted == N
    assert node.tick().mode == Mode.DRIVE


def check_state_and_estop(host, link, node):
    link.service(Odometry(1.25, -0.5, 0.75, 0.3, -0.2))
    assert wait_until(lambda: host.latest_state() is not None)
    state = host.latest_state()
    assert math.isclose(state.x_m, 1.25, abs_tol=0.01) and math.isclose(state.y_m, -0.5, abs_tol=0.01)
    assert math.isclose(state.yaw_rad, 0.75, abs_tol=1e-3) and math.isclose(state.vx_mps, 0.3, abs_tol=1e-3)
    assert math.isclose(state.yaw_rate_rps, -0.2, abs_tol=1e-3) and state.mode == Mode.DRIVE
    assert host.stats().firmware_compatible is True
    host.estop()
    assert wait_until(lambda: link.poll(0.01) >= 0 and node.faults & Fault.ESTOP)
    assert node.tick().vx_mps == 0.0


def can_expected(i):
    speed, steer = setpoint(i)
    vx = quantize("Command", "speed_mps", speed)
    return vx, vx * math.tan(quantize("Command", "steer_rad", steer)) / WHEELBASE_M


def mavlink_expected(i):
    speed, steer = setpoint(i)
    return speed, speed * math.tan(steer) / WHEELBASE_M


def clipped_mavlink_expected(i):
    vx, yaw = mavlink_expected(i)
    return vx, min(max(yaw, -8.0), 8.0)


def test_500_commands_over_virtual_can():
    channel = f"b2b-{os.getpid()}"
    fw_bus = can.Bus(interface="virtual", channel=channel)
    host = CanHost(f"virtual:{channel}", CanHostConfig(stream=False, require_feedback=False))
    node = FirmwareNode()
    link = FirmwareCanLink(fw_bus, node)
    try:
        send_500(host, link, node, can_expected)
        check_state_and_estop(host, link, node)
    finally:
        host.close()
        fw_bus.shutdown()


def test_500_commands_over_mavlink_on_a_pty():
    with open_pty_pair() as pty:
        host = MavlinkHost(pty.slave_path, MavlinkHostConfig(stream=False, require_feedback=False))
        node = FirmwareNode()
        link = FirmwareMavlinkLink(pty.master, node)
        try:
            send_500(host, link, node, clipped_mavlink_expected)
            check_state_and_estop(host, link, node)
        finally:
            host.close()


def test_500_commands_over_mavlink_udp_loopback():
    fw_port = UdpPort("127.0.0.1", 0, listen=True)
    host = MavlinkHost(
        f"udpout:127.0.0.1:{fw_port.local_address[1]}", MavlinkHostConfig(stream=False, require_feedback=False)
    )
    node = FirmwareNode()
    link = FirmwareMavlinkLink(fw_port, node)
    try:
        send_500(host, link, node, clipped_mavlink_expected)
        check_state_and_estop(host, link, node)
    finally:
        host.close()
        fw_port.close()


def test_stream_thread_sends_the_latest_setpoint_in_order():
    channel = f"stream-{os.getpid()}"
    fw_bus = can.Bus(interface="virtual", channel=channel)
    host = CanHost(f"virtual:{channel}", CanHostConfig(rate_hz=200.0, require_feedback=False))
    try:
        host.set_setpoint(0.25, -0.1)
        seqs = []
        deadline = time.monotonic() + 5.0
        while len(seqs) < 40 and time.monotonic() < deadline:
            msg = fw_bus.recv(0.1)
            if msg is None or msg.arbitration_id != 0x100:
                continue
            cmd = decode(msg.arbitration_id, msg.data)
            if not seqs and cmd.speed_mps == 0.0:  # streamed before set_setpoint landed
                continue
            assert (cmd.speed_mps, cmd.steer_rad, cmd.drive_enable) == (0.25, -0.1, True)
            seqs.append(cmd.seq)
        assert len(seqs) == 40
        assert all((b - a) % 16 == 1 for a, b in zip(seqs, seqs[1:], strict=False))
    finally:
        host.close()
        fw_bus.shutdown()


def test_host_refuses_to_drive_a_firmware_with_another_fingerprint():
    channel = f"fp-{os.getpid()}"
    fw_bus = can.Bus(interface="virtual", channel=channel)
    host = CanHost(f"virtual:{channel}", CanHostConfig(stream=False, require_feedback=False))
    try:
        can_id, data = encode(FirmwareHeartbeat(0x1234, PROTOCOL_VERSION, 0, Mode.STAND))
        fw_bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        with pytest.raises(FingerprintError):
            host.wait_for_firmware(5.0)
        host.set_setpoint(1.0, 0.2)
        host.send_now()
        msg = fw_bus.recv(1.0)
        while msg is not None and msg.arbitration_id != 0x100:  # skip the heartbeat
            msg = fw_bus.recv(1.0)
        assert decode(msg.arbitration_id, msg.data) == Command(0.0, 0.0, 0, False)
    finally:
        host.close()
        fw_bus.shutdown()
