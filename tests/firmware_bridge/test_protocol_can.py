"""CAN frames: golden bytes, round trips, validation, cantools agreement, fuzz."""

import math
from pathlib import Path

import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_bridge.errors import ChecksumError, FrameError, LengthError, RangeError, UnknownFrameError
from firmware_bridge.protocol.can_codec import decode, encode, frame_crc
from firmware_bridge.protocol.crc import crc32_mpeg2
from firmware_bridge.protocol.dbc import DBC_PATH
from firmware_bridge.protocol.messages import (
    Command,
    EStop,
    EStopReason,
    Fault,
    FirmwareHeartbeat,
    HostHeartbeat,
    Mode,
    StatePose,
    StateTwist,
)
from firmware_bridge.protocol.spec import BY_TYPE, FINGERPRINT, FIRMWARE_BOUND_IDS, FRAMES, quantize

# message -> (id, data hex). Changing a layout must change these on purpose.
GOLDEN = [
    (Command(0.5, 0.1, 3, True), 0x100, "f4410613bbe47fe8"),
    (Command(-1.234, -0.75, 15, False), 0x100, "2e2bd10fbaeac66d"),
    (EStop(EStopReason.OPERATOR, 1), 0x010, "010100003e690e3c"),
    (HostHeartbeat(FINGERPRINT, 1, 2), 0x700, "62060102305fefd5"),
    (FirmwareHeartbeat(FINGERPRINT, 1, 5, Mode.DRIVE), 0x701, "620601252780896a"),
    (StatePose(1.23, -4.5, 3.0), 0x180, "7b003efe30756d06"),
    (StateTwist(0.5, -0.25, Mode.DRIVE, 7, Fault.ESTOP | Fault.COMMAND_TIMEOUT), 0x181, "f40106ff7211e8dc"),
]


def test_golden_covers_every_frame():
    assert {type(m) for m, _, _ in GOLDEN} == {f.message_type for f in FRAMES}


def test_fingerprint_is_pinned():
    assert FINGERPRINT == 0x0662  # changes with any layout change: update GOLDEN and sgnav.dbc with it


@pytest.mark.parametrize("message,can_id,hexdata", GOLDEN)
def test_golden_bytes(message, can_id, hexdata):
    assert encode(message) == (can_id, bytes.fromhex(hexdata))
    assert decode(can_id, bytes.fromhex(hexdata)) == message


def test_command_bits_by_hand():
    # speed 500 (12 bits) | steer 100 << 12 | seq 3 << 24 | enable << 28, then CRC-32 over [id, payload]
    payload = 500 | 100 << 12 | 3 << 24 | 1 << 28
    crc = crc32_mpeg2((0x100).to_bytes(4, "big") + payload.to_bytes(4, "big"))
    assert encode(Command(0.5, 0.1, 3, True))[1] == payload.to_bytes(4, "little") + crc.to_bytes(4, "little")


@pytest.mark.parametrize("message,can_id,hexdata", GOLDEN)
def test_cantools_decodes_and_encodes_the_same_bytes(message, can_id, hexdata):
    db = cantools.database.load_file(DBC_PATH)
    data = bytes.fromhex(hexdata)
    decoded = db.decode_message(can_id, data, decode_choices=False)
    for name, value in decoded.items():
        if name in ("crc",) or name.startswith("reserved"):
            continue
        ours = getattr(message, name)
        assert math.isclose(float(value), float(ours), abs_tol=1e-9), name
    assert db.encode_message(can_id, decoded) == data


def test_rejects_wrong_shape_and_unknown_ids():
    can_id, data = encode(Command(0.1, 0.0, 0))
    with pytest.raises(LengthError):
        decode(can_id, data[:7])
    with pytest.raises(UnknownFrameError):
        decode(0x123, data)
    with pytest.raises(UnknownFrameError):
        decode(can_id, data, is_extended_id=True)
    with pytest.raises(UnknownFrameError):
        decode(0x800, data)
    with pytest.raises(ChecksumError):
        decode(can_id, bytes([data[0] ^ 1]) + data[1:])
    with pytest.raises(ChecksumError):  # the id is inside the CRC: a Command is not an EStop
        decode(BY_TYPE[EStop].can_id, data)


def _with_valid_crc(message_type, payload: int) -> bytes:
    spec = BY_TYPE[message_type]
    return (payload | frame_crc(spec, payload) << spec.payload_bits).to_bytes(8, "little")


def test_range_checks_after_a_valid_checksum():
    with pytest.raises(RangeError, match="reserved"):
        decode(0x100, _with_valid_crc(Command, 1 << 29))
    with pytest.raises(RangeError, match="speed_mps"):
        decode(0x100, _with_valid_crc(Command, 2047))  # 2.047 m/s > 2.0
    with pytest.raises(RangeError, match="mode"):
        decode(0x181, _with_valid_crc(StateTwist, 3 << 32))


def test_encoder_names_the_limit():
    with pytest.raises(RangeError, match=r"speed_mps = 2.5 is outside \[-2.0, 2.0\] m/s"):
        encode(Command(2.5, 0.0, 0))
    with pytest.raises(RangeError, match="finite"):
        encode(Command(math.nan, 0.0, 0))
    with pytest.raises(RangeError):
        encode(Command(0.0, 0.0, 16))


def test_quantize_is_what_decodes():
    can_id, data = encode(Command(0.12345, -0.6789, 1))
    cmd = decode(can_id, data)
    assert cmd.speed_mps == quantize("Command", "speed_mps", 0.12345)
    assert cmd.steer_rad == quantize("Command", "steer_rad", -0.6789)


# ---- fuzz ---------------------------------------------------------------------------------------------
ANY_ID = st.one_of(
    st.sampled_from([f.can_id for f in FRAMES]), st.integers(0, 0x7FF), st.integers(-5, 1 << 30)
)


@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(can_id=ANY_ID, data=st.binary(min_size=0, max_size=16))
def test_random_bytes_raise_only_frame_errors_and_never_command(can_id, data):
    try:
        message = decode(can_id, data)
    except FrameError:
        return
    # random bytes reaching here must be telemetry (CRC-16); nothing the firmware acts on
    assert can_id not in FIRMWARE_BOUND_IDS, (hex(can_id), data.hex(), message)


FIRMWARE_BOUND = st.one_of(
    st.builds(Command, st.floats(-2.0, 2.0), st.floats(-1.5, 1.5), st.integers(0, 15), st.booleans()),
    st.builds(EStop, st.sampled_from(EStopReason), st.integers(0, 15)),
    st.builds(HostHeartbeat, st.integers(0, 0xFFFF), st.integers(0, 255), st.integers(0, 15)),
)


@pytest.mark.slow
@settings(max_examples=2000, deadline=None)
@given(message=FIRMWARE_BOUND, flips=st.sets(st.integers(0, 74), min_size=1, max_size=8))
def test_bit_flipped_frames_are_never_accepted(message, flips):
    can_id, data = encode(message)
    word = int.from_bytes(data, "little") | can_id << 64  # 64 data bits, then the 11 id bits
    for bit in flips:
        word ^= 1 << bit
    with pytest.raises(FrameError):
        decode(word >> 64, (word & (1 << 64) - 1).to_bytes(8, "little"))


TELEMETRY = st.one_of(
    st.builds(StatePose, st.floats(-327.0, 327.0), st.floats(-327.0, 327.0), st.floats(-3.14, 3.14)),
    st.builds(
        StateTwist,
        st.floats(-4.0, 4.0),
        st.floats(-8.0, 8.0),
        st.sampled_from(Mode),
        st.integers(0, 15),
        st.integers(0, 255).map(Fault),
    ),
)


@settings(max_examples=500, deadline=None)
@given(message=TELEMETRY, flips=st.sets(st.integers(0, 74), min_size=1, max_size=3))
def test_telemetry_crc16_catches_up_to_three_flipped_bits(message, flips):
    can_id, data = encode(message)
    word = int.from_bytes(data, "little") | can_id << 64
    for bit in flips:
        word ^= 1 << bit
    with pytest.raises(FrameError):
        decode(word >> 64, (word & (1 << 64) - 1).to_bytes(8, "little"))


def test_dbc_path_is_in_the_package():
    assert DBC_PATH.parent == Path(decode.__code__.co_filename).parent
