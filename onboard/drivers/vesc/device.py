"""The VESC that drives the telescoping tail, over CAN or UART (VescConfig.transport).

A driver, not a controller: it sends the set-points it is given and reports what the VESC says.
  * set-points (current, RPM, brake; onboard.drivers.vesc.setpoint) with a keep-alive: the last
    one is re-sent every keepalive_period_s, well inside the firmware's command timeout
    (GET_VALUES does not reset that timer, PROTOCOL.md section 7);
  * telemetry (onboard.drivers.vesc.telemetry) from CAN status frames (STATUS 1, 4, 5) or by
    polling COMM_GET_VALUES (UART, or CAN through the multi-frame buffer), in the drive's units
    through the gearing (length from the tachometer once referenced, speed from the ERPM).

The length law, stall detection and homing are onboard.control.length, stepped by the control
tick. `tick()` is called from a daemon loop too (no task of its own, no busy waiting).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import can

from onboard.drivers.vesc.can_frames import (STATUS_COMMANDS, CanPacket, Status1, Status4, Status5, can_set_current,
                                             can_set_current_brake, can_set_rpm, decode_status, split_can_id)
from onboard.drivers.vesc.comm import (AppTimeout, Comm, FwVersion, VescValues, comm_fw_version, comm_get_appconf,
                                       comm_get_values, comm_set_current, comm_set_current_brake, comm_set_rpm,
                                       parse_appconf_timeout, parse_fw_version, parse_get_values)
from onboard.drivers.vesc.framing import CanBufferAssembler, UartPacketParser, encode_can_buffer, encode_packet
from onboard.drivers.vesc.setpoint import RELEASE, Setpoint, SetpointKind
from onboard.drivers.vesc.telemetry import ERPM_MARGIN, VescTelemetry
from onboard.transports.base import ByteTransport
from onboard.transports.can import CanTransport
from onboard.drivers.transmission import LengthGearing

if TYPE_CHECKING:
    from onboard.config import VescConfig


@dataclass
class VescCounters:
    commands: int = 0
    keepalives: int = 0
    send_failures: int = 0
    status_frames: int = 0
    ignored: int = 0              # frames for other nodes / commands we do not handle
    malformed: int = 0            # short status frames, unparsable replies
    implausible: int = 0          # well-formed values the drive cannot produce (telemetry.py), refused
    replies: int = 0
    polls: int = 0
    poll_timeouts: int = 0


_ENCODERS = {
    SetpointKind.CURRENT: (can_set_current, comm_set_current),
    SetpointKind.RPM: (can_set_rpm, comm_set_rpm),
    SetpointKind.BRAKE: (can_set_current_brake, comm_set_current_brake),
}
_CURRENT, _RPM, _BRAKE = SetpointKind.CURRENT, SetpointKind.RPM, SetpointKind.BRAKE


class VescDevice:
    def __init__(self, cfg: VescConfig, *, clock: Callable[[], float],
                 can_transport: CanTransport | None = None,
                 serial: ByteTransport | None = None,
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
        self.gearing = LengthGearing.from_config(cfg)
        self.telemetry = VescTelemetry(self.gearing, max_erpm=cfg.erpm_limit * ERPM_MARGIN)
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
            self.parser = UartPacketParser()
        else:
            if can_transport is None:
                raise ValueError("vesc.transport is 'can' but no CAN transport was given")
            can_transport.add_handler(self._on_frame, extended=True)
            self.assembler = CanBufferAssembler()
        self._setpoint: Setpoint | None = None
        self._last_send = -float("inf")
        self._last_poll = -float("inf")
        self._poll_outstanding = False
        self._last_rx = -float("inf")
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

    # ---- set-points -----------------------------------------------------------------------
    def send(self, setpoint: Setpoint) -> bool:
        """Send `setpoint` now and keep it alive; currents are limited to current_limit, RPM to
        erpm_limit (whatever asked for more), a brake current is a magnitude. NaN is refused
        (ValueError). False if the transport refused it."""
        kind, value = setpoint.kind, setpoint.value
        limited = abs(_clamp(value, self.cfg.current_limit)) if kind is _BRAKE else _clamp(
            value, self.cfg.erpm_limit if kind is _RPM else self.cfg.current_limit)
        self._setpoint = setpoint if limited == value else Setpoint(kind, limited)
        self.counters.commands += 1
        return self._send_setpoint()

    def set_current(self, amps: float) -> bool:
        return self.send(Setpoint(_CURRENT, amps))

    def set_rpm(self, erpm: float) -> bool:
        return self.send(Setpoint(_RPM, erpm))

    def brake(self, amps: float) -> bool:
        return self.send(Setpoint(_BRAKE, amps))

    def release(self) -> bool:
        """Zero current: the motor coasts (the worm gear is expected to hold the length)."""
        return self.send(RELEASE)

    @property
    def setpoint(self) -> Setpoint | None:
        """The last set-point sent (the one the keep-alive repeats)."""
        return self._setpoint

    def _send_setpoint(self) -> bool:
        sp = self._setpoint
        assert sp is not None
        can_enc, comm_enc = _ENCODERS[sp.kind]
        self._last_send = self.clock()
        if self.uart:
            return self._write_packet(comm_enc(sp.value))
        arb, data = can_enc(self.vesc_id, sp.value)
        return self._send_can(arb, data)

    # ---- telemetry ------------------------------------------------------------------------
    @property
    def length(self) -> float | None:
        """Metres, None until referenced and a tachometer arrived (VescTelemetry.length)."""
        return self.telemetry.length

    @property
    def length_speed(self) -> float:
        """m/s from the last motion status (+ = extending)."""
        return self.telemetry.speed

    def set_length_reference(self, length: float) -> None:
        """The tail is at `length` now (VescTelemetry.set_length_reference)."""
        self.telemetry.set_length_reference(length)

    @property
    def answering(self) -> bool:
        return self.clock() - self.telemetry.last_reply <= self.status_timeout_s

    # ---- periodic -------------------------------------------------------------------------
    def tick(self, now: float | None = None) -> None:
        """Keep-alive and polling; call at any rate >= 1/keepalive_period."""
        now = self.clock() if now is None else now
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
            self._request(comm_get_values())
        if self.uart and self.parser.pending and now - self._last_rx > self.poll_period_s:
            self.parser.flush()          # a silence: the partial frame will never complete

    # ---- requests -------------------------------------------------------------------------
    async def request_values(self, timeout: float = 0.2) -> VescValues | None:
        payload = await self._ask(comm_get_values(), Comm.GET_VALUES, timeout)
        return None if payload is None else self.telemetry.values

    async def fw_version(self, timeout: float = 0.5) -> FwVersion | None:
        payload = await self._ask(comm_fw_version(), Comm.FW_VERSION, timeout)
        if payload is None:
            return None
        try:
            return parse_fw_version(payload)
        except ValueError:
            self.counters.malformed += 1
            return None

    async def app_timeout(self, timeout: float = 0.2, attempts: int = 5) -> AppTimeout | None:
        """The App Settings' command timeout (COMM_GET_APPCONF; read only, never written). The
        reply is long: a lost frame is filled in by the next attempt's (framing.CanBufferAssembler)."""
        payload = None
        for _ in range(attempts):
            payload = await self._ask(comm_get_appconf(), Comm.GET_APPCONF, timeout)
            if payload is not None:
                break
        if payload is None:
            return None
        try:
            return parse_appconf_timeout(payload)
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
        for arb, data in encode_can_buffer(payload, self.vesc_id, self.host_id):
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
            self._serial.write(encode_packet(payload))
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
        cmd, node = split_can_id(msg.arbitration_id)
        if node == self.host_id and CAN_BUFFER_FIRST <= cmd <= CAN_BUFFER_LAST:
            packet = self.assembler.feed(cmd, msg.data)
            if packet is not None:
                if packet.sender_id == self.vesc_id:
                    self._on_payload(packet.payload)
                else:
                    self.counters.ignored += 1
            return
        if node != self.vesc_id or cmd not in STATUS_COMMANDS:
            self.counters.ignored += 1
            return
        status = decode_status(msg.arbitration_id, msg.data)
        if status is None:
            self.counters.malformed += 1
            return
        self.counters.status_frames += 1
        now = self.clock()
        t = self.telemetry
        if isinstance(status, Status1):
            ok = t.on_motion(now, status.erpm, status.current, status.duty)
        elif isinstance(status, Status5):
            ok = t.on_tacho(now, status.tachometer, status.v_in)
        else:
            if isinstance(status, Status4):
                t.on_temps(now, status.temp_fet, status.temp_motor, status.current_in)
            return
        if not ok:
            self.counters.implausible += 1      # refused like a malformed frame (telemetry.py)

    def _on_payload(self, payload: bytes) -> None:
        comm = payload[0]
        if comm == Comm.GET_VALUES:
            try:
                v = parse_get_values(payload)
            except ValueError:
                self.counters.malformed += 1
                return
            self._poll_outstanding = False
            self._apply_values(v)
        self.counters.replies += 1
        for fut in self._waiters.pop(comm, []):
            if not fut.done():
                fut.set_result(payload)

    def _apply_values(self, v: VescValues) -> None:
        if not self.telemetry.on_values(self.clock(), v):
            self.counters.implausible += 1


_TIME_EPS = 1e-6   # 100.05 - 100.0 < 0.05 in binary: a period must not slip by a whole tick
CAN_BUFFER_FIRST = CanPacket.FILL_RX_BUFFER
CAN_BUFFER_LAST = CanPacket.PROCESS_SHORT_BUFFER


def _clamp(x: float, limit: float) -> float:
    if x != x:
        raise ValueError("NaN setpoint refused; a finite number is required")
    return limit if x > limit else -limit if x < -limit else x
