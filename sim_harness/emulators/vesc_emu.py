"""VESC + Antigravity 5008 + self-locking worm: the telescoping tail drive.

Protocol (onboard/drivers/vesc/PROTOCOL.md, vedderb/bldc behaviour):
  * CAN simple commands to the VESC's id or 255: SET_DUTY / SET_CURRENT / SET_CURRENT_BRAKE /
    SET_RPM (4-byte big-endian);
  * COMM packets over CAN (FILL_RX_BUFFER[_LONG] + PROCESS_RX_BUFFER, PROCESS_SHORT_BUFFER),
    replies with the same mechanism to the sender's id with send_mode 1; and over UART
    (0x02/0x03 framing, CRC-16/XMODEM). COMM: FW_VERSION, GET_VALUES, SET_DUTY / CURRENT /
    CURRENT_BRAKE / RPM, ALIVE, FORWARD_CAN (to itself), GET_APPCONF (the timeout fields and
    padding to a realistic length); others are counted and ignored;
  * status broadcasts (STATUS 1, 4, 5 by default) at `status_rate_hz` when enabled (the
    current firmware enables none by default: VescParams.status_messages);
  * command timeout: no SET_* / ALIVE for the App Settings timeout (VescParams.app_timeout_ms,
    default the YAML's command_timeout_s; 0 = off) -> release (0 A).

Drive (per physics step, in `actuate`): the worm cannot be back-driven, so the slide only
moves when the motor moves it. The motor follows a linear force-speed line
(F_max at standstill, no-load speed at erpm_limit): the commanded speed is reached only while
the load opposing the motion stays below the line; when it exceeds `force_limit_n` the drive
stalls (no progress, current at current_limit). Current mode pushes with F = F_max I/I_max.
The slide is coupled to the drive position by the plant (`set_length_drive`); the tachometer
counts the drive's motion through onboard.drivers.transmission.LengthGearing (6 per electrical
revolution, sign per extend_positive).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from onboard.drivers.vesc.can_frames import BROADCAST_ID, CanPacket, can_id, split_can_id
from onboard.drivers.vesc.comm import Comm, VescValues, encode_get_values_reply
from onboard.drivers.vesc.framing import (CanBufferAssembler, SendMode, UartPacketParser, encode_can_buffer,
                                          encode_packet)
from onboard.drivers.vesc.scaled import INT32_MAX, INT32_MIN
from onboard.drivers.transmission import LengthGearing


@dataclass
class VescParams:
    """The emulated controller and drive (values not in the VESC YAML)."""

    force_limit_n: float = 100.0        # drive force at current_limit (stall force)
    speed_tau_s: float = 0.01           # the VESC speed loop + rotor: first-order response
    load_tau_s: float = 0.005           # how fast the current follows the transmitted force
    status_rate_hz: float = 50.0
    status_messages: tuple[int, ...] = (1, 4, 5)   # STATUS numbers enabled in App Settings
    v_in: float = 24.0
    temp_fet_c: float = 30.0
    temp_motor_c: float = 30.0
    idle_current: float = 0.3           # A while moving freely
    fw_version: tuple[int, int] = (6, 2)
    hw_name: str = "60"
    fw_name: str = ""
    controller_id: int | None = None    # None = the YAML's can_id
    initial_tachometer: int = 0
    silent: bool = False                # powered off: no replies, no status
    app_timeout_ms: int | None = None   # App Settings timeout; None = the YAML's command_timeout_s
    appconf_signature: int = 0x1F0B2C64
    appconf_bytes: int = 420            # serialised app configuration length (6.x: several hundred)


@dataclass
class VescEmuCounters:
    can_commands: int = 0
    comm_packets: int = 0
    comm_replies: int = 0
    status_frames: int = 0
    ignored: int = 0
    unsupported: int = 0
    timeouts: int = 0
    stall_steps: int = 0


def encode_status(vesc_id: int, number: int, *, erpm: float, current: float, duty: float,
                  temp_fet: float, temp_motor: float, current_in: float, pid_pos: float,
                  tachometer: int, v_in: float) -> tuple[int, bytes] | None:
    """One status broadcast (the firmware's comm_can status encoders), or None if unknown."""
    if number == 1:
        return can_id(CanPacket.STATUS, vesc_id), struct.pack(
            ">ihh", _i32(erpm), _i16(current * 10), _i16(duty * 1000))
    if number == 4:
        return can_id(CanPacket.STATUS_4, vesc_id), struct.pack(
            ">hhhh", _i16(temp_fet * 10), _i16(temp_motor * 10), _i16(current_in * 10),
            _i16(pid_pos * 50))
    if number == 5:
        return can_id(CanPacket.STATUS_5, vesc_id), struct.pack(
            ">ihh", tachometer, _i16(v_in * 10), 0)
    return None


def _i16(x: float) -> int:
    return max(-32768, min(32767, round(x)))


def _i32(x: float) -> int:
    return max(INT32_MIN, min(INT32_MAX, round(x)))


class VescEmulator:
    """The VESC node (CAN: on_frame / emit; UART: receive / send) and its worm drive.

    `plant` must offer `length_state() -> (length, velocity)`, `length_force()` (the force the
    drive exerted on the slide in the last step, + = extending) and
    `set_length_drive(position, velocity)`; `dt`.
    """

    def __init__(self, cfg: Any, params: VescParams | None = None, *,
                 clock: Callable[[], float] | None = None) -> None:
        self.cfg = cfg
        self.params = params = params or VescParams()  # a fresh one: tests mutate faults on it
        self.vesc_id: int = cfg.can_id if params.controller_id is None else params.controller_id
        self.gearing = LengthGearing.from_config(cfg)
        self.clock = clock
        self.emit: Callable[[can.Message], None] | None = None
        self.send: Callable[[bytes], None] | None = None
        self.counters = VescEmuCounters()
        self.assembler = CanBufferAssembler()
        self.uart = UartPacketParser()
        self.mode = "release"          # release | current | rpm | brake | duty
        self.setpoint = 0.0
        self.drive_position: float | None = None    # m, the worm nut (None until first look)
        self.speed = 0.0               # m/s, of the drive
        self.current = 0.0             # A, motor current
        self.stalled = False
        self.load = 0.0                # N, low-passed force the drive transmits (+ = extending)
        self.tachometer = params.initial_tachometer
        self.tachometer_abs = 0
        self._tacho_ref: float | None = None
        self._now = 0.0
        self._last_command = -math.inf
        self._next_status: float | None = None
        self.v_max = self.gearing.speed(cfg.erpm_limit)  # m/s (signed by the gearing)

    def now(self) -> float:
        return self.clock() if self.clock is not None else self._now

    @property
    def line_baud(self) -> int:
        """UART rate of the VESC (App Settings); a link at another baud sees garbage."""
        return self.cfg.uart_baud

    # ---- drive --------------------------------------------------------------------------
    @property
    def erpm(self) -> float:
        return self.gearing.erpm(self.speed)

    def _wanted(self) -> tuple[float | None, float | None]:
        """(speed m/s, force N) the mode asks for; None = not that kind of command."""
        cfg = self.cfg
        if self.mode == "rpm":
            erpm = max(-cfg.erpm_limit, min(cfg.erpm_limit, self.setpoint))
            return self.gearing.speed(erpm), None
        if self.mode == "duty":
            duty = max(-1.0, min(1.0, self.setpoint))
            return self.gearing.speed(duty * cfg.erpm_limit), None
        if self.mode == "current":
            amps = max(-cfg.current_limit, min(cfg.current_limit, self.setpoint))
            # motor current direction is the ERPM direction; turn it into a slide force
            sign = 1.0 if self.gearing.speed(1.0) > 0 else -1.0
            return None, sign * self.params.force_limit_n * amps / cfg.current_limit
        return 0.0, None  # release and brake: the worm holds

    def actuate(self, plant: Any) -> None:
        dt = plant.dt
        length, _ = plant.length_state()
        if self.drive_position is None:
            self.drive_position = length
            self._tacho_ref = length
        now = self.now()
        if self.mode not in ("release",) and now - self._last_command > self.timeout_s:
            self.mode, self.setpoint = "release", 0.0
            self.counters.timeouts += 1
        p = self.params
        self.load += (plant.length_force() - self.load) * min(1.0, dt / p.load_tau_s)
        want, force = self._wanted()
        self.stalled = False
        if want is not None:
            target, current = self._speed_mode(want, self.load)
        else:
            assert force is not None
            target, current = self._force_mode(force, self.load)
        if self.stalled or self.mode in ("release", "brake"):
            speed = 0.0      # self-locking: without drive (or against too much load) it stops
        else:
            speed = self._inertia_limited(plant, self.speed + (target - self.speed) * min(1.0, dt / p.speed_tau_s))
        lo, hi = plant.length_range
        new = min(max(self.drive_position + speed * dt, lo), hi)
        if new != self.drive_position + speed * dt:      # end stop: the worm nut cannot go on
            speed = (new - self.drive_position) / dt
            if want is not None and want != 0.0:
                # the speed loop winds up against the stop: current at the limit, no motion
                # (what a homing run detects as a stall)
                current = self._current_sign(1.0 if want > 0 else -1.0) * self.cfg.current_limit
        self.speed = speed
        self.current = current
        self.drive_position = new
        self._update_tacho()
        plant.set_length_drive(new, speed)

    def _inertia_limited(self, plant: Any, speed: float) -> float:
        """The drive cannot change the slide's speed faster than its force limit accelerates the
        moving mass: without this the speed loop's 10 ms response would jerk the 1.25 kg tail end
        at ~200 m/s^2 (a 2-3 g reaction on the body, above the touch-down threshold), a force the
        drive cannot produce. Plants without a moving mass (scripted rigs) are not limited."""
        mass_of = getattr(plant, "length_mass", None)
        if mass_of is None:
            return speed
        dv = self.params.force_limit_n / mass_of() * plant.dt
        return min(max(speed, self.speed - dv), self.speed + dv)

    def _speed_mode(self, want: float, f_prev: float) -> tuple[float, float]:
        p, cfg = self.params, self.cfg
        if want == 0.0:
            return 0.0, 0.0
        s = 1.0 if want > 0 else -1.0
        opposing = max(0.0, s * f_prev)      # load the motor has to push against
        if opposing >= p.force_limit_n:
            self.stalled = True
            self.counters.stall_steps += 1
            return 0.0, self._current_sign(s) * cfg.current_limit
        line = abs(self.v_max) * (1.0 - opposing / p.force_limit_n)
        speed = s * min(abs(want), line)
        amps = p.idle_current + cfg.current_limit * opposing / p.force_limit_n
        if abs(want) > line:                 # on the current limit line
            amps = cfg.current_limit
        return speed, self._current_sign(s) * min(amps, cfg.current_limit)

    def _force_mode(self, force: float, f_prev: float) -> tuple[float, float]:
        p, cfg = self.params, self.cfg
        if force == 0.0:
            return 0.0, 0.0
        s = 1.0 if force > 0 else -1.0
        opposing = max(0.0, s * f_prev)
        net = abs(force) - opposing
        amps = cfg.current_limit * abs(force) / p.force_limit_n
        if net <= 0.0:
            self.stalled = True
            self.counters.stall_steps += 1
            return 0.0, self._current_sign(s) * amps
        return s * abs(self.v_max) * net / p.force_limit_n, self._current_sign(s) * amps

    def _current_sign(self, slide_direction: float) -> float:
        """Motor current has the sign of the ERPM that moves the slide that way."""
        return slide_direction * (1.0 if self.gearing.speed(1.0) > 0 else -1.0)

    def _update_tacho(self) -> None:
        assert self.drive_position is not None and self._tacho_ref is not None
        counts = round(self.gearing.counts(self.drive_position - self._tacho_ref))
        step = counts + self.params.initial_tachometer - self.tachometer
        self.tachometer_abs += abs(step)
        self.tachometer += step

    # ---- status -------------------------------------------------------------------------
    def sense(self, t: float, plant: Any) -> None:
        self._now = t
        if self.params.silent or not self.params.status_messages or self.emit is None:
            return
        period = 1.0 / self.params.status_rate_hz
        if self._next_status is None:
            self._next_status = t
        if t + 1e-12 < self._next_status:
            return
        self._next_status += period * max(1, math.floor((t - self._next_status) / period) + 1)
        for number in self.params.status_messages:
            frame = encode_status(
                self.vesc_id, number, erpm=self.erpm, current=self.current, duty=self._duty(),
                temp_fet=self.params.temp_fet_c, temp_motor=self.params.temp_motor_c,
                current_in=self._input_current(), pid_pos=0.0, tachometer=self.tachometer,
                v_in=self.params.v_in)
            if frame is not None:
                self.counters.status_frames += 1
                self.emit(can.Message(arbitration_id=frame[0], data=frame[1],
                                      is_extended_id=True))

    def _duty(self) -> float:
        return max(-1.0, min(1.0, self.erpm / self.cfg.erpm_limit))

    def _input_current(self) -> float:
        return abs(self.current * self._duty())

    # ---- CAN ----------------------------------------------------------------------------
    def on_frame(self, msg: can.Message) -> None:
        if not msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame \
                or self.params.silent:
            return
        cmd, node = split_can_id(msg.arbitration_id)
        data = bytes(msg.data)
        if node not in (self.vesc_id, BROADCAST_ID):
            return
        if CanPacket.FILL_RX_BUFFER <= cmd <= CanPacket.PROCESS_SHORT_BUFFER:
            if node != self.vesc_id:
                return
            packet = self.assembler.feed(cmd, data)
            if packet is not None:
                reply = self._comm(packet.payload)
                if reply is not None and packet.send_mode in (SendMode.PROCESS_AND_REPLY,
                                                              SendMode.PROCESS_REPLY_LOCAL):
                    self._can_reply(packet.sender_id, reply)
            return
        if len(data) < 4:
            self.counters.ignored += 1
            return
        value = struct.unpack_from(">i", data)[0]
        if cmd == CanPacket.SET_DUTY:
            self._set("duty", value / 1e5)
        elif cmd == CanPacket.SET_CURRENT:
            self._set("current", value / 1e3)
        elif cmd == CanPacket.SET_CURRENT_BRAKE:
            self._set("brake", value / 1e3)
        elif cmd == CanPacket.SET_RPM:
            self._set("rpm", float(value))
        else:
            self.counters.unsupported += 1
            return
        self.counters.can_commands += 1

    def _can_reply(self, target: int, payload: bytes) -> None:
        if self.emit is None:
            return
        self.counters.comm_replies += 1
        for arb, data in encode_can_buffer(payload, target, self.vesc_id, SendMode.IS_REPLY):
            self.emit(can.Message(arbitration_id=arb, data=data, is_extended_id=True))

    # ---- UART ---------------------------------------------------------------------------
    def receive(self, data: bytes) -> None:
        if self.params.silent:
            return
        for payload in self.uart.feed(data):
            reply = self._comm(payload)
            if reply is not None and self.send is not None:
                self.counters.comm_replies += 1
                self.send(encode_packet(reply))

    # ---- COMM ---------------------------------------------------------------------------
    def _set(self, mode: str, value: float) -> None:
        if value != value:
            self.counters.ignored += 1
            return
        if mode == "current" and value == 0.0:
            mode = "release"
        self.mode, self.setpoint = mode, value
        self._last_command = self.now()

    def _comm(self, payload: bytes) -> bytes | None:
        self.counters.comm_packets += 1
        comm = payload[0]
        body = payload[1:]
        if comm == Comm.FW_VERSION:
            return self._fw_version()
        if comm == Comm.GET_VALUES:
            return encode_get_values_reply(self.values())
        if comm == Comm.GET_APPCONF:
            return self._appconf()
        if comm == Comm.ALIVE:
            self._last_command = self.now()
            return None
        if comm == Comm.FORWARD_CAN and len(body) >= 2:
            if body[0] == self.vesc_id:
                return self._comm(bytes(body[1:]))
            self.counters.ignored += 1   # no other VESC on this emulated bus
            return None
        setters = {Comm.SET_DUTY: ("duty", 1e5), Comm.SET_CURRENT: ("current", 1e3),
                   Comm.SET_CURRENT_BRAKE: ("brake", 1e3), Comm.SET_RPM: ("rpm", 1.0)}
        if comm in setters and len(body) >= 4:
            mode, scale = setters[comm]
            self._set(mode, struct.unpack_from(">i", body)[0] / scale)
            return None
        self.counters.unsupported += 1
        return None

    @property
    def timeout_s(self) -> float:
        """The firmware command timeout in s (inf when the App Settings timeout is 0: off)."""
        ms = self.params.app_timeout_ms
        if ms is None:
            return self.cfg.command_timeout_s
        return ms / 1000.0 if ms > 0 else math.inf

    def _appconf(self) -> bytes:
        p = self.params
        ms = round(self.cfg.command_timeout_s * 1000) if p.app_timeout_ms is None else p.app_timeout_ms
        head = struct.pack(">BIBII", Comm.GET_APPCONF, p.appconf_signature, self.vesc_id, ms, 0)
        return head + bytes(max(0, p.appconf_bytes - len(head) + 1))

    def _fw_version(self) -> bytes:
        p = self.params
        uuid = bytes(range(0x10, 0x1C))
        return (bytes((Comm.FW_VERSION, p.fw_version[0], p.fw_version[1]))
                + p.hw_name.encode() + b"\x00" + uuid + bytes((0, 0, 0, 1, 0, 0, 0, 0))
                + p.fw_name.encode() + b"\x00" + (0).to_bytes(4, "big"))

    def values(self) -> VescValues:
        p = self.params
        timeout = self.mode == "release" and math.isfinite(self._last_command) and \
            self.now() - self._last_command > self.timeout_s
        return VescValues(
            temp_fet=p.temp_fet_c, temp_motor=p.temp_motor_c,
            avg_motor_current=self.current, avg_input_current=self._input_current(),
            avg_id=0.0, avg_iq=self.current, duty_now=self._duty(), rpm=self.erpm,
            v_in=p.v_in, amp_hours=0.0, amp_hours_charged=0.0, watt_hours=0.0,
            watt_hours_charged=0.0, tachometer=self.tachometer,
            tachometer_abs=self.tachometer_abs, fault_code=0, pid_pos_now=0.0,
            controller_id=self.vesc_id, temp_mos=(p.temp_fet_c,) * 3, avg_vd=0.0,
            avg_vq=0.0, status=1 if timeout else 0)
