"""The leg postures and gains each phase's leg mode asks for, built and checked once from the
robot YAML. Joint order: legs in `legs.order` (FR, FL, RR, RL), per leg hip, thigh, calf."""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

from onboard.core.phases import LegMode
from onboard.drivers.a1.device import LegCommand

if TYPE_CHECKING:
    from onboard.config import LegsConfig

_RIGHT = ("FR", "RR")


def full_posture(legs: LegsConfig, per_leg: Sequence[float]) -> tuple[float, ...]:
    """12 joint angles from one leg's (hip, thigh, calf), given for the left legs.

    Right legs mirror the hip (abduction) so the posture is symmetric; thigh and calf are the same.
    Every angle is checked against the joint ranges of the robot YAML.
    """
    if len(per_leg) != 3:
        raise ValueError(f"a leg posture has 3 angles (hip, thigh, calf), got {list(per_leg)}")
    hip, thigh, calf = (float(v) for v in per_leg)
    for name, value, rng in (("hip", hip, legs.hip_range), ("thigh", thigh, legs.thigh_range),
                             ("calf", calf, legs.calf_range)):
        if not rng[0] <= value <= rng[1]:
            raise ValueError(f"legs posture {name} angle {value} rad is outside legs.{name}_range {list(rng)}")
    if not legs.hip_range[0] <= -hip <= legs.hip_range[1]:
        raise ValueError(f"legs posture hip angle {hip} rad cannot be mirrored within legs.hip_range")
    out: list[float] = []
    for leg in legs.order:
        out += [-hip if leg in _RIGHT else hip, thigh, calf]
    return tuple(out)


@dataclass(frozen=True)
class LegPostures:
    """The two commands the phases use, built and checked once from RobotConfig.legs."""

    flight: LegCommand
    landing: LegCommand

    @classmethod
    def from_config(cls, legs: LegsConfig) -> "LegPostures":
        return cls(
            flight=LegCommand(full_posture(legs, legs.flight_posture), legs.flight_kp, legs.flight_kd),
            landing=LegCommand(full_posture(legs, legs.landing_posture), legs.stance_kp, legs.stance_kd),
        )

    def for_mode(self, mode: LegMode) -> LegCommand | None:
        """The command for a phase's leg mode; None for PASSIVE (leave the legs as they are)."""
        if mode == LegMode.FLIGHT:
            return self.flight
        if mode == LegMode.LANDING:
            return self.landing
        return None
