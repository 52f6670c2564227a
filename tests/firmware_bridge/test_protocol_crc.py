"""The Unitree/STM32 CRC-32 and the CRC-16 against references written independently."""

import os
import struct
import zlib

import numpy as np
import pytest
from crccheck.crc import Crc32Mpeg2

from firmware_bridge.errors import LengthError
from firmware_bridge.protocol.crc import FixedLengthCrc32, crc16_ccitt, crc32_mpeg2, crc32_words


def reference_word_crc(words):
    """Bit-serial CRC over 32-bit words, MSB first (slow on purpose: the definition)."""
    reg = 0xFFFFFFFF
    for word in words:
        for bit in range(31, -1, -1):
            feedback = ((reg >> 31) ^ (word >> bit)) & 1
            reg = (reg << 1) & 0xFFFFFFFF
            if feedback:
                reg ^= 0x04C11DB7
    return reg


def swap_words(data: bytes) -> bytes:
    return b"".join(data[i : i + 4][::-1] for i in range(0, len(data), 4))


def mpeg2_via_zlib(data: bytes) -> int:
    """CRC-32/MPEG-2 from zlib's reflected CRC-32: reflect input bytes and output, undo the final xor."""
    rev8 = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))
    reflected = zlib.crc32(data.translate(rev8))
    return int(f"{reflected:032b}"[::-1], 2) ^ 0xFFFFFFFF


def test_check_values():
    assert crc32_mpeg2(b"123456789") == 0x0376E6E7  # CRC-32/MPEG-2 catalogue check value
    assert crc16_ccitt(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE catalogue check value


@pytest.mark.parametrize("n_words", [1, 2, 3, 17, 97, 122])
def test_word_crc_matches_definition_and_independent_references(n_words):
    rng = np.random.default_rng(n_words)
    data = rng.integers(0, 256, 4 * n_words, dtype=np.uint8).tobytes()
    words = struct.unpack(f"<{n_words}I", data)
    expected = reference_word_crc(words)
    assert crc32_words(words) == expected
    assert FixedLengthCrc32(4 * n_words)(data) == expected
    assert Crc32Mpeg2.calc(swap_words(data)) == expected
    assert mpeg2_via_zlib(swap_words(data)) == expected


def test_fixed_length_crc_on_lowcmd_size_random_messages():
    crc = FixedLengthCrc32(488)
    for _ in range(20):
        data = os.urandom(488)
        assert crc(data) == Crc32Mpeg2.calc(swap_words(data))


def test_fixed_length_crc_rejects_other_lengths():
    with pytest.raises(LengthError):
        FixedLengthCrc32(8)(b"\x00" * 12)
    with pytest.raises(ValueError):
        FixedLengthCrc32(6)
