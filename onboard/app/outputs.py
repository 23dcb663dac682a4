"""The write step of the tick: a TickResult to the motors, the length drive and the legs.

Set points arrive decided and limited (app.tick, core.safety); this module only sends them,
applies a leg-mode change once, and counts what the transports refused. `sent` and `failed`
(SENT_* bits) say what the bus took and what it refused this tick, for the COMMANDS record:
the log records what reached the wire, not only what was meant.
"""
from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any, Sequence

from onboard.app.counters import DaemonCounters
from onboard.app.tick import TickResult
from onboard.control.setpoints import SetpointPair
from onboard.drivers.ak60.setpoint import NO_SETPOINT
from onboard.core.phases import LegMode
from onboard.control.leg_postures import LegPostures
from onboard.drivers.legs import LegPort

if TYPE_CHECKING:
    from onboard.drivers.vesc.device import VescDevice

log = logging.getLogger("tailrightd")

SENT_MOTOR_A, SENT_MOTOR_B, SENT_VESC = 1, 2, 4


class Outputs:
    """What was last sent (the log's COMMANDS record reads it) and the leg mode applied."""

    def __init__(self, motors: Sequence[Any], vesc: VescDevice, legs: LegPort | None,
                 postures: LegPostures | None, counters: DaemonCounters) -> None:
        self.motors = tuple(motors)
        self.vesc = vesc
        self.legs = legs
        self.postures = postures
        self.counters = counters
        self.setpoints: SetpointPair = (NO_SETPOINT, NO_SETPOINT)
        self.sent = 0       # SENT_* bits: frames the transport took this tick
        self.failed = 0     # SENT_* bits: frames it refused
        self._legs_applied: LegMode | None = None

    def write(self, now: float, result: TickResult) -> None:
        if result.torque_only:
            self._send_torques(result.setpoints)
        else:
            self.send_motors(result.setpoints)
        if result.vesc_setpoint is not None:
            if self.vesc.send(result.vesc_setpoint):
                self.sent |= SENT_VESC
            else:
                self.failed |= SENT_VESC
                self.counters.command_failures += 1
        self.vesc.tick(now)
        self._legs(result.actions.legs)

    def send_motors(self, sps: SetpointPair) -> None:
        self.setpoints = sps
        ma, mb = self.motors
        ok_a = ma.command(*sps[0])      # MitSetpoint is (p, v, kp, kd, t_ff), the argument order
        ok_b = mb.command(*sps[1])
        self._motors_sent(ok_a, ok_b)

    def _send_torques(self, sps: SetpointPair) -> None:
        """send_motors for pure torque set points (the tracking law's), on the faster encoder."""
        self.setpoints = sps
        ma, mb = self.motors
        ok_a = ma.command_torque(sps[0].t_ff)
        ok_b = mb.command_torque(sps[1].t_ff)
        self._motors_sent(ok_a, ok_b)

    def _motors_sent(self, ok_a: bool, ok_b: bool) -> None:
        """The tick's first sends: the masks start over here."""
        sent = (SENT_MOTOR_A if ok_a else 0) | (SENT_MOTOR_B if ok_b else 0)
        self.sent, self.failed = sent, (SENT_MOTOR_A | SENT_MOTOR_B) & ~sent
        if sent != SENT_MOTOR_A | SENT_MOTOR_B:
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
        except Exception:  # noqa: BLE001
            self.counters.command_failures += 1
