"""LPMS-BE1 device and serial transport against a minimal LPBUS responder on a real pty.

The responder speaks the IG1-style command set with the onboard codec's frame encoder and
parser (both checked byte-exactly in test_lpms.py); it streams at absolute deadlines so its
mean rate is exact. The device opens the pty's slave path with pyserial, as on the robot.
"""

from __future__ import annotations

import asyncio
import math
import os
import random
import struct
import time
import tty
from dataclasses import dataclass, field

import pytest

from onboard.drivers.lpms.lpbus import Frame, FrameParser, _encode
from onboard.drivers.lpms.packets import GRAVITY, ImuSample, PacketLayout, encode_packet, mask_from_fields
from onboard.config import DEFAULT_CONFIG_DIR, load_device, with_overrides
from onboard.drivers.lpms.device import DeviceState, LpmsDevice
from onboard.drivers.lpms.handshake import LpmsDeviceError
from onboard.transports.base import TransportError, TransportState
from onboard.transports.serial import SerialTransport

pytestmark = pytest.mark.timeout(60)

BASE_CFG = load_device("imu", DEFAULT_CONFIG_DIR / "devices" / "lpms_be1.yaml")


def make_cfg(port: str, **over):
    values = {
        "port": port, "stream_rate_hz": 100, "startup_timeout_s": 1.5, "rate_tolerance": 0.1,
        "baud": 921600,
    }
    values.update(over)
    return with_overrides(BASE_CFG, values)


@dataclass
class SensorState:
    mask: int = 0x3882
    freq: int = 50
    unit: int = 0  # degrees, the factory default
    precision: int = 1  # float32, the factory default
    baud_value: int = 115200


@dataclass
class Responder:
    """Minimal BE1 stand-in on the pty master: command mode, ACK/NACK, GET/SET, streaming."""

    fd: int
    state: SensorState = field(default_factory=SensorState)
    sensor_id: int = 1
    model: str = "LPMS-BE1"
    firmware: str = "BE1-1.0.4-20200101"
    legacy: bool = False
    silent: bool = False
    ignore_command_mode: int = 0  # swallow the first N GOTO_COMMAND_MODE (lost ACK)
    actual_rate_hz: float | None = None  # stream this fast regardless of the setting
    garbage_prob: float = 0.0  # chance per packet of random bytes / a corrupted frame before it
    drop_every: int = 0  # skip every Nth packet (the timestamp still advances)
    received: list[int] = field(default_factory=list)
    tx_overflow: int = 0
    packets_sent: int = 0

    def __post_init__(self) -> None:
        self.parser = FrameParser()
        self.streaming = True  # a real BE1 powers up streaming
        self.timestamp = 0
        self.rng = random.Random(1)
        self._task: asyncio.Task | None = None

    def start(self) -> None:
        os.set_blocking(self.fd, False)
        loop = asyncio.get_running_loop()
        loop.add_reader(self.fd, self._on_readable)
        self._task = loop.create_task(self._stream())

    def stop(self) -> None:
        asyncio.get_running_loop().remove_reader(self.fd)
        if self._task:
            self._task.cancel()

    def _send(self, raw: bytes) -> None:
        try:
            os.write(self.fd, raw)
        except BlockingIOError:  # nobody reading the slave: a UART would drop it too
            self.tx_overflow += 1

    def _reply(self, command: int, data: bytes = b"") -> None:
        self._send(_encode(self.sensor_id, command, data))

    def _on_readable(self) -> None:
        try:
            chunk = os.read(self.fd, 4096)
        except OSError:
            return
        for frame in self.parser.feed(chunk):
            self.received.append(frame.command)
            if not self.silent and frame.sensor_id == self.sensor_id:
                self._handle(frame)

    def _handle(self, f: Frame) -> None:
        s = self.state
        c = f.command
        gets = {31: s.mask, 35: s.freq, 37: s.unit, 137: s.precision, 131: s.baud_value}
        sets = {30: "mask", 34: "freq", 36: "unit", 136: "precision"}
        if c == 6:
            if self.ignore_command_mode > 0:
                self.ignore_command_mode -= 1
                return
            self.streaming = False
            self._reply(0)
        elif c == 7:
            self.streaming = True
            self._reply(0)
        elif c == 21:
            if self.legacy:
                self._reply(21, struct.pack("<I", 1))
            else:
                self._reply(21, self.firmware.encode().ljust(24, b"\0"))
        elif c == 20:
            self._reply(20, self.model.encode().ljust(24, b"\0"))
        elif c in gets and not self.streaming:
            self._reply(c, struct.pack("<I", gets[c]))
        elif c in sets and not self.streaming and len(f.data) == 4:
            setattr(s, sets[c], struct.unpack("<I", f.data)[0])
            self._reply(0)
        elif c == 4 and not self.streaming:
            self._reply(0)
        else:
            self._reply(1)

    def _packet(self) -> bytes:
        s = self.state
        layout = PacketLayout(s.mask, s.precision, s.unit)
        a = 0.01 * self.timestamp
        deg = 180 / math.pi if s.unit == 0 else 1.0
        values = {
            "acc_raw": (0.0, 0.0, 1.0), "acc_calibrated": (0.01, -0.02, 1.0),
            "gyro_raw": (0.1 * deg, 0.0, 0.0), "gyro_bias_calibrated": (0.1 * deg, 0.0, 0.0),
            "gyro_align_calibrated": (0.1 * deg, -0.2 * deg, 0.05 * deg),
            "angular_velocity": (0.1 * deg, 0.0, 0.0),
            "quaternion": (math.cos(a / 2), math.sin(a / 2), 0.0, 0.0),
            "euler": (a % 1.0 * deg, 0.0, 0.0), "linear_acc": (0.0, 0.0, 0.0),
            "temperature": (31.5,),
        }
        return _encode(self.sensor_id, 9, encode_packet(layout, self.timestamp, values))

    async def _stream(self) -> None:
        loop = asyncio.get_running_loop()
        k, t0, period = 0, loop.time(), None
        while True:
            rate = self.actual_rate_hz or self.state.freq
            if period != 1.0 / rate:  # rate changed: restart the absolute schedule
                period, k, t0 = 1.0 / rate, 0, loop.time()
            k += 1
            await asyncio.sleep(max(0.0, t0 + k * period - loop.time()))
            self.timestamp = (self.timestamp + max(1, round(500 / rate))) & 0xFFFFFFFF
            if not self.streaming or self.silent:
                continue
            if self.drop_every and k % self.drop_every == 0:
                continue
            if self.garbage_prob and self.rng.random() < self.garbage_prob:
                self._send(self._garbage())
            self._send(self._packet())
            self.packets_sent += 1

    def _garbage(self) -> bytes:
        kind = self.rng.randrange(3)
        if kind == 0:
            return bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 20)))
        bad = bytearray(self._packet())
        if kind == 1:
            bad[self.rng.randrange(7, len(bad) - 4)] ^= 0x40  # bad LRC
            return bytes(bad)
        return bytes(bad[: self.rng.randrange(1, len(bad) - 1)])  # truncated frame


class Pty:
    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


@pytest.fixture
def pty():
    p = Pty()
    yield p
    p.close()


def run(coro, timeout: float = 30.0):
    return asyncio.run(asyncio.wait_for(coro, timeout))


async def with_device(pty, responder_kw=None, cfg_kw=None, dev_kw=None, body=None):
    responder = Responder(pty.master, **(responder_kw or {}))
    responder.start()
    dev = LpmsDevice(make_cfg(pty.path, **(cfg_kw or {})), time.monotonic,
                     command_timeout_s=0.2, rate_window_s=0.6, **(dev_kw or {}))
    try:
        if body is None:
            return await dev.start(), dev, responder
        return await body(dev, responder)
    finally:
        await dev.stop()
        responder.stop()


def _physical(s: ImuSample) -> bool:
    q = s.quat
    return (
        q is not None and math.isclose(math.hypot(*q), 1.0, rel_tol=1e-9)
        and all(abs(v) < 20 * GRAVITY for v in s.acc)
        and all(abs(v) < math.radians(2200) for v in s.gyro)
    )


# --------------------------------------------------------------------------------------------
# Start-up


def test_startup_applies_differing_settings_and_streams(pty):
    async def body(dev, resp):
        samples = []
        dev.on_sample = samples.append
        report = await dev.start()
        health = dev.health()
        return report, health, samples, resp

    report, health, samples, resp = run(with_device(pty, cfg_kw={"precision": "fixed16"}, body=body))
    assert report.model == "LPMS-BE1" and report.firmware == "BE1-1.0.4-20200101"
    assert report.before.mask == 0x3882 and report.before.stream_rate_hz == 50
    assert set(report.changed) == {"output_fields", "stream_rate_hz", "units", "precision"}
    want = mask_from_fields(["acc_calibrated", "gyro_align_calibrated", "quaternion"])
    assert (resp.state.mask, resp.state.freq, resp.state.unit, resp.state.precision) == (want, 100, 1, 0)
    assert (report.after.mask, report.after.stream_rate_hz) == (want, 100)
    assert any("115200" in w and "not changed" in w for w in report.warnings)  # no baud change
    assert 130 not in resp.received  # SET_UART_BAUDRATE never sent at start-up
    assert 4 not in resp.received and 5 not in resp.received
    assert report.rate_ok and abs(report.measured_rate_hz - 100) < 10
    assert health.healthy, health.reason
    assert len(samples) > 20 and all(_physical(s) for s in samples)
    s = samples[-1]
    assert s.gyro == pytest.approx((0.1, -0.2, 0.05), abs=0.01)  # rad/s, fixed16 rad divisors
    assert s.acc[2] == pytest.approx(GRAVITY, rel=1e-3)
    assert s.t <= time.monotonic()
    assert health.rejected_samples == 0 and health.dropped_samples == 0


def test_startup_with_matching_settings_changes_nothing(pty):
    mask = mask_from_fields(["acc_calibrated", "gyro_align_calibrated", "quaternion"])
    st = SensorState(mask=mask, freq=100, unit=1, precision=1, baud_value=7)
    report, dev, resp = run(with_device(pty, responder_kw={"state": st}, cfg_kw={"baud_encoding": "index"}))
    assert report.changed == ()
    assert report.warnings == ()  # index 7 = 921600, the configured baud
    assert not {30, 34, 36, 136} & set(resp.received)
    assert report.rate_ok


def test_command_mode_retried_until_acked(pty):
    report, dev, resp = run(with_device(pty, responder_kw={"ignore_command_mode": 2}))
    assert report.command_mode_attempts == 3
    assert resp.received.count(6) >= 3


def test_rate_too_low_is_reported_unhealthy(pty):
    async def body(dev, resp):
        report = await dev.start()
        return report, dev.health()

    report, health = run(with_device(pty, responder_kw={"actual_rate_hz": 70.0}, body=body))
    assert not report.rate_ok
    assert report.measured_rate_hz == pytest.approx(70, rel=0.15)
    assert not health.healthy and "rate" in health.reason and "100 Hz" in health.reason


def test_garbage_and_corrupt_frames_are_survived_and_counted(pty):
    async def body(dev, resp):
        got = []
        dev.on_sample = got.append
        report = await dev.start()
        await asyncio.sleep(0.3)
        return report, dev.health(), got, resp

    report, health, got, resp = run(with_device(pty, responder_kw={"garbage_prob": 0.3}, body=body))
    assert report.rate_ok or report.measured_rate_hz > 60  # 30 % of frames cut or corrupted
    assert health.garbage_bytes > 0 and health.checksum_errors + health.resyncs > 0
    assert got and all(_physical(s) for s in got)


def test_parser_accounts_for_every_byte_on_the_wire(pty):
    async def body(dev, resp):
        await dev.start()
        await asyncio.sleep(0.2)
        return dev.parser.counters, dev.parser.buffered, dev.transport.counters

    pc, buffered, tc = run(with_device(pty, responder_kw={"garbage_prob": 0.5}, body=body))
    assert pc.bytes_fed == tc.bytes_in
    assert pc.bytes_fed == pc.bytes_in_frames + pc.bytes_dropped + buffered


def test_dropped_samples_counted_from_timestamp_gaps(pty):
    async def body(dev, resp):
        await dev.start()
        await asyncio.sleep(0.5)
        return dev.health(), resp

    health, resp = run(with_device(pty, responder_kw={"drop_every": 10}, body=body))
    assert health.dropped_samples >= 3


def test_silent_sensor_times_out_with_diagnosis(pty):
    async def body(dev, resp):
        t0 = time.monotonic()
        with pytest.raises(LpmsDeviceError) as e:
            await dev.start()
        return e.value, time.monotonic() - t0, (dev.state, dev.health())

    err, elapsed, (state, health) = run(with_device(pty, responder_kw={"silent": True},
                                        cfg_kw={"startup_timeout_s": 0.6}, body=body))
    msg = str(err)
    assert "did not ACK GOTO_COMMAND_MODE within 0.6 s" in msg and "nothing received" in msg
    assert pty.path in msg
    assert 0.5 < elapsed < 3.0
    assert state is DeviceState.FAILED and not health.healthy
    assert "did not ACK" in health.reason


def test_legacy_family_refused(pty):
    async def body(dev, resp):
        with pytest.raises(LpmsDeviceError, match="legacy LPMS2"):
            await dev.start()
        return resp

    resp = run(with_device(pty, responder_kw={"legacy": True}, body=body))
    assert resp.received[-1] == 21  # nothing after the family probe
    assert 4 not in resp.received and 5 not in resp.received


def test_other_model_refused(pty):
    async def body(dev, resp):
        with pytest.raises(LpmsDeviceError, match="LPMS-IG1"):
            await dev.start()
        return resp

    resp = run(with_device(pty, responder_kw={"model": "LPMS-IG1"}, body=body))
    assert 30 not in resp.received


def test_wrong_sensor_id_is_diagnosed(pty):
    async def body(dev, resp):
        with pytest.raises(LpmsDeviceError, match="another sensor id"):
            await dev.start()

    run(with_device(pty, responder_kw={"sensor_id": 2}, cfg_kw={"startup_timeout_s": 0.6}, body=body))


def test_stale_stream_turns_unhealthy(pty):
    async def body(dev, resp):
        await dev.start()
        ok = dev.health()
        resp.silent = True
        await asyncio.sleep(0.2)
        return ok, dev.health()

    ok, stale = run(with_device(pty, body=body))
    assert ok.healthy
    assert not stale.healthy and "no sample" in stale.reason and stale.stale_s > 0.1


# --------------------------------------------------------------------------------------------
# Serial transport


def test_transport_round_trip_large_write_and_read_mode(pty):
    async def main():
        t = SerialTransport(pty.path, 115200, reconnect=False)
        await t.open()
        os.write(pty.master, b"hello")
        assert await asyncio.wait_for(t.read(), 2) == b"hello"
        payload = bytes(range(256)) * 200  # larger than the pty buffer: goes through the queue
        t.write(payload)
        got = bytearray()
        while len(got) < len(payload):
            await asyncio.sleep(0.005)
            try:
                got += os.read(pty.master, 65536)
            except BlockingIOError:
                pass
        await asyncio.wait_for(t.drain(), 2)
        t.close()
        return bytes(got), t

    os.set_blocking(pty.master, False)
    got, t = run(main())
    assert got == bytes(range(256)) * 200
    assert t.counters.bytes_out == len(got) and t.counters.writes_queued >= 1
    assert t.state is TransportState.CLOSED
    with pytest.raises(TransportError, match="closed"):
        t.write(b"x")


def test_transport_reports_hangup_and_reconnect_attempts():
    p = Pty()
    states = []

    async def main():
        t = SerialTransport(p.path, 115200, on_bytes=lambda b: None,
                            on_state=lambda s, e: states.append(s), reconnect_delay_s=0.05)
        await t.open()
        p.close()  # the cable is gone
        await asyncio.sleep(0.3)
        t.close()
        return t

    t = run(main())
    assert states[0] is TransportState.OPEN and TransportState.RECONNECTING in states
    assert states[-1] is TransportState.CLOSED
    assert t.counters.errors == 1 and t.counters.reconnects == 0


def test_transport_open_failure_names_port():
    async def main():
        await SerialTransport("/dev/does-not-exist-lpms", 115200).open()

    with pytest.raises(TransportError, match="does-not-exist-lpms.*115200"):
        run(main())


def test_transport_write_queue_is_bounded(pty):
    async def main():
        t = SerialTransport(pty.path, 115200, reconnect=False, max_write_queue=1000)
        await t.open()
        with pytest.raises(TransportError, match="not draining"):
            for _ in range(1000):  # nobody reads the master: the kernel buffer fills first
                t.write(b"x" * 500)
        t.close()
        return t

    t = run(main())
    assert t.counters.bytes_dropped_out == 500 and t.counters.write_queue_peak <= 1000


def test_device_reconfigures_after_reconnect(tmp_path):
    """Port path is a symlink (like /dev/serial/by-id/...): unplug, replug a fresh sensor."""
    first, second = Pty(), Pty()
    link = tmp_path / "lpms"
    link.symlink_to(first.path)

    async def main():
        r1 = Responder(first.master)
        r1.start()
        transport = SerialTransport(str(link), 921600, reconnect_delay_s=0.05)
        dev = LpmsDevice(make_cfg(str(link)), time.monotonic, transport=transport,
                         command_timeout_s=0.2, rate_window_s=0.6)
        try:
            await dev.start()
            r1.stop()
            link.unlink()
            link.symlink_to(second.path)
            first.close()  # hang-up: the transport reports it and reopens the path
            r2 = Responder(second.master)  # factory settings again: must be reconfigured
            r2.start()
            await asyncio.sleep(0.1)
            mid = dev.health()
            for _ in range(100):
                await asyncio.sleep(0.05)
                if dev.health().healthy:
                    break
            return mid, dev.health(), r2, transport.counters
        finally:
            await dev.stop()

    try:
        mid, end, r2, tc = run(main())
    finally:
        first.close()
        second.close()
    assert not mid.healthy
    assert end.healthy, end.reason
    assert end.reconnects == 1 and tc.reconnects == 1 and tc.errors == 1
    assert r2.state.freq == 100 and r2.state.unit == 1  # configured again after the replug
