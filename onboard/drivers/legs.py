"""Leg posture commands of the phases, behind a port the backend implements.

The phases decide which posture (flight or landing) and which gains (stiff or compliant) the
12 leg joints get; a `LegPort` applies them. The harness provides a MuJoCo-backed port; on the
robot the A1's low-level leg interface is a later issue, and `RobotLegPort` says so instead of
pretending. Joint order: legs in `legs.order` (FR, FL, RR, RL), per leg hip, thigh, calf.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

from onboard.core.phases import LegMode

if TYPE_CHECKING:
    from onboard.config import LegsConfig

_RIGHT = ("FR", "RR")


class LegsUnavailableError(RuntimeError):
    """This build cannot drive the legs on this platform (the message says what is missing)."""


@dataclass(frozen=True)
class LegCommand:
    posture: tuple[float, ...]  # 12 joint angles, rad
    kp: float                   # N m / rad, every joint
    kd: float                   # N m s / rad


class LegPort(ABC):
    """Where leg commands go. Implementations must not block the control tick."""

    @abstractmethod
    def set_posture(self, q: Sequence[float]) -> None:
        """Target angles (rad) of the 12 joints."""

    @abstractmethod
    def set_gains(self, kp: float, kd: float) -> None:
        """Joint PD gains used to hold the posture."""

    def apply(self, cmd: LegCommand) -> None:
        # Gains first: a stiff jump to a new posture with the old gains is what must not happen
        # when going from flight (stiff) to landing (compliant).
        self.set_gains(cmd.kp, cmd.kd)
        self.set_posture(cmd.posture)


class RobotLegPort(LegPort):
    """The A1's legs on the robot: not available in this release."""

    def __init__(self) -> None:
        raise LegsUnavailableError(
            "leg control on the robot is not available: it needs a driver for the Unitree A1 "
            "low-level interface (unitree_legged_sdk LowCmd/LowState over UDP to the leg MCU), "
            "which tailright does not include yet; run with legs: null in the robot YAML or in "
            "the simulation harness, which provides its own LegPort")

    def set_posture(self, q: Sequence[float]) -> None:  # pragma: no cover - cannot be constructed
        raise LegsUnavailableError("leg control on the robot is not available")

    def set_gains(self, kp: float, kd: float) -> None:  # pragma: no cover
        raise LegsUnavailableError("leg control on the robot is not available")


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
