"""Physical parameters of the tailed single rigid body (tSRBD), taken from a RobotConfig.

The model code depends on this small record, not on the whole robot config, so a test or a
parameter study can change one number (the tail base position, the length) without writing YAML.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

TAILS = ("2dof", "3dof")


@dataclass(frozen=True)
class ModelParams:
    """tSRBD numbers in SI units; angles in radians."""

    gravity: float
    body_mass: float
    body_inertia: tuple[float, float, float]  # principal, about the body CoM, body axes
    tail_base: tuple[float, float, float]  # joint origin in the body frame, m
    tail_mass: float  # point mass at the tail end, kg
    link_inertia: tuple[float, float, float]  # about the end mass, tail frame (0 = point mass)
    length_range: tuple[float, float]  # m
    retract_speed: float  # m/s, bound on |dl/dt|
    torque_limit: tuple[float, float]  # N m, pitch and yaw joints
    pitch_range: tuple[float, float]  # rad
    yaw_range: tuple[float, float]  # rad
    cone_min_cos: float  # cos(pitch) cos(yaw) >= this

    @classmethod
    def from_robot(cls, robot: Any) -> "ModelParams":
        """Read the tSRBD numbers of a RobotConfig (onboard.config.load_robot)."""
        tail = robot.tail
        return cls(
            gravity=float(robot.gravity),
            body_mass=float(robot.body.mass),
            body_inertia=_triple(robot.body.inertia_diag, "body.inertia_diag"),
            tail_base=_triple(tail.base_position, "tail.base_position"),
            tail_mass=float(tail.mass),
            link_inertia=_triple(tail.link_inertia_diag, "tail.link_inertia_diag"),
            length_range=_pair(tail.length_range, "tail.length_range"),
            retract_speed=float(tail.retract_speed),
            torque_limit=_pair(tail.torque_limit, "tail.torque_limit"),
            pitch_range=_pair(tail.pitch_range, "tail.pitch_range"),
            yaw_range=_pair(tail.yaw_range, "tail.yaw_range"),
            cone_min_cos=float(tail.cone_min_cos),
        )

    def __post_init__(self) -> None:
        if self.body_mass <= 0 or self.tail_mass <= 0:
            raise ValueError(f"masses must be > 0, got body {self.body_mass}, tail {self.tail_mass}")
        if min(self.body_inertia) <= 0:
            raise ValueError(f"body inertia must be > 0, got {self.body_inertia}")
        if min(self.link_inertia) < 0:
            raise ValueError(f"tail link inertia must be >= 0, got {self.link_inertia}")
        lo, hi = self.length_range
        if not 0 < lo <= hi:
            raise ValueError(f"tail length_range must satisfy 0 < min <= max, got {self.length_range}")

    @property
    def total_mass(self) -> float:
        return self.body_mass + self.tail_mass

    @property
    def reduced_mass(self) -> float:
        """mu = m_b m_t / (m_b + m_t): the tail's effective mass relative to the body."""
        return self.body_mass * self.tail_mass / self.total_mass

    @property
    def max_length(self) -> float:
        return self.length_range[1]

    def with_(self, **changes: Any) -> "ModelParams":
        """A copy with some fields changed (e.g. tail_base=(0, 0, 0) for the planar check)."""
        return replace(self, **changes)


def planar_effectiveness(robot_or_params: Any, length: float | None = None) -> float:
    """Body pitch change per tail pitch swing, -(mu l^2) / (I_b,yy + mu l^2).

    Exact for a point-mass tail whose joint sits at the body CoM, swung in the sagittal plane
    from rest (zero total angular momentum); an approximation otherwise.
    """
    p = robot_or_params if isinstance(robot_or_params, ModelParams) else ModelParams.from_robot(robot_or_params)
    ell = p.max_length if length is None else float(length)
    mu_l2 = p.reduced_mass * ell**2
    return -mu_l2 / (p.body_inertia[1] + mu_l2)


def _triple(v: Any, name: str) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"robot {name} must have 3 numbers, got {v!r}")
    return (float(a[0]), float(a[1]), float(a[2]))


def _pair(v: Any, name: str) -> tuple[float, float]:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (2,):
        raise ValueError(f"robot {name} must have 2 numbers, got {v!r}")
    return (float(a[0]), float(a[1]))
