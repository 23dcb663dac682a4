"""The VESC that drives the telescoping tail, over CAN or UART (VescConfig.transport).

What it does:
  * setpoints (current, RPM, brake) with a keep-alive: the last setpoint is re-sent every
    keepalive_period_s, well inside the firmware's command timeout (GET_VALUES does not reset
    that timer, PROTOCOL.md section 7);
  * telemetry from CAN status frames (STATUS 1, 4, 5) or by polling COMM_GET_VALUES (UART, or
    CAN through the multi-frame buffer);
  * the tail length, closed on the Pi: the VESC's single-turn "position" is useless on a
    sensorless Antigravity, so the length comes from the tachometer (`LengthDrive`) and a
    P-loop turns a length target into an ERPM command;
  * stall detection: the paper saw retraction stick under centrifugal load; a stall is high
    current with (almost) no motion for stall_time_s.

`tick()` is called from a daemon loop (no task of its own, no busy waiting); the length loop
itself runs when a new tachometer value arrives, so it adds no bus traffic beyond the status
rate.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from onboard.drivers.vesc import codec
from onboard.transports.base import ByteTransport
from onboard.transports.can import CanTransport
from onboard.drivers.transmission import LengthGearing


# ---------------------------------------------------------------------------------------
# Pure pieces: length P-loop and stall detector

class LengthDrive:
    """Tail length from the tachometer and the P-loop that drives it.

    The tachometer is relative, so the drive needs a reference: `reference(length, tacho)`,
    normally the fully retracted length at power-up (the worm holds it).
    """

    def __init__(self, gearing: LengthGearing, length_range: tuple[float, float], *,
                 kp: float, tolerance: float, erpm_limit: float) -> None:
        lo, hi = length_range
        if not 0 <= lo < hi:
            raise ValueError(f"tail.length_range {length_range!r}: need 0 <= min < max")
        self.gearing = gearing
        self.length_min, self.length_max = float(lo), float(hi)
        self.kp = kp
        self.tolerance = tolerance
        self.erpm_limit = erpm_limit
        self._ref_length: float | None = None
        self._ref_tacho = 0

    @classmethod
    def from_config(cls, vesc_cfg: Any, length_range: tuple[float, float]) -> "LengthDrive":
        return cls(LengthGearing.from_config(vesc_cfg), length_range, kp=vesc_cfg.length_kp,
                   tolerance=vesc_cfg.length_tolerance, erpm_limit=vesc_cfg.erpm_limit)

    @property
    def referenced(self) -> bool:
        return self._ref_length is not None

    def reference(self, length: float, tacho: int) -> None:
        self._ref_length = float(length)
        self._ref_tacho = int(tacho)

    def length(self, tacho: int) -> float:
        if self._ref_length is None:
            raise RuntimeError("length drive has no reference: call reference(length, tacho) "
                               "with the tail at a known length (normally fully retracted)")
        return self._ref_length + self.gearing.metres(tacho - self._ref_tacho)

    def speed(self, erpm: float) -> float:
        return self.gearing.speed(erpm)

    def erpm_for(self, target: float, length: float, max_speed: float | None = None) -> float:
        """P-loop: ERPM toward target (clamped to the stroke), 0 inside the tolerance band,
        limited by erpm_limit and by max_speed (m/s) if given."""
        target = min(max(target, self.length_min), self.length_max)
        error = target - length
        if abs(error) <= self.tolerance:
            return 0.0
        speed = self.kp * error
        if max_speed is not None and abs(speed) > max_speed:
            speed = max_speed if speed > 0 else -max_speed
        erpm = self.gearing.erpm(speed)
        lim = self.erpm_limit
        return lim if erpm > lim else -lim if erpm < -lim else erpm


    def erpm_for_rate(self, speed: float, length: float) -> float:
        """ERPM for an extension speed: the P-loop toward the stroke end it moves to, capped at
        that speed, so braked near the end (kp times the room left) and 0 within the tolerance
        of it. A slide run into its end stop at speed jolts the body by several g, which the
        touch-down detector cannot tell from a landing."""
        if speed == 0.0:
            return 0.0
        return self.erpm_for(self.length_max if speed > 0 else self.length_min, length, abs(speed))


class StallDetector:
    """Stalled = |current| >= fraction * limit and |speed| < min_speed, continuously for
    stall_time_s. Time comes from the samples, so it works on any clock."""

    def __init__(self, current_limit: float, fraction: float, min_speed: float,
                 stall_time_s: float) -> None:
        self.current_threshold = fraction * current_limit
        self.min_speed = min_speed
        self.stall_time_s = stall_time_s
        self.stalled = False
        self.events = 0
        self._since: float | None = None

    @classmethod
    def from_config(cls, vesc_cfg: Any) -> "StallDetector":
        return cls(vesc_cfg.current_limit, vesc_cfg.stall_current_fraction,
                   vesc_cfg.stall_min_speed, vesc_cfg.stall_time_s)

    def update(self, t: float, current: float, speed: float) -> bool:
        if abs(current) >= self.current_threshold and abs(speed) < self.min_speed:
            if self._since is None:
                self._since = t
            if not self.stalled and t - self._since >= self.stall_time_s:
                self.stalled = True
                self.events += 1
        else:
            self._since = None
            self.stalled = False
        return self.stalled

    def reset(self) -> None:
        self._since = None
        self.stalled = False


# ---------------------------------------------------------------------------------------
# Device

@dataclass
class VescTelemetry:
    """Latest values; each group carries the clock time it was received (None = never)."""

    erpm: float = 0.0
    current: float = 0.0          # A, motor current
    duty: float = 0.0
    t_motion: float | None = None
    tachometer: int = 0
    v_in: float = 0.0
    t_tacho: float | None = None
    temp_fet: float = 0.0
    temp_motor: float = 0.0
    current_in: float = 0.0
    t_temps: float | None = None
    fault_code: int = 0
    values: codec.VescValues | None = None   # last full GET_VALUES reply


@dataclass
class VescCounters:
    commands: int = 0
    keepalives: int = 0
    send_failures: int = 0
    status_frames: int = 0
    ignored: int = 0              # frames for other nodes / commands we do not handle
    malformed: int = 0            # short status frames, unparsable replies
    replies: int = 0
    polls: int = 0
    poll_timeouts: int = 0
    feedback_lost: int = 0        # length mode with a stale tachometer: released


_SETPOINTS = {
    "current": (codec.can_set_current, codec.comm_set_current),
    "rpm": (codec.can_set_rpm, codec.comm_set_rpm),
    "brake": (codec.can_set_current_brake, codec.comm_set_current_brake),
}


class VescDevice:
    def __init__(self, cfg: Any, *, clock: Callable[[], float],
                 can_transport: CanTransport | None = None,
                 serial: ByteTransport | None = None,
                 length_range: tuple[float, float] = (0.12, 0.49),
                 status_timeout_s: float = 0.2, poll_period_s: float = 0.02,
                 poll_values: bool | None = None) -> None:
        self.cfg = cfg
        self.clock = clock
        self.vesc_id: int = cfg.can_id
        self.host_id: int = cfg.host_can_id
        self.uart = cfg.transport == "uart"
        self.status_timeout_s = status_timeout_s
        self.poll_period_s = poll_period_s
        self.poll_values = self.uart if poll_values is None else poll_values
        self.counters = VescCounters()
        self.telemetry = VescTelemetry()
        self.drive = LengthDrive.from_config(cfg, length_range)
        self.stall = StallDetector.from_config(cfg)
        self._can = can_transport
        self._serial = serial
        self._own_serial = False
        if self.uart:
            if serial is None:
                from onboard.transports.serial import SerialTransport
                self._serial = SerialTransport(cfg.uart_port, cfg.uart_baud)
                self._own_serial = True
            assert self._serial is not None
            self._serial.on_bytes = self._on_bytes
            self.parser = codec.UartPacketParser()
        else:
            if can_transport is None:
                raise ValueError("vesc.transport is 'can' but no CAN transport was given")
            can_transport.add_handler(self._on_frame, extended=True)
            self.assembler = codec.CanBufferAssembler()
        self._setpoint: tuple[str, float] | None = None
        self._last_send = -float("inf")
        self._last_poll = -float("inf")
        self._poll_outstanding = False
        self._last_rx = -float("inf")
        self._mode: str = "direct"         # direct | length | retract | rate | home
        self._target = 0.0
        self._rate = 0.0
        self._max_speed: float | None = None
        self._length: float | None = None
        self._length_speed = 0.0
        self._waiters: dict[int, list[asyncio.Future[bytes]]] = {}
        self._last_error: Exception | None = None

    # ---- life cycle -----------------------------------------------------------------------
    async def start(self) -> None:
        if self._own_serial and self._serial is not None:
            await self._serial.open()

    def close(self) -> None:
        if self._own_serial and self._serial is not None:
            self._serial.close()
        if self._can is not None and not self.uart:
            self._can.remove_handler(self._on_frame, extended=True)

    # ---- setpoints ------------------------------------------------------------------------
    def set_current(self, amps: float) -> bool:
        """Motor current, limited to current_limit. Leaves length mode."""
        self._mode = "direct"
        return self._command("current", _clamp(amps, self.cfg.current_limit))

    def set_rpm(self, erpm: float) -> bool:
        """Electrical RPM, limited to erpm_limit. Leaves length mode."""
        self._mode = "direct"
        return self._command("rpm", _clamp(erpm, self.cfg.erpm_limit))

    def brake(self, amps: float) -> bool:
        self._mode = "direct"
        return self._command("brake", abs(_clamp(amps, self.cfg.current_limit)))

    def release(self) -> bool:
        """Zero current: the motor coasts (the worm gear is expected to hold the length)."""
        return self.set_current(0.0)

    def _command(self, kind: str, value: float) -> bool:
        self._setpoint = (kind, value)
        self.counters.commands += 1
        return self._send_setpoint()

    def _send_setpoint(self) -> bool:
        assert self._setpoint is not None
        kind, value = self._setpoint
        can_enc, comm_enc = _SETPOINTS[kind]
        self._last_send = self.clock()
        if self.uart:
            return self._write_packet(comm_enc(value))
        arb, data = can_enc(self.vesc_id, value)
        return self._send_can(arb, data)

    # ---- length ---------------------------------------------------------------------------
    @property
    def length(self) -> float | None:
        """Metres, None until referenced and a tachometer arrived (kept from the last status:
        the control tick reads it several times, the tachometer changes at the status rate)."""
        return self._length

    @property
    def length_speed(self) -> float:
        """m/s from the last motion status (+ = extending)."""
        return self._length_speed

    def _length_now(self, length: float) -> float:
        """The length extrapolated from the last tachometer at the last measured speed: at the
        status rate (50 Hz) the reading is up to 20 ms old, 2-4 cm at a 3-DoF plan's speeds."""
        t = self.telemetry.t_tacho
        return length if t is None else length + self._length_speed * (self.clock() - t)

    def _update_length(self) -> None:
        t = self.telemetry
        self._length = (None if t.t_tacho is None or not self.drive.referenced
                        else self.drive.length(t.tachometer))

    def set_length_reference(self, length: float) -> None:
        """The tail is at `length` now (e.g. fully retracted at start-up)."""
        if self.telemetry.t_tacho is None:
            raise RuntimeError("no tachometer reading yet: enable CAN status 5 (or poll "
                               "GET_VALUES) before referencing the length")
        self.drive.reference(length, self.telemetry.tachometer)
        self._update_length()

    def set_length_target(self, length: float) -> None:
        """Close the length loop on the Pi toward `length` (clamped to the stroke)."""
        self._mode, self._target, self._max_speed = "length", length, None
        self.stall.reset()
        self._run_length_loop()

    def retract(self, speed: float) -> None:
        """Drive to the minimum length at `speed` m/s (the P-loop, capped at that speed)."""
        self._mode, self._target, self._max_speed = "retract", self.drive.length_min, abs(speed)
        self.stall.reset()
        self._run_length_loop()

    def set_length_rate(self, speed: float) -> bool:
        """Extend (+) or retract (-) at `speed` m/s (a 3-DoF plan's length-rate command),
        stopping at the ends of the stroke: driven into its stop, the speed loop winds up to the
        current limit, which is what the stall detector (rightly) calls a stall. Without a length
        reference it does not move. False if the set point could not be sent."""
        if speed != speed:
            raise ValueError("NaN length rate refused; a finite number is required")
        self._mode, self._rate = "rate", speed
        return self._run_length_loop()

    def home(self) -> None:
        """Retract at homing_speed whatever the length is believed to be, onto the end stop: the
        tachometer is relative and the worm holds any length through a power cycle, so the one
        length the Pi can know for sure is the stop. Done when `stalled` (current at the limit,
        no motion); then `set_length_reference(length_min)` and release."""
        erpm = _clamp(self.drive.gearing.erpm(-self.cfg.homing_speed), self.cfg.erpm_limit)
        self._mode = "home"
        self.stall.reset()
        self._command("rpm", erpm)

    @property
    def at_target(self) -> bool:
        length = self.length
        return (self._mode in ("length", "retract") and length is not None
                and abs(length - min(max(self._target, self.drive.length_min),
                                     self.drive.length_max)) <= self.drive.tolerance)

    @property
    def stalled(self) -> bool:
        return self.stall.stalled

    def _run_length_loop(self) -> bool:
        if self._mode == "home":
            return True     # a fixed speed until the stall; the keep-alive repeats it
        length = self.length
        if self._mode == "rate":
            erpm = 0.0 if length is None else self.drive.erpm_for_rate(self._rate, self._length_now(length))
        elif length is None:
            return True
        else:
            erpm = self.drive.erpm_for(self._target, length, self._max_speed)
        return self._command("rpm", erpm)

    # ---- periodic -------------------------------------------------------------------------
    def tick(self, now: float | None = None) -> None:
        """Keep-alive, polling and staleness checks; call at any rate >= 1/keepalive_period."""
        now = self.clock() if now is None else now
        if self._mode != "direct" and not self._tacho_fresh(now):
            self.counters.feedback_lost += 1
            self._mode = "direct"
            self._command("current", 0.0)
        if (self._setpoint is not None
                and now - self._last_send >= self.cfg.keepalive_period_s - _TIME_EPS):
            self.counters.keepalives += 1
            self._send_setpoint()
        if self.poll_values and now - self._last_poll >= self.poll_period_s - _TIME_EPS:
            if self._poll_outstanding:
                self.counters.poll_timeouts += 1
            self._last_poll = now
            self._poll_outstanding = True
            self.counters.polls += 1
            self._request(codec.comm_get_values())
        if self.uart and self.parser.pending and now - self._last_rx > self.poll_period_s:
            self.parser.flush()          # a silence: the partial frame will never complete

    def _tacho_fresh(self, now: float) -> bool:
        t = self.telemetry.t_tacho
        return t is not None and now - t <= self.status_timeout_s

    @property
    def answering(self) -> bool:
        t = self.telemetry
        last = max((x for x in (t.t_motion, t.t_tacho, t.t_temps) if x is not None),
                   default=None)
        return last is not None and self.clock() - last <= self.status_timeout_s

    # ---- requests -------------------------------------------------------------------------
    async def request_values(self, timeout: float = 0.2) -> codec.VescValues | None:
        payload = await self._ask(codec.comm_get_values(), codec.Comm.GET_VALUES, timeout)
        return None if payload is None else self.telemetry.values

    async def fw_version(self, timeout: float = 0.5) -> codec.FwVersion | None:
        payload = await self._ask(codec.comm_fw_version(), codec.Comm.FW_VERSION, timeout)
        if payload is None:
            return None
        try:
            return codec.parse_fw_version(payload)
        except ValueError:
            self.counters.malformed += 1
            return None

    async def _ask(self, request: bytes, comm: int, timeout: float) -> bytes | None:
        fut: asyncio.Future[bytes] = asyncio.get_running_loop().create_future()
        self._waiters.setdefault(comm, []).append(fut)
        self._request(request)
        try:
            return await asyncio.wait_for(fut, timeout)
        except asyncio.TimeoutError:
            return None
        finally:
            waiters = self._waiters.get(comm, [])
            if fut in waiters:
                waiters.remove(fut)

    def _request(self, payload: bytes) -> bool:
        if self.uart:
            return self._write_packet(payload)
        ok = True
        for arb, data in codec.encode_can_buffer(payload, self.vesc_id, self.host_id):
            ok = self._send_can(arb, data) and ok
        return ok

    # ---- I/O ------------------------------------------------------------------------------
    def _send_can(self, arb: int, data: bytes) -> bool:
        assert self._can is not None
        if not self._can.send(arb, data, extended=True):
            self.counters.send_failures += 1
            return False
        return True

    def _write_packet(self, payload: bytes) -> bool:
        assert self._serial is not None
        try:
            self._serial.write(codec.encode_packet(payload))
        except (OSError, ConnectionError) as exc:   # closed / reconnecting port
            self.counters.send_failures += 1
            self._last_error = exc
            return False
        return True

    def _on_bytes(self, chunk: bytes) -> None:
        self._last_rx = self.clock()
        for payload in self.parser.feed(chunk):
            self._on_payload(payload)

    def _on_frame(self, msg: can.Message) -> None:
        cmd, node = codec.split_can_id(msg.arbitration_id)
        if node == self.host_id and CAN_BUFFER_FIRST <= cmd <= CAN_BUFFER_LAST:
            packet = self.assembler.feed(cmd, msg.data)
            if packet is not None:
                if packet.sender_id == self.vesc_id:
                    self._on_payload(packet.payload)
                else:
                    self.counters.ignored += 1
            return
        if node != self.vesc_id or cmd not in codec.STATUS_COMMANDS:
            self.counters.ignored += 1
            return
        status = codec.decode_status(msg.arbitration_id, msg.data)
        if status is None:
            self.counters.malformed += 1
            return
        self.counters.status_frames += 1
        now = self.clock()
        t = self.telemetry
        if isinstance(status, codec.Status1):
            t.erpm, t.current, t.duty, t.t_motion = status.erpm, status.current, status.duty, now
            self._on_motion(now)
        elif isinstance(status, codec.Status5):
            t.tachometer, t.v_in, t.t_tacho = status.tachometer, status.v_in, now
            self._on_tacho()
        elif isinstance(status, codec.Status4):
            t.temp_fet, t.temp_motor, t.current_in = (status.temp_fet, status.temp_motor,
                                                      status.current_in)
            t.t_temps = now

    def _on_payload(self, payload: bytes) -> None:
        comm = payload[0]
        if comm == codec.Comm.GET_VALUES:
            try:
                v = codec.parse_get_values(payload)
            except ValueError:
                self.counters.malformed += 1
                return
            self._poll_outstanding = False
            self._apply_values(v)
        self.counters.replies += 1
        for fut in self._waiters.pop(comm, []):
            if not fut.done():
                fut.set_result(payload)

    def _apply_values(self, v: codec.VescValues) -> None:
        now = self.clock()
        t = self.telemetry
        t.values = v
        t.erpm, t.current, t.duty, t.t_motion = v.rpm, v.avg_motor_current, v.duty_now, now
        t.temp_fet, t.temp_motor, t.current_in, t.t_temps = (v.temp_fet, v.temp_motor,
                                                             v.avg_input_current, now)
        t.fault_code = v.fault_code
        t.tachometer, t.v_in, t.t_tacho = v.tachometer, v.v_in, now
        self._on_motion(now)
        self._on_tacho()

    def _on_motion(self, now: float) -> None:
        t = self.telemetry
        self._length_speed = speed = self.drive.speed(t.erpm)
        self.stall.update(now, t.current, speed)

    def _on_tacho(self) -> None:
        self._update_length()
        if self._mode != "direct":
            self._run_length_loop()


_TIME_EPS = 1e-6   # 100.05 - 100.0 < 0.05 in binary: a period must not slip by a whole tick
CAN_BUFFER_FIRST = codec.CanPacket.FILL_RX_BUFFER
CAN_BUFFER_LAST = codec.CanPacket.PROCESS_SHORT_BUFFER


def _clamp(x: float, limit: float) -> float:
    if x != x:
        raise ValueError("NaN setpoint refused; a finite number is required")
    return limit if x > limit else -limit if x < -limit else x
