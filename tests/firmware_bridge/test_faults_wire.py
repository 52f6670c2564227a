"""Each wire fault against the real firmware node and host: CAN over python-can's virtual bus, MAVLink over a pty.

The contract checked here: commands missing or untrustworthy -> zero velocity within the command
timeout (3 periods, seen at the first 2 ms tick after it); drive again only after the hold time and
fresh valid commands; every frame the host sent or received is in its CAN log; a corrupted frame is
never applied.
"""

import itertools
import os
import time

import can
import pytest

from firmware_bridge.clock import SimClock, s_to_ns
from firmware_bridge.errors import BridgeError, TransportError
from firmware_bridge.firmware.link import FirmwareCanLink, FirmwareMavlinkLink
from firmware_bridge.firmware.node import FirmwareConfig, FirmwareNode
from firmware_bridge.host.byte_port import SerialPort, open_pty_pair
from firmware_bridge.host.can_host import CanHost, CanHostConfig
from firmware_bridge.host.can_log import CanLog
from firmware_bridge.host.mavlink_host import MavlinkHost, MavlinkHostConfig
from firmware_bridge.protocol.can_codec import decode, decode_can_message, encode
from firmware_bridge.protocol.messages import (
    Command,
    FirmwareHeartbeat,
    HostHeartbeat,
    Mode,
    Odometry,
    StatePose,
    StateTwist,
)
from firmware_bridge.protocol.spec import BY_TYPE
from sim.faults.clock import JumpClock, StopMonitor
from sim.faults.plan import FaultPlan
from sim.faults.serial import FaultyPort
from sim.faults.spec import parse_fault_spec
from sim.faults.wire import FaultyBus

TICK_NS = s_to_ns(0.002)
PERIOD_S = FirmwareConfig().command_period_s
LIMIT_PERIODS = FirmwareConfig().command_timeout_periods + 0.002 / PERIOD_S + 1e-6
_CHANNELS = itertools.count()


class CanRig:
    """Host -> (faulty) virtual bus -> FirmwareCanLink -> FirmwareNode, stepped in simulated time."""

    def __init__(self, spec: str, seed: int = 0, log_path=None, node_clock=None) -> None:
        self.clock = SimClock()
        channel = f"faults-wire-{os.getpid()}-{next(_CHANNELS)}"
        plan = FaultPlan(parse_fault_spec(spec), seed)
        # frames stamped on the sim clock by their sender, kept by the buses: a delayed frame is as old as it is
        self.bus = FaultyBus(
            can.Bus(interface="virtual", channel=channel, preserve_timestamps=True),
            plan.wire,
            self.clock,
            rng=plan.rng("w"),
        )
        self.host_bus = FaultyBus(
            can.Bus(interface="virtual", channel=channel, preserve_timestamps=True),
            plan.wire,
            self.clock,
            rng=plan.rng("h"),
            role="host",
        )
        self.log = CanLog(log_path, clock="sim") if log_path is not None else None
        # the firmware's failsafe is under test here: the host streams without waiting to hear the firmware
        # (its receive thread is not synchronised with this loop; the arming rule is in test_host_feedback.py)
        self.host = CanHost(
            self.host_bus,
            CanHostConfig(stream=False, require_feedback=False),
            clock=self.clock,
            log=self.log,
            stamp_clock=self.clock,
        )
        self.node_clock = node_clock(self.clock) if node_clock else self.clock
        self.node = FirmwareNode(FirmwareConfig(), self.node_clock)
        self.link = FirmwareCanLink(self.bus, self.node, bus_clock=self.clock)
        self.monitor = StopMonitor(PERIOD_S)
        self.ticks: list[tuple[int, object, int]] = []  # (t_ns, VelocityCommand, accepted so far)
        self.send_errors = 0

    def run(self, seconds: float, speed_mps: float = 0.5, host: CanHost | None = None, silent: bool = False) -> None:
        host = host or self.host
        for _ in range(int(round(seconds / 0.002))):
            t = self.clock.now_ns()
            if not silent and (t // TICK_NS) % 10 == 0:
                host.set_setpoint(speed_mps, 0.05)
                try:
                    host.send_now()
                except BridgeError:  # what the host's stream thread does with a failed send
                    self.send_errors += 1
            out = self.link.service(Odometry(), self.node_clock.now_ns())
            self.monitor.on_tick(t, self.node, out)
            self.ticks.append((t, out, self.node.counters.accepted))
            self.clock.advance(TICK_NS)

    def first(self, pred, after_s: float = 0.0):
        for t, out, acc in self.ticks:
            if t >= s_to_ns(after_s) and pred(out):
                return t, out, acc
        return None

    def last_accept_before(self, t_ns: int) -> int:
        """True time of the tick at which the node last accepted a command before t_ns."""
        last, prev = None, -1
        for t, _, acc in self.ticks:
            if t >= t_ns:
                break
            if acc != prev:
                last, prev = t, acc
        return last

    def close(self) -> None:
        self.host.close()
        self.host_bus.shutdown()
        self.bus.shutdown()
        if self.log is not None:
            self.log.stop()


def _driving(out) -> bool:
    return out.mode == Mode.DRIVE


def test_bus_off_stops_within_three_periods_and_resumes_only_on_fresh_commands():
    rig = CanRig("busoff@1s+0.5s")
    try:
        rig.run(3.0)
    finally:
        rig.close()
    assert rig.first(_driving) is not None and rig.first(_driving)[0] < s_to_ns(1.0)  # armed before the fault
    t_stop, out, _ = rig.first(lambda o: not _driving(o), after_s=0.5)
    assert out.vx_mps == 0.0 and out.yaw_rate_rps == 0.0
    assert (t_stop - rig.last_accept_before(t_stop)) * 1e-9 / PERIOD_S <= LIMIT_PERIODS
    assert s_to_ns(1.0) <= t_stop <= s_to_ns(1.0 + 3 * PERIOD_S + 0.002)
    # stopped for the whole outage, and after it until the hold and three fresh commands
    t_back, _, acc_back = rig.first(_driving, after_s=t_stop * 1e-9)
    acc_at_return = rig.first(lambda o: True, after_s=1.5)[2]
    assert t_back >= s_to_ns(1.5) and t_back - t_stop >= s_to_ns(FirmwareConfig().hold_s)
    assert acc_back - acc_at_return >= FirmwareConfig().rearm_commands
    assert rig.send_errors > 0 and rig.host_bus.counters.send_refused == rig.send_errors
    assert rig.monitor.max_drive_gap_periods <= LIMIT_PERIODS


@pytest.mark.parametrize("spec", ["loss=0.3", "loss=0.1,delay_ms=80,jitter_ms=20", "dup=0.1,reorder=0.1"])
def test_random_wire_faults_never_leave_the_robot_driving_without_fresh_commands(spec):
    rig = CanRig(spec, seed=4)
    try:
        rig.run(12.0)
    finally:
        rig.close()
    assert rig.monitor.max_drive_gap_periods <= LIMIT_PERIODS
    assert all(p <= LIMIT_PERIODS for p in rig.monitor.fault_to_stop_periods)
    assert rig.monitor.nonfinite_outputs == 0
    if spec.startswith("loss=0.3"):  # 2.7 % of frames start a run of three losses: it must have stopped
        assert rig.monitor.failsafe_stops >= 1 and rig.bus.counters.lost > 0


def test_duplicates_and_reordered_frames_are_never_applied_twice():
    rig = CanRig("dup=0.2,reorder=0.1", seed=2)
    try:
        rig.run(6.0)
    finally:
        rig.close()
    c = rig.bus.counters
    assert c.duplicated > 0 and c.reordered > 0
    # every duplicate and every late frame is a sequence error that is not applied
    assert rig.node.counters.accepted <= rig.host.stats().commands_sent
    assert rig.node.counters.sequence_errors >= c.duplicated


def test_bit_flips_are_never_accepted():
    rig = CanRig("bitflip=0.01", seed=1)
    applied: list[tuple[float, float]] = []
    real = rig.node.on_carlike_command

    def record(speed_mps, steer_rad, *args):
        applied.append((speed_mps, steer_rad))
        real(speed_mps, steer_rad, *args)

    rig.node.on_carlike_command = record
    sent = set()
    try:
        for k in range(150):  # a new setpoint every period: a flipped value would be a new pair
            speed = round(0.3 + 0.004 * k, 3)
            for seq in range(16):
                got = decode(*encode(Command(speed, 0.05, seq)))
                sent.add((got.speed_mps, got.steer_rad))
            rig.host.set_setpoint(speed, 0.05)
            rig.run(0.02, speed_mps=speed)
    finally:
        rig.close()
    assert rig.bus.counters.corrupted > 50 and rig.node.counters.invalid_frames > 0
    assert applied and set(applied) <= sent


def test_flood_of_foreign_frames_is_ignored_and_does_not_stop_the_robot():
    rig = CanRig("flood", seed=0)
    try:
        rig.run(2.0)
    finally:
        rig.close()
    assert rig.bus.counters.flood > 0.9 * 1.6 * 9000  # ~line rate after the first tick
    assert rig.link.counters.foreign >= rig.bus.counters.flood * 0.99
    assert rig.node.counters.invalid_frames == 0 and rig.monitor.failsafe_stops == 0
    assert _driving(rig.ticks[-1][1])


def test_no_frame_the_host_sent_or_received_is_missing_from_its_log(tmp_path):
    path = tmp_path / "can.blf"
    rig = CanRig("loss=0.2,dup=0.05,reorder=0.05,bitflip=0.002,busoff@1s+0.1s", seed=3, log_path=path)
    try:
        rig.run(4.0)
        # the host's receive thread drains the bus: wait until it has taken nothing new for 0.5 s (a count
        # compared with frames sent is no stop rule: duplicates reach it early, and on a loaded machine the
        # log was then closed with frames still queued)
        deadline = time.monotonic() + 20.0
        last, still_since = -1, time.monotonic()
        while time.monotonic() < deadline:
            st = rig.host.stats()
            total = st.frames_received + st.bad_frames + st.foreign_frames
            if total != last:
                last, still_since = total, time.monotonic()
            elif time.monotonic() - still_since > 0.5:
                break
            time.sleep(0.01)
    finally:
        rig.close()
    st = rig.host.stats()
    logged = [m for p in rig.log.paths for m in can.LogReader(str(p))]
    by_id: dict[int, list] = {}
    for m in logged:
        by_id.setdefault(m.arbitration_id, []).append(m)
    assert len(by_id[BY_TYPE[Command].can_id]) == st.commands_sent
    assert len(by_id[BY_TYPE[HostHeartbeat].can_id]) == st.heartbeats_sent
    fw = sum(len(by_id.get(BY_TYPE[t].can_id, [])) for t in (StatePose, StateTwist, FirmwareHeartbeat))
    assert fw == rig.bus.counters.sent  # every firmware frame that reached the wire
    # the only gaps in the logged command sequence are the sends that bus-off refused (not sent, not logged)
    seqs = [decode_can_message(m).seq for m in by_id[BY_TYPE[Command].can_id]]
    gaps = sum((b - a) % 16 - 1 for a, b in zip(seqs, seqs[1:], strict=False))
    assert 0 < gaps <= rig.send_errors == rig.host_bus.counters.send_refused


def test_backward_clock_jump_still_stops_on_command_loss():
    """The firmware's clock jumps back 0.5 s between two commands, then commands stop."""
    rig = CanRig("busoff@1.007s+1s", node_clock=lambda base: JumpClock(base, s_to_ns(1.007), -0.5))
    try:
        rig.run(2.5)
    finally:
        rig.close()
    t_stop, out, _ = rig.first(lambda o: not _driving(o), after_s=0.5)
    assert out.vx_mps == 0.0
    assert (t_stop - rig.last_accept_before(t_stop)) * 1e-9 / PERIOD_S <= LIMIT_PERIODS
    assert rig.monitor.max_drive_gap_periods <= LIMIT_PERIODS


def test_forward_clock_jump_stops_and_recovers():
    rig = CanRig("none", node_clock=lambda base: JumpClock(base, s_to_ns(1.007), 0.5))
    try:
        rig.run(3.5)
    finally:
        rig.close()
    assert rig.monitor.failsafe_stops == 1 and rig.monitor.stop_reasons == {"command_timeout": 1}
    assert _driving(rig.ticks[-1][1])


def test_killed_host_stops_the_robot_and_a_fresh_host_rearms_it():
    rig = CanRig("none")
    try:
        rig.run(1.0)
        rig.host.close()  # edge-run killed: silence
        rig.run(0.5, silent=True)
        channel = rig.bus.inner.channel_info
        assert "virtual" in channel.lower() or channel
        fresh = CanHost(  # sequence from 0
            rig.host_bus.inner,
            CanHostConfig(stream=False, require_feedback=False),
            clock=rig.clock,
            stamp_clock=rig.clock,
        )
        try:
            rig.run(2.0, host=fresh)
        finally:
            fresh.close()
    finally:
        rig.close()
    t_stop, out, _ = rig.first(lambda o: not _driving(o), after_s=0.5)
    assert out.vx_mps == 0.0 and (t_stop - rig.last_accept_before(t_stop)) * 1e-9 / PERIOD_S <= LIMIT_PERIODS
    t_back, _, acc_back = rig.first(_driving, after_s=1.5)
    acc_restart = rig.first(lambda o: True, after_s=1.5)[2]
    assert t_back - t_stop >= s_to_ns(FirmwareConfig().hold_s)
    assert acc_back - acc_restart >= FirmwareConfig().rearm_commands


class MavRig:
    """MavlinkHost -> FaultyPort -> pty -> FirmwareMavlinkLink -> FirmwareNode."""

    def __init__(self, spec: str, seed: int = 0) -> None:
        self.clock = SimClock()
        plan = FaultPlan(parse_fault_spec(spec), seed)
        self.pty = open_pty_pair()
        self.port = FaultyPort(SerialPort(self.pty.slave_path), plan.serial, self.clock, rng=plan.rng("s"))
        self.host = MavlinkHost(self.port, MavlinkHostConfig(stream=False, require_feedback=False), clock=self.clock)
        self.node = FirmwareNode(FirmwareConfig(), self.clock)
        self.link = FirmwareMavlinkLink(self.pty.master, self.node)
        self.monitor = StopMonitor(PERIOD_S)
        self.ticks: list[tuple[int, object, int]] = []
        self.send_errors = 0

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds / 0.002))):
            t = self.clock.now_ns()
            if (t // TICK_NS) % 10 == 0:
                self.host.set_setpoint(0.5, 0.05)
                try:
                    self.host.send_now()
                except TransportError:
                    self.send_errors += 1
                self.link.poll(0.002)  # the pty hands bytes over at once; wait a little for them
            out = self.link.service(Odometry(), t)
            self.monitor.on_tick(t, self.node, out)
            self.ticks.append((t, out, self.node.counters.accepted))
            self.clock.advance(TICK_NS)

    def close(self) -> None:
        self.host.close()
        self.link.close()
        self.pty.close()


def test_serial_garbage_and_truncated_packets_are_refused_not_applied():
    rig = MavRig("garbage=0.2,truncate=0.2", seed=5)
    try:
        rig.run(4.0)
    finally:
        rig.close()
    assert rig.port.counters.garbage > 10 and rig.port.counters.truncated > 10
    assert rig.node.counters.invalid_frames + rig.link.counters.foreign > 0
    assert rig.node.counters.accepted > 0 and rig.node.last_command.vx_mps == pytest.approx(0.5)
    assert rig.monitor.max_drive_gap_periods <= LIMIT_PERIODS


def test_unplugged_serial_device_stops_the_robot_within_three_periods():
    rig = MavRig("unplug@1s+0.5s")
    try:
        rig.run(3.0)
    finally:
        rig.close()
    assert rig.send_errors > 0
    stops = rig.monitor.fault_to_stop_periods
    assert len(stops) == 1 and stops[0] <= LIMIT_PERIODS
    assert rig.monitor.max_drive_gap_periods <= LIMIT_PERIODS
    assert rig.ticks[-1][1].mode == Mode.DRIVE  # plugged back in: it re-armed


class _FailingBus:
    """A real virtual bus whose receive and send raise can.CanError while `failing` (the firmware's own bus off)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.failing = False

    def recv(self, timeout=None):
        if self.failing:
            raise can.CanError("bus-off")
        return self.bus.recv(timeout)

    def send(self, msg, timeout=None):
        if self.failing:
            raise can.CanError("bus-off")
        self.bus.send(msg, timeout)

    def shutdown(self) -> None:
        self.bus.shutdown()


def test_a_failing_firmware_bus_stops_the_robot_and_never_ends_the_firmware_loop():
    clock = SimClock()
    channel = f"faults-wire-own-bus-{os.getpid()}-{next(_CHANNELS)}"
    fw_bus = _FailingBus(can.Bus(interface="virtual", channel=channel))
    host_bus = can.Bus(interface="virtual", channel=channel)
    host = CanHost(host_bus, CanHostConfig(stream=False, require_feedback=False), clock=clock)  # see CanRig
    node = FirmwareNode(FirmwareConfig(), clock)
    link = FirmwareCanLink(fw_bus, node)
    modes = []
    try:
        for k in range(int(3.0 / 0.002)):
            t = clock.now_ns()
            fw_bus.failing = 1.0 <= t * 1e-9 < 1.5
            if k % 10 == 0:
                host.set_setpoint(0.5, 0.0)
                host.send_now()
            out = link.service(Odometry(), t)  # must not raise while the bus is off
            modes.append((t * 1e-9, out.mode, out.vx_mps))
            clock.advance(TICK_NS)
    finally:
        host.close()
        host_bus.shutdown()
        fw_bus.shutdown()
    assert link.counters.transport_errors > 0 and "bus-off" in link.counters.last_error
    assert any(m == Mode.DRIVE for t, m, _ in modes if t < 1.0)  # driving before
    stopped = [t for t, m, v in modes if t >= 1.0 and m != Mode.DRIVE and v == 0.0]
    assert stopped and stopped[0] <= 1.0 + 3 * PERIOD_S + 0.002  # zero velocity within 3 periods
    assert all(m != Mode.DRIVE for t, m, _ in modes if 1.0 + 3 * PERIOD_S + 0.002 < t < 1.5)
    assert any(m == Mode.DRIVE for t, m, _ in modes if t > 2.5)  # fresh commands after the bus is back
