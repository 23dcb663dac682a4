"""The VESC's latest status, in the drive's units: what the driver parses, what the length
controller and the daemon read.

Plausibility: a receipt the drive cannot have produced is refused (False; the device counts it)
and never reaches the length: an ERPM beyond `max_erpm` (the configured ERPM limit with a margin),
or a tachometer that moved more since the last accepted one than `max_erpm` allows in the time
between their receipts, at least BUNCHED_S (6 counts per electrical revolution: counts/s =
ERPM / 10), plus a few counts of jitter. That is loose (0.16 m at 60000 ERPM in 50 ms) and still
refuses a corrupted or spoofed count by orders of magnitude. A VESC that rebooted restarts its tachometer at 0: IMPLAUSIBLE_REBASE consecutive
refused tachometers that agree with each other are a new count, and the length reference is
dropped (length unknown: the daemon homes again before it arms).

The tachometer is relative (the VESC's single-turn "position" is useless on a sensorless
Antigravity), so the length needs a reference: `set_length_reference(length)` says where the
tail is now (homing puts it on the retracted stop). `length` is then kept from the last
tachometer: the control tick reads it several times, the tachometer changes at the status rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from onboard.drivers.transmission import LengthGearing
from onboard.drivers.vesc.comm import VescValues

ERPM_MARGIN = 1.5          # max_erpm = erpm_limit x this: the speed loop overshoots its limit a little
TACHO_JITTER_COUNTS = 12   # edges that may come and go around a standing motor
IMPLAUSIBLE_REBASE = 3
BUNCHED_S = 0.05           # receipts bunch when the loop runs late: a burst may span this much motion


@dataclass(slots=True)
class VescTelemetry:
    """Latest values; each group carries the clock time it was received (None = never) and a
    sequence number that counts receipts (a new sample is a new number, whatever the clock)."""

    gearing: LengthGearing
    erpm: float = 0.0
    current: float = 0.0          # A, motor current
    duty: float = 0.0
    speed: float = 0.0            # m/s from the ERPM (+ = extending)
    t_motion: float | None = None
    motion_seq: int = 0
    tachometer: int = 0
    v_in: float = 0.0
    t_tacho: float | None = None
    tacho_seq: int = 0
    length: float | None = None   # m; None until referenced and a tachometer arrived
    temp_fet: float = 0.0
    temp_motor: float = 0.0
    current_in: float = 0.0
    t_temps: float | None = None
    fault_code: int = 0
    values: VescValues | None = None   # last full GET_VALUES reply
    last_reply: float = -math.inf  # the newest status or GET_VALUES receipt (-inf = never)
    max_erpm: float = math.inf     # plausibility bound (module docstring)
    rebased: int = 0               # tachometer restarts detected (reference dropped)
    _pending: list[int] = field(default_factory=list, repr=False)
    _ref_length: float | None = field(default=None, repr=False)
    _ref_tacho: int = field(default=0, repr=False)

    @property
    def referenced(self) -> bool:
        return self._ref_length is not None

    def set_length_reference(self, length: float) -> None:
        """The tail is at `length` now (homing: on the retracted stop)."""
        if self.t_tacho is None:
            raise RuntimeError("no tachometer reading yet: enable CAN status 5 (or poll "
                               "GET_VALUES) before referencing the length")
        self._ref_length = float(length)
        self._ref_tacho = int(self.tachometer)
        self._update_length()

    # ---- receipts (the driver's parse) ---------------------------------------------------
    def on_motion(self, now: float, erpm: float, current: float, duty: float) -> bool:
        """Apply a motion receipt; False (refused, counted) if its ERPM is beyond the drive."""
        if not -self.max_erpm <= erpm <= self.max_erpm:
            return False
        self.erpm, self.current, self.duty, self.t_motion = erpm, current, duty, now
        self.speed = erpm * self.gearing.mps_per_erpm
        self.motion_seq += 1
        self.last_reply = now
        return True

    def on_tacho(self, now: float, tachometer: int, v_in: float) -> bool:
        """Apply a tachometer receipt; False (refused, counted) if it jumped further than the
        drive can move since the last accepted one."""
        if self.t_tacho is not None and not self._plausible(now, tachometer):
            return False
        self._apply_tacho(now, tachometer, v_in)
        return True

    def _apply_tacho(self, now: float, tachometer: int, v_in: float) -> None:
        self.tachometer, self.v_in, self.t_tacho = tachometer, v_in, now
        self.tacho_seq += 1
        self.last_reply = now
        self._update_length()

    def _plausible(self, now: float, tachometer: int) -> bool:
        dt = max(now - self.t_tacho, BUNCHED_S) if self.t_tacho is not None else BUNCHED_S
        reach = self.max_erpm / 10.0 * dt + TACHO_JITTER_COUNTS
        if abs(tachometer - self.tachometer) <= reach:
            self._pending.clear()
            return True
        pending = self._pending
        if pending and abs(tachometer - pending[-1]) > reach:
            pending.clear()
        pending.append(tachometer)
        if len(pending) < IMPLAUSIBLE_REBASE:
            return False
        pending.clear()             # a new count (the VESC restarted): take it, forget the reference
        self.rebased += 1
        self._ref_length, self.length = None, None
        return True

    def on_temps(self, now: float, temp_fet: float, temp_motor: float, current_in: float) -> None:
        self.temp_fet, self.temp_motor, self.current_in, self.t_temps = (
            temp_fet, temp_motor, current_in, now)
        self.last_reply = now

    def on_values(self, now: float, v: VescValues) -> bool:
        """A GET_VALUES reply: every group at once (an implausible one is refused whole)."""
        if not -self.max_erpm <= v.rpm <= self.max_erpm or (self.t_tacho is not None
                                                             and not self._plausible(now, v.tachometer)):
            return False
        self.values = v
        self.fault_code = v.fault_code
        self.on_temps(now, v.temp_fet, v.temp_motor, v.avg_input_current)
        self._apply_tacho(now, v.tachometer, v.v_in)
        self.on_motion(now, v.rpm, v.avg_motor_current, v.duty_now)
        return True

    def _update_length(self) -> None:
        ref = self._ref_length
        if ref is not None and self.t_tacho is not None:
            self.length = ref + self.gearing.metres(self.tachometer - self._ref_tacho)
