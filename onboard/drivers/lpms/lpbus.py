"""LPBUS framing for the LP-Research LPMS-BE1 IMU: frame layout, checksum, stream parser.

Pure functions and small stateful parsers only: no I/O, no clock. Commands and their replies
are in commands.py, the streamed data packets in packets.py.

Wire format (PROTOCOL.md beside this file, section 2), identical in both directions::

    0x3A | sensor_id u16 | command u16 | length u16 | data[length] | LRC u16 | 0x0D 0x0A

All integers little-endian; LRC is the plain 16-bit sum of the id, command, length and data
bytes (start byte excluded). `_encode` frames any command unchecked; the only public
encoder, commands.encode_frame, refuses the destructive ones.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

START = 0x3A
END = b"\r\n"
HEADER = struct.Struct("<HHH")
HEADER_LEN = 7  # start byte + id + command + length
OVERHEAD = 11  # header + LRC + CR LF
DEFAULT_MAX_DATA_LEN = 512


class LpmsError(ValueError):
    """A frame, reply or request that the LPBUS protocol (or our safety rules) does not allow."""



@dataclass(frozen=True, slots=True)
class Frame:
    """One LPBUS frame, already checked (LRC and terminator)."""

    sensor_id: int
    command: int
    data: bytes


def lrc(body: bytes | bytearray | memoryview) -> int:
    """LPBUS checksum: plain 16-bit byte sum of id, command, length and data."""
    return sum(body) & 0xFFFF


def _check_u16(name: str, value: int) -> None:
    if not 0 <= value <= 0xFFFF:
        raise LpmsError(f"{name} must be an integer in 0..65535, got {value!r}")


def _encode(sensor_id: int, command: int, data: bytes) -> bytes:
    _check_u16("sensor_id", sensor_id)
    _check_u16("command", command)
    _check_u16("data length", len(data))
    body = HEADER.pack(sensor_id, command, len(data)) + bytes(data)
    return bytes((START,)) + body + struct.pack("<H", lrc(body)) + END



@dataclass
class ParserCounters:
    """What the parser did with every byte: bytes_fed == bytes_in_frames + bytes_dropped + buffered."""

    bytes_fed: int = 0
    bytes_in_frames: int = 0
    frames_ok: int = 0
    garbage_bytes: int = 0  # bytes skipped while looking for a start byte
    bad_checksum: int = 0
    bad_terminator: int = 0  # usually a truncated frame followed by the next one
    bad_length: int = 0  # header announced more than max_data_len bytes
    flushed_bytes: int = 0  # partial frame discarded by reset()

    @property
    def resyncs(self) -> int:
        """Rejected start bytes; each one is a dropped byte and a restart one byte later."""
        return self.bad_checksum + self.bad_terminator + self.bad_length

    @property
    def bytes_dropped(self) -> int:
        return self.garbage_bytes + self.resyncs + self.flushed_bytes


class FrameParser:
    """Incremental LPBUS frame parser for arbitrary byte chunks.

    Rejecting a candidate drops only its start byte and restarts the search one byte later,
    because a real frame may begin inside a corrupted one (e.g. after a truncated frame).
    A smaller `max_data_len` (the longest frame the device expects) bounds how long a corrupt
    length field can delay good frames behind it.
    """

    def __init__(self, max_data_len: int = DEFAULT_MAX_DATA_LEN) -> None:
        if not 0 <= max_data_len <= 0xFFFF:
            raise LpmsError(f"max_data_len must be in 0..65535, got {max_data_len!r}")
        self.max_data_len = max_data_len
        self.counters = ParserCounters()
        self._buf = bytearray()

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def reset(self) -> None:
        """Drop a partial frame (e.g. after reopening the port); counted as flushed."""
        self.counters.flushed_bytes += len(self._buf)
        self._buf.clear()

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[Frame]:
        """Add bytes, return every complete good frame now available, in stream order."""
        c = self.counters
        c.bytes_fed += len(chunk)
        buf = self._buf
        buf += chunk
        frames: list[Frame] = []
        pos = 0
        n = len(buf)
        while True:
            start = buf.find(START, pos)
            if start < 0:
                c.garbage_bytes += n - pos
                pos = n
                break
            c.garbage_bytes += start - pos
            pos = start
            if n - pos < HEADER_LEN:
                break
            sensor_id, command, length = HEADER.unpack_from(buf, pos + 1)
            if length > self.max_data_len:
                c.bad_length += 1
                pos += 1
                continue
            end = pos + OVERHEAD + length
            if end > n:
                break
            lrc_at = pos + HEADER_LEN + length
            if buf[lrc_at + 2] != 0x0D or buf[lrc_at + 3] != 0x0A:
                c.bad_terminator += 1
                pos += 1
                continue
            if sum(buf[pos + 1 : lrc_at]) & 0xFFFF != buf[lrc_at] | (buf[lrc_at + 1] << 8):
                c.bad_checksum += 1
                pos += 1
                continue
            frames.append(Frame(sensor_id, command, bytes(buf[pos + HEADER_LEN : lrc_at])))
            c.frames_ok += 1
            c.bytes_in_frames += end - pos
            pos = end
        del buf[:pos]
        return frames
