"""VESC codec (vedderb/bldc firmware; PROTOCOL.md beside this file): pure functions, no I/O.

Three layers, all big-endian scaled integers ("float16/32" in VESC speak is int ÷ scale):
  * CAN simple commands and status broadcasts: 29-bit ID = cmd << 8 | VESC ID, 4-8 bytes.
  * COMM packets tunnelled over CAN in the multi-frame rx buffer (FILL_RX_BUFFER[_LONG] +
    PROCESS_RX_BUFFER with a CRC-16 over the payload) or in one PROCESS_SHORT_BUFFER frame.
  * UART framing: 0x02 len / 0x03 len16 / 0x04 len24, payload, CRC-16/XMODEM (high byte
    first), 0x03. The stream parser resynchronises byte by byte like the firmware's and
    accounts for every byte it was given.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from typing import NamedTuple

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
# Scaled integers

INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1


def scaled_int32(value: float, scale: float, name: str) -> int:
    """round(value * scale) saturated to int32; NaN is refused (it has no safe meaning).

    Rounding, not the firmware's truncation: 3.3 A * 1000 is 3299.9999... in binary and
    would otherwise be sent as 3.299 A.
    """
    if value != value:
        raise ValueError(f"{name} is NaN; a finite number is required")
    scaled = value * scale
    if scaled >= INT32_MAX:
        return INT32_MAX
    if scaled <= INT32_MIN:
        return INT32_MIN
    return round(scaled)


# ---------------------------------------------------------------------------------------
# CAN: IDs, simple commands, status frames

class CanPacket(enum.IntEnum):
    """CAN_PACKET_ID (datatypes.h), the command byte of the extended ID."""

    SET_DUTY = 0
    SET_CURRENT = 1
    SET_CURRENT_BRAKE = 2
    SET_RPM = 3
    SET_POS = 4
    FILL_RX_BUFFER = 5
    FILL_RX_BUFFER_LONG = 6
    PROCESS_RX_BUFFER = 7
    PROCESS_SHORT_BUFFER = 8
    STATUS = 9
    SET_CURRENT_REL = 10
    SET_CURRENT_BRAKE_REL = 11
    SET_CURRENT_HANDBRAKE = 12
    SET_CURRENT_HANDBRAKE_REL = 13
    STATUS_2 = 14
    STATUS_3 = 15
    STATUS_4 = 16
    STATUS_5 = 27
    STATUS_6 = 58


BROADCAST_ID = 255
MAX_EXTENDED_ID = (1 << 29) - 1


def can_id(cmd: int, vesc_id: int) -> int:
    """29-bit extended ID: bits 15..8 command, bits 7..0 target (or sender) VESC ID."""
    if not 0 <= vesc_id <= 255:
        raise ValueError(f"VESC CAN id {vesc_id} out of range 0..255")
    return (cmd << 8) | vesc_id


def split_can_id(arbitration_id: int) -> tuple[int, int]:
    """(command, VESC ID) of an extended ID; bits 28..16 are unused by the firmware."""
    return (arbitration_id >> 8) & 0xFF, arbitration_id & 0xFF


def _simple(cmd: CanPacket, vesc_id: int, value: float, scale: float,
            name: str) -> tuple[int, bytes]:
    return can_id(cmd, vesc_id), struct.pack(">i", scaled_int32(value, scale, name))


def can_set_duty(vesc_id: int, duty: float) -> tuple[int, bytes]:
    return _simple(CanPacket.SET_DUTY, vesc_id, duty, 1e5, "duty")


def can_set_current(vesc_id: int, amps: float) -> tuple[int, bytes]:
    """4-byte form only: the 6-byte off-delay form is decoded inconsistently (PROTOCOL.md section 2)."""
    return _simple(CanPacket.SET_CURRENT, vesc_id, amps, 1e3, "current")


def can_set_current_brake(vesc_id: int, amps: float) -> tuple[int, bytes]:
    return _simple(CanPacket.SET_CURRENT_BRAKE, vesc_id, amps, 1e3, "brake current")


def can_set_rpm(vesc_id: int, erpm: float) -> tuple[int, bytes]:
    return _simple(CanPacket.SET_RPM, vesc_id, erpm, 1.0, "erpm")


def can_set_pos(vesc_id: int, degrees: float) -> tuple[int, bytes]:
    """Single-turn angle; meaningless on a sensorless motor (PROTOCOL.md section 8)."""
    return _simple(CanPacket.SET_POS, vesc_id, degrees, 1e6, "position")


class Status1(NamedTuple):
    vesc_id: int
    erpm: float
    current: float       # A, motor current
    duty: float


class Status2(NamedTuple):
    vesc_id: int
    amp_hours: float
    amp_hours_charged: float


class Status3(NamedTuple):
    vesc_id: int
    watt_hours: float
    watt_hours_charged: float


class Status4(NamedTuple):
    vesc_id: int
    temp_fet: float      # deg C
    temp_motor: float    # deg C
    current_in: float    # A
    pid_pos: float       # deg


class Status5(NamedTuple):
    vesc_id: int
    tachometer: int      # counts, 6 per electrical revolution
    v_in: float          # V


class Status6(NamedTuple):
    vesc_id: int
    adc1: float
    adc2: float
    adc3: float
    ppm: float


StatusFrame = Status1 | Status2 | Status3 | Status4 | Status5 | Status6

_S_I32_I16_I16 = struct.Struct(">ihh")
_S_I32_I32 = struct.Struct(">ii")
_S_4I16 = struct.Struct(">hhhh")
_S_I32_I16 = struct.Struct(">ih")
STATUS_COMMANDS = frozenset({9, 14, 15, 16, 27, 58})


def decode_status(arbitration_id: int, data: bytes | bytearray) -> StatusFrame | None:
    """Decode a status broadcast; None if the ID is not a status or the frame is short.

    The low ID byte is the *sender's* VESC ID. Every field is a bounded integer ÷ scale, so
    no byte pattern decodes outside the representable range.
    """
    cmd = (arbitration_id >> 8) & 0xFF
    sender = arbitration_id & 0xFF
    n = len(data)
    if cmd == 9:
        if n < 8:
            return None
        erpm, cur, duty = _S_I32_I16_I16.unpack_from(data)
        return Status1(sender, float(erpm), cur / 10.0, duty / 1000.0)
    if cmd == 27:
        if n < 6:
            return None
        tacho, vin = _S_I32_I16.unpack_from(data)
        return Status5(sender, tacho, vin / 10.0)
    if cmd == 16:
        if n < 8:
            return None
        fet, mot, cin, pos = _S_4I16.unpack_from(data)
        return Status4(sender, fet / 10.0, mot / 10.0, cin / 10.0, pos / 50.0)
    if cmd == 14 or cmd == 15:
        if n < 8:
            return None
        a, b = _S_I32_I32.unpack_from(data)
        cls = Status2 if cmd == 14 else Status3
        return cls(sender, a / 1e4, b / 1e4)
    if cmd == 58:
        if n < 8:
            return None
        a1, a2, a3, ppm = _S_4I16.unpack_from(data)
        return Status6(sender, a1 / 1e3, a2 / 1e3, a3 / 1e3, ppm / 1e3)
    return None


# ---------------------------------------------------------------------------------------
# COMM packets (commands.c)

class Comm(enum.IntEnum):
    FW_VERSION = 0
    GET_VALUES = 4
    SET_DUTY = 5
    SET_CURRENT = 6
    SET_CURRENT_BRAKE = 7
    SET_RPM = 8
    SET_POS = 9
    ALIVE = 30
    FORWARD_CAN = 34
    GET_VALUES_SELECTIVE = 50


def _comm_i32(comm: Comm, value: float, scale: float, name: str) -> bytes:
    return struct.pack(">Bi", comm, scaled_int32(value, scale, name))


def comm_get_values() -> bytes:
    return bytes((Comm.GET_VALUES,))


def comm_fw_version() -> bytes:
    return bytes((Comm.FW_VERSION,))


def comm_alive() -> bytes:
    """Resets the firmware command timeout without changing the setpoint."""
    return bytes((Comm.ALIVE,))


def comm_set_duty(duty: float) -> bytes:
    return _comm_i32(Comm.SET_DUTY, duty, 1e5, "duty")


def comm_set_current(amps: float) -> bytes:
    return _comm_i32(Comm.SET_CURRENT, amps, 1e3, "current")


def comm_set_current_brake(amps: float) -> bytes:
    return _comm_i32(Comm.SET_CURRENT_BRAKE, amps, 1e3, "brake current")


def comm_set_rpm(erpm: float) -> bytes:
    return _comm_i32(Comm.SET_RPM, erpm, 1.0, "erpm")


def comm_set_pos(degrees: float) -> bytes:
    return _comm_i32(Comm.SET_POS, degrees, 1e6, "position")


def comm_forward_can(target_id: int, inner: bytes) -> bytes:
    """Ask the UART-attached VESC to forward a COMM packet to another VESC on its CAN bus."""
    if not 0 <= target_id <= 255:
        raise ValueError(f"forward target id {target_id} out of range 0..255")
    return bytes((Comm.FORWARD_CAN, target_id)) + inner


GET_VALUES_LEN = 74


@dataclass(frozen=True, slots=True)
class VescValues:
    """COMM_GET_VALUES reply (current firmware layout, PROTOCOL.md section 6; not pyvesc's)."""

    temp_fet: float
    temp_motor: float
    avg_motor_current: float
    avg_input_current: float
    avg_id: float
    avg_iq: float
    duty_now: float
    rpm: float
    v_in: float
    amp_hours: float
    amp_hours_charged: float
    watt_hours: float
    watt_hours_charged: float
    tachometer: int
    tachometer_abs: int
    fault_code: int
    pid_pos_now: float
    controller_id: int
    temp_mos: tuple[float, float, float]
    avg_vd: float
    avg_vq: float
    status: int

    @property
    def timeout_active(self) -> bool:
        return bool(self.status & 1)

    @property
    def kill_switch_active(self) -> bool:
        return bool(self.status & 2)


_GET_VALUES = struct.Struct(">hhiiiihihiiiiiiBiBhhhiiB")
assert _GET_VALUES.size == GET_VALUES_LEN - 1


def parse_get_values(payload: bytes | bytearray) -> VescValues:
    """Parse a COMM_GET_VALUES reply payload (ID byte first). Extra trailing bytes (newer
    firmware) are ignored; a shorter or foreign payload raises ValueError."""
    if not payload or payload[0] != Comm.GET_VALUES:
        raise ValueError(f"not a COMM_GET_VALUES reply (first byte "
                         f"{payload[0] if payload else None}, expected 4)")
    if len(payload) < GET_VALUES_LEN:
        raise ValueError(f"COMM_GET_VALUES reply has {len(payload)} bytes, "
                         f"expected at least {GET_VALUES_LEN}")
    f = _GET_VALUES.unpack_from(payload, 1)
    return VescValues(
        temp_fet=f[0] / 10.0, temp_motor=f[1] / 10.0,
        avg_motor_current=f[2] / 100.0, avg_input_current=f[3] / 100.0,
        avg_id=f[4] / 100.0, avg_iq=f[5] / 100.0, duty_now=f[6] / 1000.0,
        rpm=float(f[7]), v_in=f[8] / 10.0,
        amp_hours=f[9] / 1e4, amp_hours_charged=f[10] / 1e4,
        watt_hours=f[11] / 1e4, watt_hours_charged=f[12] / 1e4,
        tachometer=f[13], tachometer_abs=f[14], fault_code=f[15],
        pid_pos_now=f[16] / 1e6, controller_id=f[17],
        temp_mos=(f[18] / 10.0, f[19] / 10.0, f[20] / 10.0),
        avg_vd=f[21] / 1000.0, avg_vq=f[22] / 1000.0, status=f[23])


def encode_get_values_reply(v: VescValues) -> bytes:
    """The firmware side of COMM_GET_VALUES, for emulators and round-trip tests."""
    return bytes((Comm.GET_VALUES,)) + _GET_VALUES.pack(
        round(v.temp_fet * 10), round(v.temp_motor * 10),
        round(v.avg_motor_current * 100), round(v.avg_input_current * 100),
        round(v.avg_id * 100), round(v.avg_iq * 100), round(v.duty_now * 1000),
        round(v.rpm), round(v.v_in * 10),
        round(v.amp_hours * 1e4), round(v.amp_hours_charged * 1e4),
        round(v.watt_hours * 1e4), round(v.watt_hours_charged * 1e4),
        v.tachometer, v.tachometer_abs, v.fault_code, round(v.pid_pos_now * 1e6),
        v.controller_id, *(round(t * 10) for t in v.temp_mos),
        round(v.avg_vd * 1000), round(v.avg_vq * 1000), v.status)


@dataclass(frozen=True, slots=True)
class FwVersion:
    """COMM_FW_VERSION reply; fields newer firmware appends are None on older firmware."""

    major: int
    minor: int
    hw_name: str | None = None
    uuid: bytes | None = None
    pairing_done: int | None = None
    test_version: int | None = None
    hw_type: int | None = None
    custom_config_count: int | None = None
    phase_filters: int | None = None
    qml_hw: int | None = None
    qml_app: int | None = None
    nrf_flags: int | None = None
    fw_name: str | None = None
    hw_crc: int | None = None


_FW_U8_FIELDS = ("pairing_done", "test_version", "hw_type", "custom_config_count",
                 "phase_filters", "qml_hw", "qml_app", "nrf_flags")


def parse_fw_version(payload: bytes | bytearray) -> FwVersion:
    """Parse a COMM_FW_VERSION reply by length: stop at the first field that is not there."""
    if len(payload) < 3 or payload[0] != Comm.FW_VERSION:
        raise ValueError(f"not a COMM_FW_VERSION reply ({len(payload)} bytes, first byte "
                         f"{payload[0] if payload else None}, expected 0 and >= 3 bytes)")
    fields: dict[str, object] = {"major": payload[1], "minor": payload[2]}
    i = 3
    name, i = _cstring(payload, i)
    if name is None:
        return FwVersion(**fields)  # type: ignore[arg-type]
    fields["hw_name"] = name
    if i + 12 > len(payload):
        return FwVersion(**fields)  # type: ignore[arg-type]
    fields["uuid"] = bytes(payload[i:i + 12])
    i += 12
    for key in _FW_U8_FIELDS:
        if i >= len(payload):
            return FwVersion(**fields)  # type: ignore[arg-type]
        fields[key] = payload[i]
        i += 1
    fw_name, i = _cstring(payload, i)
    if fw_name is None:
        return FwVersion(**fields)  # type: ignore[arg-type]
    fields["fw_name"] = fw_name
    if i + 4 <= len(payload):
        fields["hw_crc"] = int.from_bytes(payload[i:i + 4], "big")
    return FwVersion(**fields)  # type: ignore[arg-type]


def _cstring(buf: bytes | bytearray, start: int) -> tuple[str | None, int]:
    end = buf.find(0, start)
    if end < 0:
        return None, start
    return bytes(buf[start:end]).decode("ascii", "replace"), end + 1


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
    instead of being CRC-checked against stale bytes.
    """

    def __init__(self) -> None:
        self._buf = bytearray(RX_BUFFER_SIZE)
        self._filled = bytearray(RX_BUFFER_SIZE)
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
        filled = self._filled
        try:
            if not 1 <= length <= RX_BUFFER_SIZE:
                self.counters.malformed += 1
                return None
            if filled.find(0, 0, length) >= 0:
                self.counters.incomplete += 1
                return None
            payload = bytes(self._buf[:length])
            if crc16(payload) != crc:
                self.counters.crc_errors += 1
                return None
            self.counters.packets += 1
            return CanBufferPacket(sender, mode, payload)
        finally:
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
