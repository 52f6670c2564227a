"""A stale setpoint is streamed as zero speed: a stalled planner never keeps the robot moving."""

import itertools

import can
import pytest

from firmware_bridge.clock import SimClock, s_to_ns
from firmware_bridge.errors import ConfigError
from firmware_bridge.host.can_host import CanHost, CanHostConfig
from firmware_bridge.protocol.can_codec import decode_can_message
from firmware_bridge.protocol.messages import Command

_CH = itertools.count()


def _commands(bus: can.BusABC) -> list[Command]:
    out = []
    while (msg := bus.recv(timeout=0.05)) is not None:
        m = decode_can_message(msg)
        if isinstance(m, Command):
            out.append(m)
    return out


def test_setpoint_older_than_the_timeout_streams_zero_speed_until_a_fresh_one():
    channel = f"setpoint-timeout-{next(_CH)}"
    rx = can.Bus(interface="virtual", channel=channel)
    clock = SimClock()
    host = CanHost(
        can.Bus(interface="virtual", channel=channel),
        CanHostConfig(stream=False, setpoint_timeout_s=0.5, require_feedback=False),  # no firmware here
        clock=clock,
    )
    try:
        host.set_setpoint(0.8, 0.2)
        host.send_now()
        clock.advance(s_to_ns(0.45))
        host.send_now()  # 0.45 s old: still the planner's
        clock.advance(s_to_ns(0.1))
        host.send_now()  # 0.55 s old: stale
        host.send_now()
        sent = _commands(rx)
        assert [round(c.speed_mps, 2) for c in sent] == [0.8, 0.8, 0.0, 0.0]
        assert all(abs(c.steer_rad - 0.2) < 0.01 for c in sent)  # steering is kept, only speed drops
        assert host.stats().stale_setpoints == 2
        host.set_setpoint(0.5, 0.0)  # the planner is back
        host.send_now()
        assert [round(c.speed_mps, 2) for c in _commands(rx)] == [0.5]
    finally:
        host.close()
        rx.shutdown()


def test_setpoint_timeout_zero_turns_it_off_and_negative_is_refused():
    assert CanHostConfig(setpoint_timeout_s=0.0).setpoint_timeout_s == 0.0
    with pytest.raises(ConfigError, match="setpoint_timeout_s"):
        CanHostConfig(setpoint_timeout_s=-1.0)
