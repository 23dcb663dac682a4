"""LPMS-BE1 emulator: the sensor's side of LPBUS, fed from MuJoCo's IMU site.

Behaves like the device where the driver and the controller can tell:
  * powers up streaming with its flash settings (`LpmsFactory`), like a real BE1;
  * command mode / stream mode, ACK / NACK, every GET_* and SET_* of the start-up sequence,
    text replies for GET_SENSOR_MODEL / FIRMWARE_INFO / SERIAL_NUMBER (char[24], NUL padded),
    settings kept until a power cycle (WRITE_REGISTERS saves them to the emulated flash);
    SET/GET other than the mode switches are NACKed in stream mode (a driver must switch
    first); RESTORE_FACTORY_VALUE (5) is ignored and counted, never obeyed;
  * streams command-9 packets on its own sample clock (n / rate, optional ppm drift) with the
    configured fields, precision and angle unit, encoded with onboard.drivers.lpms.packets.encode_packet;
  * readings in sensor units (g, rad/s or deg/s, quaternion w,x,y,z) from the plant's
    accelerometer (specific force), gyro and frame quaternion; saturated at the set ranges.

Imperfections and faults (`LpmsImperfections`): white noise, constant bias, latency in
samples, emission jitter, dropped samples (the timestamp still advances, so the driver can
count them), corrupted bytes, silence. All randomness comes from one seeded generator.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np

from onboard.drivers.lpms.commands import (BAUD_INDEX, BAUD_LITERAL, STREAM_RATES_HZ, TEXT_REPLY_LEN, Command,
                                           baud_parameter)
from onboard.drivers.lpms.lpbus import Frame, FrameParser, _encode
from onboard.drivers.lpms.packets import (DEG, GRAVITY, KNOWN_MASK, AngleUnit, PacketLayout, Precision,
                                          encode_packet, fields_from_mask)
from onboard.common import so3

ACC_RANGES_G = (2, 4, 8, 16)
GYRO_RANGES_DPS = (125, 250, 500, 1000, 2000)
FILTER_MODES = (0, 1, 3)
TIMESTAMP_HZ = 500.0  # sensor counter rate (OpenZen scales V1 timestamps by 0.002 s)


class ImuReading(NamedTuple):
    """What the plant's IMU site measures, in SI and the sensor frame.

    `specific_force` is what an accelerometer reads (0 in free fall, +g up at rest);
    `quat_wxyz` is the sensor-to-world rotation as MuJoCo's framequat gives it; `gravity` is
    the world gravity vector (for the linear-acceleration output).
    """

    t: float
    specific_force: tuple[float, float, float]
    gyro: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)


def resting_reading(t: float = 0.0, g: float = 9.81) -> ImuReading:
    """A level sensor lying still (bench set-ups without a plant)."""
    return ImuReading(t, (0.0, 0.0, g), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -g))


@dataclass
class LpmsFactory:
    """Settings in the emulated flash (what the sensor powers up with)."""

    mask: int = 0x3882
    stream_rate_hz: int = 100
    unit: int = int(AngleUnit.DEG)
    precision: int = int(Precision.FLOAT32)
    sensor_id: int = 1
    baud: int = 921600
    baud_encoding: str = "literal"   # how this unit's firmware encodes SET/GET_UART_BAUDRATE
    acc_range_g: int = 16
    gyro_range_dps: int = 2000
    filter_mode: int = 1
    gyro_autocalibration: int = 1
    gyro_threshold: float = 0.0
    uart_format: int = 0
    model: str = "LPMS-BE1"
    firmware: str = "BE1-1.1.4-20200408"
    serial_number: str = "SIM-BE1-000001"
    filter_version: str = "1.0.0"


@dataclass
class LpmsImperfections:
    """Sensor imperfections and injected faults; defaults are a perfect sensor."""

    acc_noise: float = 0.0                      # m/s^2, white, per axis (1 sigma)
    gyro_noise: float = 0.0                     # rad/s, white, per axis
    quat_noise: float = 0.0                     # rad, white rotation noise of the orientation
    acc_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)     # m/s^2
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)    # rad/s
    latency_samples: int = 0                    # packet n carries the sample taken at n - latency
    jitter_s: float = 0.0                       # emission delayed by U(0, jitter_s)
    dropout_prob: float = 0.0                   # a sample is not sent (timestamp still advances)
    corrupt_prob: float = 0.0                   # one byte of a packet is flipped
    clock_ppm: float = 0.0                      # sample clock error
    temperature_c: float = 30.0
    silent: bool = False                        # answers nothing, streams nothing (power loss)
    seed: int = 0


@dataclass
class LpmsEmuCounters:
    frames_in: int = 0
    foreign_id: int = 0
    acks: int = 0
    nacks: int = 0
    packets: int = 0
    dropped: int = 0
    corrupted: int = 0
    factory_reset_refused: int = 0
    flash_writes: int = 0
    bytes_out: int = 0
    commands: dict[int, int] = field(default_factory=dict)


@dataclass
class _Settings:
    mask: int
    stream_rate_hz: int
    unit: int
    precision: int
    sensor_id: int
    baud: int
    acc_range_g: int
    gyro_range_dps: int
    filter_mode: int
    gyro_autocalibration: int
    gyro_threshold: float
    uart_format: int


def _settings_from(f: LpmsFactory) -> _Settings:
    return _Settings(f.mask, f.stream_rate_hz, f.unit, f.precision, f.sensor_id, f.baud,
                     f.acc_range_g, f.gyro_range_dps, f.filter_mode, f.gyro_autocalibration,
                     f.gyro_threshold, f.uart_format)


class LpmsEmulator:
    """One LPMS-BE1 behind a byte link. A SimDevice: `sense(t, plant)` samples and streams.

    `send` is set by the link (SimByteLink.attach, LpmsPty); `receive(bytes)` takes the host's
    bytes. `plant` must offer `imu_reading() -> ImuReading`.
    """

    def __init__(self, factory: LpmsFactory | None = None,
                 imperfections: LpmsImperfections | None = None) -> None:
        factory = factory or LpmsFactory()
        fields_from_mask(factory.mask)
        self.factory = factory
        self.imp = imperfections or LpmsImperfections()  # a fresh one: tests mutate faults on it
        self.flash = _settings_from(factory)
        self.settings = replace(self.flash)
        self.streaming = True
        self.send: Callable[[bytes], None] | None = None
        self.counters = LpmsEmuCounters()
        self.rng = np.random.default_rng(self.imp.seed)
        self.parser = FrameParser()
        self._layout: PacketLayout | None = None
        self._ts_offset = 0
        self._n = 0                       # index of the next sample on the sensor clock
        self._rate_epoch = 0.0            # sensor time at which sample 0 of this rate was due
        self._epoch_ticks = 0             # timestamp counter at that time
        self._pipeline: deque[ImuReading] = deque()
        self._pending: deque[tuple[float, bytes]] = deque()
        self._last_emit = -math.inf
        self._now = 0.0
        self._reading: ImuReading | None = None
        self._clock_started = False
        self._rebuild()

    # ---- SimDevice ----------------------------------------------------------------------
    def actuate(self, plant: Any) -> None:
        """An IMU actuates nothing."""

    def sense(self, t: float, plant: Any) -> None:
        """Take every sample due by `t` (from the plant's current reading) and send what is due."""
        self._now = t
        if not self._clock_started:  # the sensor's sample clock starts with the first look
            self._clock_started = True
            self._rate_epoch = t / (1.0 + self.imp.clock_ppm * 1e-6)
            self._epoch_ticks = 0
            self._n = 0
        reading = plant.imu_reading()
        self._reading = reading
        while self._sample_time(self._n) <= t + 1e-12:
            self._take_sample(self._sample_time(self._n), self._ticks(self._n), reading)
            self._n += 1
        while self._pending and self._pending[0][0] <= t + 1e-12:
            self._transmit(self._pending.popleft()[1])

    @property
    def line_baud(self) -> int:
        """The UART rate the sensor runs at (SimByteLink garbles both ways if it differs)."""
        return self.settings.baud

    # ---- power --------------------------------------------------------------------------
    def power_cycle(self) -> None:
        """Lose power: unsaved settings revert to flash, the sensor comes back streaming."""
        self.settings = replace(self.flash)
        self.streaming = True
        self.parser.reset()
        self._pipeline.clear()
        self._pending.clear()
        self._rebuild()
        self._restart_clock(self._now)

    # ---- sampling -----------------------------------------------------------------------
    def _sample_time(self, n: int) -> float:
        period = 1.0 / self.settings.stream_rate_hz
        return (self._rate_epoch + n * period) * (1.0 + self.imp.clock_ppm * 1e-6)

    def _ticks_per_sample(self) -> int:
        return round(TIMESTAMP_HZ / self.settings.stream_rate_hz)

    def _ticks(self, n: int) -> int:
        """The sensor's timestamp counter (an integer clock: no float rounding jitter)."""
        return (self._epoch_ticks + n * self._ticks_per_sample() + self._ts_offset) & 0xFFFFFFFF

    def _restart_clock(self, t: float) -> None:
        """Re-anchor the sample clock after a rate change: next sample one period from now."""
        elapsed = (t / (1.0 + self.imp.clock_ppm * 1e-6) - self._rate_epoch) * TIMESTAMP_HZ
        self._epoch_ticks += max(0, round(elapsed))
        self._rate_epoch = t / (1.0 + self.imp.clock_ppm * 1e-6)
        self._n = 1

    def _take_sample(self, t_sample: float, ticks: int, reading: ImuReading) -> None:
        imp = self.imp
        self._pipeline.append(reading)
        if len(self._pipeline) <= imp.latency_samples:
            return
        measured = self._pipeline.popleft()
        if not self.streaming or imp.silent:
            return
        if imp.dropout_prob and self.rng.random() < imp.dropout_prob:
            self.counters.dropped += 1
            return
        packet = self._packet(ticks, measured)
        emit_at = t_sample + (self.rng.uniform(0.0, imp.jitter_s) if imp.jitter_s > 0 else 0.0)
        emit_at = max(emit_at, self._last_emit)
        self._last_emit = emit_at
        self._pending.append((emit_at, packet))

    def _packet(self, ts: int, r: ImuReading) -> bytes:
        s = self.settings
        layout = self._layout
        assert layout is not None
        data = encode_packet(layout, ts, self._values(r))
        frame = bytearray(_encode(s.sensor_id, Command.GET_IMU_DATA, data))
        if self.imp.corrupt_prob and self.rng.random() < self.imp.corrupt_prob:
            i = int(self.rng.integers(0, len(frame)))
            frame[i] ^= int(self.rng.integers(1, 256))
            self.counters.corrupted += 1
        self.counters.packets += 1
        return bytes(frame)

    def _values(self, r: ImuReading) -> dict[str, tuple[float, ...]]:
        """The enabled fields in sensor units (plain floats: this runs at up to 500 Hz)."""
        imp = self.imp
        s = self.settings
        rng = self.rng
        fb, wb = imp.acc_bias, imp.gyro_bias
        f = [r.specific_force[i] + fb[i] for i in range(3)]
        w = [r.gyro[i] + wb[i] for i in range(3)]
        if imp.acc_noise:
            f = [a + b for a, b in zip(f, rng.normal(0.0, imp.acc_noise, 3))]
        if imp.gyro_noise:
            w = [a + b for a, b in zip(w, rng.normal(0.0, imp.gyro_noise, 3))]
        qw, qx, qy, qz = r.quat_wxyz
        if imp.quat_noise:
            qx, qy, qz, qw = (float(v) for v in so3.quat_mul(
                np.array([qx, qy, qz, qw]), so3.quat_exp(rng.normal(0.0, imp.quat_noise, 3))))
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        sign = -1.0 if qw < 0 else 1.0      # one sign, like so3.quat_normalize
        qw, qx, qy, qz = (sign * v / norm for v in (qw, qx, qy, qz))
        acc_lim = s.acc_range_g * GRAVITY
        gyro_lim = s.gyro_range_dps * DEG
        ang = 1.0 if s.unit == AngleUnit.RAD else 1.0 / DEG
        f = [min(max(v, -acc_lim), acc_lim) for v in f]
        acc_g = tuple(v / GRAVITY for v in f)
        gyro = tuple(min(max(v, -gyro_lim), gyro_lim) * ang for v in w)
        out: dict[str, tuple[float, ...]] = {
            "acc_raw": acc_g, "acc_calibrated": acc_g, "gyro_raw": gyro,
            "gyro_bias_calibrated": gyro, "gyro_align_calibrated": gyro, "angular_velocity": gyro,
            "quaternion": (qw, qx, qy, qz), "temperature": (imp.temperature_c,),
        }
        if self._needs_rotation:
            q = np.array([qx, qy, qz, qw])
            rot = so3.quat_to_rot(q)
            lin = np.asarray(f) + rot.T @ np.asarray(r.gravity, dtype=float)
            yaw, pitch, roll = (float(a) for a in so3.quat_to_ypr(q))
            out["euler"] = (roll * ang, pitch * ang, yaw * ang)
            out["linear_acc"] = tuple(float(v) / GRAVITY for v in lin)
        return out

    def _rebuild(self) -> None:
        s = self.settings
        self._layout = PacketLayout(s.mask, s.precision, s.unit)
        self._needs_rotation = bool({"euler", "linear_acc"} & set(self._layout.fields))

    def _transmit(self, data: bytes) -> None:
        if self.send is not None and not self.imp.silent:
            self.counters.bytes_out += len(data)
            self.send(data)

    # ---- commands -----------------------------------------------------------------------
    def receive(self, data: bytes) -> None:
        """Bytes from the host (the sensor's RX line)."""
        for frame in self.parser.feed(data):
            self.counters.frames_in += 1
            if self.imp.silent:
                continue
            if frame.sensor_id != self.settings.sensor_id:
                self.counters.foreign_id += 1
                continue
            c = self.counters.commands
            c[frame.command] = c.get(frame.command, 0) + 1
            self._handle(frame)

    def _reply(self, command: int, data: bytes = b"") -> None:
        self._transmit(_encode(self.settings.sensor_id, command, data))

    def _ack(self) -> None:
        self.counters.acks += 1
        self._reply(Command.REPLY_ACK)

    def _nack(self) -> None:
        self.counters.nacks += 1
        self._reply(Command.REPLY_NACK)

    def _handle(self, f: Frame) -> None:
        cmd = f.command
        if cmd == Command.RESTORE_FACTORY_VALUE:
            self.counters.factory_reset_refused += 1  # never obeyed, never answered
            return
        if cmd == Command.GOTO_COMMAND_MODE:
            self.streaming = False
            self._pending.clear()
            self._ack()
            return
        if cmd == Command.GOTO_STREAM_MODE:
            self.streaming = True
            self._ack()
            return
        if self.streaming:
            self._nack()
            return
        if cmd == Command.WRITE_REGISTERS:
            self.flash = replace(self.settings)
            self.counters.flash_writes += 1
            self._ack()
        elif cmd == Command.GET_IMU_DATA:
            reading = self._reading or resting_reading(self._now)
            self._transmit(self._packet(self._ticks(self._n), reading))
        elif cmd in _TEXT_GETS:
            self._reply(cmd, _text(getattr(self.factory, _TEXT_GETS[cmd])))
        elif cmd in _U32_GETS:
            self._reply(cmd, struct.pack("<I", self._get_u32(cmd)))
        elif cmd == Command.GET_GYR_THRESHOLD:
            self._reply(cmd, struct.pack("<f", self.settings.gyro_threshold))
        elif cmd in _SETS:
            self._set(cmd, f.data)
        elif cmd in (Command.RESET_ORIENTATION_OFFSET, Command.START_GYR_CALIBRATION):
            self._ack()
        else:
            self._nack()

    def _get_u32(self, cmd: int) -> int:
        s = self.settings
        if cmd == Command.GET_UART_BAUDRATE:
            return baud_parameter(s.baud, self.factory.baud_encoding)
        if cmd == Command.GET_SENSOR_STATUS:
            return 0
        return int(getattr(s, _U32_GETS[cmd]))

    def _set(self, cmd: int, data: bytes) -> None:
        if len(data) != 4:
            self._nack()
            return
        value = struct.unpack("<I", data)[0]
        s = self.settings
        ok = True
        if cmd == Command.SET_IMU_TRANSMIT_DATA:
            ok = (value & ~KNOWN_MASK) == 0
            if ok:
                s.mask = value
        elif cmd == Command.SET_STREAM_FREQ:
            ok = value in STREAM_RATES_HZ
            if ok:
                s.stream_rate_hz = value
                self._restart_clock(self._now)
        elif cmd == Command.SET_DEGRAD_OUTPUT:
            ok = value in (0, 1)
            if ok:
                s.unit = value
        elif cmd == Command.SET_LPBUS_DATA_PRECISION:
            ok = value in (0, 1)
            if ok:
                s.precision = value
        elif cmd == Command.SET_ACC_RANGE:
            ok = value in ACC_RANGES_G
            if ok:
                s.acc_range_g = value
        elif cmd == Command.SET_GYR_RANGE:
            ok = value in GYRO_RANGES_DPS
            if ok:
                s.gyro_range_dps = value
        elif cmd == Command.SET_FILTER_MODE:
            ok = value in FILTER_MODES
            if ok:
                s.filter_mode = value
        elif cmd == Command.SET_ENABLE_GYR_AUTOCALIBRATION:
            ok = value in (0, 1)
            if ok:
                s.gyro_autocalibration = value
        elif cmd == Command.SET_GYR_THRESHOLD:
            s.gyro_threshold = struct.unpack("<f", data)[0]
        elif cmd == Command.SET_UART_FORMAT:
            ok = value == 0  # ASCII output is not emulated: refuse it rather than pretend
        elif cmd == Command.SET_UART_BAUDRATE:
            ok = self._set_baud(value)
        elif cmd == Command.SET_TIMESTAMP:
            self._ts_offset = (self._ts_offset + value - self._ticks(self._n)) & 0xFFFFFFFF
        elif cmd == Command.SET_ORIENTATION_OFFSET:
            ok = value in (0, 1, 2)
        elif cmd == Command.SET_IMU_ID:
            ok = 0 <= value <= 0xFFFF
        if not ok:
            self._nack()
            return
        self._ack()
        if cmd == Command.SET_IMU_ID:
            s.sensor_id = value  # the ACK still comes from the old id
        self._rebuild()

    def _set_baud(self, value: int) -> bool:
        try:
            if self.factory.baud_encoding == "index":
                baud = BAUD_INDEX[value]
            else:
                baud = value if value in BAUD_LITERAL else -1
        except IndexError:
            return False
        if baud < 0:
            return False
        self.settings.baud = baud
        return True


_TEXT_GETS = {
    Command.GET_SENSOR_MODEL: "model",
    Command.GET_FIRMWARE_INFO: "firmware",
    Command.GET_SERIAL_NUMBER: "serial_number",
    Command.GET_FILTER_VERSION: "filter_version",
}
_U32_GETS = {
    Command.GET_SENSOR_STATUS: "",
    Command.GET_IMU_TRANSMIT_DATA: "mask",
    Command.GET_IMU_ID: "sensor_id",
    Command.GET_STREAM_FREQ: "stream_rate_hz",
    Command.GET_DEGRAD_OUTPUT: "unit",
    Command.GET_ACC_RANGE: "acc_range_g",
    Command.GET_GYR_RANGE: "gyro_range_dps",
    Command.GET_ENABLE_GYR_AUTOCALIBRATION: "gyro_autocalibration",
    Command.GET_FILTER_MODE: "filter_mode",
    Command.GET_UART_BAUDRATE: "",
    Command.GET_UART_FORMAT: "uart_format",
    Command.GET_LPBUS_DATA_PRECISION: "precision",
}
_SETS = frozenset({
    Command.SET_IMU_TRANSMIT_DATA, Command.SET_IMU_ID, Command.SET_STREAM_FREQ,
    Command.SET_DEGRAD_OUTPUT, Command.SET_ORIENTATION_OFFSET, Command.SET_ACC_RANGE,
    Command.SET_GYR_RANGE, Command.SET_ENABLE_GYR_AUTOCALIBRATION, Command.SET_GYR_THRESHOLD,
    Command.SET_FILTER_MODE, Command.SET_UART_BAUDRATE, Command.SET_UART_FORMAT,
    Command.SET_LPBUS_DATA_PRECISION, Command.SET_TIMESTAMP,
})


def _text(value: str) -> bytes:
    raw = value.encode("ascii")[:TEXT_REPLY_LEN]
    return raw + b"\x00" * (TEXT_REPLY_LEN - len(raw))
