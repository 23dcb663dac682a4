"""LPMS-BE1 commands (LPMS3 / IG1-style set): request frames, reply decoding, baud encoding.

Pure functions: no I/O, no clock. Frames are built by lpbus; the data-field encoding the
SET_IMU_TRANSMIT_DATA mask and precision/unit settings refer to is in packets.py.

Safety: the BE1 speaks the IG1-style IDs, where 5 is RESTORE_FACTORY_VALUE (legacy GET_STATUS)
and 4 is WRITE_REGISTERS, a flash save (legacy GET_CONFIG). `encode_frame` refuses both; a
flash save is only possible through `write_registers(..., save_to_flash=True)`, and a factory
reset is not possible at all.
"""

from __future__ import annotations

import struct
from enum import IntEnum

from onboard.drivers.lpms.lpbus import Frame, LpmsError, _encode
from onboard.drivers.lpms.packets import AngleUnit, Precision, fields_from_mask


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
