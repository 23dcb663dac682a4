"""LPBUS codec for the LP-Research LPMS-BE1 IMU (LPMS3 / IG1-style command set).

Pure functions and small stateful parsers only: no I/O, no clock. The device driver
(`onboard.drivers.lpms.device`) and the simulator's emulator both build on this module.

Wire format (PROTOCOL.md beside this file, section 2), identical in both directions::

    0x3A | sensor_id u16 | command u16 | length u16 | data[length] | LRC u16 | 0x0D 0x0A

All integers little-endian; LRC is the plain 16-bit sum of the id, command, length and data
bytes (start byte excluded).

Safety: the BE1 speaks the IG1-style IDs, where 5 is RESTORE_FACTORY_VALUE (legacy GET_STATUS)
and 4 is WRITE_REGISTERS, a flash save (legacy GET_CONFIG). `encode_frame` refuses both; a
flash save is only possible through `write_registers(..., save_to_flash=True)`, and a factory
reset is not possible at all.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import Iterable, NamedTuple, Sequence

START = 0x3A
END = b"\r\n"
HEADER = struct.Struct("<HHH")
HEADER_LEN = 7  # start byte + id + command + length
OVERHEAD = 11  # header + LRC + CR LF
DEFAULT_MAX_DATA_LEN = 512
GRAVITY = 9.80665  # m/s^2 per g (the sensor reports accelerations in g)
DEG = math.pi / 180.0


class LpmsError(ValueError):
    """A frame, reply or request that the LPBUS protocol (or our safety rules) does not allow."""


class Command(IntEnum):
    """LPMS3/IG1-style command IDs as used by the BE1 (PROTOCOL.md section 3)."""

    REPLY_ACK = 0
    REPLY_NACK = 1
    # Dangerous, named only so that they can be recognised and refused:
    WRITE_REGISTERS = 4  # saves all settings to flash; only via write_registers(save_to_flash=True)
    RESTORE_FACTORY_VALUE = 5  # destructive factory reset; encode_frame always refuses it
    GOTO_COMMAND_MODE = 6
    GOTO_STREAM_MODE = 7
    GET_SENSOR_STATUS = 8
    GET_IMU_DATA = 9  # also the command ID of every streamed data packet
    GET_SENSOR_MODEL = 20
    GET_FIRMWARE_INFO = 21  # legacy sensors answer GET_IMU_ID (4 bytes) here
    GET_SERIAL_NUMBER = 22
    GET_FILTER_VERSION = 23
    SET_IMU_TRANSMIT_DATA = 30
    GET_IMU_TRANSMIT_DATA = 31
    SET_IMU_ID = 32
    GET_IMU_ID = 33
    SET_STREAM_FREQ = 34
    GET_STREAM_FREQ = 35
    SET_DEGRAD_OUTPUT = 36
    GET_DEGRAD_OUTPUT = 37
    SET_ORIENTATION_OFFSET = 38
    RESET_ORIENTATION_OFFSET = 39
    SET_ACC_RANGE = 50
    GET_ACC_RANGE = 51
    SET_GYR_RANGE = 60
    GET_GYR_RANGE = 61
    START_GYR_CALIBRATION = 62
    SET_ENABLE_GYR_AUTOCALIBRATION = 64
    GET_ENABLE_GYR_AUTOCALIBRATION = 65
    SET_GYR_THRESHOLD = 66
    GET_GYR_THRESHOLD = 67
    SET_FILTER_MODE = 90
    GET_FILTER_MODE = 91
    SET_UART_BAUDRATE = 130
    GET_UART_BAUDRATE = 131
    SET_UART_FORMAT = 132
    GET_UART_FORMAT = 133
    SET_LPBUS_DATA_PRECISION = 136
    GET_LPBUS_DATA_PRECISION = 137
    SET_TIMESTAMP = 152


FORBIDDEN_COMMANDS = frozenset({Command.RESTORE_FACTORY_VALUE})
FLASH_COMMANDS = frozenset({Command.WRITE_REGISTERS})

STREAM_RATES_HZ = (5, 10, 50, 100, 250, 500)
BAUD_INDEX = (19200, 38400, 57600, 115200, 230400, 256000, 460800, 921600)
BAUD_LITERAL = frozenset(BAUD_INDEX)
TEXT_REPLY_LEN = 24


class Precision(IntEnum):
    """SET/GET_LPBUS_DATA_PRECISION values."""

    FIXED16 = 0
    FLOAT32 = 1


class AngleUnit(IntEnum):
    """SET/GET_DEGRAD_OUTPUT values."""

    DEG = 0
    RAD = 1


# ---------------------------------------------------------------------------------------------
# Frames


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


def encode_frame(sensor_id: int, command: int, data: bytes = b"") -> bytes:
    """Encode one frame. Refuses RESTORE_FACTORY_VALUE (5) always and WRITE_REGISTERS (4).

    The refusal is here, in the only encoder, so no caller (CLI, harness, a typo in an ID)
    can wipe the sensor's calibration or wear its flash by accident.
    """
    if command in FORBIDDEN_COMMANDS:
        raise LpmsError(
            f"command {command} is RESTORE_FACTORY_VALUE on the LPMS-BE1 (legacy GET_STATUS): "
            "refusing to encode a factory reset"
        )
    if command in FLASH_COMMANDS:
        raise LpmsError(
            f"command {command} is WRITE_REGISTERS (flash save) on the LPMS-BE1 (legacy "
            "GET_CONFIG): use write_registers(sensor_id, save_to_flash=True) if the user asked"
        )
    return _encode(sensor_id, command, data)


def encode_u32(sensor_id: int, command: int, value: int) -> bytes:
    """Frame with one uint32 parameter (the form of every SET_* used here)."""
    if not 0 <= value <= 0xFFFFFFFF:
        raise LpmsError(f"parameter of command {command} must fit uint32, got {value!r}")
    return encode_frame(sensor_id, command, struct.pack("<I", value))


def goto_command_mode(sensor_id: int = 1) -> bytes:
    return encode_frame(sensor_id, Command.GOTO_COMMAND_MODE)


def goto_stream_mode(sensor_id: int = 1) -> bytes:
    return encode_frame(sensor_id, Command.GOTO_STREAM_MODE)


def set_stream_freq(sensor_id: int, hz: int) -> bytes:
    if hz not in STREAM_RATES_HZ:
        raise LpmsError(f"stream rate {hz!r} Hz not supported; allowed: {STREAM_RATES_HZ}")
    return encode_u32(sensor_id, Command.SET_STREAM_FREQ, hz)


def set_imu_transmit_data(sensor_id: int, mask: int) -> bytes:
    fields_from_mask(mask)  # rejects reserved bits before they reach the sensor
    return encode_u32(sensor_id, Command.SET_IMU_TRANSMIT_DATA, mask)


def set_lpbus_data_precision(sensor_id: int, precision: Precision | int) -> bytes:
    return encode_u32(sensor_id, Command.SET_LPBUS_DATA_PRECISION, int(Precision(precision)))


def set_degrad_output(sensor_id: int, unit: AngleUnit | int) -> bytes:
    return encode_u32(sensor_id, Command.SET_DEGRAD_OUTPUT, int(AngleUnit(unit)))


def get_imu_transmit_data(sensor_id: int = 1) -> bytes:
    return encode_frame(sensor_id, Command.GET_IMU_TRANSMIT_DATA)


def get_stream_freq(sensor_id: int = 1) -> bytes:
    return encode_frame(sensor_id, Command.GET_STREAM_FREQ)


def get_degrad_output(sensor_id: int = 1) -> bytes:
    return encode_frame(sensor_id, Command.GET_DEGRAD_OUTPUT)


def get_lpbus_data_precision(sensor_id: int = 1) -> bytes:
    return encode_frame(sensor_id, Command.GET_LPBUS_DATA_PRECISION)


def get_uart_baudrate(sensor_id: int = 1) -> bytes:
    return encode_frame(sensor_id, Command.GET_UART_BAUDRATE)


def get_sensor_model(sensor_id: int = 1) -> bytes:
    return encode_frame(sensor_id, Command.GET_SENSOR_MODEL)


def get_firmware_info(sensor_id: int = 1) -> bytes:
    return encode_frame(sensor_id, Command.GET_FIRMWARE_INFO)


def write_registers(sensor_id: int, *, save_to_flash: bool = False) -> bytes:
    """WRITE_REGISTERS (4): persist the current settings in the sensor's flash.

    Only for an explicit user request; the flag exists so that no default call path can
    produce this frame.
    """
    if save_to_flash is not True:
        raise LpmsError("write_registers saves to flash: pass save_to_flash=True explicitly")
    return _encode(sensor_id, Command.WRITE_REGISTERS, b"")


# ---------------------------------------------------------------------------------------------
# Replies


def reply_u32(frame: Frame) -> int:
    """The uint32 value of a GET_* reply (exactly 4 data bytes)."""
    if len(frame.data) != 4:
        raise LpmsError(
            f"reply to command {frame.command} must carry 4 data bytes, got {len(frame.data)}"
        )
    return struct.unpack("<I", frame.data)[0]


def reply_text(frame: Frame) -> str:
    """A char[24] reply (model, firmware, serial) with trailing NULs stripped."""
    if len(frame.data) > TEXT_REPLY_LEN:
        raise LpmsError(
            f"text reply to command {frame.command} is {len(frame.data)} bytes, "
            f"at most {TEXT_REPLY_LEN} allowed"
        )
    return frame.data.split(b"\x00", 1)[0].decode("ascii", errors="replace").strip()


def baud_parameter(baud: int, encoding: str) -> int:
    """The SET_UART_BAUDRATE parameter for `baud` in `encoding` ('literal' or 'index')."""
    if baud not in BAUD_LITERAL:
        raise LpmsError(f"baud {baud!r} not supported; allowed: {BAUD_INDEX}")
    if encoding == "literal":
        return baud
    if encoding == "index":
        return BAUD_INDEX.index(baud)
    raise LpmsError(f"baud encoding must be 'literal' or 'index', got {encoding!r}")


def decode_baud_reply(value: int) -> tuple[int, str]:
    """GET_UART_BAUDRATE value -> (baud, encoding): small values are indices, others literal."""
    if 0 <= value < len(BAUD_INDEX):
        return BAUD_INDEX[value], "index"
    if value in BAUD_LITERAL:
        return value, "literal"
    raise LpmsError(
        f"GET_UART_BAUDRATE returned {value}: neither an index 0..{len(BAUD_INDEX) - 1} "
        f"nor one of {BAUD_INDEX}"
    )


# ---------------------------------------------------------------------------------------------
# Stream parser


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


# ---------------------------------------------------------------------------------------------
# Output fields and data packets


@dataclass(frozen=True, slots=True)
class FieldSpec:
    """One output field of a data packet: its mask bit, number of values and unit kind."""

    name: str
    bit: int
    count: int
    kind: str  # "acc" (g), "gyro" (deg/s or rad/s), "angvel", "quat", "euler", "temp"


# BE1 meaning of the SET_IMU_TRANSMIT_DATA bits (PROTOCOL.md section 4); the BE's one gyro sits in
# the IG1 "gyro 1" positions 3/5/7, the even gyro bits and the magnetometer bits are reserved.
FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("acc_raw", 0, 3, "acc"),
    FieldSpec("acc_calibrated", 1, 3, "acc"),
    FieldSpec("gyro_raw", 3, 3, "gyro"),
    FieldSpec("gyro_bias_calibrated", 5, 3, "gyro"),
    FieldSpec("gyro_align_calibrated", 7, 3, "gyro"),
    FieldSpec("angular_velocity", 10, 3, "angvel"),
    FieldSpec("quaternion", 11, 4, "quat"),
    FieldSpec("euler", 12, 3, "euler"),
    FieldSpec("linear_acc", 13, 3, "acc"),
    FieldSpec("temperature", 16, 1, "temp"),
)
FIELD_BY_NAME = {f.name: f for f in FIELDS}
KNOWN_MASK = sum(1 << f.bit for f in FIELDS)
RESERVED_BITS = (2, 4, 6, 8, 9, 14, 15)

# 16-bit fixed-point divisors per kind and angle unit (PROTOCOL.md section 5; the rad-mode values have one source).
_FIXED16_DIVISOR = {
    ("acc", AngleUnit.DEG): 1000.0,
    ("acc", AngleUnit.RAD): 1000.0,
    ("gyro", AngleUnit.DEG): 10.0,
    ("gyro", AngleUnit.RAD): 100.0,
    ("angvel", AngleUnit.DEG): 100.0,
    ("angvel", AngleUnit.RAD): 100.0,
    ("quat", AngleUnit.DEG): 10000.0,
    ("quat", AngleUnit.RAD): 10000.0,
    ("euler", AngleUnit.DEG): 100.0,
    ("euler", AngleUnit.RAD): 10000.0,
    ("temp", AngleUnit.DEG): 100.0,
    ("temp", AngleUnit.RAD): 100.0,
}


def mask_from_fields(names: Iterable[str]) -> int:
    """Output-field names -> SET_IMU_TRANSMIT_DATA bitmask."""
    mask = 0
    for name in names:
        spec = FIELD_BY_NAME.get(name)
        if spec is None:
            raise LpmsError(f"unknown LPMS output field {name!r}; allowed: {sorted(FIELD_BY_NAME)}")
        mask |= 1 << spec.bit
    return mask


def fields_from_mask(mask: int) -> tuple[str, ...]:
    """SET/GET_IMU_TRANSMIT_DATA bitmask -> field names in packet order; reserved bits refused."""
    if not 0 <= mask <= 0xFFFFFFFF:
        raise LpmsError(f"transmit mask must fit uint32, got {mask!r}")
    unknown = mask & ~KNOWN_MASK
    if unknown:
        bits = [b for b in range(32) if unknown >> b & 1]
        raise LpmsError(
            f"transmit mask 0x{mask:X} sets bits {bits} that are reserved on the LPMS-BE1; "
            f"allowed fields: {[(f.bit, f.name) for f in FIELDS]}"
        )
    return tuple(f.name for f in FIELDS if mask >> f.bit & 1)


@dataclass(frozen=True, slots=True)
class SampleLimits:
    """Physical plausibility bounds; a sample outside them is a corrupt frame, not a motion."""

    acc_g: float = 16.0  # largest BE1 accelerometer range, per axis
    gyro_dps: float = 2000.0  # largest BE1 gyro range, per axis
    margin: float = 1.1
    quat_norm_tol: float = 0.05
    temp_c: tuple[float, float] = (-60.0, 150.0)


class ImuSample(NamedTuple):
    """One decoded LPMS data packet, in SI units and our conventions.

    Vectors are in the sensor frame; `quat` is (x, y, z, w), normalised. Fields not enabled in
    the transmit mask are None. `t` is the host receive time (injected clock), `timestamp` the
    sensor's raw counter. A NamedTuple because it is built 500 times a second on a Pi 3B+ and a
    frozen dataclass costs several times more to construct.
    """

    t: float
    timestamp: int
    acc: tuple[float, float, float] | None = None  # calibrated, m/s^2
    gyro: tuple[float, float, float] | None = None  # alignment+bias calibrated, rad/s
    quat: tuple[float, float, float, float] | None = None
    acc_raw: tuple[float, float, float] | None = None
    gyro_raw: tuple[float, float, float] | None = None
    gyro_bias_calibrated: tuple[float, float, float] | None = None
    angular_velocity: tuple[float, float, float] | None = None
    euler: tuple[float, float, float] | None = None  # roll, pitch, yaw (x, y, z), rad
    linear_acc: tuple[float, float, float] | None = None  # m/s^2
    temperature: float | None = None  # deg C


_SAMPLE_ATTR = {
    "acc_raw": "acc_raw",
    "acc_calibrated": "acc",
    "gyro_raw": "gyro_raw",
    "gyro_bias_calibrated": "gyro_bias_calibrated",
    "gyro_align_calibrated": "gyro",
    "angular_velocity": "angular_velocity",
    "quaternion": "quat",
    "euler": "euler",
    "linear_acc": "linear_acc",
    "temperature": "temperature",
}


class PacketRejected(LpmsError):
    """A data packet that must not be acted on; `reason` is a counter key."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


REJECT_REASONS = ("length", "non_finite", "range", "quat_norm")


class PacketLayout:
    """How to decode command-9 packets for one (mask, precision, unit) sensor setting.

    The packet carries no field map (pitfall 2), so this is built from the values read back
    from the sensor and must be rebuilt after every reconfiguration.
    """

    def __init__(
        self,
        mask: int,
        precision: Precision | int,
        unit: AngleUnit | int,
        limits: SampleLimits = SampleLimits(),
    ) -> None:
        self.mask = mask
        self.precision = Precision(precision)
        self.unit = AngleUnit(unit)
        self.limits = limits
        self.fields = fields_from_mask(mask)
        code = "f" if self.precision is Precision.FLOAT32 else "h"
        specs = [FIELD_BY_NAME[n] for n in self.fields]
        self._struct = struct.Struct("<I" + "".join(code * s.count for s in specs))
        self.data_len = self._struct.size
        self._plan = self._build_plan(specs)
        self._bounds = {attr: _bound(kind, limits, attr) for attr, kind, *_ in self._plan}

    def _build_plan(self, specs: Sequence[FieldSpec]) -> list[tuple[str, str, int, int, float]]:
        """(attr, kind, start, stop, scale-to-SI) per field, over the unpacked tuple."""
        plan = []
        index = 1
        for s in specs:
            scale = _si_scale(s.kind, self.unit)
            if self.precision is Precision.FIXED16:
                scale /= _FIXED16_DIVISOR[(s.kind, self.unit)]
            plan.append((_SAMPLE_ATTR[s.name], s.kind, index, index + s.count, scale))
            index += s.count
        return plan

    def decode(self, data: bytes, t: float = 0.0) -> ImuSample:
        """Decode and check one packet; raises PacketRejected (never returns bad data)."""
        if len(data) != self.data_len:
            raise PacketRejected(
                "length",
                f"packet has {len(data)} bytes, mask 0x{self.mask:X} in "
                f"{self.precision.name} needs {self.data_len}",
            )
        values = self._struct.unpack(data)
        out: dict[str, object] = {}
        for attr, kind, lo, hi, scale in self._plan:
            vec = tuple([v * scale for v in values[lo:hi]])
            out[attr] = self._check(kind, attr, vec)
        return ImuSample(t, values[0], **out)  # type: ignore[arg-type]

    def _check(self, kind: str, attr: str, vec: tuple[float, ...]) -> object:
        # sum() propagates NaN and inf (inf - inf = NaN), so one isfinite covers the vector
        if not math.isfinite(sum(vec)):
            raise PacketRejected("non_finite", f"{attr} = {vec}")
        lim = self.limits
        if kind == "quat":
            w, x, y, z = vec
            norm = math.sqrt(w * w + x * x + y * y + z * z)
            if abs(norm - 1.0) > lim.quat_norm_tol:
                raise PacketRejected(
                    "quat_norm", f"|quat| = {norm:.4f}, must be 1 +- {lim.quat_norm_tol}"
                )
            return (x / norm, y / norm, z / norm, w / norm)
        if kind == "temp":
            lo, hi = lim.temp_c
            if not lo <= vec[0] <= hi:
                raise PacketRejected("range", f"temperature {vec[0]:.2f} C outside [{lo}, {hi}]")
            return vec[0]
        bound = self._bounds[attr]
        if max(vec) > bound or min(vec) < -bound:
            raise PacketRejected("range", f"{attr} = {vec}: |component| > {bound:.3f} (SI)")
        return vec


def _si_scale(kind: str, unit: AngleUnit) -> float:
    if kind == "acc":
        return GRAVITY
    if kind in ("gyro", "angvel", "euler"):
        return DEG if unit is AngleUnit.DEG else 1.0
    return 1.0


def _bound(kind: str, lim: SampleLimits, attr: str) -> float:
    if kind == "acc":
        # linear acc = acc - gravity, so it may exceed the accelerometer range by 1 g
        extra = 1.0 if attr == "linear_acc" else 0.0
        return (lim.acc_g + extra) * GRAVITY * lim.margin
    if kind in ("gyro", "angvel"):
        return lim.gyro_dps * DEG * lim.margin
    return math.pi * lim.margin  # euler, rad


def encode_packet(
    layout: PacketLayout,
    timestamp: int,
    values: dict[str, Sequence[float]],
) -> bytes:
    """Build command-9 packet data in the sensor's own units (g, deg or rad, quat w,x,y,z).

    The inverse of decode for tests and the simulator's emulator; `values` maps field names to
    sensor-unit values. Fixed-point values are rounded and clamped to int16.
    """
    flat: list[float | int] = [timestamp]
    for name in layout.fields:
        spec = FIELD_BY_NAME[name]
        vals = list(values[name])
        if len(vals) != spec.count:
            raise LpmsError(f"field {name} needs {spec.count} values, got {len(vals)}")
        if layout.precision is Precision.FIXED16:
            div = _FIXED16_DIVISOR[(spec.kind, layout.unit)]
            vals = [max(-32768, min(32767, round(v * div))) for v in vals]
        flat.extend(vals)
    return layout._struct.pack(*flat)
