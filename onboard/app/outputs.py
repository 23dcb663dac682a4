"""The write step of the tick: a TickResult to the motors, the length drive and the legs.

Set points arrive limited (core.safety); this module only sends them, applies a mode change of
the length drive or the legs once, and counts what the transports refused. The length is the
one output with a law of its own below the tick (control.length: the P-loop on the Pi, the
stall detector, homing): the write step steps it once a tick and sends the set-point it returns,
so the length loop runs at the tick rate on the newest status, whoever changed its mode.
"""
from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, Any, Sequence

from onboard.app.tick import TickResult
from onboard.control.setpoints import SetpointPair
from onboard.drivers.ak60.setpoint import NO_SETPOINT
from onboard.core.phases import LegMode, LengthMode
from onboard.control.leg_postures import LegPostures
from onboard.drivers.legs import LegPort

if TYPE_CHECKING:
    from onboard.control.length import LengthController
    from onboard.drivers.vesc.device import VescDevice

log = logging.getLogger("tailrightd")

_STOP, _RETRACT, _FOLLOW_PLAN, _EXTEND = LengthMode.STOP, LengthMode.RETRACT, LengthMode.FOLLOW_PLAN, LengthMode.EXTEND


class Outputs:
    """What was last sent (the log's COMMANDS record reads it) and the modes applied."""

    def __init__(self, motors: Sequence[Any], vesc: VescDevice, length_control: LengthController,
                 legs: LegPort | None, postures: LegPostures | None, retract_speed: float,
                 full_length: float, counters: Any) -> None:
        self.motors = tuple(motors)
        self.vesc = vesc
        self.length_control = length_control
        self.legs = legs
        self.postures = postures
        self.retract_speed = retract_speed
        self.full_length = full_length
        self.counters = counters
        self.setpoints: SetpointPair = (NO_SETPOINT, NO_SETPOINT)
        self.length_rate_cmd = 0.0        # m/s, as the COMMANDS record reports it
        self._length_applied: LengthMode | None = None
        self._legs_applied: LegMode | None = None

    def write(self, now: float, result: TickResult) -> None:
        if result.torque_only:
            self._send_torques(result.setpoints)
        else:
            self.send_motors(result.setpoints)
        self._length(now, result.actions.length, result.length_rate)
        self.vesc.tick(now)
        self._legs(result.actions.legs)

    def send_motors(self, sps: SetpointPair) -> None:
        self.setpoints = sps
        ma, mb = self.motors
        ok_a = ma.command(*sps[0])      # MitSetpoint is (p, v, kp, kd, t_ff), the argument order
        ok_b = mb.command(*sps[1])
        if not (ok_a and ok_b):
            self.counters.command_failures += 1

    def _send_torques(self, sps: SetpointPair) -> None:
        """send_motors for pure torque set points (the tracking law's), on the faster encoder."""
        self.setpoints = sps
        ma, mb = self.motors
        ok_a = ma.command_torque(sps[0].t_ff)
        ok_b = mb.command_torque(sps[1].t_ff)
        if not (ok_a and ok_b):
            self.counters.command_failures += 1

    def _length(self, now: float, mode: LengthMode, rate: float) -> None:
        """The phase's length action as a request to the controller (a mode once, a planned rate
        every tick), then the controller's step: the set-point it returns goes out now."""
        vesc, ctl = self.vesc, self.length_control
        tele = vesc.telemetry
        if mode != self._length_applied:
            self._length_applied = mode
            if mode == _STOP:
                ctl.stop()
            elif mode == _RETRACT:
                ctl.retract(self.retract_speed)
            elif mode == _EXTEND:
                ctl.hold(self.full_length)
        if mode == _FOLLOW_PLAN:
            if math.isfinite(rate) and tele.length is not None:
                self.length_rate_cmd = rate
                ctl.follow(rate)
            else:
                self.length_rate_cmd = 0.0
                ctl.stop()
        elif mode == _STOP:
            self.length_rate_cmd = 0.0
        else:
            self.length_rate_cmd = tele.speed
        setpoint = ctl.update(now, tele)
        if setpoint is not None and not vesc.send(setpoint):
            self.counters.command_failures += 1

    def _legs(self, mode: LegMode) -> None:
        if mode == self._legs_applied or self.legs is None or self.postures is None:
            return
        self._legs_applied = mode
        cmd = self.postures.for_mode(mode)
        if cmd is None:
            return
        try:
            self.legs.apply(cmd)
        except Exception as exc:  # noqa: BLE001 - a leg backend failure must not stop the tail
            self.counters.leg_errors += 1
            log.warning("legs: %s failed: %r", mode.name, exc)

    def safe(self, damp: SetpointPair) -> None:
        """After a failed tick: damping in the motors, VESC stopped, whatever else broke."""
        try:
            self.send_motors(damp)
        except Exception:  # noqa: BLE001
            self.counters.command_failures += 1
        try:
            self.vesc.release()           # directly: the failed step may be the controller's
            self.length_control.stop()
            self._length_applied = _STOP
        except Exception:  # noqa: BLE001
            self.counters.command_failures += 1
