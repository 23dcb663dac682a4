"""Validation of plans against a robot: shapes, finiteness, time, quaternions, gains, limits.

The writer and the loader (tlib.py) both run these checks, so a file the host writes is one the
robot accepts. Every refusal is a LibraryError that names the plan, the field, the value and
what is allowed; the tolerances are documented so the host writer knows exactly what to meet.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING

import numpy as np

from onboard.plans.records import (LENGTH_INDEX, PITCH_INDEX, QUAT_SLICE, TAIL_DIMS, YAW_INDEX, Library,
                                   LibraryError, Plan)

if TYPE_CHECKING:
    from onboard.config import RobotConfig

MAX_NAME_CHARS = 128

# Tolerances: documented so the host writer knows exactly what it must meet.
QUAT_NORM_TOL = 1e-6  # | |q| - 1 | for every stored quaternion
INIT_QUAT_TOL = 1e-6  # max component difference between init_quat and +-xs[0, 3:7]
TORQUE_REL_TOL = 1e-6  # |tau_j| <= torque_limit[j] * (1 + TORQUE_REL_TOL)
SPEED_REL_TOL = 1e-6  # |dlength/dt| <= retract_speed * (1 + SPEED_REL_TOL)
STATE_BOUND_TOL = 1e-3  # m or rad: state bounds are met to the solver's constraint tolerance
LENGTH_MATCH_TOL = 1e-6  # m: 3-DoF length schedule equals the length state xs[:, 9]
GAIN_BOUND = 1e4  # |K| entries; larger gains are a solver blow-up, not a controller
TIME_MARGIN_S = 1.0  # touchdown may come after the plan's horizon (the fall goes on), by at most this


@dataclass(frozen=True)
class Limits:
    """The robot limits a plan must respect (from RobotConfig.tail); angles in rad."""

    torque_limit: tuple[float, float]
    length_range: tuple[float, float]
    retract_speed: float
    pitch_range: tuple[float, float] | None = None
    yaw_range: tuple[float, float] | None = None

    @classmethod
    def from_robot(cls, robot: RobotConfig) -> Limits:
        tail = robot.tail
        pitch = getattr(tail, "pitch_range", None)
        yaw = getattr(tail, "yaw_range", None)
        return cls(
            torque_limit=(float(tail.torque_limit[0]), float(tail.torque_limit[1])),
            length_range=(float(tail.length_range[0]), float(tail.length_range[1])),
            retract_speed=float(tail.retract_speed),
            pitch_range=None if pitch is None else (float(pitch[0]), float(pitch[1])),
            yaw_range=None if yaw is None else (float(yaw[0]), float(yaw[1])),
        )


def resolve_limits(robot: RobotConfig | None, limits: Limits | None) -> Limits | None:
    """The limits to check against: `limits` if given, else the robot's, else none."""
    if limits is not None or robot is None:
        return limits
    return Limits.from_robot(robot)


def check_library(library: Library, robot: RobotConfig | None, limits: Limits | None) -> None:
    """Refuse a library whose fields are malformed, made for another robot, or with a bad plan."""
    _check_library_fields(library, robot)
    for i, plan in enumerate(library.plans):
        check_plan(plan, limits, where=f"plan {i} {plan.name!r}")


_HASH_RE = re.compile(r"[0-9a-f]{64}")


def _check_library_fields(library: Library, robot: RobotConfig | None) -> None:
    for key in ("robot_name", "robot_hash", "created_utc", "tool_version"):
        if not isinstance(getattr(library, key), str):
            raise LibraryError(f"library {key} = {getattr(library, key)!r} must be a string")
    if not isinstance(library.plans, tuple) or not all(isinstance(p, Plan) for p in library.plans):
        raise LibraryError("library plans must be a tuple of Plan records")
    if not library.plans:
        raise LibraryError("library has no plans (at least one is required)")
    if not library.robot_name:
        raise LibraryError("robot name is empty")
    if not _HASH_RE.fullmatch(library.robot_hash):
        raise LibraryError(f"robot hash {library.robot_hash!r} is not a 64-digit lowercase SHA-256 hex string")
    if robot is not None and library.robot_hash != robot.hash():
        raise LibraryError(
            f"library was made for robot {library.robot_name!r} with config hash {library.robot_hash[:16]}..., "
            f"but this robot {robot.name!r} has config hash {robot.hash()[:16]}... (re-plan for this config)"
        )
    try:
        datetime.fromisoformat(library.created_utc)
    except ValueError as exc:
        raise LibraryError(f"created_utc {library.created_utc!r} is not an ISO 8601 time") from exc
    if not library.tool_version:
        raise LibraryError("tool_version is empty")
    if not isinstance(library.meta, dict):
        raise LibraryError(f"meta must be a dict, got {type(library.meta).__name__}")
    seen: dict[str, int] = {}
    for i, plan in enumerate(library.plans):
        if plan.name in seen:
            raise LibraryError(f"plan {i}: name {plan.name!r} is already used by plan {seen[plan.name]} "
                               "(names must be unique)")
        seen[plan.name] = i


def check_plan(plan: Plan, limits: Limits | None, where: str = "plan") -> None:
    """Refuse a plan that is malformed or, with `limits`, outside what this robot can do."""
    with np.errstate(all="ignore"):  # inf/nan from hostile values are refused below, not warned about
        _check_plan(plan, limits, where)


def _check_plan(plan: Plan, limits: Limits | None, where: str) -> None:
    _check_identity(plan, where)
    _check_shapes(plan, where)
    for key in ("init_quat", "t", "xs", "us", "K", "length"):
        _check_finite(np.asarray(getattr(plan, key), dtype=float), f"{where}: {key}")
    _check_scalars(plan, where)
    _check_time(np.asarray(plan.t), where)
    _check_quats(plan, where)
    _check_bound(np.asarray(plan.K), -GAIN_BOUND, GAIN_BOUND, f"{where}: K", "the gain bound")
    if plan.tail == "3dof":
        length_state = np.asarray(plan.xs)[:, LENGTH_INDEX]
        diff = np.abs(np.asarray(plan.length) - length_state)
        k = int(np.argmax(diff))
        if diff[k] > LENGTH_MATCH_TOL:
            raise LibraryError(
                f"{where}: length[{k}] = {plan.length[k]:.9g} m differs from the length state xs[{k}, "
                f"{LENGTH_INDEX}] = {length_state[k]:.9g} m by more than {LENGTH_MATCH_TOL} m"
            )
    if limits is not None:
        _check_limits(plan, limits, where)


def _check_identity(plan: Plan, where: str) -> None:
    if not isinstance(plan.name, str) or not plan.name or len(plan.name) > MAX_NAME_CHARS:
        raise LibraryError(f"{where}: name {plan.name!r} must be a non-empty string of at most "
                           f"{MAX_NAME_CHARS} characters")
    if not plan.name.isprintable():
        raise LibraryError(f"{where}: name {plan.name!r} contains control characters")
    if plan.tail not in TAIL_DIMS:
        raise LibraryError(f"{where}: tail {plan.tail!r} is not one of {sorted(TAIL_DIMS)}")


def _check_shapes(plan: Plan, where: str) -> int:
    dims = TAIL_DIMS[plan.tail]
    n = np.shape(plan.us)[0] if np.ndim(plan.us) >= 1 else -1
    if n < 1:
        raise LibraryError(f"{where}: us has shape {np.shape(plan.us)}; a plan needs at least one step")
    expected = {
        "init_quat": (4,),
        "t": (n + 1,),
        "xs": (n + 1, dims.nx),
        "us": (n, dims.nu),
        "K": (n, dims.nu, dims.ndx),
        "length": (n + 1,),
    }
    for key, shape in expected.items():
        actual = np.shape(getattr(plan, key))
        if actual != shape:
            raise LibraryError(
                f"{where}: {key} has shape {actual}, a {plan.tail} plan with N={n} steps needs {shape}"
            )
    return n


def _check_finite(a: np.ndarray, what: str) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise LibraryError(f"{what}{list(idx)} = {float(a[idx])}: only finite numbers are allowed")


def _check_scalars(plan: Plan, where: str) -> None:
    for key in ("height", "retract_start", "touchdown_time"):
        value = getattr(plan, key)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            raise LibraryError(f"{where}: {key} = {value!r} must be a finite number")
    if plan.height <= 0:
        raise LibraryError(f"{where}: height = {plan.height!r} m must be > 0")
    t_end = float(plan.t[-1])
    latest = t_end + TIME_MARGIN_S
    if not 0.0 <= plan.retract_start <= latest:
        raise LibraryError(f"{where}: retract_start = {plan.retract_start!r} s is outside [0, {latest:.6g}] "
                           f"(plan ends at {t_end:.6g} s, margin {TIME_MARGIN_S} s)")
    if not plan.retract_start <= plan.touchdown_time <= latest:
        raise LibraryError(f"{where}: touchdown_time = {plan.touchdown_time!r} s is outside "
                           f"[retract_start = {plan.retract_start!r}, {latest:.6g}] s")
    if not isinstance(plan.figures, dict):
        raise LibraryError(f"{where}: figures must be a dict of name -> number")
    for key, value in plan.figures.items():
        if not isinstance(key, str) or not key:
            raise LibraryError(f"{where}: figure name {key!r} must be a non-empty string")
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            raise LibraryError(f"{where}: figure {key!r} = {value!r} must be a finite number")


def _check_time(t: np.ndarray, where: str) -> None:
    if t[0] != 0.0:
        raise LibraryError(f"{where}: t[0] = {t[0]!r} s; time must start at 0 (the release)")
    steps = np.diff(t)
    if (steps <= 0).any():
        k = int(np.argmax(steps <= 0))
        raise LibraryError(f"{where}: t[{k + 1}] = {t[k + 1]!r} s is not after t[{k}] = {t[k]!r} s "
                           "(time must increase strictly)")


def _check_quats(plan: Plan, where: str) -> None:
    q0 = np.asarray(plan.init_quat, dtype=float)
    if abs(np.linalg.norm(q0) - 1.0) > QUAT_NORM_TOL:
        raise LibraryError(f"{where}: init_quat {q0.tolist()} has norm {np.linalg.norm(q0):.9g}, must be 1 "
                           f"(+-{QUAT_NORM_TOL})")
    quats = np.asarray(plan.xs)[:, QUAT_SLICE]
    err = np.abs(np.linalg.norm(quats, axis=1) - 1.0)
    k = int(np.argmax(err))
    if err[k] > QUAT_NORM_TOL:
        raise LibraryError(f"{where}: xs[{k}] quaternion {quats[k].tolist()} has norm "
                           f"{np.linalg.norm(quats[k]):.9g}, must be 1 (+-{QUAT_NORM_TOL})")
    sign = 1.0 if float(np.dot(q0, quats[0])) >= 0 else -1.0
    gap = float(np.max(np.abs(q0 - sign * quats[0])))
    if gap > INIT_QUAT_TOL:
        raise LibraryError(f"{where}: init_quat {q0.tolist()} is not the first state's quaternion "
                           f"{quats[0].tolist()} (differs by {gap:.3g} > {INIT_QUAT_TOL})")


def _check_bound(a: np.ndarray, low: float, high: float, what: str, name: str, unit: str = "") -> None:
    bad = (a < low) | (a > high)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise LibraryError(f"{what}{list(idx)} = {a[idx]:.9g}{unit} is outside [{low:.9g}, {high:.9g}]{unit} ({name})")


def _check_limits(plan: Plan, limits: Limits, where: str) -> None:
    us = np.asarray(plan.us)
    for j, joint in enumerate(("pitch", "yaw")):
        lim = limits.torque_limit[j] * (1.0 + TORQUE_REL_TOL)
        _check_bound(us[:, j], -lim, lim, f"{where}: us[:, {j}] ({joint} torque) index",
                     f"tail.torque_limit[{j}]", " N m")
    lo, hi = limits.length_range
    _check_bound(np.asarray(plan.length), lo - STATE_BOUND_TOL, hi + STATE_BOUND_TOL, f"{where}: length",
                 "tail.length_range", " m")
    xs = np.asarray(plan.xs)
    for index, joint, rng in ((PITCH_INDEX, "pitch", limits.pitch_range), (YAW_INDEX, "yaw", limits.yaw_range)):
        if rng is not None:
            _check_bound(xs[:, index], rng[0] - STATE_BOUND_TOL, rng[1] + STATE_BOUND_TOL,
                         f"{where}: xs[:, {index}] ({joint} angle) index", f"tail.{joint}_range", " rad")
    if plan.tail == "3dof":
        speed = limits.retract_speed * (1.0 + SPEED_REL_TOL)
        _check_bound(us[:, 2], -speed, speed, f"{where}: us[:, 2] (length rate command) index",
                     "tail.retract_speed", " m/s")
        rate = np.diff(np.asarray(plan.length)) / np.diff(np.asarray(plan.t))
        _check_bound(rate, -speed, speed, f"{where}: dlength/dt between samples", "tail.retract_speed", " m/s")
