"""MAVLink 2 traffic: golden bytes, frame conventions, validation, fuzz."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from firmware_bridge.errors import ChecksumError, RangeError, UnknownFrameError
from firmware_bridge.protocol.mavlink_codec import (
    HOST_COMPONENT_ID,
    HOST_SYSTEM_ID,
    MAVLINK_FINGERPRINT,
    TYPE_MASK_VELOCITY_YAW_RATE,
    MavAttitude,
    MavEStop,
    MavHeartbeat,
    MavlinkCodec,
    MavPosition,
    MavSetpoint,
    forward_speed,
)
from firmware_bridge.protocol.messages import Fault, Mode, Odometry


def host() -> MavlinkCodec:
    return MavlinkCodec(HOST_SYSTEM_ID, HOST_COMPONENT_ID)


def firmware() -> MavlinkCodec:
    return MavlinkCodec(1, 1)


def test_fingerprint_is_pinned():
    assert MAVLINK_FINGERPRINT == 0x4F31


def test_golden_host_messages():
    h = host()
    assert h.encode_host_heartbeat().hex() == "fd09000000ffbf0000000000314f12080004030ed6"
    assert h.encode_setpoint(0.5, 0.25, 1000).hex() == (
        "fd35000001ffbf540000e80300000000000000000000000000000000003f0000000000000000000000000000000000000000"
        "00000000000080bee70501010846ba"
    )
    assert h.encode_estop().hex() == (
        "fd20000002ffbf4c0000000000000098a5460000000000000000000000000000000000000000900101013fc5"
    )


def test_golden_firmware_messages():
    f = firmware()
    assert (
        f.encode_firmware_heartbeat(Mode.DRIVE, Fault.NONE).hex()
        == "fd0900000001010000000200314f0a008104038030"
    )
    assert f.encode_state(2000, Odometry(1.0, 2.0, 0.5, 0.3, 0.1)).hex() == (
        "fd180000010101200000d00700000000803f000000c000000000f3cb863e8f4713bec0e9fd1c00000201011e0000d0070000"
        "0000000000000000000000bf0000000000000000cdccccbd93de"
    )


def test_setpoint_is_the_standard_body_frame_velocity_message():
    raw = mavlink2.MAVLink(None, 1, 1).parse_buffer(host().encode_setpoint(0.5, 0.25, 7))[0]
    assert raw.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert raw.coordinate_frame == mavlink2.MAV_FRAME_BODY_NED == 8
    assert raw.type_mask == TYPE_MASK_VELOCITY_YAW_RATE == 0x05E7
    assert (raw.vx, raw.vy, raw.yaw_rate) == (0.5, 0.0, -0.25)  # CCW in our frame is negative in NED
    assert raw.get_msgbuf()[0] == 0xFD  # MAVLink 2


def test_round_trip_and_frame_conventions():
    h, f = host(), firmware()
    events = f.decode(h.encode_host_heartbeat() + h.encode_setpoint(0.5, 0.25, 0) + h.encode_estop())
    assert [type(e) for e in events] == [MavHeartbeat, MavSetpoint, MavEStop]
    assert events[0].fingerprint == MAVLINK_FINGERPRINT and not events[0].from_firmware
    assert (events[1].vx_mps, events[1].yaw_rate_rps) == (0.5, 0.25)
    assert [e.seq for e in events] == [0, 1, 2]
    odom = Odometry(1.5, -2.0, 2.5, 0.4, -0.3)
    events = h.decode(f.encode_firmware_heartbeat(Mode.STOP, Fault.ESTOP) + f.encode_state(0, odom))
    hb, pos, att = events
    assert isinstance(pos, MavPosition) and isinstance(att, MavAttitude)
    assert (hb.mode, hb.faults, hb.from_firmware) == (Mode.STOP, Fault.ESTOP, True)
    assert math.isclose(pos.x_m, 1.5) and math.isclose(pos.y_m, -2.0)
    assert math.isclose(att.yaw_rad, 2.5, rel_tol=1e-6) and math.isclose(att.yaw_rate_rps, -0.3, rel_tol=1e-6)
    assert math.isclose(forward_speed(pos, att.yaw_rad), 0.4, rel_tol=1e-5)


def test_corruption_and_misuse_come_back_as_frame_errors():
    h, f = host(), firmware()
    data = bytearray(h.encode_setpoint(0.5, 0.25, 0))
    data[20] ^= 0x04
    (err,) = f.decode(bytes(data))
    assert isinstance(err, ChecksumError)
    mav = mavlink2.MAVLink(None, 255, 191)
    wrong_mask = mav.set_position_target_local_ned_encode(
        0, 1, 1, 8, 0x0DC7, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0
    )
    sideways = mav.set_position_target_local_ned_encode(
        0, 1, 1, 8, 0x05E7, 0, 0, 0, 0.5, 0.2, 0, 0, 0, 0, 0, 0
    )
    too_fast = mav.set_position_target_local_ned_encode(0, 1, 1, 8, 0x05E7, 0, 0, 0, 5.0, 0, 0, 0, 0, 0, 0, 0)
    other_sys = mav.set_position_target_local_ned_encode(
        0, 7, 1, 8, 0x05E7, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0
    )
    kinds = [type(f.decode(m.pack(mav))[0]) for m in (wrong_mask, sideways, too_fast, other_sys)]
    assert kinds == [UnknownFrameError, RangeError, RangeError, UnknownFrameError]
    with pytest.raises(RangeError):
        h.encode_setpoint(3.0, 0.0, 0)


@settings(max_examples=1000, deadline=None)
@given(data=st.binary(max_size=300))
def test_random_bytes_never_raise_and_never_command(data):
    for event in firmware().decode(data):  # decode() itself must not raise
        assert not isinstance(event, MavSetpoint | MavEStop), event
