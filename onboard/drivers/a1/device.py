"""The A1's 12 leg joints over the low-level UDP link: one LowCmd every command period, each
LowState parsed as it arrives (unitree_legged_sdk LOWLEVEL; PROTOCOL.md beside this file).

The phases choose a `LegCommand` (posture and PD gains, app.outputs applies it once per leg-mode
change); the device sends it every tick, clamped by the guard (guard.py), whose power and angle
checks run on each state frame as it arrives (off the tick). The frame is encoded only when
what it carries changes (a new command, a trip): the same bytes go out otherwise. Until the
first command and after a trip the legs get the limp, damped command (Kp 0, Kd limp_kd, no
torque; q = PosStopF keeps the position term off). Received datagrams that are not valid LowState frames are counted by kind and never
used; the newest valid one is `reading`, stamped with the injected clock on arrival.
"""
from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, NamedTuple, Sequence

import numpy as np

from onboard.drivers.a1.codec import (MODE_SERVO, N_JOINTS, POS_STOP_F, CommandEncoder, FrameError,
                                      LegStateFrame, StateDecoder)
from onboard.drivers.a1.guard import SDK_LEGS, LegGuard
from onboard.transports.udp import DatagramTransport

if TYPE_CHECKING:
    from onboard.config import A1LinkConfig, LegsConfig

log = logging.getLogger("tailrightd")


@dataclass(frozen=True)
class LegCommand:
    """A posture and the PD gains that hold it (all 12 joints the same gains)."""

    posture: tuple[float, ...]  # 12 joint angles, rad, in legs.order (per leg hip, thigh, calf)
    kp: float                   # N m / rad
    kd: float                   # N m s / rad


class LegReading(NamedTuple):
    """The newest valid state frame and when it arrived (injected clock). Arrays in wire order;
    the two summaries are what the touch-down detector reads (computed on arrival, off the tick)."""

    t: float
    state: LegStateFrame
    foot_force_max: float       # raw counts, the most loaded foot
    calf_dq_min: float          # rad/s, the fastest-flexing calf (flexion is negative)


@dataclass
class LegCounters:
    commands: int = 0
    send_failures: int = 0
    states: int = 0
    crc_errors: int = 0
    wrong_size: int = 0
    wrong_level_flag: int = 0
    stale_ticks: int = 0       # a command went out with no valid state within reply_timeout_s
    trips: int = 0


_KIND_COUNTER = {"crc": "crc_errors", "size": "wrong_size", "level_flag": "wrong_level_flag"}


def wire_order(legs_order: Sequence[str]) -> np.ndarray:
    """Index array: wire slot k takes posture element perm[k] (postures are in legs.order)."""
    return np.array([3 * list(legs_order).index(leg) + j for leg in SDK_LEGS for j in range(3)])


class A1Legs:
    """The leg link. `await start()` once; then `apply(cmd)` on a mode change, `tick(now)` every
    control tick; `reading`, `fault`, `counters` for the daemon."""

    def __init__(self, link: A1LinkConfig, legs: LegsConfig, clock: Callable[[], float],
                 transport: DatagramTransport) -> None:
        self.cfg = link
        self.clock = clock
        self.transport = transport
        transport.on_datagram = self._on_datagram
        self.guard = LegGuard.from_config(link, legs)
        self._perm = wire_order(legs.order)
        self.encoder = CommandEncoder()
        self.decoder = StateDecoder()
        self.counters = LegCounters()
        self.reading: LegReading | None = None
        self.command: LegCommand | None = None
        self.target_q: np.ndarray | None = None    # the clamped posture sent (wire order); None: limp
        self._target: np.ndarray | None = None
        self.healthy = False
        self.replies_per_command = 0.0
        self._every = 1
        self._ticks = 0
        self._frame: bytes | None = None
        self._tripped = ""             # the guard's trip the cached frame was encoded for

    def set_command_divider(self, control_hz: float) -> None:
        """Send on every n-th tick so commands go out at leg_link.rate_hz."""
        self._every = max(1, round(control_hz / self.cfg.rate_hz))

    # ---------------------------------------------------------------- start-up -----------
    async def start(self) -> bool:
        """Open the socket and send limp commands (the robot answers only once the client has
        sent, PROTOCOL.md 1) until startup_frames valid state frames came back; False if they
        did not within startup_timeout_s (the legs then stay unhealthy: arming is refused)."""
        await self.transport.open()
        loop = asyncio.get_running_loop()
        end = loop.time() + self.cfg.startup_timeout_s
        first, sent = self.counters.states, self.counters.commands
        while self.counters.states - first < self.cfg.startup_frames and loop.time() < end:
            self._send(self._current_frame())
            await asyncio.sleep(1.0 / self.cfg.rate_hz)
        states, sent = self.counters.states - first, self.counters.commands - sent
        self.healthy = states >= self.cfg.startup_frames
        self.replies_per_command = states / sent if sent else 0.0
        return self.healthy

    def reply_pattern_seen(self) -> str:
        """What start-up saw of the board's reply pattern (PROTOCOL.md 1: not documented)."""
        r = self.replies_per_command
        seen = "per_command" if 0.8 <= r <= 1.2 else "stream" if r > 1.2 else "fewer replies than commands"
        return f"{r:.2f} state frames per command at start-up ({seen}; leg_link.reply_pattern = {self.cfg.reply_pattern})"

    # ---------------------------------------------------------------- commands -----------
    def apply(self, cmd: LegCommand | None) -> None:
        """The command from now on (None: limp and damped). Checked and clamped here, once,
        not in the tick: the posture in wire order inside the joint ranges less the margin."""
        target = None
        if cmd is not None:
            q = np.asarray(cmd.posture, dtype=float)
            if q.shape != (N_JOINTS,) or not np.isfinite(q).all():
                raise ValueError(f"leg posture must be {N_JOINTS} finite angles (rad), got {cmd.posture!r}")
            for name, v in (("kp", cmd.kp), ("kd", cmd.kd)):
                if not (np.isfinite(v) and v >= 0):
                    raise ValueError(f"leg gain {name} must be a finite number >= 0, got {v!r}")
            target = self.guard.clamp_q(q[self._perm])
        self.command = cmd
        self._target = target
        self._frame = None

    def tick(self, now: float) -> None:
        """One control tick: the command (the cached bytes unless it or the guard's verdict
        changed). The guard already ran on each state frame as it arrived."""
        self._ticks += 1
        if self._ticks % self._every:
            return
        r = self.reading
        if r is None or now - r.t > self.cfg.reply_timeout_s:
            self.counters.stale_ticks += 1
        if self._tripped != self.guard.trip:
            self._tripped = self.guard.trip
            self._frame = None
        self._send(self._current_frame())

    @property
    def fault(self) -> str:
        """The latched protection trip ("" if none)."""
        return self.guard.trip

    def reset(self) -> None:
        """Clear a trip (the operator disarmed): the commanded posture is sent again."""
        self.guard.reset()

    def _current_frame(self) -> bytes:
        frame = self._frame
        if frame is None:
            frame = self._frame = self._encode()
        return frame

    def _encode(self) -> bytes:
        cmd, q = self.command, self._target
        if cmd is not None and q is not None and not self.guard.trip:
            self.target_q = q
            return self.encoder.encode(MODE_SERVO, q, 0.0, 0.0, cmd.kp, cmd.kd)
        self.target_q = None
        return self.encoder.encode(MODE_SERVO, POS_STOP_F, 0.0, 0.0, 0.0, self.cfg.limp_kd)

    def _send(self, frame: bytes) -> None:
        if self.transport.send(frame):
            self.counters.commands += 1
        else:
            self.counters.send_failures += 1

    # ---------------------------------------------------------------- receive ------------
    def _on_datagram(self, data: bytes) -> None:
        try:
            state = self.decoder.decode(data)
        except FrameError as exc:
            name = _KIND_COUNTER[exc.kind]
            setattr(self.counters, name, getattr(self.counters, name) + 1)
            return
        self.counters.states += 1
        self.reading = LegReading(self.clock(), state, float(state.foot_force.max()), float(state.dq[2::3].min()))
        guard = self.guard
        tripped = bool(guard.trip)
        if guard.check(state) and not tripped:
            self.counters.trips += 1
            log.error("legs: %s; legs limp and damped until disarmed", guard.trip)

    def close(self) -> None:
        self.transport.close()
