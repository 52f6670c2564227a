"""LowCmd / LowState: layout, golden bytes, CRC, validation."""

import hashlib

import numpy as np
import pytest
from crccheck.crc import Crc32Mpeg2

from firmware_bridge.errors import ChecksumError, FrameError, LengthError, RangeError
from firmware_bridge.protocol.lowlevel_structs import (
    LOWCMD_BYTES,
    LOWSTATE_BYTES,
    MOTOR_NAMES,
    LowCmd,
    LowState,
    pack_lowcmd,
    pack_lowstate,
    unpack_lowcmd,
    unpack_lowstate,
)

STAND = np.tile(np.array([0.0, 0.67, -1.3], dtype=np.float32), 4)


def reference_cmd() -> LowCmd:
    q = np.zeros(20, np.float32)
    q[:12] = STAND
    mode = np.zeros(20, np.uint8)
    mode[:12] = 1
    return LowCmd(
        tick=123456,
        mode=mode,
        q_rad=q,
        dq_radps=np.linspace(-1, 1, 20),
        tau_nm=np.arange(20) * 0.5,
        kp=np.where(mode == 1, 60.0, 0.0),
        kd=np.where(mode == 1, 5.0, 0.0),
    )


def reference_state() -> LowState:
    q = np.zeros(20, np.float32)
    q[:12] = STAND
    mode = np.zeros(20, np.uint8)
    mode[:12] = 1
    return LowState(
        tick=42,
        quaternion_wxyz=[0.9, 0.1, -0.2, 0.3],
        gyro_radps=[0.1, 0.2, 0.3],
        accel_mps2=[0, 0, 9.81],
        motor_mode=mode,
        q_rad=q,
        dq_radps=np.arange(20) * 0.1,
        tau_est_nm=-np.arange(20) * 0.1,
        foot_force_n=[10, 20, 30, 40],
    )


def swap_words(data: bytes) -> bytes:
    return b"".join(data[i : i + 4][::-1] for i in range(0, len(data), 4))


def test_sizes_and_motor_order():
    assert (LOWCMD_BYTES, LOWSTATE_BYTES) == (492, 388)
    assert MOTOR_NAMES[:3] == ("FR_hip", "FR_thigh", "FR_calf")
    assert MOTOR_NAMES[3::3] == ("FL_hip", "RR_hip", "RL_hip")
    assert len(MOTOR_NAMES) == 12


def test_lowcmd_golden_bytes():
    data = pack_lowcmd(reference_cmd())
    # head FE EF, level FF, reserved, tick 123456;
    # motor 0: mode 1, q 0.0, dq -1.0, tau 0.0, kp 60, kd 5; motor 1: mode 1, q 0.67
    assert data[:40].hex() == (
        "feefff0040e201000100000000000000000080bf00000000000070420000a040010000001f852b3f"
    )
    assert data[-4:].hex() == "f2c8f5da"
    assert (
        hashlib.sha256(data).hexdigest() == "a1f22adcdde91db45d03d612e41b7ecfb00ea6ae51f87340c5842f6e2cb5193b"
    )


def test_lowstate_golden_bytes():
    data = pack_lowstate(reference_state())
    assert (
        data[:24].hex() == "feefff002a0000006666663fcdcccc3dcdcc4cbe9a99993e"
    )  # header, tick 42, quaternion
    assert data[-20:].hex() == "000020410000a0410000f04100002042347c4b2e"  # foot forces 10..40 N, crc
    assert (
        hashlib.sha256(data).hexdigest() == "e26ecc459dda3dfb286191a8bf0191ea3fbfa47f70c76d169fd57944da9c564b"
    )


@pytest.mark.parametrize(
    "packed", [lambda: pack_lowcmd(reference_cmd()), lambda: pack_lowstate(reference_state())]
)
def test_crc_word_is_crc32_mpeg2_of_byte_swapped_words(packed):
    data = packed()
    assert int.from_bytes(data[-4:], "little") == Crc32Mpeg2.calc(swap_words(data[:-4]))


def test_round_trips():
    assert unpack_lowcmd(pack_lowcmd(reference_cmd())) == reference_cmd()
    assert unpack_lowstate(pack_lowstate(reference_state())) == reference_state()


@pytest.mark.parametrize("position", [0, 5, 100, 300, 487, 490])
def test_any_flipped_byte_is_refused(position):
    data = bytearray(pack_lowcmd(reference_cmd()))
    data[position] ^= 0x10
    with pytest.raises(FrameError) as info:
        unpack_lowcmd(bytes(data))
    assert isinstance(info.value, ChecksumError | LengthError)  # header bytes fail before the CRC


def test_validation():
    with pytest.raises(LengthError):
        unpack_lowcmd(pack_lowcmd(reference_cmd())[:-1])
    with pytest.raises(LengthError):
        unpack_lowstate(pack_lowcmd(reference_cmd()))
    bad = reference_cmd()
    bad.q_rad[3] = np.nan
    with pytest.raises(RangeError):
        pack_lowcmd(bad)
    with pytest.raises(ValueError):
        LowCmd(q_rad=np.zeros(12))
