"""Checksums used on the wire.

CRC-32 here is the one the STM32 CRC unit computes and Unitree's LowCmd /
LowState use: polynomial 0x04C11DB7, init 0xFFFFFFFF, no reflection, no final
xor, over little-endian 32-bit words fed most significant bit first. Over a
plain byte stream the same register is CRC-32/MPEG-2; over a struct of LE
words it equals CRC-32/MPEG-2 of the struct with each 4-byte word reversed.

Two implementations of that one CRC:
- `crc32_mpeg2` / `crc32_words`: byte-table driven, for the few bytes of a CAN frame.
- `FixedLengthCrc32`: for a fixed-size struct (LowCmd, LowState). A CRC without
  final xor is affine in the message bits, so the CRC of an n-byte message is
  K xor (xor over positions p of C[p, byte_p]); C is precomputed once per
  length and the per-message cost is one gather plus one xor-reduce in NumPy.

CRC-16 (telemetry CAN frames) is CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF,
no reflection, no final xor (binascii.crc_hqx).
"""

from __future__ import annotations

import binascii
import struct
from collections.abc import Iterable

import numpy as np

from firmware_bridge.errors import LengthError

CRC32_POLY = 0x04C11DB7
CRC32_INIT = 0xFFFFFFFF
CRC16_INIT = 0xFFFF
_MASK32 = 0xFFFFFFFF


def _build_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        reg = byte << 24
        for _ in range(8):
            reg = ((reg << 1) ^ CRC32_POLY) if reg & 0x80000000 else (reg << 1)
        table.append(reg & _MASK32)
    return tuple(table)


CRC32_TABLE = _build_table()  # (256,) register after shifting one byte through a zero register
_TABLE_NP = np.array(CRC32_TABLE, dtype=np.uint32)  # (256,)


def crc32_mpeg2(data: bytes | bytearray | memoryview, crc: int = CRC32_INIT) -> int:
    """CRC-32/MPEG-2 of a byte stream (table-driven, MSB first)."""
    table = CRC32_TABLE
    for byte in bytes(data):
        crc = ((crc << 8) & _MASK32) ^ table[(crc >> 24) ^ byte]
    return crc


def crc32_words(words: Iterable[int]) -> int:
    """STM32/Unitree CRC-32 over 32-bit words (each fed MSB first)."""
    words = tuple(words)
    return crc32_mpeg2(struct.pack(f">{len(words)}I", *words))


class FixedLengthCrc32:
    """Vectorised STM32/Unitree CRC-32 of an `n_bytes` struct of little-endian words."""

    def __init__(self, n_bytes: int) -> None:
        if n_bytes <= 0 or n_bytes % 4:
            raise ValueError(f"a word CRC needs a positive multiple of 4 bytes, got {n_bytes}")
        self.n_bytes = n_bytes
        stream = np.empty((n_bytes, 256), dtype=np.uint32)  # (n_bytes, 256) by stream position
        contrib = _TABLE_NP.copy()  # a byte at the last stream position
        stream[n_bytes - 1] = contrib
        for pos in range(n_bytes - 2, -1, -1):
            contrib = (contrib << np.uint32(8)) ^ _TABLE_NP[contrib >> np.uint32(24)]
            stream[pos] = contrib
        # struct byte i (word i//4, byte i%4 counted from the LSB) is fed at stream position 4*(i//4)+3-i%4
        idx = np.arange(n_bytes)
        self._by_struct_byte = np.ascontiguousarray(stream[(idx // 4) * 4 + 3 - idx % 4])  # (n_bytes, 256)
        self._rows = idx  # (n_bytes,)
        init = CRC32_INIT
        for _ in range(n_bytes):  # the init register pushed through n zero bytes
            init = ((init << 8) & _MASK32) ^ CRC32_TABLE[init >> 24]
        self._init_term = np.uint32(init)

    def __call__(self, data: bytes | bytearray | memoryview | np.ndarray) -> int:
        buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.view(np.uint8)
        if buf.size != self.n_bytes:
            raise LengthError(f"CRC over {self.n_bytes} bytes, got {buf.size}")
        terms = self._by_struct_byte[self._rows, buf]  # (n_bytes,)
        return int(np.bitwise_xor.reduce(terms) ^ self._init_term)


def crc16_ccitt(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE."""
    return binascii.crc_hqx(bytes(data), CRC16_INIT)
