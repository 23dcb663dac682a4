"""The A1 low-level CRC (unitree_legged_sdk `crc32`) as a per-position lookup table.

The SDK's CRC (polynomial 0x04C11DB7, MSB first, init 0xFFFFFFFF, no reflection, no final XOR)
runs over the frame's 32-bit little-endian words. It is affine over GF(2): crc(frame) =
crc(zeros) XOR (XOR over byte positions i of T[i][frame[i]]), where T[i][v] is what byte value v
at position i contributes. Both A1 frames have fixed lengths, so the table is built once per
length and one CRC is a gather plus an XOR reduction in numpy (a few microseconds), where a
pure-Python byte loop costs ~0.12 ms per frame (PROTOCOL.md, "CRC").
"""
from __future__ import annotations

import numpy as np

POLY = 0x04C11DB7
INIT = 0xFFFFFFFF


def crc32_words(words: "list[int] | tuple[int, ...]") -> int:
    """The SDK's bit-by-bit routine over 32-bit words (the reference the table is checked against)."""
    crc = INIT
    for w in words:
        for bit in range(31, -1, -1):
            top = crc & 0x80000000
            crc = (crc << 1) & 0xFFFFFFFF
            if top:
                crc ^= POLY
            if (w >> bit) & 1:
                crc ^= POLY
    return crc


class CrcTable:
    """The CRC of the first `4 * n_words` bytes of a frame (the SDK covers len/4 - 1 words)."""

    def __init__(self, n_words: int) -> None:
        self.n_bytes = 4 * n_words
        n_bits = 32 * n_words
        # A one bit streamed at index j (0 first) of n_bits contributes x^(n_bits - 1 - j + 32) mod P.
        powers = np.empty(n_bits, dtype=np.uint32)
        r = POLY  # x^32 mod P
        for k in range(n_bits):       # powers[k] = x^(32 + k) mod P
            powers[k] = r
            r = ((r << 1) & 0xFFFFFFFF) ^ (POLY if r & 0x80000000 else 0)
        # Byte i = word w, byte s: bit b of that byte is bit 8s + b of the little-endian word,
        # streamed at j = 32 w + 31 - (8 s + b).
        i = np.arange(self.n_bytes)
        w, s = i // 4, i % 4
        table = np.zeros((self.n_bytes, 256), dtype=np.uint32)
        values = np.arange(256)
        for b in range(8):
            j = 32 * w + 31 - (8 * s + b)
            contrib = powers[n_bits - 1 - j]                      # (n_bytes,)
            table ^= np.where((values >> b) & 1, contrib[:, None], np.uint32(0)).astype(np.uint32)
        self._flat = table.reshape(-1)
        self._offsets = (np.arange(self.n_bytes, dtype=np.intp) * 256)
        self._index = np.empty(self.n_bytes, dtype=np.intp)
        self.zero_crc = crc32_words([0] * n_words)

    def __call__(self, frame: "bytes | bytearray | memoryview") -> int:
        """CRC of frame[:n_bytes] (the frame may be longer: the CRC field itself is not covered)."""
        return self.of_array(np.frombuffer(frame, dtype=np.uint8, count=self.n_bytes))

    def of_array(self, data: np.ndarray) -> int:
        """The same for a uint8 array of exactly n_bytes (a view kept by the caller: no copy)."""
        idx = self._index
        np.add(self._offsets, data, out=idx)
        return self.zero_crc ^ int(np.bitwise_xor.reduce(self._flat.take(idx)))
