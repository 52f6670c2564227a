"""Issue 18, fault 2: the firmware never acts on a command older than its timeout.

Every command carries its arrival on the firmware clock (CAN: the receive timestamp; MAVLink:
time_boot_ms against the quickest recent delay); a backed-up queue is drained to the newest command,
the rest counted and never applied; the watchdog counts from arrival. Deterministic tests stamp
frames by hand on a simulated clock (a virtual bus with preserve_timestamps=True and bus_clock = the
node's clock); one test floods a real virtual bus from a thread at the bus's full rate.
"""

import itertools
import os
import threading
import time

import can
import pytest

from firmware_bridge.clock import MonotonicClock, SimClock
from firmware_bridge.firmware.command_age import DelayFloor, can_arrival_ns
from firmware_bridge.firmware.link import FirmwareCanLink, FirmwareMavlinkLink, LinkConfig
from firmware_bridge.firmware.node import FirmwareConfig, FirmwareNode
from firmware_bridge.host.can_host import CanHost, CanHostConfig
from firmware_bridge.protocol.can_codec import encode
from firmware_bridge.protocol.mavlink_codec import HOST_COMPONENT_ID, HOST_SYSTEM_ID, MavlinkCodec
from firmware_bridge.protocol.messages import Command, EStop, EStopReason, Fault, HostHeartbeat, Mode, Odometry
from firmware_bridge.protocol.spec import FINGERPRINT, PROTOCOL_VERSION

MS = 1_000_000
PERIOD_NS = 20 * MS
TIMEOUT_NS = round(FirmwareConfig().command_timeout_s * 1e9)  # 3 periods = 60 ms
BASE_NS = 10_000 * MS  # stamps start at 10 s: a timestamp of exactly 0 means "none" to python-can
_CHANNELS = itertools.count()


class StampedRig:
    """FirmwareCanLink + FirmwareNode on a SimClock; the sender stamps frames by hand on that same clock."""

    def __init__(self, config: LinkConfig | None = None) -> None:
        self.clock = SimClock(BASE_NS)
        self.node = FirmwareNode(FirmwareConfig(), self.clock)
        channel = f"age-{os.getpid()}-{next(_CHANNELS)}"
        self.fw_bus = can.Bus(interface="virtual", channel=channel)
        self.tx_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.link = FirmwareCanLink(self.fw_bus, self.node, config, bus_clock=self.clock)
        self.seq = 0

    def send(self, message, stamp_ns: int, corrupt: bool = False) -> None:
        can_id, data = encode(message)
        if corrupt:
            data = bytes([data[0] ^ 0x01]) + data[1:]
        self.tx_bus.send(can.Message(timestamp=stamp_ns * 1e-9, arbitration_id=can_id, data=data, is_extended_id=False))

    def command(self, stamp_ns: int, speed_mps: float = 0.5, enable: bool = True, seq_step: int = 1) -> None:
        self.seq = (self.seq + seq_step) % 16
        self.send(Command(speed_mps, 0.0, self.seq, enable), stamp_ns)

    def heartbeat(self, stamp_ns: int) -> None:
        self.send(HostHeartbeat(FINGERPRINT, PROTOCOL_VERSION, 0), stamp_ns)

    def period(self, stamp_age_ns: int = 0, **kw) -> object:
        """One 20 ms period: a heartbeat every 5th, one command stamped `stamp_age_ns` before now, service."""
        t = self.clock.now_ns()
        if (t - BASE_NS) // PERIOD_NS % 5 == 0:
            self.heartbeat(t)
        self.command(t - stamp_age_ns, **kw)
        out = self.link.service(Odometry(), t)
        self.clock.advance(PERIOD_NS)
        return out

    def drive(self, periods: int = 10) -> None:
        for _ in range(periods):
            out = self.period()
        assert out.mode == Mode.DRIVE

    def close(self) -> None:
        self.tx_bus.shutdown()
        self.fw_bus.shutdown()


@pytest.fixture
def rig():
    r = StampedRig()
    yield r
    r.close()


# ---- CAN: arrival from the receive timestamp -------------------------------------------------------------
def test_a_backed_up_queue_applies_only_the_newest_fresh_command(rig):
    """Commands stamped 0, 10, ..., 200 ms wait in the queue; handled at 200 ms only the newest is applied."""
    rig.heartbeat(BASE_NS + 200 * MS)
    for k in range(21):
        rig.command(BASE_NS + k * 10 * MS, speed_mps=0.01 * k)
    rig.clock.set(BASE_NS + 200 * MS)
    rig.link.poll()
    c = rig.node.counters
    cmd = rig.node.last_command
    assert c.accepted == 1 and cmd.vx_mps == pytest.approx(0.20) and cmd.age_ns == 0
    assert c.stale_commands == 15  # stamped 0 .. 140 ms: 60 ms or more old at 200 ms
    assert c.superseded_commands == 5  # 150 .. 190 ms: fresh, but a newer one was behind them
    assert rig.link.counters.stale_frames == 15  # dropped by timestamp, never decoded
    assert c.sequence_errors == 0  # neither the undecoded nor the superseded make a false gap
    rig.clock.advance(PERIOD_NS)
    rig.command(rig.clock.now_ns(), speed_mps=0.3)
    rig.link.poll()
    assert c.accepted == 2 and c.sequence_errors == 0


def test_commands_older_than_the_timeout_are_never_applied_and_never_rearm(rig):
    for _ in range(100):  # 2 s: heartbeats fresh, every command exactly at the timeout when it is handled
        out = rig.period(stamp_age_ns=TIMEOUT_NS)
        assert out.mode != Mode.DRIVE
    assert rig.node.counters.accepted == 0 and rig.node.counters.stale_commands == 100
    assert rig.node.last_command is None
    for _ in range(10):  # the same stream 10 ms younger: fresh, it arms
        out = rig.period(stamp_age_ns=TIMEOUT_NS - 10 * MS)
    assert out.mode == Mode.DRIVE and rig.node.last_command.age_ns == TIMEOUT_NS - 10 * MS


def test_a_stale_command_breaks_the_rearm_count(rig):
    rig.period()
    rig.period()  # two fresh commands: one short of re-arming
    rig.period(stamp_age_ns=TIMEOUT_NS + PERIOD_NS)  # a stale one in between
    out = rig.period()
    assert out.mode != Mode.DRIVE  # counting starts over: not 3 fresh in a row
    rig.period()
    out = rig.period()
    assert out.mode == Mode.DRIVE


def test_the_watchdog_counts_from_arrival_not_from_handling(rig):
    rig.drive()
    t = rig.clock.now_ns()
    rig.command(t - 50 * MS)  # sat 50 ms in the queue: fresh, applied, with 10 ms of life left
    rig.link.poll()
    assert rig.node.last_command.age_ns == 50 * MS
    assert rig.node.tick(t + 10 * MS - 1).mode == Mode.DRIVE
    out = rig.node.tick(t + 10 * MS)
    assert (out.mode, out.vx_mps) == (Mode.STOP, 0.0) and out.faults & Fault.COMMAND_TIMEOUT


def test_superseded_commands_keep_the_sequence_check(rig):
    rig.drive()
    t = rig.clock.now_ns()
    c = rig.node.counters
    errors = c.sequence_errors
    rig.command(t - 8 * MS)
    rig.command(t - 6 * MS, seq_step=2)  # one counter lost on the wire: a real gap, superseded or not
    rig.command(t - 4 * MS)
    rig.command(t - 2 * MS, speed_mps=0.7)
    rig.link.poll()
    assert c.sequence_errors == errors + 1
    assert rig.node.last_command.vx_mps == pytest.approx(0.7)
    assert rig.node.tick(t).mode == Mode.DRIVE  # one gap is not a streak


def test_a_superseded_stop_still_stops(rig):
    rig.drive()
    t = rig.clock.now_ns()
    rig.command(t - 4 * MS, enable=False)
    rig.command(t - 2 * MS)
    rig.link.poll()
    assert rig.node.tick(t).mode == Mode.STOP


@pytest.mark.parametrize("corrupt", [False, True])
def test_an_old_or_corrupted_estop_frame_stops_even_behind_a_flood(corrupt):
    rig = StampedRig(LinkConfig(max_frames_per_poll=4096))
    try:
        rig.drive()
        t = rig.clock.now_ns()
        for k in range(600):  # far past the decode budget of one poll
            rig.command(t - 5 * MS + k * 1000)
        rig.send(EStop(EStopReason.OPERATOR, 0), t - 5 * TIMEOUT_NS, corrupt=corrupt)  # old, maybe corrupted
        rig.command(t)
        rig.link.poll(max_items=16)
        out = rig.node.tick(t)
        assert (out.mode, out.vx_mps) == (Mode.STOP, 0.0) and out.faults & Fault.ESTOP
    finally:
        rig.close()


def test_the_work_of_one_poll_is_bounded_and_it_still_lands_on_the_newest_command(rig):
    rig.drive()
    t = rig.clock.now_ns()
    foreign = can.Message(timestamp=t * 1e-9, arbitration_id=0x7F0, data=bytes(8), is_extended_id=False)
    for _ in range(3000):
        rig.tx_bus.send(foreign)
    rig.link.poll()
    assert rig.link.counters.foreign == rig.link.config.max_frames_per_poll  # the rest waits a period
    rig.link.poll()
    rig.link.poll()
    assert rig.link.counters.foreign == 3000
    c = rig.node.counters
    applied, errors = c.accepted, c.sequence_errors
    for k in range(700):  # fresh commands, more than one poll decodes
        rig.command(t - 7 * MS + k * 10_000, speed_mps=0.001 * (k % 1000))
    rig.link.poll()
    assert c.accepted == applied + 1 and rig.node.last_command.vx_mps == pytest.approx(0.699)
    assert c.superseded_commands >= 699 and c.sequence_errors == errors  # the skipped run: no false gap


def test_the_default_bus_clock_is_the_system_clock():
    """Without bus_clock the timestamp is read as system time (SocketCAN, a plain virtual bus), whatever the
    firmware's own clock: a frame stamped 1 s ago is stale, one stamped in the future counts as just arrived."""
    clock = SimClock(BASE_NS)
    node = FirmwareNode(FirmwareConfig(), clock)
    channel = f"age-wall-{os.getpid()}-{next(_CHANNELS)}"
    fw_bus = can.Bus(interface="virtual", channel=channel)
    tx_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    link = FirmwareCanLink(fw_bus, node)
    try:
        for seq, stamp_s in enumerate((time.time() - 1.0, time.time() + 10.0, 0.0)):
            can_id, data = encode(Command(0.5, 0.0, seq))
            tx_bus.send(can.Message(timestamp=stamp_s, arbitration_id=can_id, data=data, is_extended_id=False))
            link.poll()
        assert node.counters.stale_commands == 1 and node.counters.accepted == 2
        assert node.last_command.age_ns == 0  # no timestamp: arrived when handled
    finally:
        tx_bus.shutdown()
        fw_bus.shutdown()


def test_can_arrival_rule():
    assert can_arrival_ns(0.0, 123) is None and can_arrival_ns(None, 123) is None
    assert can_arrival_ns(2.5, -1_000_000_000) == 1_500_000_000


@pytest.mark.slow
def test_flood_at_full_rate_never_applies_a_command_older_than_three_periods():
    """A host thread floods the virtual bus as fast as it can (valid commands through CanHost.send_now, and
    foreign frames); the firmware is serviced every 20 ms on the real clock. The age of every command it
    applied is below the timeout (the node's own rule), and the ones it drained past are counted."""
    channel = f"age-flood-{os.getpid()}-{next(_CHANNELS)}"
    fw_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel)
    host = CanHost(host_bus, CanHostConfig(stream=False))
    node = FirmwareNode(FirmwareConfig(), MonotonicClock())
    link = FirmwareCanLink(fw_bus, node)
    foreign = can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False)
    stop = threading.Event()
    sent = [0]

    def flood() -> None:
        while not stop.is_set():
            host.set_setpoint(0.5, 0.0)
            host.send_now()
            host_bus.send(foreign)
            sent[0] += 2

    ages_ns, applied_per_period = [], []
    thread = threading.Thread(target=flood, name="flood", daemon=True)
    thread.start()
    try:
        seen = 0
        next_s = time.perf_counter()
        for _ in range(150):  # 3 s
            before = node.counters.accepted
            link.service(Odometry())
            applied_per_period.append(node.counters.accepted - before)
            cmd = node.last_command
            if cmd is not None and cmd.count != seen:
                seen = cmd.count
                ages_ns.append(cmd.age_ns)
            next_s += 0.02
            time.sleep(max(next_s - time.perf_counter(), 0.0))
    finally:
        stop.set()
        thread.join(10.0)
        host.close()
        host_bus.shutdown()
        fw_bus.shutdown()
    c = node.counters
    assert sent[0] > 150 * 40  # a flood: far beyond the 50 Hz stream (generous for a loaded machine)
    assert ages_ns and max(ages_ns) < TIMEOUT_NS  # <= 3 periods, by the node's rule, however loaded the box
    assert max(applied_per_period) == 1  # one command per period: drained to the newest
    assert c.stale_commands + c.superseded_commands > 0
    assert c.accepted == len(ages_ns)


# ---- MAVLink: extra delay from time_boot_ms ---------------------------------------------------------------
def test_delay_floor_extra_delay_restart_and_forgetting():
    floor = DelayFloor(4000 * MS)
    assert floor.extra_ns(BASE_NS, 0) == 0  # the first one sets the floor
    assert floor.extra_ns(BASE_NS + 20 * MS, 20) == 0
    assert floor.extra_ns(BASE_NS + 140 * MS, 40) == 100 * MS  # 100 ms slower than the quickest
    assert floor.extra_ns(BASE_NS + 141 * MS, 140) == 1 * MS
    assert floor.extra_ns(BASE_NS + 200 * MS, 5) == 0 and floor.resets == 1  # time_boot_ms went back: restart
    # a floor set long ago is forgotten: a path that became 30 ms slower is the new normal after a window
    for k in range(1, 500):
        t = BASE_NS + 200 * MS + k * 20 * MS
        extra = floor.extra_ns(t + 30 * MS, 5 + k * 20)
    assert extra == 0


class MavRig:
    def __init__(self) -> None:
        self.clock = SimClock(BASE_NS)
        self.node = FirmwareNode(FirmwareConfig(), self.clock)

        class _Silent:
            def write(self, data: bytes) -> None:
                return None

            def read(self, timeout_s: float) -> bytes:
                return b""

            def close(self) -> None:
                return None

        self.link = FirmwareMavlinkLink(_Silent(), self.node)
        self.host = MavlinkCodec(HOST_SYSTEM_ID, HOST_COMPONENT_ID)

    def setpoint(self, boot_ms: int, vx_mps: float = 0.5) -> bytes:
        return self.host.encode_setpoint(vx_mps, 0.0, boot_ms)

    def period(self, k: int, boot_ms: int, vx_mps: float = 0.5, late_ms: int = 0) -> None:
        """Host period k (its boot clock reads `boot_ms`), read by the firmware `late_ms` after it was sent."""
        self.clock.set(BASE_NS + k * PERIOD_NS + late_ms * MS)
        data = self.host.encode_host_heartbeat() if k % 5 == 0 else b""
        self.link.handle_bytes(data + self.setpoint(boot_ms, vx_mps))
        self.node.tick()


def test_mavlink_commands_late_by_more_than_the_timeout_are_not_applied():
    rig = MavRig()
    for k in range(20):  # host booted 3 s before the firmware: its clock reads 3000 + 20 k ms
        rig.period(k, 3000 + 20 * k)
    c = rig.node.counters
    assert c.accepted == 20 and rig.node.mode == Mode.DRIVE
    rig.period(20, 3000 + 20 * 20, late_ms=70)  # 70 ms in some queue on the way
    assert c.accepted == 20 and c.stale_commands == 1
    rig.period(21, 3000 + 20 * 21, late_ms=50)  # read at the same instant: 50 ms late, applied, aged 50 ms
    assert c.accepted == 21 and rig.node.last_command.age_ns == 50 * MS
    # a backlog read in one go: only the newest is applied, the others are superseded
    rig.clock.set(BASE_NS + 25 * PERIOD_NS)
    rig.link.handle_bytes(b"".join(rig.setpoint(3000 + 20 * 22 + 20 * i, 0.1 * i) for i in range(4)))
    assert c.accepted == 22 and rig.node.last_command.vx_mps == pytest.approx(0.3)
    assert rig.node.last_command.age_ns == 0
    assert c.superseded_commands == 3 and c.sequence_errors == 0 and c.stale_commands == 1


def test_mavlink_host_restart_and_clock_drift_are_not_read_as_delay():
    rig = MavRig()
    for k in range(50):
        rig.period(k, 500_000 + 20 * k)  # a host up for 500 s
    # restarted: boot clock from 0 (its first commands would look 500 s late against the old floor) and
    # MAVLink sequence from 0 (the sequence check refuses those until the counter passes the old one)
    rig.host = MavlinkCodec(HOST_SYSTEM_ID, HOST_COMPONENT_ID)
    c = rig.node.counters
    before = c.accepted
    for k in range(50, 3050):  # 60 s on a host clock 0.5 % slow: 300 ms of drift, forgotten as it builds
        rig.period(k, round((k - 50) * 20 * 0.995))
    assert rig.link.delay_floor((HOST_SYSTEM_ID, HOST_COMPONENT_ID)).resets == 1
    assert c.stale_commands == 0 and c.accepted > before + 2900
    assert rig.node.mode == Mode.DRIVE and rig.node.last_command.age_ns < 25 * MS
