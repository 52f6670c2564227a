"""ProcessHost: the command stream in its own process, on real python-can buses and a real CAN log.

The receiver (the real firmware node) runs beside the stream in the child (`receiver_probe`), since a
python-can virtual bus only reaches its own process.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from firmware_bridge.errors import ConfigError, RangeError, TransportError
from firmware_bridge.host.can_host import CanHost, CanHostConfig
from firmware_bridge.host.process_host import ProcessHost
from firmware_bridge.host.stream_check import CommandReceiver, max_gap_periods
from firmware_bridge.protocol.can_codec import decode_can_message
from firmware_bridge.protocol.messages import Command, EStop, EStopReason
from firmware_bridge.protocol.spec import BY_TYPE

ROOT = Path(__file__).resolve().parents[2]
PROBE = "firmware_bridge.host.stream_check:receiver_probe"
RATE_HZ = 50.0


def hold_the_gil(seconds: float) -> tuple[int, int]:
    """One C call that keeps this interpreter's GIL for about `seconds`: (start, end) monotonic ns."""
    n = 2_000_000
    t = time.perf_counter()
    sum(range(n))
    per_item = (time.perf_counter() - t) / n
    t0 = time.monotonic_ns()
    sum(range(int(seconds / max(per_item, 1e-10))))
    return t0, time.monotonic_ns()


def in_window(report: dict, t0: int, t1: int) -> int:
    """Commands that arrived inside the middle 80 % of [t0, t1] (the GIL changes hands at the edges)."""
    a = report["arrivals_ns"]
    margin = 0.1 * (t1 - t0)
    return int(np.count_nonzero((a > t0 + margin) & (a < t1 - margin)))


def test_setpoints_reach_the_firmware_and_stats_come_back(tmp_path):
    host = ProcessHost(can="virtual:hp-basic", config={"rate_hz": RATE_HZ}, probe=PROBE)
    host.wait_ready(10.0)
    host.set_setpoint(0.5, 0.1)
    time.sleep(0.4)
    stats = host.stats()
    host.estop(EStopReason.OPERATOR)
    time.sleep(0.1)
    host.close()
    report = host.probe_report
    assert stats.commands_sent >= 5 and stats.heartbeats_sent >= 1
    assert host.priority.startswith(("SCHED_RR", "nice", "default"))
    # the probe's bus opens just after the host's stream starts: it may miss the very first command
    assert report["speeds_mps"].size >= stats.commands_sent - 1
    assert np.any(np.isclose(report["speeds_mps"], 0.5, atol=0.01))
    assert report["estops"] >= 1
    with pytest.raises(TransportError, match="closed"):
        host.set_setpoint(0.1, 0.0)


def test_the_stream_keeps_its_rate_while_the_parent_holds_its_gil():
    """The reason for the process: an in-process stream thread stops while its GIL is held."""
    host = ProcessHost(can="virtual:hp-gil", config={"rate_hz": RATE_HZ}, probe=PROBE)
    host.wait_ready(10.0)
    host.set_setpoint(0.3, 0.0)
    time.sleep(0.2)
    t0, t1 = hold_the_gil(0.6)
    time.sleep(0.1)
    host.close()
    expected = (t1 - t0) * 0.8 * 1e-9 * RATE_HZ
    assert in_window(host.probe_report, t0, t1) >= 0.5 * expected

    # the same with the stream thread in this process: nothing is sent while the GIL is held
    buses = [can.Bus(interface="virtual", channel="hp-gil-thread") for _ in range(2)]
    receiver = CommandReceiver(buses[1])
    thread_host = CanHost(buses[0], CanHostConfig(stream=True, rate_hz=RATE_HZ))
    thread_host.set_setpoint(0.3, 0.0)
    time.sleep(0.2)
    u0, u1 = hold_the_gil(0.6)
    time.sleep(0.1)
    thread_host.close()
    report = receiver.stop()
    for bus in buses:
        bus.shutdown()
    assert in_window(report, u0, u1) <= 1
    assert max_gap_periods(report, 1.0 / RATE_HZ) > 0.5 * (u1 - u0) * 1e-9 * RATE_HZ


def test_bad_setpoints_and_bad_wires_are_refused_with_the_reason():
    with pytest.raises(ConfigError, match="exactly one"):
        ProcessHost()
    with pytest.raises(ConfigError, match="unknown key"):
        ProcessHost(can="virtual:x", config={"rate_hzz": 50.0})
    host = ProcessHost(can="socketcan:sgnav-no-such-if")  # no SocketCAN here: the child cannot open it
    with pytest.raises(TransportError, match="sgnav-no-such-if"):
        host.wait_ready(10.0)
    host.close()
    ok = ProcessHost(can="virtual:hp-range")
    ok.wait_ready(10.0)
    with pytest.raises(RangeError, match="speed_mps"):
        ok.set_setpoint(float("nan"), 0.0)
    ok.close()


def test_a_killed_parent_leaves_a_stopped_robot_and_a_readable_log(tmp_path):
    """SIGKILL of the process that owns the stream: the child streams zero, sends EStop, closes the log."""
    log = tmp_path / "can.blf"
    code = (
        "import os, signal, sys, time\n"
        "from firmware_bridge.host.process_host import ProcessHost\n"
        # no firmware on this bus: stream without waiting to hear one, to see the child's own stop
        f"h = ProcessHost(can='virtual:hp-kill', config={{'log_path': {str(log)!r}, 'require_feedback': False}})\n"
        "h.wait_ready(10.0)\n"
        "h.set_setpoint(0.6, 0.0)\n"
        "time.sleep(0.5)\n"
        "print(h.child_pid, flush=True)\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    res = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == -signal.SIGKILL, res.stderr
    child = int(res.stdout.split()[0])
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and Path(f"/proc/{child}").exists():
        time.sleep(0.05)
    assert not Path(f"/proc/{child}").exists(), "the stream process outlived its parent"
    frames = [decode_can_message(m) for m in can.LogReader(str(log))]
    commands = [f for f in frames if isinstance(f, Command)]
    assert any(c.speed_mps == pytest.approx(0.6, abs=0.01) for c in commands)  # it drove
    last_drive = max(i for i, f in enumerate(frames) if isinstance(f, Command) and f.speed_mps > 0)
    after = frames[last_drive + 1 :]
    assert any(isinstance(f, Command) and f.speed_mps == 0.0 for f in after)  # then zero speed
    assert isinstance(frames[-1], EStop) and frames[-1].reason == EStopReason.HOST_FAULT  # and an EStop last
    assert BY_TYPE[EStop].can_id in {m.arbitration_id for m in can.LogReader(str(log))}


def test_over_mavlink_udp_loopback_with_the_firmware_in_this_process():
    """The wire leaves the child for real: MAVLink 2 over UDP 127.0.0.1 to a firmware link polled here."""
    from firmware_bridge.firmware.link import FirmwareMavlinkLink
    from firmware_bridge.firmware.node import FirmwareNode
    from firmware_bridge.host.byte_port import UdpPort
    from firmware_bridge.protocol.messages import Mode, Odometry

    fw_port = UdpPort("127.0.0.1", 0, listen=True)
    node = FirmwareNode()
    link = FirmwareMavlinkLink(fw_port, node)
    host = ProcessHost(mavlink=f"udpout:127.0.0.1:{fw_port.local_address[1]}")
    try:
        host.wait_ready(10.0)
        deadline = time.monotonic() + 10.0
        drove = 0.0
        while time.monotonic() < deadline:
            host.set_setpoint(0.4, 0.0)  # a planner refreshes it (an older one is streamed as zero)
            out = link.service(Odometry(x_m=1.5, vx_mps=0.4))  # the firmware's loop, here at ~500 Hz
            if out.mode == Mode.DRIVE:
                drove = max(drove, out.vx_mps)
            if node.counters.accepted > 10 and host.latest_state() is not None and drove > 0.39:
                break
            time.sleep(0.002)
        state, stats = host.latest_state(), host.stats()
    finally:
        host.close()
        fw_port.close()
    assert node.counters.accepted > 10 and drove == pytest.approx(0.4, abs=0.01)
    assert stats.firmware_compatible is True and stats.firmware_mode is not None
    assert state is not None and state.x_m == pytest.approx(1.5, abs=0.05)
