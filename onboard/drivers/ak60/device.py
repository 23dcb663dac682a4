"""One AK60-6 on the CAN bus in MIT mode: enable / disable, commands, latest state.

Positions here are raw motor coordinates (output shaft, the motor's own sign and zero) but
*unwrapped*: the reply's 16-bit field wraps every 2 * p_max (about two output turns), so turns
are tracked from consecutive replies, predicted with the last velocity so that a gap in the
replies does not lose a turn. `tail_mechanism.Differential` maps these to the joints.

Reply bookkeeping: the MIT firmware answers every frame it receives, in order. Each command
sent joins a queue of send times; each reply retires the oldest. A command whose reply has not
arrived within `reply_timeout_s` is a miss; after `miss_limit` consecutive misses the motor
is reported as not answering (cable, power, or a motor that reset into rest mode).
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import can

from onboard.drivers.ak60.codec import (ENTER_MOTOR_MODE, ERROR_NONE, EXIT_MOTOR_MODE, MitCodec,
                                        error_name)
from onboard.transports.can import CanTransport

if TYPE_CHECKING:
    from onboard.config import AkConfig, AkMotorConfig

MAX_OUTSTANDING = 64


class MotorState(NamedTuple):
    """A NamedTuple, not a frozen dataclass: built twice per tick, it costs a third."""

    t: float                     # clock time the reply was received
    position: float              # rad, unwrapped raw output-shaft angle
    velocity: float              # rad/s
    torque: float                # N m (motor's estimate)
    temperature_c: float | None
    error: int


@dataclass
class AkCounters:
    commands: int = 0
    specials: int = 0
    send_failures: int = 0
    replies: int = 0
    misses: int = 0              # commands without a reply within reply_timeout_s
    consecutive_misses: int = 0
    ignored: int = 0             # standard frames addressed to another motor
    malformed: int = 0           # standard frames that cannot be a reply (DLC not 6 / 8)
    unwrap_turns: int = 0


class Ak60Device:
    """Driver for one motor; `motor` is an AkMotorConfig, `ak` the AkConfig it belongs to."""

    def __init__(self, transport: CanTransport, motor: AkMotorConfig, ak: AkConfig, *,
                 clock: Callable[[], float], miss_limit: int = 3,
                 codec: MitCodec | None = None) -> None:
        self.transport = transport
        self.name: str = motor.name
        self.can_id: int = motor.can_id
        self.clock = clock
        self.codec = codec or MitCodec.from_config(ak)
        self.reply_timeout_s: float = ak.reply_timeout_s
        self.miss_limit = miss_limit
        self.counters = AkCounters()
        self.enabled = False
        self.state: MotorState | None = None
        self._period = 2 * self.codec.p_max * 65536 / 65535  # one wrap = 65536 position codes
        self._outstanding: deque[float] = deque(maxlen=MAX_OUTSTANDING)
        self._turns = 0
        self._reply_event = asyncio.Event()
        transport.add_handler(self._on_frame, extended=False)

    # ---- status ---------------------------------------------------------------------------
    @property
    def answering(self) -> bool:
        """True once the motor has replied and fewer than miss_limit consecutive commands
        since went unanswered."""
        self._expire(self.clock())
        return self.state is not None and self.counters.consecutive_misses < self.miss_limit

    def age(self) -> float:
        """Seconds since the last reply (inf before the first)."""
        return float("inf") if self.state is None else self.clock() - self.state.t

    @property
    def fault(self) -> bool:
        return self.state is not None and self.state.error != ERROR_NONE

    @property
    def fault_name(self) -> str:
        return error_name(self.state.error if self.state else ERROR_NONE)

    # ---- commands -------------------------------------------------------------------------
    def command(self, p: float, v: float, kp: float, kd: float, t_ff: float) -> bool:
        """Send one MIT command now (non-blocking). The set point comes limited (core.safety);
        the codec clamps only to its encoding range. NaN is refused (ValueError): a controller
        bug must not reach the motor."""
        data = self.codec.encode_command(p, v, kp, kd, t_ff)
        self.counters.commands += 1
        return self._send(data)

    def command_torque(self, t_ff: float) -> bool:
        """`command(0, 0, 0, 0, t_ff)` (pure torque mode, the tracking law's), encoded faster."""
        data = self.codec.encode_torque(t_ff)
        self.counters.commands += 1
        return self._send(data)

    async def enable(self, timeout: float | None = None) -> bool:
        """Enter motor mode without a kick: first a zero-gain command replaces whatever stale
        setpoint the motor holds, then the enter frame. True once the motor answered."""
        self.command(0.0, 0.0, 0.0, 0.0, 0.0)
        self._special(ENTER_MOTOR_MODE)
        self.enabled = True
        return await self.wait_reply(timeout)

    async def disable(self, timeout: float | None = None) -> bool:
        """Zero command (no kick on the way out), then exit motor mode (the motor goes limp)."""
        self.command(0.0, 0.0, 0.0, 0.0, 0.0)
        self._special(EXIT_MOTOR_MODE)
        self.enabled = False
        return await self.wait_reply(timeout)

    async def wait_reply(self, timeout: float | None = None) -> bool:
        """Wait (event, no polling) for the next reply; timeout defaults to reply_timeout_s."""
        self._reply_event.clear()
        try:
            await asyncio.wait_for(self._reply_event.wait(),
                                   self.reply_timeout_s if timeout is None else timeout)
        except asyncio.TimeoutError:
            self._expire(self.clock())
            return False
        return True

    def _special(self, data: bytes) -> bool:
        self.counters.specials += 1
        return self._send(data)

    def _send(self, data: bytes) -> bool:
        now = self.clock()
        q = self._outstanding
        if q and q[0] < now - self.reply_timeout_s:   # the common case (all answered) skips the call
            self._expire(now)
        if not self.transport.send(self.can_id, data, extended=False):
            self.counters.send_failures += 1
            return False
        self._outstanding.append(now)
        return True

    def _expire(self, now: float) -> None:
        q = self._outstanding
        limit = now - self.reply_timeout_s
        while q and q[0] < limit:
            q.popleft()
            self.counters.misses += 1
            self.counters.consecutive_misses += 1

    # ---- replies --------------------------------------------------------------------------
    def _on_frame(self, msg: can.Message) -> None:
        data = msg.data
        n = len(data)
        if n != 8 and n != 6:
            self.counters.malformed += 1
            return
        if data[0] != self.can_id:
            self.counters.ignored += 1
            return
        now = self.clock()
        reply = self.codec.decode_reply(data)
        assert reply is not None
        c = self.counters
        self._expire(now)
        if self._outstanding:
            self._outstanding.popleft()
        c.replies += 1
        c.consecutive_misses = 0
        self.state = MotorState(now, self._unwrap(reply.position, now), reply.velocity,
                                reply.torque, reply.temperature_c, reply.error)
        self._reply_event.set()

    def _unwrap(self, raw: float, now: float) -> float:
        """Nearest copy of raw (mod one wrap) to where the last state predicts the motor is."""
        prev = self.state
        if prev is None:
            self._turns = 0
            return raw
        predicted = prev.position + prev.velocity * (now - prev.t)
        turns = round((predicted - raw) / self._period)
        if turns != self._turns:
            self.counters.unwrap_turns += abs(turns - self._turns)
            self._turns = turns
        return raw + turns * self._period
