"""Leg commands (posture and gains of the 12 joints), behind a port the backend implements.

The phases decide which posture (flight or landing) and which gains (stiff or compliant) the
12 leg joints get; a `LegPort` applies them. The harness provides a MuJoCo-backed port; on the
robot the A1's low-level leg interface is a later issue, and `RobotLegPort` says so instead of
pretending. Joint order: legs in `legs.order` (FR, FL, RR, RL), per leg hip, thigh, calf.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Sequence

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
