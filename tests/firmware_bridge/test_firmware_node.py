"""Firmware node in simulated time: conversion, limits, failsafe, recovery. No sleeps."""

import math

import can
import pytest

from firmware_bridge.clock import SimClock
from firmware_bridge.errors import ConfigError
from firmware_bridge.firmware.link import FirmwareCanLink
from firmware_bridge.firmware.node import FirmwareConfig, FirmwareNode
from firmware_bridge.protocol.can_codec import encode
from firmware_bridge.protocol.messages import Command, EStop, EStopReason, Fault, HostHeartbeat, Mode
from firmware_bridge.protocol.spec import FINGERPRINT, PROTOCOL_VERSION

MS = 1_000_000


class Rig:
    """A node on a simulated clock, fed like a 50 Hz host would feed it, ticked every 1 ms."""

    def __init__(self, **config):
        self.config = FirmwareConfig(**config)
        self.clock = SimClock()
        self.node = FirmwareNode(self.config, self.clock)
        self.period_ns = round(self.config.command_period_s * 1e9)
        self.log = []  # (t_ns, VelocityCommand)

    def run(
        self,
        duration_ns,
        *,
        commands=True,
        heartbeats=True,
        speed_mps=0.5,
        steer_rad=0.0,
        enable=True,
        compatible=True,
        tick_ns=MS,
    ):
        end = self.clock.now_ns() + duration_ns
        while self.clock.now_ns() < end:
            t = self.clock.now_ns()
            if heartbeats and t % (100 * MS) == 0:
                self.node.on_heartbeat(compatible)
            if commands and t % self.period_ns == 0:
                self.node.on_carlike_command(speed_mps, steer_rad, 1, enable)
            self.log.append((t, self.node.tick()))
            self.clock.advance(tick_ns)
        return self.log[-1][1]

    def first(self, predicate, after_ns=0):
        return next(t for t, out in self.log if t >= after_ns and predicate(out))

    def at(self, t_ns):
        return next(out for t, out in self.log if t == t_ns)


def driving(rig, duration_ns=1000 * MS, **kw):
    out = rig.run(duration_ns, **kw)
    assert out.mode == Mode.DRIVE and out.vx_mps > 0
    return out


def test_starts_standing_and_needs_a_heartbeat_to_drive():
    rig = Rig()
    out = rig.node.tick()
    assert (out.mode, out.vx_mps, out.faults) == (Mode.STAND, 0.0, Fault.HEARTBEAT_LOST)
    out = rig.run(500 * MS, heartbeats=False)
    assert out.mode == Mode.STAND and out.vx_mps == 0.0
    rig.run(200 * MS)
    t_drive = rig.first(lambda o: o.mode == Mode.DRIVE)
    assert t_drive <= 500 * MS + rig.period_ns  # heartbeat at 500 ms, commands already fresh


@pytest.mark.parametrize("period_s", [0.02, 0.01])
def test_commands_stopping_at_t0_give_zero_velocity_by_t0_plus_three_periods(period_s):
    rig = Rig(command_period_s=period_s)
    period = rig.period_ns
    driving(rig, 1000 * MS + 1)  # the last command lands at t0 = 1000 ms
    t0 = 1000 * MS
    rig.run(2000 * MS, commands=False)
    t_zero = rig.first(lambda o: o.vx_mps == 0.0 and o.yaw_rate_rps == 0.0, after_ns=t0)
    assert t_zero <= t0 + 3 * period
    assert rig.at(t0 + 3 * period - MS).mode == Mode.DRIVE  # not before its time: no false trips on jitter
    out = rig.at(t0 + 3 * period)
    assert (out.mode, out.faults) == (Mode.STOP, Fault.COMMAND_TIMEOUT)
    stand_at = rig.first(lambda o: o.mode == Mode.STAND, after_ns=t0)
    assert stand_at == t0 + 3 * period + round(rig.config.stop_to_stand_s * 1e9)


def test_heartbeat_loss_stops():
    rig = Rig()
    driving(rig, 1000 * MS + 1)  # last heartbeat at 1000 ms
    rig.run(1000 * MS, heartbeats=False)
    t_zero = rig.first(lambda o: o.vx_mps == 0.0, after_ns=1000 * MS)
    assert t_zero <= 1000 * MS + round(rig.config.heartbeat_timeout_s * 1e9)
    assert rig.log[-1][1].faults & Fault.HEARTBEAT_LOST


def test_fingerprint_mismatch_refuses_to_drive_and_trips_a_driving_node():
    rig = Rig()
    out = rig.run(1000 * MS, compatible=False)
    assert out.mode == Mode.STAND and out.faults & Fault.FINGERPRINT_MISMATCH
    rig = Rig()
    driving(rig)
    rig.node.on_heartbeat(False)
    out = rig.node.tick()
    assert (out.mode, out.vx_mps) == (Mode.STOP, 0.0) and out.faults & Fault.FINGERPRINT_MISMATCH


# ---- frames through the CAN link (checksum, sequence, EStop) -------------------------------------------
def can_rig():
    rig = Rig()
    bus = can.Bus(interface="virtual", channel=f"node-test-{id(rig)}")
    link = FirmwareCanLink(bus, rig.node)
    rig.seq = 0

    def send(message):
        can_id, data = encode(message)
        link.handle_message(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def corrupt(message):
        can_id, data = encode(message)
        link.handle_message(
            can.Message(arbitration_id=can_id, data=bytes([data[0] ^ 0x01]) + data[1:], is_extended_id=False)
        )

    def command(seq_step=1):
        rig.seq = (rig.seq + seq_step) % 16
        send(Command(0.5, 0.0, rig.seq))

    send(HostHeartbeat(FINGERPRINT, PROTOCOL_VERSION, 0))
    for _ in range(5):
        command()
        rig.node.tick()
    assert rig.node.mode == Mode.DRIVE
    return rig, send, corrupt, command, bus


def test_checksum_failure_streak_trips_but_isolated_failures_do_not():
    rig, send, corrupt, command, bus = can_rig()
    corrupt(Command(0.5, 0.0, 3))
    corrupt(Command(0.5, 0.0, 3))
    command()
    assert rig.node.tick().mode == Mode.DRIVE and rig.node.counters.invalid_frames == 2
    for _ in range(3):
        corrupt(Command(0.5, 0.0, 3))
    out = rig.node.tick()
    assert (out.mode, out.vx_mps) == (Mode.STOP, 0.0) and out.faults & Fault.CHECKSUM_STREAK
    bus.shutdown()


def test_sequence_gap_streak_trips_and_repeats_are_dropped():
    rig, send, corrupt, command, bus = can_rig()
    count = rig.node.counters.accepted
    send(Command(0.9, 0.0, rig.seq))  # a repeat of the last counter: never applied
    assert rig.node.counters.accepted == count and rig.node.counters.sequence_errors == 1
    command(seq_step=2)  # one lost frame: counted, still driving
    command()
    assert rig.node.tick().mode == Mode.DRIVE
    for _ in range(3):
        command(seq_step=3)
    out = rig.node.tick()
    assert out.mode == Mode.STOP and out.faults & Fault.SEQUENCE_STREAK
    bus.shutdown()


def test_any_frame_on_the_estop_id_stops_even_a_corrupted_one():
    rig, send, corrupt, command, bus = can_rig()
    corrupt(EStop(EStopReason.OPERATOR, 0))
    out = rig.node.tick()
    assert (out.mode, out.vx_mps) == (Mode.STOP, 0.0) and out.faults & Fault.ESTOP
    bus.shutdown()


def test_estop_wins_over_any_command():
    rig = Rig()
    driving(rig)
    rig.node.on_estop()
    rig.node.on_carlike_command(1.0, 0.2, 1)  # same instant, after the EStop
    assert rig.node.tick().vx_mps == 0.0
    t_estop = rig.clock.now_ns()
    rig.run(round(rig.config.estop_hold_s * 1e9) - MS, speed_mps=1.0, steer_rad=0.3)  # host keeps commanding
    assert all(out.vx_mps == 0.0 and out.yaw_rate_rps == 0.0 for t, out in rig.log if t >= t_estop)
    assert rig.log[-1][1].faults & Fault.ESTOP and rig.log[-1][1].mode == Mode.STAND


@pytest.mark.parametrize("trip", ["timeout", "estop"])
def test_recovery_needs_hold_time_then_fresh_valid_commands(trip):
    rig = Rig()
    driving(rig)
    if trip == "timeout":
        rig.run(100 * MS, commands=False)
        t_trip = rig.first(lambda o: o.mode == Mode.STOP)
        hold_ns = round(rig.config.hold_s * 1e9)
    else:
        t_trip = rig.clock.now_ns()
        rig.node.on_estop()
        hold_ns = round(rig.config.estop_hold_s * 1e9)
    rig.run(hold_ns + 500 * MS)  # commands resume at once
    t_drive = rig.first(lambda o: o.mode == Mode.DRIVE, after_ns=t_trip)
    first_fresh = -(-(t_trip + hold_ns) // rig.period_ns) * rig.period_ns  # first command after the hold
    assert t_drive == first_fresh + (rig.config.rearm_commands - 1) * rig.period_ns
    assert rig.log[-1][1].faults == Fault.NONE


def test_sparse_commands_never_rearm():
    rig = Rig(command_period_s=0.02)
    driving(rig)
    rig.run(2000 * MS, commands=False)
    for _ in range(20):  # one command every 100 ms: each is stale by the time the next arrives
        rig.node.on_carlike_command(0.5, 0.0, 1)
        rig.run(100 * MS, commands=False)
    assert rig.node.mode == Mode.STAND


def test_drive_enable_false_is_a_stop_without_fault():
    rig = Rig()
    driving(rig)
    out = rig.run(100 * MS, enable=False)
    assert (out.mode, out.vx_mps, out.faults) == (Mode.STOP, 0.0, Fault.NONE)
    t = rig.clock.now_ns()
    rig.run(200 * MS)
    assert (
        rig.first(lambda o: o.mode == Mode.DRIVE, after_ns=t) == t + 2 * rig.period_ns
    )  # no hold: 3 commands


# ---- conversion, clamps, rate limits ------------------------------------------------------------------
def test_carlike_conversion():
    rig = Rig()
    out = driving(rig, 3000 * MS, speed_mps=1.0, steer_rad=0.3)
    assert math.isclose(out.vx_mps, 1.0) and math.isclose(out.yaw_rate_rps, math.tan(0.3) / 0.4)


@pytest.mark.parametrize(
    "speed,steer,vx,yaw",
    [(2.0, 0.0, 1.5, 0.0), (-2.0, 0.0, -1.0, 0.0), (1.0, 1.5, 1.0, 2.0), (1.0, -1.5, 1.0, -2.0)],
)
def test_clamps_to_robot_limits(speed, steer, vx, yaw):
    rig = Rig()
    out = rig.run(4000 * MS, speed_mps=speed, steer_rad=steer)
    assert math.isclose(out.vx_mps, vx) and math.isclose(out.yaw_rate_rps, yaw)


def test_acceleration_and_deceleration_are_rate_limited():
    rig = Rig()
    rig.run(3000 * MS, speed_mps=1.0, steer_rad=0.3)
    rig.run(2000 * MS, speed_mps=0.0, steer_rad=0.0)
    outs = [out for _, out in rig.log if out.mode == Mode.DRIVE]
    dvs = [b.vx_mps - a.vx_mps for a, b in zip(outs, outs[1:], strict=False)]
    dyaws = [b.yaw_rate_rps - a.yaw_rate_rps for a, b in zip(outs, outs[1:], strict=False)]
    assert max(dvs) <= rig.config.accel_mps2 * 1e-3 + 1e-12
    assert min(dvs) >= -rig.config.decel_mps2 * 1e-3 - 1e-12
    assert max(abs(d) for d in dyaws) <= rig.config.yaw_accel_rps2 * 1e-3 + 1e-12
    assert math.isclose(max(o.vx_mps for o in outs), 1.0) and outs[-1].vx_mps == 0.0


def test_config_unknown_keys_and_bad_values_are_errors():
    assert FirmwareConfig.from_dict({"wheelbase_m": 0.5}).wheelbase_m == 0.5
    with pytest.raises(ConfigError, match="wheelbase"):
        FirmwareConfig.from_dict({"wheel_base": 0.5})
    with pytest.raises(ConfigError, match="expected"):
        FirmwareConfig.from_dict({"fault_streak": 2.5})
    with pytest.raises(ConfigError):
        FirmwareConfig(accel_mps2=-1.0)


def test_sequence_tracker_is_not_moved_back_by_a_late_frame():
    from firmware_bridge.protocol.sequence import SequenceTracker

    tracker = SequenceTracker(256)
    # one swapped pair (3 before 2) costs two errors, not three: 4 is in order again
    assert [tracker.update(s) for s in (0, 1, 3, 2, 4)] == [1, 1, 2, -1, 1]
    assert [tracker.update(s) for s in (4, 5, 255, 6)] == [0, 1, -6, 1]  # a repeat and a stale counter
    assert [tracker.update(s) for s in (100, 101, 102)] == [94, 1, 1]  # a gap moves it on
    assert [tracker.update(s) for s in range(103, 256)] == [1] * 153
    assert tracker.update(0) == 1  # wraps
