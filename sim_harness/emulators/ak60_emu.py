"""AK60-6 emulator (MIT mode) and the differential that couples two of them to the tail.

Firmware behaviour emulated (onboard/drivers/ak60/PROTOCOL.md: MIT reference firmware + CubeMars notes):
  * standard-ID frames addressed to the motor's CAN ID; everything else is ignored;
  * rest mode at power-up: command frames are stored but produce no torque (CubeMars keeps the
    setpoint, which is why drivers send a zero command before FC); FC enters motor mode, FD
    leaves it; FE makes the current position the zero and the motor is silent (no replies,
    frames ignored) for `zero_silence_s`;
  * every other received frame gets exactly one reply, DLC 8: motor id in data[0], 16-bit
    position that WRAPS every 65536 codes like the firmware's unclamped conversion, 12-bit
    velocity and torque (clamped), temperature byte (deg C - temperature_offset_c), error byte;
  * the motor's own PD at EVERY physics step with the latest command:
    tau = kp (p_des - p) + kd (v_des - v) + t_ff, limited to min(t_max, peak torque) and by a
    linear torque-speed line (no driving torque at `no_load_speed`), all on the output shaft;
  * temperature: first order, heating with tau^2; over-temperature sets error 1;
  * the firmware's command timeout, on by default like the MIT firmware's counter: no frame for
    `command_timeout_s` zeroes the command (kp = kd = t_ff = 0: no torque) until the next one
    (onboard/drivers/ak60/PROTOCOL.md; None turns it off).
Faults: `answering = False` (the motor is there but never replies), `command_loss` /
`reply_loss` probabilities, `silent` (power loss: receives nothing, sends nothing).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from onboard.drivers.ak60.codec import (ENTER_MOTOR_MODE, ERROR_NONE, ERROR_OVER_TEMPERATURE, EXIT_MOTOR_MODE,
                          SET_ZERO, MitCodec, uint_to_float)
from onboard.drivers.transmission import Differential


@dataclass
class AkMotorParams:
    """The physical motor behind the firmware (AK60-6 datasheet values)."""

    peak_torque: float = 9.0            # N m, output shaft
    no_load_speed: float = 41.87        # rad/s, output shaft (torque-speed line)
    zero_silence_s: float = 1.0
    ambient_c: float = 25.0
    thermal_tau_s: float = 60.0
    heating_c_per_nm2: float = 6.0      # steady-state rise per (N m)^2
    over_temperature_c: float = 100.0
    initial_temperature_c: float | None = None   # None = ambient
    command_timeout_s: float | None = 0.025   # CAN_TIMEOUT = 1000 cycles of the 40 kHz loop [?]
    encoder_offset: float = 0.0         # rad added to the true raw angle at power-up
    reply_dlc: int = 8
    command_loss: float = 0.0
    reply_loss: float = 0.0
    seed: int = 0


@dataclass
class MitCommand:
    p: float = 0.0
    v: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    t_ff: float = 0.0


@dataclass
class AkEmuCounters:
    frames_in: int = 0
    commands: int = 0
    specials: int = 0
    replies: int = 0
    ignored: int = 0             # other ids, extended, wrong length
    lost_commands: int = 0
    lost_replies: int = 0
    during_zero: int = 0
    timeouts: int = 0


def decode_command(codec: MitCodec, data: bytes) -> MitCommand:
    """The firmware's unpack_cmd: 5 fields bit-packed big-endian, uint_to_float each."""
    word = int.from_bytes(data[:8], "big")
    return MitCommand(
        p=uint_to_float(word >> 48, -codec.p_max, codec.p_max, 16),
        v=uint_to_float((word >> 36) & 0xFFF, -codec.v_max, codec.v_max, 12),
        kp=uint_to_float((word >> 24) & 0xFFF, 0.0, codec.kp_max, 12),
        kd=uint_to_float((word >> 12) & 0xFFF, 0.0, codec.kd_max, 12),
        t_ff=uint_to_float(word & 0xFFF, -codec.t_max, codec.t_max, 12),
    )


def _c_int(x: float) -> int:
    """C's (int) cast: truncation toward zero."""
    return int(x)


def encode_reply(codec: MitCodec, motor_id: int, position: float, velocity: float,
                 torque: float, temperature_byte: int, error: int, dlc: int = 8) -> bytes:
    """The firmware's pack_reply. Position is NOT clamped: its 16-bit field wraps like the
    firmware's (int) cast into two bytes; velocity and torque are clamped to their ranges."""
    pu = _c_int((position + codec.p_max) * 65535.0 / (2 * codec.p_max)) & 0xFFFF
    v = min(max(velocity, -codec.v_max), codec.v_max)
    t = min(max(torque, -codec.t_max), codec.t_max)
    vu = min(int((v + codec.v_max) * 4095.0 / (2 * codec.v_max)), 4095)
    tu = min(int((t + codec.t_max) * 4095.0 / (2 * codec.t_max)), 4095)
    raw = (pu << 24) | (vu << 12) | tu
    data = bytes((motor_id & 0xFF,)) + raw.to_bytes(5, "big") + bytes(
        (max(0, min(255, temperature_byte)), error & 0xFF))
    return data[:dlc]


class Ak60Emulator:
    """One AK60-6 on the bus. Positions here are raw (output shaft, the motor's sign and zero)."""

    def __init__(self, motor: Any, ak: Any, params: AkMotorParams | None = None, *,
                 clock: Callable[[], float] | None = None) -> None:
        self.name: str = motor.name
        self.can_id: int = motor.can_id
        self.codec = MitCodec.from_config(ak)
        self.temperature_offset_c: float = ak.temperature_offset_c
        self.params = params = params or AkMotorParams()  # a fresh one: tests mutate faults on it
        self.clock = clock
        self.rng = random.Random(params.seed)
        self.emit: Callable[[can.Message], None] | None = None
        self.counters = AkEmuCounters()
        self.motor_mode = False
        self.answering = True
        self.silent = False
        self.command = MitCommand()
        self.zero_offset = params.encoder_offset   # reported = true raw + zero_offset
        self.true_position = 0.0
        self.velocity = 0.0
        self.torque = 0.0
        self.temperature_c = (params.ambient_c if params.initial_temperature_c is None
                              else params.initial_temperature_c)
        self._now = 0.0
        self._silent_until = -math.inf
        self._last_frame = -math.inf

    # ---- state --------------------------------------------------------------------------
    @property
    def position(self) -> float:
        """Reported (unwrapped) position: the true raw angle shifted by the motor's zero."""
        return self.true_position + self.zero_offset

    @property
    def error(self) -> int:
        return ERROR_OVER_TEMPERATURE if self.temperature_c >= self.params.over_temperature_c \
            else ERROR_NONE

    def now(self) -> float:
        return self.clock() if self.clock is not None else self._now

    def observe(self, t: float, raw_position: float, raw_velocity: float) -> None:
        """The shaft's true raw angle and rate (from the plant, through the differential)."""
        self._now = t
        self.true_position = raw_position
        self.velocity = raw_velocity

    def compute_torque(self, dt: float) -> float:
        """The firmware's PD with the latest command, limited; advances the thermal model."""
        p = self.params
        c = self.command
        now = self.now()
        if p.command_timeout_s is not None and now - self._last_frame > p.command_timeout_s \
                and self.motor_mode and (c.kp or c.kd or c.t_ff):
            self.command = c = MitCommand()
            self.counters.timeouts += 1
        if self.motor_mode:
            tau = c.kp * (c.p - self.position) + c.kd * (c.v - self.velocity) + c.t_ff
            tau = self._limit(tau)
        else:
            tau = 0.0
        self.torque = tau
        if dt > 0:
            rise = p.heating_c_per_nm2 * tau * tau
            target = p.ambient_c + rise
            self.temperature_c += (target - self.temperature_c) * min(1.0, dt / p.thermal_tau_s)
        return tau

    def _limit(self, tau: float) -> float:
        p = self.params
        lim = min(self.codec.t_max, p.peak_torque)
        tau = min(max(tau, -lim), lim)
        v = self.velocity
        if tau * v > 0.0:  # driving: the torque-speed line of the motor
            avail = lim * max(0.0, 1.0 - abs(v) / p.no_load_speed)
            tau = min(max(tau, -avail), avail)
        return tau

    # ---- CAN ----------------------------------------------------------------------------
    def on_frame(self, msg: can.Message) -> None:
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame \
                or msg.arbitration_id != self.can_id:
            return
        if self.silent:
            return
        c = self.counters
        c.frames_in += 1
        data = bytes(msg.data)
        if len(data) != 8:
            c.ignored += 1
            return
        now = self.now()
        if now < self._silent_until:
            c.during_zero += 1
            return
        if self.params.command_loss and self.rng.random() < self.params.command_loss:
            c.lost_commands += 1
            return
        self._last_frame = now
        if data == ENTER_MOTOR_MODE:
            c.specials += 1
            self.motor_mode = True
        elif data == EXIT_MOTOR_MODE:
            c.specials += 1
            self.motor_mode = False
        elif data == SET_ZERO:
            c.specials += 1
            self.zero_offset = -self.true_position
            self._silent_until = now + self.params.zero_silence_s
            return
        else:
            c.commands += 1
            self.command = decode_command(self.codec, data)
        self._reply()

    def _reply(self) -> None:
        if not self.answering or self.emit is None:
            return
        if self.params.reply_loss and self.rng.random() < self.params.reply_loss:
            self.counters.lost_replies += 1
            return
        temp_byte = round(self.temperature_c - self.temperature_offset_c)
        data = encode_reply(self.codec, self.can_id, self.position, self.velocity, self.torque,
                            temp_byte, self.error, self.params.reply_dlc)
        self.counters.replies += 1
        self.emit(can.Message(arbitration_id=0, data=data, is_extended_id=False))

    # ---- SimDevice (standalone use; on the tail use TailMotorsEmulator) -------------------
    def actuate(self, plant: Any) -> None:
        self.compute_torque(getattr(plant, "dt", 0.0))

    def sense(self, t: float, plant: Any) -> None:
        self._now = t


class TailMotorsEmulator:
    """Two AK60-6 driving the (pitch, yaw) joints through the differential bevel gearbox.

    Each physics step: joint state -> raw motor angles/rates (Differential.raw_angles /
    raw_velocities, i.e. the configured directions and zero offsets), each motor's PD -> raw
    torques -> joint torques (tau_joint = G^-T tau_motor) -> plant. The gearbox is ideal
    (lossless, rigid, no backlash, no rotor inertia).
    `plant` must offer `tail_joint_state() -> (pitch, yaw, dpitch, dyaw)` and
    `set_tail_torques(tau_pitch, tau_yaw)`.
    """

    def __init__(self, motor_a: Ak60Emulator, motor_b: Ak60Emulator,
                 differential: Differential) -> None:
        self.motors = (motor_a, motor_b)
        self.differential = differential
        self.joint_torques = (0.0, 0.0)

    @classmethod
    def from_config(cls, ak: Any, differential_cfg: Any,
                    params: tuple[AkMotorParams, AkMotorParams] | None = None, *,
                    clock: Callable[[], float] | None = None) -> "TailMotorsEmulator":
        pa, pb = params or (AkMotorParams(seed=1), AkMotorParams(seed=2))
        a = Ak60Emulator(ak.motors[0], ak, pa, clock=clock)
        b = Ak60Emulator(ak.motors[1], ak, pb, clock=clock)
        return cls(a, b, Differential.from_config(differential_cfg, ak))

    def attach(self, bus: Any) -> None:
        for m in self.motors:
            bus.attach(m)

    def _observe(self, t: float, plant: Any) -> None:
        pitch, yaw, dpitch, dyaw = plant.tail_joint_state()
        d = self.differential
        ra, rb = d.raw_angles(pitch, yaw)
        va, vb = d.raw_velocities(dpitch, dyaw)
        self.motors[0].observe(t, ra, va)
        self.motors[1].observe(t, rb, vb)

    def actuate(self, plant: Any) -> None:
        self._observe(self.motors[0]._now, plant)
        dt = plant.dt
        ta = self.motors[0].compute_torque(dt)
        tb = self.motors[1].compute_torque(dt)
        self.joint_torques = self.differential.joint_torques(ta, tb)
        plant.set_tail_torques(*self.joint_torques)

    def sense(self, t: float, plant: Any) -> None:
        self._observe(t, plant)
