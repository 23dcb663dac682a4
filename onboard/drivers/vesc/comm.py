"""VESC COMM packet payloads (commands.c; PROTOCOL.md beside this file): pure functions, no I/O.

A COMM payload is an ID byte (Comm) and big-endian scaled integers. The same payload travels
in a UART frame or in the CAN rx buffer (framing.py); this module only builds requests and
parses the replies (GET_VALUES, FW_VERSION, the timeout fields of GET_APPCONF).
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

from onboard.drivers.vesc.scaled import scaled_int32


class Comm(enum.IntEnum):
    FW_VERSION = 0
    GET_VALUES = 4
    SET_DUTY = 5
    SET_CURRENT = 6
    SET_CURRENT_BRAKE = 7
    SET_RPM = 8
    SET_POS = 9
    GET_APPCONF = 17
    ALIVE = 30
    FORWARD_CAN = 34
    GET_VALUES_SELECTIVE = 50


def _comm_i32(comm: Comm, value: float, scale: float, name: str) -> bytes:
    return struct.pack(">Bi", comm, scaled_int32(value, scale, name))


def comm_get_values() -> bytes:
    return bytes((Comm.GET_VALUES,))


def comm_fw_version() -> bytes:
    return bytes((Comm.FW_VERSION,))


def comm_get_appconf() -> bytes:
    """Read the App Settings (the reply is the whole serialised app configuration)."""
    return bytes((Comm.GET_APPCONF,))


@dataclass(frozen=True)
class AppTimeout:
    """The App Settings' command timeout (PROTOCOL.md section 7): 0 ms = off."""

    signature: int
    controller_id: int
    timeout_ms: int
    brake_current: float       # A applied on expiry (0: the drive coasts)


def parse_appconf_timeout(payload: bytes | bytearray) -> AppTimeout:
    """The first fields of a COMM_GET_APPCONF reply: u32 signature, u8 controller_id, u32
    timeout_msec, float32_auto timeout_brake_current (big-endian, `confgenerator.c`)."""
    if len(payload) < 14 or payload[0] != Comm.GET_APPCONF:
        raise ValueError(f"not a COMM_GET_APPCONF reply ({len(payload)} bytes, first byte "
                         f"{payload[0] if payload else None}, expected 17 and >= 14 bytes)")
    signature, controller_id, timeout_ms, brake = struct.unpack_from(">IBII", payload, 1)
    return AppTimeout(signature, controller_id, timeout_ms, float32_auto_decode(brake))


def float32_auto_decode(word: int) -> float:
    """VESC `buffer_get_float32_auto`: 8-bit exponent (bias 126), 23-bit significand of
    [0.5, 1), sign in bit 31."""
    e, sig_i = (word >> 23) & 0xFF, word & 0x7FFFFF
    sig = 0.0 if e == 0 and sig_i == 0 else sig_i / (8388608.0 * 2.0) + 0.5
    value = math.ldexp(sig, e - 126)
    return -value if word & 0x80000000 else value


def float32_auto_encode(value: float) -> int:
    """VESC `buffer_append_float32_auto` (the emulator's side of float32_auto_decode)."""
    if value == 0.0:
        return 0
    sig, e = math.frexp(abs(value))          # abs(value) = sig * 2**e, sig in [0.5, 1)
    word = ((e + 126) & 0xFF) << 23 | int((sig - 0.5) * 2.0 * 8388608.0) & 0x7FFFFF
    return word | (0x80000000 if value < 0 else 0)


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
