"""COMMAND_LONG -> COMMAND_ACK for the tail controller.

Why a table of our own: only a handful of commands make sense for this robot, and each must
answer precisely -- a refused arm says which pre-arm check failed, a busy link says "try again",
anything else is UNSUPPORTED rather than silently ignored.

Commands (COMMAND_LONG params are float32):

  MAV_CMD_COMPONENT_ARM_DISARM (400)
      param1 = 1 arm, 0 disarm. Arming runs the daemon's pre-arm checks (`CommandTarget.arm`);
      refused -> DENIED and a STATUSTEXT naming every failing check. Passed -> IN_PROGRESS at
      once, then the final answer once the control tick has taken the arm: ACCEPTED when the
      daemon is armed, DENIED with the reason when the tick refused it (ACCEPTED means armed,
      not "the checks passed when the command came"). The "force" value in param2 (21196) is
      ignored: pre-arm checks are never bypassed from the ground. Disarm is always accepted,
      even while the link is busy (the operator always wins).
  MAV_CMD_USER_1 (31010) "release"
      Manual release (a drop rig's trigger): the daemon enters FLIGHT as if free fall had been
      detected. Only while ARMED; otherwise DENIED with the reason. No parameters.
  MAV_CMD_USER_2 (31011) "select library"
      param1 = slot N (0..99): validate library_dir/slot<N>.tlib completely and make it the active
      library (onboard.link.library_slots). param4 = 1: also require the file's MAVLink CRC32 to be
      param2 + 65536 * param3 (low and high 16-bit halves, exact in float32), so the uploader
      knows the validated bytes are the ones it sent. Refused while armed or arming. IN_PROGRESS
      at once; the final ACK once the daemon has installed the library (ACCEPTED) or refused it
      (DENIED with a STATUSTEXT giving the reason; the old library stays, in RAM and on disk).
      The file is checked with the daemon's own checks (`CommandTarget.check_library`, the
      function the daemon installs with) before it replaces the active library.
  MAV_CMD_USER_3 (31012) "prepare"
      param1 = 1: IDLE only, move the tail to the start pose of the plan the current attitude
      selects (the zero pose unless the library's plan starts elsewhere), hold it there and extend
      the tail to full length, so the pre-arm checks tail_at_start_pose and tail_at_full_length can
      pass (after power-up the tail is retracted and the worm cannot be moved by hand). param2 > 0:
      the drop height in m (plan selection prefers its plans); 0 or NaN: none given. param1 = 0:
      relax (tail damped again). Refused outside IDLE with the reason.
  The link's own commands (MAV_CMD_REQUEST_MESSAGE, MAV_CMD_SET_MESSAGE_INTERVAL, ...) are
  decided by `fallback` (onboard.link.services).

COMMAND_INT is decided like COMMAND_LONG (params 1-4, x and y as floats, z). While a library
activation runs, every command but disarm is TEMPORARILY_REJECTED with the reason in a
STATUSTEXT. Everything else is UNSUPPORTED.
"""
from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass
from typing import Any, Awaitable, Callable, Protocol

from pymavlink.dialects.v20 import common as mavlink

from onboard.link.library_slots import MAX_SLOT, ActivationError, Activated, LibraryActivator, slot_name

ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
RELEASE = mavlink.MAV_CMD_USER_1
SELECT_LIBRARY = mavlink.MAV_CMD_USER_2
PREPARE = mavlink.MAV_CMD_USER_3

INFO, WARNING, ERROR = mavlink.MAV_SEVERITY_INFO, mavlink.MAV_SEVERITY_WARNING, mavlink.MAV_SEVERITY_ERROR


class CommandTarget(Protocol):
    """What the daemon provides to the command handler (all called on the event loop)."""

    def is_armed(self) -> bool: ...

    def arm(self) -> tuple[str, ...]:
        """Run the pre-arm checks and queue the arm if they pass; return the names of the failing ones."""

    def arm_confirmation(self) -> "asyncio.Future[str]":
        """After arm() queued an arm: resolves to "" once armed, else to why the tick refused it."""

    def disarm(self) -> None: ...

    def release(self) -> str:
        """Trigger a manual release; "" if accepted, else why not."""

    def prepare(self, height: float | None = None) -> str:
        """Move to the start pose, hold it, extend the tail (IDLE only); "" if accepted, else why not."""

    def relax(self) -> None:
        """End prepare: the tail is damped again."""

    def check_library(self, library: Any) -> Any:
        """The daemon's own checks of a decoded library, what it installs (worker thread; raises
        LibraryError or ValueError with the reason)."""

    def library_activated(self, activated: Activated) -> str:
        """The checked library is the active file now: install `activated.prepared` (on the
        loop); "" if installed, else why not."""


@dataclass(frozen=True)
class CommandOutcome:
    """The COMMAND_ACK result, an optional STATUSTEXT, and work to finish off the event loop."""

    result: int
    text: str = ""
    severity: int = INFO
    deferred: Callable[[], "CommandOutcome"] | None = None  # run in a worker thread, then acked
    on_loop: Callable[[], "CommandOutcome | None"] | None = None  # on the loop before the ack; may replace it
    waits: Callable[[], Awaitable["CommandOutcome"]] | None = None  # awaited on the loop, then acked
    send_message: int | None = None                         # a message id the link should send
    message_param: float = 0.0                              # what of it (a mode index, a message id)


def split_crc(crc: int) -> tuple[float, float]:
    """param2, param3 for SELECT_LIBRARY carrying a CRC32 exactly in two float32 values."""
    return float(crc & 0xFFFF), float(crc >> 16)


def join_crc(low: float, high: float) -> int | None:
    if not all(math.isfinite(v) and v == int(v) and 0 <= v <= 0xFFFF for v in (low, high)):
        return None
    return int(low) | int(high) << 16


ARM_CONFIRM_S = 2.0   # a queued arm is taken by the next control tick (2 ms); longer: the loop is stalled


class CommandHandler:
    def __init__(self, target: CommandTarget, activator: LibraryActivator,
                 fallback: Callable[[int, tuple[float, ...]], CommandOutcome | None] | None = None) -> None:
        self.target, self.activator, self.fallback = target, activator, fallback
        self.busy = ""          # the library activation running ("" none): everything but disarm waits
        self.arming = False     # an arm queued, its tick not yet run: the library cannot change
        self.counts: dict[str, int] = {"accepted": 0, "denied": 0, "unsupported": 0, "busy": 0}

    def handle(self, command: int, params: tuple[float, ...]) -> CommandOutcome:
        """Decide one COMMAND_LONG or COMMAND_INT; `params` are its 7 params as floats."""
        outcome = self._decide(int(command), tuple(params) + (0.0,) * (7 - len(params)))
        if outcome.deferred is None and outcome.waits is None:
            self._count(outcome)
        return outcome

    def _count(self, outcome: CommandOutcome) -> CommandOutcome:
        key = {mavlink.MAV_RESULT_ACCEPTED: "accepted", mavlink.MAV_RESULT_UNSUPPORTED: "unsupported",
               mavlink.MAV_RESULT_TEMPORARILY_REJECTED: "busy"}.get(outcome.result, "denied")
        self.counts[key] += 1
        return outcome

    def _decide(self, command: int, p: tuple[float, ...]) -> CommandOutcome:
        if command == ARM_DISARM and p[0] == 0:
            self.target.disarm()
            return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, "disarmed")
        if self.busy and command in (ARM_DISARM, RELEASE, SELECT_LIBRARY, PREPARE):
            what = {ARM_DISARM: "arm", RELEASE: "release", SELECT_LIBRARY: "select library", PREPARE: "prepare"}
            return CommandOutcome(mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                                  f"{what[command]} refused: busy installing library {self.busy} "
                                  "(try again once it is acknowledged)", WARNING)
        if command == ARM_DISARM:
            return self._arm(p[0])
        if command == RELEASE:
            reason = self.target.release()
            if reason:
                return CommandOutcome(mavlink.MAV_RESULT_DENIED, f"release refused: {reason}", WARNING)
            return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, "release")
        if command == SELECT_LIBRARY:
            return self._select(p)
        if command == PREPARE:
            return self._prepare(p[0], p[1])
        outcome = self.fallback(command, p) if self.fallback is not None else None
        return outcome if outcome is not None else CommandOutcome(mavlink.MAV_RESULT_UNSUPPORTED)

    def _arm(self, value: float) -> CommandOutcome:
        if value != 1:
            return CommandOutcome(mavlink.MAV_RESULT_DENIED, f"arm: param1 = {value:g} (allowed: 1 arm, 0 disarm)",
                                  WARNING)
        if self.target.is_armed():
            return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED)
        if self.arming:
            return CommandOutcome(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "arm in progress", WARNING)
        failing = self.target.arm()
        if failing:
            return CommandOutcome(mavlink.MAV_RESULT_DENIED, "arm refused: " + ", ".join(failing), WARNING)
        confirmation = self.target.arm_confirmation()
        if confirmation.done():
            return _arm_outcome(confirmation.result())
        self.arming = True

        async def wait() -> CommandOutcome:
            try:
                reason = await asyncio.wait_for(asyncio.shield(confirmation), ARM_CONFIRM_S)
            except asyncio.TimeoutError:
                reason = f"no control tick took the arm within {ARM_CONFIRM_S:g} s"
            finally:
                self.arming = False
            return self._count(_arm_outcome(reason))

        return CommandOutcome(mavlink.MAV_RESULT_IN_PROGRESS, waits=wait)

    def _prepare(self, value: float, height: float) -> CommandOutcome:
        if value == 0:
            self.target.relax()
            return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, "tail relaxed")
        if value != 1:
            return CommandOutcome(mavlink.MAV_RESULT_DENIED,
                                  f"prepare: param1 = {value:g} (allowed: 1 prepare, 0 relax)", WARNING)
        reason = self.target.prepare(height if math.isfinite(height) and height > 0 else None)
        if reason:
            return CommandOutcome(mavlink.MAV_RESULT_DENIED, reason, WARNING)
        return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, "preparing: tail to its start pose and full length")

    def _select(self, p: tuple[float, ...]) -> CommandOutcome:
        slot = p[0]
        if not (math.isfinite(slot) and slot == int(slot) and 0 <= slot <= MAX_SLOT):
            return CommandOutcome(mavlink.MAV_RESULT_DENIED,
                                  f"select library: slot {slot:g} (allowed: 0..{MAX_SLOT})", WARNING)
        crc = None
        if p[3] == 1:
            crc = join_crc(p[1], p[2])
            if crc is None:
                return CommandOutcome(mavlink.MAV_RESULT_DENIED, "select library: bad CRC halves", WARNING)
        if self.target.is_armed() or self.arming:
            return CommandOutcome(mavlink.MAV_RESULT_DENIED,
                                  f"select library refused while {'armed' if self.target.is_armed() else 'arming'}",
                                  WARNING)
        self.busy = slot_name(int(slot))
        return CommandOutcome(mavlink.MAV_RESULT_IN_PROGRESS, deferred=lambda: self._activate(int(slot), crc))

    def _activate(self, slot: int, crc: int | None) -> CommandOutcome:
        """Worker thread: validate with the daemon's checks and write; the loop installs and acks."""
        try:
            activated = self.activator.activate(slot, crc, self.target.check_library)
        except ActivationError as exc:
            return self._count(CommandOutcome(mavlink.MAV_RESULT_DENIED, f"library refused: {exc}", ERROR))
        except Exception as exc:  # disk full, memory, a bug: still one clean refusal, never a stuck busy flag
            return self._count(CommandOutcome(mavlink.MAV_RESULT_FAILED, f"library install failed: {exc}", ERROR))
        text = (f"library slot{slot} active: {len(activated.library.plans)} plans, "
                f"crc 0x{activated.crc32:08x}")

        def install() -> CommandOutcome:
            reason = self.target.library_activated(activated)
            if reason:
                return self._count(CommandOutcome(mavlink.MAV_RESULT_FAILED, f"library not installed: {reason}", ERROR))
            return self._count(CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, text, INFO))

        return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, text, INFO, on_loop=install)

    def done(self) -> None:
        """The link calls this on the loop once a deferred outcome has been acked."""
        self.busy = ""


def _arm_outcome(reason: str) -> CommandOutcome:
    if reason:
        return CommandOutcome(mavlink.MAV_RESULT_DENIED, f"arm refused: {reason}", WARNING)
    return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, "armed")
