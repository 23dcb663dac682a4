"""The A1's leg controller board at the wire: LowCmd in, LowState out (unitree_legged_sdk
LOWLEVEL, onboard/drivers/a1/PROTOCOL.md), on MuJoCo model (b)'s 12 leg joints at 1 kHz.

Robot side of the protocol, as the fact sheet's emulator notes ask: only 610-byte frames with a
good CRC and levelFlag 0xFF are accepted (anything else is dropped silently and counted, the
SDK's first all-zero frames included); replies go to where the last valid command came from.
Each motor runs the A1's law tau = tau_ff + Kp (q_des - q) + Kd (dq_des - dq) at every physics
step, with the SDK's sentinels (q = PosStopF / dq = VelStopF switch a term off), clamped at the
motor limit (33.5 N m); mode 0x00 (brake) is Kp 0 with velocity damping BRAKE_KD. Until the
first command the joints are passive (zero torque).

What the SDK leaves open follows the leg_link config (firmware_cfg/devices/a1_lowlevel.yaml):
`reply_pattern` per_command (one LowState per valid LowCmd) or stream (at stream_rate_hz);
after `command_loss_s` without a valid command `command_loss_action` hold / brake / passive.

State frames: q, dq (with encoder noise), tauEst = the torque applied, the IMU fields from the
plant's IMU site (quaternion w, x, y, z; gyro; specific force), and footForce = the foot's
MuJoCo touch sensor (the normal contact force, N) x foot_force_per_newton, plus noise, rounded
to the int16 counts the board sends. `tick` is the board's microsecond clock.

Faults (sim_harness.faults): `loss_prob` frames lost in both directions, `corrupt_prob` a reply
byte flipped inside the CRC's cover, `replies_stopped`, `frozen_motor` (that motor's q, dq and
tauEst stop changing in the replies).
"""
from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from onboard.drivers.a1.codec import (MODE_BRAKE, N_JOINTS, POS_STOP_F, VEL_STOP_F, CommandDecoder,
                                      FrameError, LegCmdFrame, StateEncoder)

BRAKE_KD = 20.0            # N m s/rad in mode 0 (the SDK's simulation model: Kp 0, velocity stiffness 20)


@dataclass
class LegImperfections:
    """Sensor noise, link latency and injected faults; the defaults are a perfect board."""

    q_noise: float = 0.0            # rad, 1 sigma
    dq_noise: float = 0.0           # rad/s
    foot_force_noise: float = 0.0   # raw counts, 1 sigma
    latency_s: float = 0.0          # board -> Pi, beyond the harness link's own
    loss_prob: float = 0.0
    corrupt_prob: float = 0.0
    replies_stopped: bool = False
    frozen_motor: int | None = None
    seed: int = 0


@dataclass
class LegEmuCounters:
    commands: int = 0
    refused: int = 0            # not a valid LowCmd (size, CRC, levelFlag)
    lost_in: int = 0
    lost_out: int = 0
    corrupted: int = 0
    replies: int = 0
    command_losses: int = 0     # times command_loss_action started


class A1LegsEmulator:
    """A SimDevice (actuate / sense) and a datagram peer (`receive`, `send` set by the link).
    `plant` offers leg_state(), set_leg_torques(), foot_forces() and imu_reading()."""

    def __init__(self, link: Any, torque_limit: float, imp: LegImperfections | None = None,
                 clock: Callable[[], float] | None = None) -> None:
        if not (math.isfinite(torque_limit) and torque_limit > 0):
            raise ValueError(f"legs torque_limit must be a finite number > 0, got {torque_limit!r}")
        self.link = link
        self.torque_limit = float(torque_limit)
        self.imp = imp or LegImperfections()
        self.clock = clock
        self.send: Callable[[bytes], None] | None = None
        self.decoder = CommandDecoder()
        self.encoder = StateEncoder()
        self.counters = LegEmuCounters()
        self.cmd: LegCmdFrame | None = None
        self.received: list[tuple[float, LegCmdFrame]] = []   # every valid command (tests read it)
        self.record = False
        self.torques = np.zeros(N_JOINTS)
        self.reseed(self.imp.seed)
        self._t = 0.0
        self._last_cmd_t = -math.inf
        self._lost_commands = False
        self._plant: Any = None
        self._law_terms: tuple[np.ndarray, ...] = ()
        self._frozen: tuple[float, float, float] | None = None
        self._next_stream = 0.0

    def reseed(self, seed: int) -> None:
        """The noise and fault draws from `seed` on (faults bring their own)."""
        self._rng = random.Random(f"a1legs/{seed}")
        self._np_rng = np.random.default_rng([seed, 15])

    # ---------------------------------------------------------------- wire --------------
    def receive(self, data: bytes) -> None:
        """A datagram from the Pi."""
        if self.imp.loss_prob and self._rng.random() < self.imp.loss_prob:
            self.counters.lost_in += 1
            return
        try:
            cmd = self.decoder.decode(data)
        except FrameError:
            self.counters.refused += 1
            return
        self.counters.commands += 1
        self.cmd = cmd
        self._law_terms = _law_terms(cmd)
        self._last_cmd_t = self._now()
        self._lost_commands = False
        if self.record:
            self.received.append((self._last_cmd_t, cmd))
        if self.link.reply_pattern == "per_command":
            self._reply()

    def _now(self) -> float:
        return self.clock() if self.clock is not None else self._t

    def _reply(self) -> None:
        if self.send is None or self._plant is None or self.imp.replies_stopped:
            return
        if self.imp.loss_prob and self._rng.random() < self.imp.loss_prob:
            self.counters.lost_out += 1
            return
        frame = self.encoder.encode(**self._state_now())
        if self.imp.corrupt_prob and self._rng.random() < self.imp.corrupt_prob:
            buf = bytearray(frame)
            buf[self._rng.randrange(1, 764)] ^= 1 << self._rng.randrange(8)
            frame = bytes(buf)
            self.counters.corrupted += 1
        self.counters.replies += 1
        self.send(frame)

    # ---------------------------------------------------------------- physics -----------
    def actuate(self, plant: Any) -> None:
        q, dq = plant.leg_state()
        plant.set_leg_torques(self._law(q, dq))

    def _law(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        if self.cmd is None:
            self.torques = np.zeros(N_JOINTS)
            return self.torques
        if self._now() - self._last_cmd_t > self.link.command_loss_s:
            if not self._lost_commands:
                self._lost_commands = True
                self.counters.command_losses += 1
            action = self.link.command_loss_action
            if action == "passive":
                self.torques = np.zeros(N_JOINTS)
                return self.torques
            if action == "brake":
                self.torques = np.clip(-BRAKE_KD * dq, -self.torque_limit, self.torque_limit)
                return self.torques
        tau0, kp, q_des, kd, dq_des = self._law_terms
        tau = tau0 + kp * (q_des - q) + kd * (dq_des - dq)
        self.torques = np.clip(tau, -self.torque_limit, self.torque_limit)
        return self.torques

    def sense(self, t: float, plant: Any) -> None:
        """Only the time and the plant: the state is read when a reply goes out (the plant does
        not move between a step and the next), which keeps the 1 kHz step cheap."""
        self._t = t
        self._plant = plant
        if self.link.reply_pattern == "stream" and t + 1e-9 >= self._next_stream:
            self._next_stream = t + 1.0 / self.link.stream_rate_hz
            self._reply()

    def _state_now(self) -> dict[str, Any]:
        plant, imp = self._plant, self.imp
        q, dq = plant.leg_state()
        tau = self.torques.copy()
        if imp.q_noise or imp.dq_noise:
            q = q + self._np_rng.normal(0.0, imp.q_noise, N_JOINTS)
            dq = dq + self._np_rng.normal(0.0, imp.dq_noise, N_JOINTS)
        if imp.frozen_motor is not None:
            i = imp.frozen_motor
            if self._frozen is None:
                self._frozen = (float(q[i]), float(dq[i]), float(tau[i]))
            q[i], dq[i], tau[i] = self._frozen
        ff = plant.foot_forces() * self.link.foot_force_per_newton
        if imp.foot_force_noise:
            ff = ff + self._np_rng.normal(0.0, imp.foot_force_noise, 4)
        r = plant.imu_reading()
        return dict(q=q, dq=dq, tau_est=tau, temperature=40, quaternion=r.quat_wxyz, gyroscope=r.gyro,
                    accelerometer=r.specific_force, imu_temperature=35, foot_force=ff,
                    tick=int(round(self._t * 1e6)))


def _law_terms(cmd: LegCmdFrame) -> tuple[np.ndarray, ...]:
    """tau_ff, Kp, q_des, Kd, dq_des of the motor law for one command, with the SDK's sentinels
    (PosStopF / VelStopF switch a term off) and brake (mode 0: Kp 0, damping BRAKE_KD) applied
    once, so each physics step evaluates one expression."""
    brake = cmd.mode == MODE_BRAKE
    kp = np.where(brake | (cmd.q >= POS_STOP_F), 0.0, cmd.kp)
    q_des = np.where(kp > 0.0, cmd.q, 0.0)
    no_vel = brake | (cmd.dq >= VEL_STOP_F)
    kd = np.where(brake, BRAKE_KD, np.where(cmd.dq >= VEL_STOP_F, 0.0, cmd.kd))
    dq_des = np.where(no_vel, 0.0, cmd.dq)
    tau0 = np.where(brake, 0.0, cmd.tau)
    return tau0, kp, q_des, kd, dq_des
