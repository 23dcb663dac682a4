"""LPMS-BE1 start-up handshake: identify the sensor, read, apply and confirm its settings.

The device never trusts data before it has identified the sensor (Klipper's rule): it puts the
sensor in command mode, checks the command family (IG1-style, not legacy LPMS2, whose command
IDs 4 and 5 mean something harmless there and something destructive here), checks the model,
reads every setting the decoder depends on, applies the configured ones and reads them back.
StartupHandshake holds those steps; LpmsDevice (device.py) runs them and then streams.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Any, Awaitable, Callable, Protocol

from onboard.drivers.lpms.commands import (STREAM_RATES_HZ, Command, decode_baud_reply, get_degrad_output,
                                           get_firmware_info, get_imu_transmit_data, get_lpbus_data_precision,
                                           get_stream_freq, get_uart_baudrate, goto_command_mode, reply_text,
                                           reply_u32, set_degrad_output, set_imu_transmit_data,
                                           set_lpbus_data_precision, set_stream_freq)
from onboard.drivers.lpms.lpbus import Frame, FrameParser, LpmsError
from onboard.drivers.lpms.packets import AngleUnit, Precision, mask_from_fields


class LpmsDeviceError(RuntimeError):
    """Start-up or command failure; the message says what was seen and what usually causes it."""


class LpmsSettings(Protocol):
    """The fields of onboard.config.LpmsConfig this driver reads."""

    port: str
    baud: int
    sensor_id: int
    stream_rate_hz: int
    output_fields: tuple[str, ...]
    precision: str
    units: str
    baud_encoding: str
    startup_timeout_s: float
    rate_tolerance: float



PRECISION_NAMES = {"float32": Precision.FLOAT32, "fixed16": Precision.FIXED16}
UNIT_NAMES = {"rad": AngleUnit.RAD, "deg": AngleUnit.DEG}


@dataclass(frozen=True)
class SensorSettings:
    """Settings read from the sensor (the decoder depends on the first four)."""

    mask: int
    stream_rate_hz: int
    unit: AngleUnit
    precision: Precision
    baud_value: int  # raw GET_UART_BAUDRATE reply: a literal baud or an index


@dataclass(frozen=True)
class StartupReport:
    firmware: str
    model: str
    before: SensorSettings
    after: SensorSettings
    changed: tuple[str, ...]
    warnings: tuple[str, ...]
    command_mode_attempts: int
    measured_rate_hz: float
    timestamp_rate_hz: float  # sensor timestamp counts per host second
    rate_ok: bool


class StartupHandshake:
    """The start-up steps of LpmsDevice, which provides config, parser, stats and _request."""

    config: LpmsSettings
    parser: FrameParser
    stats: Any
    command_timeout_s: float

    # LpmsDevice._request(frame, expect, what, *, timeout=None, retries=None, quiet=False) -> Frame
    _request: Callable[..., Awaitable[Frame]]

    async def _command_mode(self, budget_s: float) -> int:
        """GOTO_COMMAND_MODE until ACKed; stream packets and ACKs interleave, so retry."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + budget_s
        frame = goto_command_mode(self.config.sensor_id)
        attempts = 0
        while True:
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise LpmsDeviceError(self._silence_diagnosis(attempts, budget_s))
            attempts += 1
            try:
                await self._request(
                    frame, ACK_REPLIES, "GOTO_COMMAND_MODE",
                    timeout=min(self.command_timeout_s, remaining), retries=1, quiet=True,
                )
            except asyncio.TimeoutError:
                continue
            return attempts

    def _silence_diagnosis(self, attempts: int, budget_s: float) -> str:
        cfg = self.config
        pc = self.parser.counters
        base = (
            f"LPMS on {cfg.port} at {cfg.baud} baud did not ACK GOTO_COMMAND_MODE within "
            f"{budget_s:g} s ({attempts} attempts, {pc.bytes_fed} bytes and {pc.frames_ok} good "
            f"frames received)"
        )
        if pc.bytes_fed == 0:
            return base + ": nothing received; check power, TX/RX wiring and the port"
        if self.stats.foreign_frames:
            return base + f": frames came from another sensor id; set sensor_id (now {cfg.sensor_id})"
        if pc.frames_ok == 0:
            return base + ": bytes but no valid LPBUS frame, which usually means a baud mismatch " \
                          "(factory default 115200)"
        return base + ": the sensor answers but ignores the command"

    async def _detect_family(self) -> str:
        sid = self.config.sensor_id
        reply = await self._request(get_firmware_info(sid), _reply_or_nack(21), "command 21")
        _raise_on_nack(reply, "command 21 (GET_FIRMWARE_INFO)")
        if len(reply.data) == 4:
            raise LpmsDeviceError(
                f"sensor on {self.config.port} answered command 21 with 4 bytes: a legacy LPMS2 "
                "unit (GET_IMU_ID). This driver speaks the IG1-style set only; legacy IDs differ "
                "(4/5 are GET_CONFIG/GET_STATUS there), so refusing to continue"
            )
        return reply_text(reply)

    async def _read_text(self, frame: bytes, cmd: int) -> str:
        reply = await self._request(frame, _reply_or_nack(cmd), Command(cmd).name)
        _raise_on_nack(reply, Command(cmd).name)
        return reply_text(reply)

    async def _read_u32(self, frame: bytes, cmd: int) -> int:
        reply = await self._request(frame, _reply_or_nack(cmd), Command(cmd).name)
        _raise_on_nack(reply, Command(cmd).name)
        return reply_u32(reply)

    async def _read_settings(self) -> SensorSettings:
        sid = self.config.sensor_id
        mask = await self._read_u32(get_imu_transmit_data(sid), Command.GET_IMU_TRANSMIT_DATA)
        rate = await self._read_u32(get_stream_freq(sid), Command.GET_STREAM_FREQ)
        unit = await self._read_u32(get_degrad_output(sid), Command.GET_DEGRAD_OUTPUT)
        prec = await self._read_u32(get_lpbus_data_precision(sid), Command.GET_LPBUS_DATA_PRECISION)
        baud = await self._read_u32(get_uart_baudrate(sid), Command.GET_UART_BAUDRATE)
        try:
            return SensorSettings(mask, rate, AngleUnit(unit), Precision(prec), baud)
        except ValueError as exc:
            raise LpmsDeviceError(
                f"sensor reports DEGRAD_OUTPUT={unit} (allowed 0, 1) / LPBUS_DATA_PRECISION={prec} "
                f"(allowed 0, 1): {exc}"
            ) from exc

    def _wanted(self) -> SensorSettings:
        cfg = self.config
        return SensorSettings(
            mask=mask_from_fields(cfg.output_fields),
            stream_rate_hz=cfg.stream_rate_hz,
            unit=UNIT_NAMES[cfg.units],
            precision=PRECISION_NAMES[cfg.precision],
            baud_value=-1,
        )

    async def _apply(self, have: SensorSettings) -> tuple[str, ...]:
        sid = self.config.sensor_id
        want = self._wanted()
        steps = (
            ("output_fields", have.mask != want.mask, set_imu_transmit_data(sid, want.mask)),
            ("stream_rate_hz", have.stream_rate_hz != want.stream_rate_hz,
             set_stream_freq(sid, want.stream_rate_hz)),
            ("units", have.unit != want.unit, set_degrad_output(sid, want.unit)),
            ("precision", have.precision != want.precision,
             set_lpbus_data_precision(sid, want.precision)),
        )
        changed = []
        for name, differs, frame in steps:
            if differs:
                reply = await self._request(frame, ACK_REPLIES, f"set {name}")
                _raise_on_nack(reply, f"setting {name}")
                changed.append(name)
        return tuple(changed)

    def _confirm(self, got: SensorSettings) -> None:
        want = self._wanted()
        bad = [
            f"{name}: wanted {w}, sensor reports {g}"
            for name, w, g in (
                ("transmit mask", hex(want.mask), hex(got.mask)),
                ("stream_rate_hz", want.stream_rate_hz, got.stream_rate_hz),
                ("units", want.unit.name, got.unit.name),
                ("precision", want.precision.name, got.precision.name),
            )
            if w != g
        ]
        if bad:
            raise LpmsDeviceError(
                f"LPMS on {self.config.port} did not keep the configured settings ({'; '.join(bad)})"
            )

    def _baud_warnings(self, value: int) -> tuple[str, ...]:
        cfg = self.config
        try:
            baud, encoding = decode_baud_reply(value)
        except LpmsError as exc:
            return (str(exc),)
        out = []
        if baud != cfg.baud:
            out.append(f"sensor reports UART baud {baud} but the port runs at {cfg.baud}; "
                       "not changed at start-up")
        if cfg.baud_encoding != "auto" and encoding != cfg.baud_encoding:
            out.append(f"sensor uses {encoding} baud encoding (GET_UART_BAUDRATE={value}) but the "
                       f"config says baud_encoding={cfg.baud_encoding}")
        return tuple(out)


ACK_REPLIES = frozenset({Command.REPLY_ACK, Command.REPLY_NACK})


def _reply_or_nack(cmd: int) -> frozenset[int]:
    return frozenset({cmd, Command.REPLY_NACK})


def _raise_on_nack(reply: Frame, what: str) -> None:
    if reply.command == Command.REPLY_NACK:
        raise LpmsDeviceError(f"LPMS refused {what} (NACK)")



def check_config(cfg: LpmsSettings) -> None:
    """Settings the driver cannot encode fail here, before a byte is sent."""
    mask_from_fields(cfg.output_fields)
    if cfg.stream_rate_hz not in STREAM_RATES_HZ:
        raise LpmsError(f"stream_rate_hz {cfg.stream_rate_hz} not in {STREAM_RATES_HZ}")
    if cfg.precision not in PRECISION_NAMES:
        raise LpmsError(f"precision {cfg.precision!r} not in {sorted(PRECISION_NAMES)}")
    if cfg.units not in UNIT_NAMES:
        raise LpmsError(f"units {cfg.units!r} not in {sorted(UNIT_NAMES)}")
    if cfg.baud_encoding not in ("auto", "literal", "index"):
        raise LpmsError(f"baud_encoding {cfg.baud_encoding!r} not in auto, literal, index")
