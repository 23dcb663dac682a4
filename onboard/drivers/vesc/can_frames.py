"""VESC CAN simple frames (comm_can.c; PROTOCOL.md beside this file): pure functions, no I/O.

29-bit extended ID = cmd << 8 | VESC ID, 4-8 data bytes, big-endian scaled integers: the
set-point commands the host sends and the status broadcasts the VESC sends. COMM packets
carried over CAN (the multi-frame rx buffer) are in framing.py.
"""

from __future__ import annotations


import enum
import struct
from typing import NamedTuple

from onboard.drivers.vesc.scaled import scaled_int32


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
