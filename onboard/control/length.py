"""The tail length controller, stepped by the control tick.

The length loop is closed on the Pi (the VESC only knows its tachometer), so this module owns
the length law, the stall detector and homing; the VESC driver only sends the set-point that
`LengthController.update` returns and keeps it alive. Nothing here runs on its own: the daemon
calls `update(now, telemetry)` once a tick (and start-up homing calls it from its wait loop),
so the law sees every tick's request and the newest status in one place, and the tests step it
without a device.

Modes (`DriveMode`):
  * STOP: zero current once; the self-locking worm holds the length.
  * RETRACT / HOLD: the P-loop toward the minimum (capped at a speed) or a target length,
    re-evaluated on each new tachometer reading (the status rate: no bus traffic beyond it).
  * FOLLOW: a planned extension rate, evaluated every tick on the length extrapolated to now,
    braked toward the stroke end it moves to.
  * HOME: retract at vesc.homing_speed onto the end stop until the stall detector fires, then
    reference the length at the minimum (or give up after vesc.homing_timeout_s).
"""

from __future__ import annotations

import enum
from typing import TYPE_CHECKING

from onboard.drivers.transmission import LengthGearing
from onboard.drivers.vesc.setpoint import RELEASE, Setpoint, SetpointKind
from onboard.drivers.vesc.telemetry import VescTelemetry

if TYPE_CHECKING:
    from onboard.config import VescConfig

_RPM = SetpointKind.RPM


class LengthLaw:
    """The P-loop that turns a length target (or an extension rate) into an ERPM command."""

    __slots__ = ("gearing", "length_min", "length_max", "kp", "tolerance", "erpm_limit")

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

    @classmethod
    def from_config(cls, vesc: VescConfig, length_range: tuple[float, float]) -> "LengthLaw":
        return cls(LengthGearing.from_config(vesc), length_range, kp=vesc.length_kp,
                   tolerance=vesc.length_tolerance, erpm_limit=vesc.erpm_limit)

    def clamp_target(self, target: float) -> float:
        return min(max(target, self.length_min), self.length_max)

    def erpm_for(self, target: float, length: float, max_speed: float | None = None) -> float:
        """P-loop: ERPM toward target (clamped to the stroke), 0 inside the tolerance band,
        limited by erpm_limit and by max_speed (m/s) if given."""
        error = self.clamp_target(target) - length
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
    stall_time_s: the paper saw retraction stick under centrifugal load. Time comes from the
    samples, so it works on any clock."""

    __slots__ = ("current_threshold", "min_speed", "stall_time_s", "stalled", "events", "_since")

    def __init__(self, current_limit: float, fraction: float, min_speed: float,
                 stall_time_s: float) -> None:
        self.current_threshold = fraction * current_limit
        self.min_speed = min_speed
        self.stall_time_s = stall_time_s
        self.stalled = False
        self.events = 0
        self._since: float | None = None

    @classmethod
    def from_config(cls, vesc: VescConfig) -> "StallDetector":
        return cls(vesc.current_limit, vesc.stall_current_fraction, vesc.stall_min_speed,
                   vesc.stall_time_s)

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


class DriveMode(enum.Enum):
    STOP = "stop"
    RETRACT = "retract"
    HOLD = "hold"
    FOLLOW = "follow"
    HOME = "home"


class Homing(enum.Enum):
    NOT_HOMED = "not homed"     # never tried, or aborted (a stop, a stale tachometer)
    RUNNING = "running"
    HOMED = "homed"
    FAILED = "failed"           # no stall on the stop within homing_timeout_s


_STOP, _RETRACT, _HOLD, _FOLLOW, _HOME = (DriveMode.STOP, DriveMode.RETRACT, DriveMode.HOLD,
                                          DriveMode.FOLLOW, DriveMode.HOME)
_RUNNING = Homing.RUNNING


class LengthController:
    """Mode requests (stop, retract, hold, follow, home) take effect at the next `update`, which
    first takes in the newest motion sample (stall detector), then the request, then returns the
    set-point to send now, or None when the last one stands (the driver's keep-alive repeats it).

    A request made while homing runs waits for homing to end (a stop aborts it): the length is
    unknown until then, and the one length the Pi can know for sure is the stop.
    """

    def __init__(self, law: LengthLaw, stall: StallDetector, *, homing_speed: float,
                 homing_timeout_s: float, status_timeout_s: float) -> None:
        self.law = law
        self.stall = stall
        self.homing_timeout_s = homing_timeout_s
        self.status_timeout_s = status_timeout_s
        erpm, lim = law.gearing.erpm(-homing_speed), law.erpm_limit
        self._homing_setpoint = Setpoint(_RPM, lim if erpm > lim else -lim if erpm < -lim else erpm)
        self.mode = _STOP
        self.homing = Homing.NOT_HOMED
        self.target = law.length_min
        self.max_speed: float | None = None
        self.rate = 0.0
        self.feedback_lost = 0        # a moving mode with a stale tachometer: released
        self._request: DriveMode | None = None
        self._request_value = 0.0
        self._home_end = 0.0
        self._motion_seq = 0
        self._tacho_seq = 0

    @classmethod
    def from_config(cls, vesc: VescConfig, length_range: tuple[float, float], *,
                    status_timeout_s: float) -> "LengthController":
        return cls(LengthLaw.from_config(vesc, length_range), StallDetector.from_config(vesc),
                   homing_speed=vesc.homing_speed, homing_timeout_s=vesc.homing_timeout_s,
                   status_timeout_s=status_timeout_s)

    # ---- requests -------------------------------------------------------------------------
    def stop(self) -> None:
        """Zero current (once); aborts homing."""
        self._request = _STOP

    def retract(self, speed: float) -> None:
        """To the minimum length at `speed` m/s (the P-loop, capped at that speed)."""
        self._request, self._request_value = _RETRACT, abs(speed)

    def hold(self, length: float) -> None:
        """To `length` (clamped to the stroke) and hold it there."""
        self._request, self._request_value = _HOLD, length

    def follow(self, rate: float) -> None:
        """Extend (+) or retract (-) at `rate` m/s (a 3-DoF plan's length rate), braked toward
        the stroke ends: driven into its stop, the speed loop winds up to the current limit,
        which the stall detector (rightly) calls a stall. Without a length: 0 ERPM."""
        if rate != rate:
            raise ValueError("NaN length rate refused; a finite number is required")
        if self.mode is _FOLLOW and self._request is None:
            self.rate = rate          # the tick's usual call: already following, nothing to enter
            return
        self._request, self._request_value = _FOLLOW, rate

    def home(self) -> None:
        """Retract at homing_speed onto the end stop, whatever the length is believed to be:
        the tachometer is relative and the worm holds any length through a power cycle. Homed
        on a stall (then the length is referenced at the minimum), failed after the timeout."""
        self._request = _HOME

    # ---- state ----------------------------------------------------------------------------
    @property
    def stalled(self) -> bool:
        return self.stall.stalled

    @property
    def homing_running(self) -> bool:
        return self.homing is _RUNNING

    @property
    def homed(self) -> bool:
        return self.homing is Homing.HOMED

    def at_target(self, telemetry: VescTelemetry) -> bool:
        length = telemetry.length
        return (self.mode in (_RETRACT, _HOLD) and length is not None
                and abs(length - self.law.clamp_target(self.target)) <= self.law.tolerance)

    # ---- the tick -------------------------------------------------------------------------
    def update(self, now: float, telemetry: VescTelemetry) -> Setpoint | None:
        """The set-point to send now (None: the last one stands)."""
        t = telemetry
        if t.motion_seq != self._motion_seq:
            self._motion_seq = t.motion_seq
            self.stall.update(t.t_motion, t.current, t.speed)   # type: ignore[arg-type]
        request, entered = self._request, False
        if request is not None and (self.mode is not _HOME or request is _STOP or request is _HOME):
            self._request = None
            self._enter(request, now, t)
            entered = True
        mode = self.mode
        if mode is _STOP:
            return RELEASE if entered else None
        t_tacho = t.t_tacho
        if t_tacho is None or now - t_tacho > self.status_timeout_s:
            return self._lose_feedback()
        if mode is _FOLLOW:
            length = t.length
            return Setpoint(_RPM, 0.0 if length is None else self.law.erpm_for_rate(
                self.rate, length + t.speed * (now - t_tacho)))
        if mode is _HOME:
            return self._homing_setpoint if entered else self._home_step(now, t)
        # RETRACT / HOLD: on each new tachometer reading
        if t.tacho_seq == self._tacho_seq and not entered:
            return None
        self._tacho_seq = t.tacho_seq
        length = t.length
        if length is None:
            return None
        return Setpoint(_RPM, self.law.erpm_for(self.target, length, self.max_speed))

    def _enter(self, mode: DriveMode, now: float, t: VescTelemetry) -> None:
        value = self._request_value
        if mode is _STOP:
            if self.homing is _RUNNING:
                self.homing = Homing.NOT_HOMED
        elif mode is _FOLLOW:
            self.rate = value
        elif mode is _HOME:
            self.stall.reset()
            self.homing = _RUNNING
            self._home_end = now + self.homing_timeout_s
        else:
            self.target, self.max_speed = ((self.law.length_min, value) if mode is _RETRACT
                                           else (value, None))
            self.stall.reset()
            self._tacho_seq = t.tacho_seq
        self.mode = mode

    def _home_step(self, now: float, t: VescTelemetry) -> Setpoint | None:
        if now >= self._home_end:
            self.homing, self.mode = Homing.FAILED, _STOP
            return RELEASE
        if self.stall.stalled:
            t.set_length_reference(self.law.length_min)
            self.stall.reset()
            self.homing, self.mode = Homing.HOMED, _STOP
            return RELEASE
        return None

    def _lose_feedback(self) -> Setpoint:
        self.feedback_lost += 1
        if self.homing is _RUNNING:
            self.homing = Homing.NOT_HOMED
        self.mode = _STOP
        return RELEASE
