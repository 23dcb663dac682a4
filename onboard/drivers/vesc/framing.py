"""How VESC COMM packets travel (PROTOCOL.md beside this file): pure functions, no I/O.

  * CRC-16/XMODEM, over the payload in both transports.
  * COMM over CAN: the multi-frame rx buffer (FILL_RX_BUFFER[_LONG] + PROCESS_RX_BUFFER with
    the CRC) or one PROCESS_SHORT_BUFFER frame.
  * UART framing: 0x02 len / 0x03 len16 / 0x04 len24, payload, CRC-16/XMODEM (high byte
    first), 0x03. The stream parser resynchronises byte by byte like the firmware's and
    accounts for every byte it was given.
"""

from __future__ import annotations


import enum
from dataclasses import dataclass
from typing import NamedTuple

from onboard.drivers.vesc.can_frames import CanPacket, can_id


# ---------------------------------------------------------------------------------------
# CRC-16/XMODEM (poly 0x1021, init 0, no reflection, no xor-out): util/crc.c

def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/XMODEM of data; check value crc16(b"123456789") == 0x31C3."""
    crc = 0
    table = _CRC_TABLE
    for b in data:
        crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ b]
    return crc


# ---------------------------------------------------------------------------------------
# COMM over CAN: multi-frame rx buffer (comm_can.c)

class SendMode(enum.IntEnum):
    PROCESS_AND_REPLY = 0
    IS_REPLY = 1
    PROCESS_NO_REPLY = 2
    PROCESS_REPLY_LOCAL = 3


RX_BUFFER_SIZE = 512        # PACKET_MAX_PL_LEN
_SHORT_MAX = 6
_FILL_LIMIT = 255           # FILL_RX_BUFFER offsets are one byte


def encode_can_buffer(payload: bytes, target_id: int, sender_id: int,
                      send_mode: int = SendMode.PROCESS_AND_REPLY) -> list[tuple[int, bytes]]:
    """Frames (extended ID, data) that carry one COMM packet to target_id, in send order.

    Mirrors comm_can_send_buffer: <= 6 bytes go in one PROCESS_SHORT_BUFFER; longer ones in
    7-byte FILL_RX_BUFFER chunks at offsets 0, 7, ..., 252, FILL_RX_BUFFER_LONG 6-byte chunks
    from offset 259 on, then PROCESS_RX_BUFFER with the length and CRC.
    """
    n = len(payload)
    if not 1 <= n <= RX_BUFFER_SIZE:
        raise ValueError(f"COMM payload of {n} bytes; allowed 1..{RX_BUFFER_SIZE}")
    if not 0 <= sender_id <= 255:
        raise ValueError(f"sender id {sender_id} out of range 0..255")
    if n <= _SHORT_MAX:
        return [(can_id(CanPacket.PROCESS_SHORT_BUFFER, target_id),
                 bytes((sender_id, send_mode)) + payload)]
    frames: list[tuple[int, bytes]] = []
    fill = can_id(CanPacket.FILL_RX_BUFFER, target_id)
    offset = 0
    while offset < n and offset <= _FILL_LIMIT:
        frames.append((fill, bytes((offset,)) + payload[offset:offset + 7]))
        offset += 7
    fill_long = can_id(CanPacket.FILL_RX_BUFFER_LONG, target_id)
    while offset < n:
        frames.append((fill_long, offset.to_bytes(2, "big") + payload[offset:offset + 6]))
        offset += 6
    crc = crc16(payload)
    frames.append((can_id(CanPacket.PROCESS_RX_BUFFER, target_id),
                   bytes((sender_id, send_mode)) + n.to_bytes(2, "big") + crc.to_bytes(2, "big")))
    return frames


class CanBufferPacket(NamedTuple):
    sender_id: int
    send_mode: int
    payload: bytes


@dataclass
class CanBufferCounters:
    packets: int = 0
    crc_errors: int = 0
    incomplete: int = 0      # PROCESS for bytes that no FILL frame delivered
    malformed: int = 0       # wrong DLC, offset past the buffer, length 0 or too long


class CanBufferAssembler:
    """Receiver side of the multi-frame buffer for one node ID (host or VESC).

    Like the firmware it keeps one rx buffer; unlike the firmware it also tracks which bytes
    were filled since the last PROCESS, so a lost FILL frame is reported as "incomplete"
    instead of being CRC-checked against stale bytes. One exception: a retransmission of the
    packet that was incomplete (its PROCESS names the same length and CRC, as the VESC's reply
    to a repeated request does) may use the bytes the earlier attempt delivered, so a long reply
    (the ~70 frames of an app configuration) completes over a lossy bus in a few attempts; the
    CRC still checks every byte.
    """

    def __init__(self) -> None:
        self._buf = bytearray(RX_BUFFER_SIZE)
        self._filled = bytearray(RX_BUFFER_SIZE)
        self._carried = bytearray(RX_BUFFER_SIZE)    # filled by the last incomplete attempt
        self._carried_key: tuple[int, int] | None = None
        self.counters = CanBufferCounters()

    def feed(self, cmd: int, data: bytes | bytearray) -> CanBufferPacket | None:
        """Feed one buffer frame (cmd = FILL_RX_BUFFER.. PROCESS_SHORT_BUFFER); returns a
        complete packet when one is finished and valid, else None."""
        n = len(data)
        if cmd == CanPacket.FILL_RX_BUFFER:
            if n < 2:
                self.counters.malformed += 1
                return None
            self._fill(data[0], data[1:])
        elif cmd == CanPacket.FILL_RX_BUFFER_LONG:
            if n < 3:
                self.counters.malformed += 1
                return None
            self._fill((data[0] << 8) | data[1], data[2:])
        elif cmd == CanPacket.PROCESS_RX_BUFFER:
            return self._process(data)
        elif cmd == CanPacket.PROCESS_SHORT_BUFFER:
            if n < 3:
                self.counters.malformed += 1
                return None
            self.counters.packets += 1
            return CanBufferPacket(data[0], data[1], bytes(data[2:]))
        else:
            self.counters.malformed += 1
        return None

    def _fill(self, offset: int, chunk: bytes | bytearray) -> None:
        end = offset + len(chunk)
        if end > RX_BUFFER_SIZE:
            self.counters.malformed += 1
            return
        self._buf[offset:end] = chunk
        self._filled[offset:end] = b"\x01" * len(chunk)

    def _process(self, data: bytes | bytearray) -> CanBufferPacket | None:
        if len(data) < 6:
            self.counters.malformed += 1
            return None
        sender, mode = data[0], data[1]
        length = (data[2] << 8) | data[3]
        crc = (data[4] << 8) | data[5]
        filled, key = self._filled, (length, crc)
        if key == self._carried_key:
            filled[:length] = bytes(a | b for a, b in zip(filled[:length], self._carried[:length]))
        carried, self._carried_key = None, None
        try:
            if not 1 <= length <= RX_BUFFER_SIZE:
                self.counters.malformed += 1
                return None
            if filled.find(0, 0, length) >= 0:
                self.counters.incomplete += 1
                carried = key
                return None
            payload = bytes(self._buf[:length])
            if crc16(payload) != crc:
                self.counters.crc_errors += 1
                return None
            self.counters.packets += 1
            return CanBufferPacket(sender, mode, payload)
        finally:
            if carried is not None:
                self._carried[:], self._carried_key = filled, carried
            filled[:] = bytes(RX_BUFFER_SIZE)



# ---------------------------------------------------------------------------------------
# UART framing (packet.c)

UART_MAX_PAYLOAD = 512
_STOP = 0x03


def encode_packet(payload: bytes) -> bytes:
    """Frame one COMM payload for the UART (shortest header that fits)."""
    n = len(payload)
    if not 1 <= n <= 0xFFFFFF:
        raise ValueError(f"VESC packet payload of {n} bytes; allowed 1..16777215")
    if n <= 0xFF:
        head = bytes((0x02, n))
    elif n <= 0xFFFF:
        head = b"\x03" + n.to_bytes(2, "big")
    else:
        head = b"\x04" + n.to_bytes(3, "big")
    return head + payload + crc16(payload).to_bytes(2, "big") + b"\x03"


@dataclass
class UartCounters:
    """Every byte fed ends up in exactly one of bytes_framed, bytes_discarded or pending."""

    bytes_in: int = 0
    bytes_framed: int = 0       # bytes of good frames
    bytes_discarded: int = 0    # garbage, bytes of rejected candidates, flushed remnants
    packets: int = 0
    crc_errors: int = 0
    stop_errors: int = 0
    length_errors: int = 0      # zero or above max_payload
    truncated: int = 0          # flushes that dropped a partial frame (after a silence)
    abandoned: int = 0          # partial candidates skipped for a valid frame behind them


class UartPacketParser:
    """Stream parser: feed arbitrary chunks, get complete payloads.

    On a rejected candidate (bad length, stop byte or CRC) only its start byte is dropped and
    the scan restarts at the next byte, so a good frame hidden inside a corrupted one is found.
    A candidate still waiting for bytes is abandoned as soon as a complete, valid frame starts
    later in the buffer: a corrupted length byte would otherwise hold every following frame
    back by up to max_payload bytes (44 ms at 115200 baud). After a silence, flush() gives up
    on whatever is left (the firmware resets its parser on an rx timeout the same way).
    """

    def __init__(self, max_payload: int = UART_MAX_PAYLOAD) -> None:
        self._buf = bytearray()
        self.max_payload = max_payload
        self.counters = UartCounters()

    @property
    def pending(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes | bytearray) -> list[bytes]:
        self.counters.bytes_in += len(data)
        self._buf += data
        return self._drain()

    def flush(self) -> int:
        """Give up on a partial frame after a silence; returns the bytes dropped. (Nothing
        complete can be queued behind it: feed() already took any valid frame it saw.)"""
        n = len(self._buf)
        if n:
            self.counters.truncated += 1
            self._discard(n)
        return n

    def _drain(self) -> list[bytes]:
        out: list[bytes] = []
        while True:
            payload = self._next()
            if payload is None:
                return out
            out.append(payload)

    def _discard(self, n: int) -> None:
        del self._buf[:n]
        self.counters.bytes_discarded += n

    def _check(self, i: int) -> tuple[str, int]:
        """Status of the candidate starting at buf[i] (a start byte): ok | incomplete |
        length | stop | crc, and its total size when known."""
        buf = self._buf
        head = buf[i]                       # 1 start byte + (start - 1) length bytes
        if len(buf) - i < head:
            return "incomplete", 0
        length = int.from_bytes(buf[i + 1:i + head], "big")
        if length == 0 or length > self.max_payload:
            return "length", 0
        total = head + length + 3
        if len(buf) - i < total:
            return "incomplete", total
        if buf[i + total - 1] != _STOP:
            return "stop", total
        crc = (buf[i + total - 3] << 8) | buf[i + total - 2]
        if crc16(memoryview(buf)[i + head:i + head + length]) != crc:
            return "crc", total
        return "ok", total

    def _later_frame(self) -> int | None:
        buf = self._buf
        for i in range(1, len(buf)):
            if buf[i] in (2, 3, 4) and self._check(i)[0] == "ok":
                return i
        return None

    def _next(self) -> bytes | None:
        buf = self._buf
        c = self.counters
        while buf:
            start = buf[0]
            if start not in (2, 3, 4):
                self._discard(_skip_to_start(buf))
                continue
            status, total = self._check(0)
            if status == "ok":
                payload = bytes(buf[start:total - 3])
                del buf[:total]
                c.bytes_framed += total
                c.packets += 1
                return payload
            if status == "incomplete":
                later = self._later_frame()
                if later is None:
                    return None
                c.abandoned += 1
                self._discard(later)
                continue
            if status == "length":
                c.length_errors += 1
            elif status == "stop":
                c.stop_errors += 1
            else:
                c.crc_errors += 1
            self._discard(1)
        return None


def _skip_to_start(buf: bytearray) -> int:
    """Number of leading bytes before the next possible start byte (2, 3 or 4)."""
    best = len(buf)
    for s in (b"\x02", b"\x03", b"\x04"):
        i = buf.find(s, 0, best)
        if 0 <= i < best:
            best = i
    return best
