"""LPMS-BE1 IMU device: start-up, sample streaming and health over a byte stream.

LpmsDevice runs the identification and configuration handshake (handshake.py) and only then
streams: each packet is decoded against the layout read back from the sensor, checked and
handed to `on_sample`. Health is reported, never assumed: the measured rate must match the
configured one before `healthy` turns true.

Time stamps come from the injected `clock`; timeouts use the event loop's timers.
"""

from __future__ import annotations

import asyncio
import math
import statistics
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

from onboard.drivers.lpms.commands import TEXT_REPLY_LEN, Command, get_sensor_model, goto_stream_mode
from onboard.drivers.lpms.handshake import (ACK_REPLIES, LpmsDeviceError, LpmsSettings, StartupHandshake,
                                            StartupReport, check_config)
from onboard.drivers.lpms.lpbus import Frame, FrameParser, LpmsError
from onboard.drivers.lpms.packets import REJECT_REASONS, ImuSample, PacketLayout, PacketRejected, SampleLimits
from onboard.transports.base import ByteTransport, TransportState
from onboard.transports.serial import SerialTransport


class DeviceState(str, Enum):
    CLOSED = "closed"
    STARTING = "starting"
    STREAMING = "streaming"
    FAILED = "failed"




@dataclass(frozen=True)
class LpmsHealth:
    """Snapshot for the health loop and telemetry."""

    state: str
    healthy: bool
    reason: str
    rate_hz: float
    stale_s: float
    samples: int
    checksum_errors: int
    resyncs: int
    garbage_bytes: int
    dropped_samples: int
    rejected_samples: int
    rejected_by_reason: dict[str, int]
    foreign_frames: int
    transport_errors: int
    reconnects: int


@dataclass
class _Pending:
    expect: frozenset[int]
    future: asyncio.Future[Frame]


@dataclass
class _Stats:
    samples: int = 0
    dropped: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: {r: 0 for r in REJECT_REASONS})
    foreign_frames: int = 0
    unexpected_frames: int = 0
    ignored_packets: int = 0  # data packets before the layout is known (command-mode switch)
    timestamp_anomalies: int = 0


class LpmsDevice(StartupHandshake):
    """One LPMS-BE1 on a byte transport. `await start()`; each sample goes to `on_sample`.

    Samples are delivered, not stored: the consumer (the daemon's control tick) wants each one as
    it arrives, and a buffer nobody drains would cost every sample a copy for nothing.
    """

    def __init__(
        self,
        config: LpmsSettings,
        clock: Callable[[], float],
        *,
        transport: ByteTransport | None = None,
        on_sample: Callable[[ImuSample], None] | None = None,
        command_timeout_s: float = 0.5,
        command_retries: int = 3,
        rate_window_s: float = 1.0,
        stale_limit_s: float | None = None,
        limits: SampleLimits = SampleLimits(),
    ) -> None:
        check_config(config)
        self.config = config
        self.clock = clock
        self.transport: ByteTransport = transport or SerialTransport(config.port, config.baud)
        self.transport.on_bytes = self._on_bytes
        self.transport.on_state = self._on_transport_state
        self.on_sample = on_sample
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries
        # at low rates a 1 s window holds too few samples to judge the rate
        self.rate_window_s = max(rate_window_s, 10.0 / config.stream_rate_hz)
        self.stale_limit_s = stale_limit_s or max(0.05, 5.0 / config.stream_rate_hz)
        self.limits = limits
        self.parser = FrameParser()
        self.state = DeviceState.CLOSED
        self.failure = ""
        self.report: StartupReport | None = None
        self.stats = _Stats()
        self._layout: PacketLayout | None = None
        self._pending: _Pending | None = None
        self._lock = asyncio.Lock()
        self._window: deque[tuple[float, int]] = deque()
        self._last_t = -math.inf
        self._last_ts: int | None = None
        self._ts_step: float | None = None
        self._restart_task: asyncio.Task[None] | None = None
        self._reconnects = 0
        self._started = False

    # ---- public API -----------------------------------------------------------------------

    async def start(self) -> StartupReport:
        """Open the port and run the whole start-up; raises LpmsDeviceError with a diagnosis."""
        self.state = DeviceState.STARTING
        try:
            await self.transport.open()
            self.report = await self._startup()
            self._started = True
        except BaseException as exc:
            self.state = DeviceState.FAILED
            self.failure = str(exc)
            raise
        return self.report

    async def stop(self) -> None:
        """Close the port. The sensor keeps its (unsaved) settings and keeps streaming."""
        if self._restart_task is not None:
            self._restart_task.cancel()
        self.transport.close()
        self.state = DeviceState.CLOSED
        self._layout = None

    def health(self) -> LpmsHealth:
        now = self.clock()
        rate = self._rate(now)
        healthy, reason = self._judge(now, rate)
        pc = self.parser.counters
        tc = getattr(self.transport, "counters", None)
        return LpmsHealth(
            state=self.state.value,
            healthy=healthy,
            reason=reason,
            rate_hz=rate,
            stale_s=now - self._last_t,
            samples=self.stats.samples,
            checksum_errors=pc.bad_checksum,
            resyncs=pc.resyncs,
            garbage_bytes=pc.garbage_bytes,
            dropped_samples=self.stats.dropped,
            rejected_samples=sum(self.stats.rejected.values()),
            rejected_by_reason=dict(self.stats.rejected),
            foreign_frames=self.stats.foreign_frames,
            transport_errors=getattr(tc, "errors", 0),
            reconnects=self._reconnects,
        )

    # ---- start-up -------------------------------------------------------------------------

    async def _startup(self) -> StartupReport:
        cfg = self.config
        sid = cfg.sensor_id
        self._layout = None
        self.report = None  # health stays false until this start-up has measured the rate
        self.parser.reset()
        attempts = await self._command_mode(cfg.startup_timeout_s)
        firmware = await self._detect_family()
        model = await self._read_text(get_sensor_model(sid), Command.GET_SENSOR_MODEL)
        if not model.upper().startswith("LPMS-BE"):
            raise LpmsDeviceError(
                f"sensor on {cfg.port} reports model {model!r} (firmware {firmware!r}); this driver "
                "supports LPMS-BE1/BE2 only: other IG1-style models give the transmit-mask bits "
                "other meanings"
            )
        before = await self._read_settings()
        changed = await self._apply(before)
        after = await self._read_settings() if changed else before
        self._confirm(after)
        warnings = self._baud_warnings(after.baud_value)
        self._layout = PacketLayout(after.mask, after.precision, after.unit, self.limits)
        # the longest legal frame bounds how long a corrupt length field can stall the stream
        self.parser.max_data_len = max(self._layout.data_len, TEXT_REPLY_LEN, 4)
        self._reset_stream_stats()
        self.state = DeviceState.STREAMING
        await self._request(goto_stream_mode(sid), ACK_REPLIES, "GOTO_STREAM_MODE")
        rate, ts_rate = await self._measure_rate()
        rate_ok = self._rate_ok(rate)
        return StartupReport(
            firmware=firmware, model=model, before=before, after=after, changed=changed,
            warnings=warnings, command_mode_attempts=attempts, measured_rate_hz=rate,
            timestamp_rate_hz=ts_rate, rate_ok=rate_ok,
        )


    async def _measure_rate(self) -> tuple[float, float]:
        """Wait for the first sample, then measure the rate over one window (injected clock)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.config.startup_timeout_s
        while self.stats.samples == 0:
            if loop.time() >= deadline:
                raise LpmsDeviceError(self._no_data_diagnosis())
            await asyncio.sleep(0.01)
        first = self.clock()
        # the loop-time guard ends the wait even if an injected clock stands still
        guard = loop.time() + self.rate_window_s + self.config.startup_timeout_s
        while self.clock() - first < self.rate_window_s and loop.time() < guard:
            await asyncio.sleep(min(0.05, self.rate_window_s / 10))
        now = self.clock()
        times = list(self._window)
        self._learn_timestamp_step(times)
        ts_rate = _timestamp_rate(times)
        return self._rate(now), ts_rate

    def _no_data_diagnosis(self) -> str:
        rej = {k: v for k, v in self.stats.rejected.items() if v}
        lay = self._layout
        detail = f"; rejected packets: {rej}" if rej else ""
        need = f" (expected {lay.data_len}-byte packets)" if lay else ""
        return (
            f"LPMS on {self.config.port} ACKed GOTO_STREAM_MODE but sent no valid data packet in "
            f"{self.config.startup_timeout_s:g} s{need}{detail}"
        )

    # ---- requests -------------------------------------------------------------------------

    async def _request(
        self,
        frame: bytes,
        expect: frozenset[int],
        what: str,
        *,
        timeout: float | None = None,
        retries: int | None = None,
        quiet: bool = False,
    ) -> Frame:
        """Send and wait for a reply whose command is in `expect`; all commands are idempotent.

        `quiet` lets the caller handle a timeout itself (asyncio.TimeoutError) instead of the
        diagnosed LpmsDeviceError.
        """
        timeout = self.command_timeout_s if timeout is None else timeout
        retries = self.command_retries if retries is None else retries
        loop = asyncio.get_running_loop()
        async with self._lock:
            for _ in range(retries):
                fut: asyncio.Future[Frame] = loop.create_future()
                self._pending = _Pending(expect, fut)
                try:
                    self.transport.write(frame)
                    return await asyncio.wait_for(fut, timeout)
                except asyncio.TimeoutError:
                    continue
                finally:
                    self._pending = None
        if quiet:
            raise asyncio.TimeoutError(what)
        raise LpmsDeviceError(
            f"LPMS on {self.config.port}: no reply to {what} after {retries} tries of {timeout:g} s"
        )

    # ---- receive path ---------------------------------------------------------------------

    def _on_bytes(self, chunk: bytes) -> None:
        t = self.clock()
        for frame in self.parser.feed(chunk):
            self._on_frame(frame, t)

    def _on_frame(self, frame: Frame, t: float) -> None:
        if frame.sensor_id != self.config.sensor_id:
            self.stats.foreign_frames += 1
            return
        if frame.command == Command.GET_IMU_DATA:
            self._on_packet(frame.data, t)
            return
        pending = self._pending
        if pending is not None and frame.command in pending.expect and not pending.future.done():
            pending.future.set_result(frame)
        else:
            self.stats.unexpected_frames += 1  # e.g. the second ACK of a retried command

    def _on_packet(self, data: bytes, t: float) -> None:
        layout = self._layout
        if layout is None or self.state is not DeviceState.STREAMING:
            self.stats.ignored_packets += 1
            return
        try:
            sample = layout.decode(data, t)
        except PacketRejected as exc:
            self.stats.rejected[exc.reason] += 1
            return
        self._account(sample)
        if self.on_sample is not None:
            self.on_sample(sample)

    def _account(self, s: ImuSample) -> None:
        self.stats.samples += 1
        self._last_t = s.t
        self._window.append((s.t, s.timestamp))
        horizon = s.t - self.rate_window_s
        while self._window and self._window[0][0] < horizon:
            self._window.popleft()
        if self._last_ts is not None and self._ts_step:
            step = (s.timestamp - self._last_ts) & 0xFFFFFFFF
            if step == 0 or step > 0x7FFFFFFF:
                self.stats.timestamp_anomalies += 1
            elif step > 1.5 * self._ts_step:
                self.stats.dropped += round(step / self._ts_step) - 1
        self._last_ts = s.timestamp

    def _reset_stream_stats(self) -> None:
        self._window.clear()
        self._last_t = -math.inf
        self._last_ts = None
        self._ts_step = None

    def _learn_timestamp_step(self, times: list[tuple[float, int]]) -> None:
        steps = [(b - a) & 0xFFFFFFFF for (_, a), (_, b) in zip(times, times[1:])]
        steps = [s for s in steps if 0 < s < 0x7FFFFFFF]
        if steps:
            self._ts_step = float(statistics.median(steps))

    # ---- health ---------------------------------------------------------------------------

    def _rate(self, now: float) -> float:
        horizon = now - self.rate_window_s
        recent = [t for t, _ in self._window if t >= horizon]
        if len(recent) < 2 or recent[-1] <= recent[0]:
            return 0.0
        return (len(recent) - 1) / (recent[-1] - recent[0])

    def _rate_ok(self, rate: float) -> bool:
        target = self.config.stream_rate_hz
        return abs(rate - target) <= self.config.rate_tolerance * target

    def _judge(self, now: float, rate: float) -> tuple[bool, str]:
        if self.state is not DeviceState.STREAMING:
            return False, self.failure or f"state {self.state.value}"
        if self.report is None:
            return False, "start-up rate measurement not finished"
        stale = now - self._last_t
        if stale > self.stale_limit_s:
            return False, f"no sample for {stale:.3f} s (limit {self.stale_limit_s:g} s)"
        if not self._rate_ok(rate):
            tol = self.config.rate_tolerance
            return False, (f"rate {rate:.1f} Hz outside {self.config.stream_rate_hz} Hz "
                           f"+- {tol:.0%}")
        return True, "ok"

    # ---- transport events -----------------------------------------------------------------

    def _on_transport_state(self, state: TransportState, error: Exception | None) -> None:
        if state is TransportState.RECONNECTING:
            self.failure = f"serial port error: {error}"
            if self.state is DeviceState.STREAMING:
                self.state = DeviceState.STARTING
            self._layout = None
        elif state is TransportState.OPEN and self._started and self._restart_task is None:
            # the sensor may have lost power with the port: configure it again before trusting data
            self._reconnects += 1
            self._restart_task = asyncio.get_running_loop().create_task(self._restart())

    async def _restart(self) -> None:
        try:
            self.state = DeviceState.STARTING
            self.report = await self._startup()
            self.failure = ""
        except (LpmsDeviceError, LpmsError, OSError) as exc:
            self.state = DeviceState.FAILED
            self.failure = f"restart after reconnect failed: {exc}"
        finally:
            self._restart_task = None



def _timestamp_rate(times: list[tuple[float, int]]) -> float:
    if len(times) < 2 or times[-1][0] <= times[0][0]:
        return 0.0
    counts = (times[-1][1] - times[0][1]) & 0xFFFFFFFF
    return counts / (times[-1][0] - times[0][0])
