"""Issue 18, fault 1: the firmware's control loop never blocks on output.

A host that keeps sending commands but stops reading telemetry must cost telemetry (dropped and
counted), never the firmware loop: over a pty the writes go into a bounded queue of whole
messages; over CAN the firmware sends with timeout 0 and a full TX queue drops the frame.
Simulated time throughout; real time only as a join timeout so a regression fails instead of hanging.
"""

import itertools
import os
import select
import threading

import can
import pytest

from firmware_bridge.clock import SimClock
from firmware_bridge.errors import FrameError
from firmware_bridge.firmware.link import FirmwareCanLink, FirmwareMavlinkLink
from firmware_bridge.firmware.node import FirmwareNode
from firmware_bridge.host.byte_port import FdPort, SerialPort, open_pty_pair
from firmware_bridge.protocol.can_codec import encode
from firmware_bridge.protocol.mavlink_codec import (
    HOST_COMPONENT_ID,
    HOST_SYSTEM_ID,
    MavAttitude,
    MavHeartbeat,
    MavlinkCodec,
    MavPosition,
)
from firmware_bridge.protocol.messages import Command, HostHeartbeat, Mode, Odometry
from firmware_bridge.protocol.spec import FINGERPRINT, PROTOCOL_VERSION

PERIOD_NS = 20_000_000
CAN_PERIODS = 500
PERIODS = 2500  # 50 s of telemetry, ~200 kB: many times what a pty buffers (~20 kB before the old write blocked)
_CHANNELS = itertools.count()


def _drain(fd: int) -> bytes:
    """Everything readable on `fd` now."""
    os.set_blocking(fd, False)  # a SerialPort already is; made sure of here so a regression cannot hang the drain
    chunks = []
    while True:
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            break
        if not chunk:
            break
        chunks.append(chunk)
    return b"".join(chunks)


def _without_blocking(work, reader_fd: int, timeout_s: float = 60.0) -> None:
    """Run `work` in a thread; fail (instead of hanging the suite) if it blocks on the unread pty.

    A blocked writer is released by reading `reader_fd` empty until it finishes."""
    thread = threading.Thread(target=work, daemon=True)
    thread.start()
    thread.join(timeout_s)
    blocked = thread.is_alive()
    while thread.is_alive():
        _drain(reader_fd)
        thread.join(0.1)
    assert not blocked, "a write blocked on a peer that does not read"


def _read_until_quiet(fd: int, port: FdPort, rounds: int = 5, wait_s: float = 0.05) -> bytes:
    """Read `fd` (flushing `port` in between) until the port's queue is empty and `rounds` waits saw nothing."""
    data, quiet = b"", 0
    while quiet < rounds:
        port.flush()
        ready, _, _ = select.select([fd], [], [], wait_s)
        chunk = _drain(fd) if ready else b""
        data += chunk
        quiet = 0 if chunk or port.tx.queued_bytes else quiet + 1
    return data


def test_firmware_loop_keeps_its_period_when_the_host_stops_reading_telemetry():
    clock = SimClock()
    node = FirmwareNode(clock=clock)
    codec = MavlinkCodec(HOST_SYSTEM_ID, HOST_COMPONENT_ID)
    with open_pty_pair() as pty:
        host = SerialPort(pty.slave_path)  # the host end: it writes, it never reads
        link = FirmwareMavlinkLink(pty.master, node)
        record = {"periods": 0, "modes": [], "accepted": []}

        def firmware_loop() -> None:
            for k in range(PERIODS):
                t = k * PERIOD_NS
                clock.set(t)
                if k % 5 == 0:
                    host.write(codec.encode_host_heartbeat())
                host.write(codec.encode_setpoint(0.8, 0.0, t // 1_000_000))
                # the pty hands the bytes over a moment later: take this period's command before its tick
                for _ in range(500):
                    if node.counters.accepted > k:
                        break
                    link.poll(0.01)
                out = link.service(Odometry(x_m=0.016 * k, vx_mps=0.8), t)
                record["modes"].append(out.mode)
                record["accepted"].append(node.counters.accepted)
                record["periods"] += 1

        thread = threading.Thread(target=firmware_loop, name="firmware-loop", daemon=True)
        thread.start()
        thread.join(60.0)
        blocked = thread.is_alive()
        blocked_in = record["periods"]
        if blocked:  # the old blocking write: let it go so the pty can close
            while thread.is_alive():
                _drain(host.fd)
                thread.join(0.1)
        try:
            assert not blocked, f"the firmware loop blocked in period {blocked_in} of {PERIODS}"
            assert record["periods"] == PERIODS
            first_drive = record["modes"].index(Mode.DRIVE)
            assert first_drive < 10
            assert all(m == Mode.DRIVE for m in record["modes"][first_drive:])  # the watchdog never tripped
            accepted = record["accepted"]
            assert all(b == a + 1 for a, b in zip(accepted[first_drive:], accepted[first_drive + 1 :], strict=False))
            assert node.last_command.vx_mps == pytest.approx(0.8) and node.counters.sequence_errors == 0
            # telemetry the host did not read was dropped and counted, on the port and on the link
            assert link.counters.telemetry_dropped > 0
            assert pty.master.tx.dropped_units == link.counters.telemetry_dropped
            assert pty.master.tx.queued_bytes <= pty.master._queue.max_bytes
            assert link.counters.states_sent == PERIODS and link.counters.transport_errors == 0
        finally:
            host.close()


def test_what_the_host_reads_after_a_stall_is_whole_messages():
    """Drops are whole units: the bytes that do arrive parse as MAVLink with no bad packet."""
    clock = SimClock()
    node = FirmwareNode(clock=clock)
    with open_pty_pair() as pty:
        host = SerialPort(pty.slave_path)
        link = FirmwareMavlinkLink(pty.master, node)
        try:

            def stall() -> None:
                for k in range(1500):  # the host reads nothing for 30 s
                    t = k * PERIOD_NS
                    clock.set(t)
                    link.service(Odometry(x_m=0.001 * k, vx_mps=0.5), t)

            _without_blocking(stall, host.fd)
            assert link.counters.telemetry_dropped > 0
            data = b""
            for k in range(1500, 1600):  # it reads again: the firmware's queue drains behind the pty's buffer
                data += _read_until_quiet(host.fd, pty.master, rounds=1, wait_s=0.002)
                t = k * PERIOD_NS
                clock.set(t)
                link.service(Odometry(x_m=0.001 * k, vx_mps=0.5), t)
            data += _read_until_quiet(host.fd, pty.master)
            events = MavlinkCodec(HOST_SYSTEM_ID, HOST_COMPONENT_ID).decode(data)
            assert not [e for e in events if isinstance(e, FrameError)]
            kinds = {type(e) for e in events}
            assert {MavPosition, MavAttitude, MavHeartbeat} <= kinds
            # the newest telemetry got through after the stall
            newest_x = max(e.x_m for e in events if isinstance(e, MavPosition))
            assert newest_x > 0.001 * 1550
            assert pty.master.tx.queued_bytes == 0
        finally:
            host.close()


def test_a_port_never_splices_a_partial_message_with_another():
    """Fill a real pty, then write units of distinct bytes: the reader sees each unit whole or not at all."""
    with open_pty_pair() as pty:
        reader = SerialPort(pty.slave_path)
        port: FdPort = pty.master
        try:
            sent = [bytes([k % 251]) * (37 + k % 23) for k in range(4000)]  # ~190 kB, nobody reading

            def write_all() -> None:
                for unit in sent:
                    port.write(unit)

            _without_blocking(write_all, reader.fd)
            assert port.tx.dropped_units > 0
            got = _read_until_quiet(reader.fd, port)
            # consecutive units differ in their byte, so the stream splits into runs: each run must be one
            # whole unit, in order, some missing (a partial unit would be a run of the wrong length)
            runs, i = [], 0
            while i < len(got):
                j = i
                while j < len(got) and got[j] == got[i]:
                    j += 1
                runs.append(got[i:j])
                i = j
            k = 0
            for run in runs:
                while k < len(sent) and sent[k] != run:
                    k += 1
                assert k < len(sent), f"a run of {len(run)} x {run[0]} is not a whole unit"
                k += 1
            assert len(runs) > 100
            assert port.tx.sent_bytes == len(got)
        finally:
            reader.close()


def test_can_telemetry_is_dropped_not_waited_for_when_the_tx_queue_is_full():
    """A receiver that never reads, with a 1-frame queue: the firmware's sends fail at once and are counted."""
    clock = SimClock()
    node = FirmwareNode(clock=clock)
    channel = f"nonblocking-{os.getpid()}-{next(_CHANNELS)}"
    fw_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel, rx_queue_size=1)  # never read
    link = FirmwareCanLink(fw_bus, node)
    done = threading.Event()
    outs = []

    def firmware_loop() -> None:
        for k in range(CAN_PERIODS):
            t = k * PERIOD_NS
            clock.set(t)
            for message in ([HostHeartbeat(FINGERPRINT, PROTOCOL_VERSION, k % 16)] if k % 5 == 0 else []) + [
                Command(0.5, 0.0, k % 16)
            ]:
                can_id, data = encode(message)
                link.handle_message(can.Message(arbitration_id=can_id, data=data, is_extended_id=False), t)
            outs.append(link.service(Odometry(), t))
        done.set()

    thread = threading.Thread(target=firmware_loop, daemon=True)
    try:
        thread.start()
        # generous: waiting the old 0.1 s send timeout once a period, these periods took 50 s
        assert done.wait(20.0), f"the firmware loop waited on the bus ({len(outs)} of {CAN_PERIODS} periods)"
        assert link.counters.telemetry_dropped > 0
        assert "CAN send failed" in link.counters.last_error
        assert outs[-1].mode == Mode.DRIVE and node.counters.accepted == CAN_PERIODS
    finally:
        thread.join(120.0)
        host_bus.shutdown()
        fw_bus.shutdown()
