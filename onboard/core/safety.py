"""The one limiter chain every tail command passes on its way to the motors.

The tracking law returns its raw output; the phase actions (hold, damp) return motor set points.
Both go through `TailSafety` once, right before encoding (the codec's clamp is only the wire
format's guarantee), so a limit cannot be applied twice or forgotten:

  * joint torque: |tau_pitch|, |tau_yaw| <= robot.tail.torque_limit;
  * joint range: at or beyond a limit of robot.tail.{pitch,yaw}_range_deg, torque that would push
    the joint further out is removed (torque back into the range is kept);
  * cone: cos(pitch) cos(yaw) >= robot.tail.cone_min_cos keeps the tail out of the forward cone
    around the body; on or inside the cone boundary the torque component that drives deeper into
    it (against the gradient of cos(pitch) cos(yaw)) is removed;
  * length rate (3-DoF plans): |rate| <= robot.tail.retract_speed, and zero toward a stroke end
    the tail is already at;
  * motor torque: after the differential, both motors are scaled together to the AK60-6 peak
    torque (the joint torque keeps its direction);
  * MIT set points (hold, damp): the torque the motor's own PD would produce at the measured
    state is predicted, and the set point is moved (p_des toward the position, or kd down) so that
    it stays within the motor torque limit.
A command computed from an unknown tail state (NaN) or holding a non-finite value becomes zero
torque: nothing derived from bad input reaches a motor.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from typing import NamedTuple

from onboard.drivers.ak60.setpoint import MitSetpoint
from onboard.drivers.transmission import Differential

if TYPE_CHECKING:
    from onboard.config import AkConfig, RobotConfig


class Limited:
    """Which limits acted on a command, as the bits of a plain int. Not an IntFlag: on CPython
    3.11 each | or & of an IntFlag builds a new member through the enum machinery (~1 us), and
    the tick combines flags several times."""

    NONE = 0
    TORQUE = 1
    POSITION = 2
    CONE = 4
    MOTOR = 8
    NONFINITE = 16
    UNKNOWN_STATE = 32
    RATE = 64
    NAMES = {TORQUE: "torque", POSITION: "position", CONE: "cone", MOTOR: "motor",
             NONFINITE: "nonfinite", UNKNOWN_STATE: "unknown_state", RATE: "rate"}


# What the law's own saturation was: the CONTROL record's `saturated` flag.
SATURATION = Limited.TORQUE | Limited.MOTOR | Limited.RATE


class TailCommand(NamedTuple):
    """The tracking law's output after the limiter chain: joint and motor torques, length rate."""

    tau_pitch: float
    tau_yaw: float
    motor_a: float
    motor_b: float
    length_rate: float
    limited: int                 # Limited bits


@dataclass(frozen=True)
class TailSafety:
    torque_limit: tuple[float, float]
    pitch_range: tuple[float, float]
    yaw_range: tuple[float, float]
    cone_min_cos: float
    motor_torque_limit: float
    differential: Differential
    retract_speed: float = 2.0
    length_range: tuple[float, float] = (0.12, 0.49)

    @classmethod
    def from_config(cls, robot: RobotConfig, ak: AkConfig, differential: Differential) -> "TailSafety":
        t = robot.tail
        return cls(tuple(t.torque_limit), t.pitch_range, t.yaw_range, t.cone_min_cos,
                   ak.torque_limit, differential, t.retract_speed, tuple(t.length_range))

    def tracking(self, pitch: float, yaw: float, length: float, tau_p: float, tau_y: float,
                 rate: float) -> TailCommand:
        """The law's raw joint torques and length rate, limited, mixed to the motors."""
        tp, ty, flags = self.joint_torques(pitch, yaw, tau_p, tau_y)
        ma, mb, motor = self.motor_torques(tp, ty)
        rate, rate_flags = self.length_rate(length, rate)
        return TailCommand(tp, ty, ma, mb, rate, flags | motor | rate_flags)

    def length_rate(self, length: float, rate: float) -> tuple[float, int]:
        """A length rate within the drive's speed that does not push past a stroke end."""
        if rate == 0.0:
            return 0.0, _NONE
        flags = _NONE
        speed = self.retract_speed
        if rate > speed or rate < -speed:
            rate, flags = math.copysign(speed, rate), Limited.RATE
        short, long = self.length_range
        if (length <= short and rate < 0.0) or (length >= long and rate > 0.0):
            rate, flags = 0.0, Limited.RATE
        return rate, flags

    def pose_problem(self, pitch: float, yaw: float) -> str:
        """Why the tail may not be held at (pitch, yaw) rad ("" if it may): inside the forward
        cone. A plan's start pose is checked with it at load; the .tlib loader has already
        checked every state against the joint ranges."""
        c = math.cos(pitch) * math.cos(yaw)
        if c < self.cone_min_cos:
            return (f"pitch {math.degrees(pitch):.1f}, yaw {math.degrees(yaw):.1f} deg is inside the forward cone: "
                    f"cos(pitch) cos(yaw) = {c:.3f}, allowed >= tail.cone_min_cos = {self.cone_min_cos}")
        return ""

    def joint_torques(self, pitch: float, yaw: float, tau_p: float,
                      tau_y: float) -> tuple[float, float, int]:
        """Limited joint torques for the joint state (pitch, yaw) in rad."""
        if not (math.isfinite(tau_p) and math.isfinite(tau_y)):
            return 0.0, 0.0, Limited.NONFINITE
        if not (math.isfinite(pitch) and math.isfinite(yaw)):
            return 0.0, 0.0, Limited.UNKNOWN_STATE
        flags = _NONE
        lp, ly = self.torque_limit
        if tau_p > lp or tau_p < -lp or tau_y > ly or tau_y < -ly:
            flags |= Limited.TORQUE
            tau_p = lp if tau_p > lp else -lp if tau_p < -lp else tau_p
            tau_y = ly if tau_y > ly else -ly if tau_y < -ly else tau_y
        tau_p, hit_p = _keep_inside(pitch, self.pitch_range, tau_p)
        tau_y, hit_y = _keep_inside(yaw, self.yaw_range, tau_y)
        if hit_p or hit_y:
            flags |= Limited.POSITION
        cp, cy = math.cos(pitch), math.cos(yaw)
        if cp * cy <= self.cone_min_cos:
            sp, sy = math.sin(pitch), math.sin(yaw)
            gp, gy = -sp * cy, -cp * sy  # gradient of cos(pitch) cos(yaw): out of the cone
            along = tau_p * gp + tau_y * gy
            if along < 0.0:
                g2 = gp * gp + gy * gy
                if g2 > 1e-12:
                    tau_p -= along * gp / g2
                    tau_y -= along * gy / g2
                else:
                    tau_p = tau_y = 0.0
                flags |= Limited.CONE
                # The projection can lengthen one component past its limit: scale both (keeps
                # the direction, so neither the cone nor a range limit is violated again).
                scale = min(1.0, lp / abs(tau_p) if tau_p else 1.0, ly / abs(tau_y) if tau_y else 1.0)
                tau_p, tau_y = tau_p * scale, tau_y * scale
        return tau_p, tau_y, flags

    def motor_torques(self, tau_p: float, tau_y: float) -> tuple[float, float, int]:
        """Raw motor torques through the differential, scaled together to the motor limit."""
        ma, mb = self.differential.raw_torques(tau_p, tau_y)
        peak = max(abs(ma), abs(mb))
        if peak > self.motor_torque_limit:
            scale = self.motor_torque_limit / peak
            return ma * scale, mb * scale, Limited.MOTOR
        return ma, mb, _NONE

    def mit(self, sp: MitSetpoint, position: float, velocity: float) -> tuple[MitSetpoint, int]:
        """A motor PD set point whose predicted torque at (position, velocity) is within the limit."""
        total = sp.p + sp.v + sp.kp + sp.kd + sp.t_ff
        if total - total != 0.0:     # NaN or inf somewhere (one test instead of five)
            return MitSetpoint(0.0, 0.0, 0.0, 0.0, 0.0), Limited.NONFINITE
        state = position + velocity
        if state - state != 0.0:
            # Unknown state: no stiffness (a wrong p_des would yank the tail), damping only.
            return MitSetpoint(0.0, 0.0, 0.0, sp.kd, 0.0), Limited.UNKNOWN_STATE if sp.kp else Limited.NONE
        limit = self.motor_torque_limit
        flags = _NONE
        if sp.t_ff > limit or sp.t_ff < -limit:
            sp = sp._replace(t_ff=limit if sp.t_ff > 0 else -limit)
            flags = Limited.MOTOR
        damp = sp.kd * (sp.v - velocity)
        tau = sp.kp * (sp.p - position) + damp + sp.t_ff
        if -limit <= tau <= limit:
            return sp, flags
        target = limit if tau > 0 else -limit
        if sp.kp > _MIN_GAIN:
            # Move the set point toward the measured position until the PD gives the limit.
            p = position + (target - damp - sp.t_ff) / sp.kp
            return sp._replace(p=p), Limited.MOTOR
        if damp == 0.0:       # only a negligible stiffness term was over: drop it
            return sp._replace(kp=0.0), Limited.MOTOR
        # Damping only: scale kd to reach the limit.
        kd = max(0.0, sp.kd * (target - sp.t_ff) / damp)
        return sp._replace(kp=0.0, kd=kd), Limited.MOTOR


_NONE = Limited.NONE
_MIN_GAIN = 1e-6   # N m/rad: below this a stiffness is noise (and 1/kp would overflow)


def _keep_inside(q: float, rng: tuple[float, float], tau: float) -> tuple[float, bool]:
    lo, hi = rng
    if (q >= hi and tau > 0.0) or (q <= lo and tau < 0.0):
        return 0.0, True
    return tau, False
