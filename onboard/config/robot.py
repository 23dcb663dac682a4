"""The robot file's sections (robots/*.yaml): body, tail, legs, IMU mount, landing -> RobotConfig.

One frozen, validated dataclass per YAML mapping. Each field's rules are declared with
`spec(...)` and checked by `Section` (onboard.config.schema); `_invariants` hold the rules that
span fields. RobotConfig's hash ties plan files to exactly these numbers.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from onboard.config.schema import Section, Vec2, Vec3, config_hash, contains_zero, increasing, spec, triangle

__all__ = ["RobotConfig", "BodyConfig", "TailConfig", "LegsConfig", "ImuMountConfig", "LandingConfig"]


@dataclass(frozen=True)
class BodyConfig(Section):
    """The body without the tail: one rigid body in flight (kind a1 adds legs for landing)."""

    kind: str = spec(choices=("a1", "cuboid"))
    mass: float = spec(gt=0)
    inertia_diag: Vec3 = spec(gt=0)
    box_size: Vec3 = spec(gt=0)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        yield from triangle("inertia_diag", self.inertia_diag)


@dataclass(frozen=True)
class TailConfig(Section):
    """The 3-DoF tail: joint angles in degrees here, radians through the properties."""

    joint_order: tuple[str, ...] = spec(choices=("pitch", "yaw", "length"), unique=True)
    base_position: Vec3 = spec()
    mass: float = spec(gt=0)
    link_inertia_diag: Vec3 = spec(ge=0)
    length_range: Vec2 = spec(gt=0)
    retract_speed: float = spec(gt=0)
    landing_length_fraction: float = spec(gt=0, le=1)
    pitch_range_deg: Vec2 = spec(ge=-180, le=180)
    yaw_range_deg: Vec2 = spec(ge=-180, le=180)
    torque_limit: Vec2 = spec(gt=0)
    joint_velocity_limit: Vec2 = spec(gt=0)
    cone_min_cos: float = spec(ge=-1, le=1)

    @property
    def pitch_range(self) -> tuple[float, float]:
        """Pitch joint range in radians (the YAML is in degrees for people)."""
        return (math.radians(self.pitch_range_deg[0]), math.radians(self.pitch_range_deg[1]))

    @property
    def yaw_range(self) -> tuple[float, float]:
        """Yaw joint range in radians."""
        return (math.radians(self.yaw_range_deg[0]), math.radians(self.yaw_range_deg[1]))

    @property
    def landing_length(self) -> float:
        """Length to retract to before touch-down: the fraction is of the full length."""
        return self.landing_length_fraction * self.length_range[1]

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        if self.joint_order[:2] != ("pitch", "yaw"):
            yield "joint_order", self.joint_order, "must start with pitch, yaw (the plan's q_t order)"
        yield from triangle("link_inertia_diag", self.link_inertia_diag)
        yield from increasing("length_range", self.length_range)
        for key in ("pitch_range_deg", "yaw_range_deg"):
            yield from increasing(key, getattr(self, key))
            yield from contains_zero(key, getattr(self, key))
        if self.landing_length < self.length_range[0]:
            yield ("landing_length_fraction", self.landing_length_fraction,
                   f"gives {self.landing_length:g} m, shorter than length_range min {self.length_range[0]:g} m")


@dataclass(frozen=True)
class LegsConfig(Section):
    """A1 legs (MuJoCo Menagerie convention); per-leg triples are hip, thigh, calf."""

    order: tuple[str, str, str, str] = spec(choices=("FR", "FL", "RR", "RL"), unique=True)
    hip_offset: Vec2 = spec(gt=0)
    thigh_offset_y: float = spec(gt=0)
    thigh_length: float = spec(gt=0)
    calf_length: float = spec(gt=0)
    foot_radius: float = spec(gt=0)
    foot_friction: float = spec(gt=0)
    hip_range: Vec2 = spec()
    thigh_range: Vec2 = spec()
    calf_range: Vec2 = spec()
    torque_limit: float = spec(gt=0)
    velocity_limit: float = spec(gt=0)
    link_mass: Vec3 = spec(gt=0)
    link_com: tuple[Vec3, Vec3, Vec3] = spec()
    link_inertia_diag: tuple[Vec3, Vec3, Vec3] = spec(gt=0)
    flight_posture: Vec3 = spec()
    landing_posture: Vec3 = spec()
    flight_kp: float = spec(gt=0)
    flight_kd: float = spec(ge=0)
    stance_kp: float = spec(gt=0)
    stance_kd: float = spec(ge=0)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        ranges = (self.hip_range, self.thigh_range, self.calf_range)
        for key, pair in zip(("hip_range", "thigh_range", "calf_range"), ranges):
            yield from increasing(key, pair)
        for i, diag in enumerate(self.link_inertia_diag):
            yield from triangle(f"link_inertia_diag[{i}]", diag)
        for key in ("flight_posture", "landing_posture"):
            for i, (angle, (lo, hi)) in enumerate(zip(getattr(self, key), ranges)):
                if not lo <= angle <= hi:
                    yield f"{key}[{i}]", angle, f"outside its joint range [{lo:g}, {hi:g}]"


@dataclass(frozen=True)
class ImuMountConfig(Section):
    """Where the IMU sits on the body (the estimator rotates its readings into the body frame)."""

    mount_position: Vec3 = spec()
    mount_rpy_deg: Vec3 = spec(ge=-180, le=180)


@dataclass(frozen=True)
class LandingConfig(Section):
    """Cushion the legless test platform lands on (simulation contact model)."""

    cushion_stiffness: float = spec(gt=0)
    cushion_damping: float = spec(ge=0)


@dataclass(frozen=True)
class RobotConfig(Section):
    """One robot's physical parameters; its hash ties plan files to exactly these numbers."""

    name: str = spec(nonempty=True)
    gravity: float = spec(ge=0)
    body: BodyConfig = spec()
    tail: TailConfig = spec()
    legs: LegsConfig | None = spec()  # required key: a robot without legs says `legs: null`
    imu: ImuMountConfig = spec()
    landing: LandingConfig | None = spec(default=None)

    def hash(self) -> str:
        """Identity of these parameters for plan files (see `config_hash`); computed once (the
        configuration is frozen), since arming stamps it into every log session."""
        cached = self.__dict__.get("_hash")
        if cached is None:
            cached = config_hash(self)
            object.__setattr__(self, "_hash", cached)
        return cached

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        if self.body.kind == "a1" and self.legs is None:
            yield "legs", None, "body.kind a1 has legs (allowed: a legs mapping)"
        if self.body.kind == "cuboid" and self.legs is not None:
            yield "legs", "<mapping>", "body.kind cuboid has no legs (allowed: null)"
