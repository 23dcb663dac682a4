"""Tailright configuration: YAML files -> frozen, validated dataclasses.

Why so strict: the daemon acts on these numbers (torque ranges, CAN ids, loop rates). A wrong
value must stop it at start-up with ONE message naming the file, the key path, the value and what
is allowed -- never surface in flight as a silently scaled torque or a starved control loop.

How: every dataclass mirrors its YAML mapping key for key. Each field declares its type by its
annotation and its allowed values with `spec(...)`; one generic validator (`_Section.__post_init__`)
coerces and checks them, then runs the class's cross-field `_invariants`. Validation runs on every
construction, so `dataclasses.replace` and `with_overrides` variants are checked like loaded files.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import hashlib
import json
import math
import numbers
import os
import re
import reprlib
import types
from collections.abc import Iterator, Mapping
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from pathlib import Path, PurePath
from typing import Any, Union, get_args, get_origin, get_type_hints

import numpy as np
import yaml

__all__ = [
    "ConfigError", "DEFAULT_CONFIG_DIR", "config_dir", "load_robot", "load_device", "load_onboard",
    "with_overrides", "config_hash", "Spec", "LPMS_OUTPUT_FIELDS",
    "RobotConfig", "BodyConfig", "TailConfig", "LegsConfig", "ImuMountConfig", "LandingConfig",
    "LpmsConfig", "AkConfig", "AkMotorConfig", "MitRanges", "DifferentialConfig", "VescConfig",
    "CanConfig", "LoopsConfig", "DetectorConfig", "PhasesConfig", "TimeoutsConfig", "PathsConfig",
    "LinkConfig", "OnboardConfig",
]

CONFIG_DIR_ENV = "TAILRIGHT_CONFIG_DIR"
_REPO_CONFIG_DIR = Path(__file__).resolve().parents[2] / "firmware_cfg"


def config_dir() -> Path:
    """The config directory: $TAILRIGHT_CONFIG_DIR if set (an installed robot), else the repo's."""
    env = os.environ.get(CONFIG_DIR_ENV)
    return Path(env) if env else _REPO_CONFIG_DIR


#: Value at import time; the loaders call `config_dir()` so a later env change is honoured.
DEFAULT_CONFIG_DIR: Path = config_dir()

# --------------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------------

_NO_VALUE = object()
_repr = reprlib.Repr()
_repr.maxstring, _repr.maxother, _repr.maxlist, _repr.maxdict, _repr.maxlevel = 60, 60, 8, 6, 3


class ConfigError(ValueError):
    """A bad configuration: `str()` is one line "file[:line]: key = value: problem (allowed ...)".

    The parts are kept as attributes (file, line, key, value, problem) so callers and tests can
    tell which setting was wrong without parsing the text.
    """

    def __init__(self, problem: str, *, key: str = "", value: Any = _NO_VALUE,
                 file: str | PurePath | None = None, line: int | None = None) -> None:
        self.problem, self.key, self.value, self.file, self.line = problem, key, value, file, line
        super().__init__(self._text())

    def _text(self) -> str:
        where = "" if self.file is None else str(self.file)
        if where and self.line is not None:
            where += f":{self.line}"
        what = self.key
        if self.value is not _NO_VALUE:
            what = f"{what} = {_repr.repr(self.value)}" if what else _repr.repr(self.value)
        return ": ".join(part for part in (where, what, self.problem) if part)

    def _copy(self, **changes: Any) -> ConfigError:
        parts = dict(key=self.key, value=self.value, file=self.file, line=self.line) | changes
        return ConfigError(self.problem, **parts)

    def under(self, prefix: str) -> ConfigError:
        """The same error seen from the enclosing mapping (key `mass` -> `tail.mass`)."""
        if not self.key:
            return self._copy(key=prefix)
        sep = "" if self.key.startswith("[") else "."
        return self._copy(key=f"{prefix}{sep}{self.key}")

    def in_file(self, file: str | PurePath) -> ConfigError:
        return self._copy(file=file)


# --------------------------------------------------------------------------------------------
# Declarative field specs and the one generic validator
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Spec:
    """What a field allows beyond its type; applied to every number or string inside a list."""

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    choices: tuple[Any, ...] | None = None
    unique: bool = False
    nonempty: bool = False

    def describe(self) -> str:
        parts = [f"{op} {bound:g}" for op, bound in
                 ((">", self.gt), (">=", self.ge), ("<", self.lt), ("<=", self.le)) if bound is not None]
        if self.choices is not None:
            parts.append("one of " + ", ".join(str(c) for c in self.choices))
        if self.unique:
            parts.append("no repeats")
        if self.nonempty:
            parts.append("not empty")
        return " and ".join(parts)

    def violates(self, leaf: Any) -> bool:
        """True if one scalar breaks a bound or the allowed set (strings are only set-checked)."""
        if self.choices is not None and leaf not in self.choices:
            return True
        if not isinstance(leaf, (int, float)):
            return False
        return ((self.gt is not None and not leaf > self.gt) or (self.ge is not None and not leaf >= self.ge)
                or (self.lt is not None and not leaf < self.lt) or (self.le is not None and not leaf <= self.le))

    def check(self, value: Any) -> None:
        allowed = f"(allowed: {self.describe()})"
        if self.nonempty and isinstance(value, (str, tuple)) and len(value) == 0:
            raise ConfigError(f"must not be empty {allowed}", value=value)
        if self.unique and isinstance(value, tuple) and len(set(value)) != len(value):
            raise ConfigError(f"has repeated items {allowed}", value=value)
        for index, leaf in _leaves(value):
            if self.violates(leaf):
                kind = "not allowed" if self.choices is not None else "out of range"
                raise ConfigError(f"{kind} {allowed}", key=index, value=leaf)


def spec(default: Any = MISSING, **rules: Any) -> Any:
    """Declare a field's rules: `mass: float = spec(gt=0)`."""
    return field(default=default, metadata={"spec": Spec(**rules)})


def _leaves(value: Any, index: str = "") -> Iterator[tuple[str, Any]]:
    if isinstance(value, tuple):
        for i, item in enumerate(value):
            yield from _leaves(item, f"{index}[{i}]")
    elif not is_dataclass(value) and value is not None:
        yield index, value


class _Section:
    """Base of every config dataclass: coerce and validate each field, then the invariants."""

    def __post_init__(self) -> None:
        hints = _type_hints(type(self))
        for f in fields(self):  # type: ignore[arg-type]
            try:
                value = _coerce(hints[f.name], getattr(self, f.name))
                if "spec" in f.metadata:
                    f.metadata["spec"].check(value)
            except ConfigError as err:
                raise err.under(f.name) from None
            object.__setattr__(self, f.name, value)
        for key, value, problem in self._invariants():
            raise ConfigError(problem, key=key, value=value)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        """Cross-field rules: yield (key relative to this mapping, value, what is wrong)."""
        return iter(())


_type_hints = functools.cache(get_type_hints)  # annotations are strings (future import)


def _wrong_type(raw: Any, expected: str) -> ConfigError:
    return ConfigError(f"wrong type {type(raw).__name__}, expected {expected}", value=raw)


def _to_float(raw: Any) -> float:
    # bool is an int in Python, but `mass: true` is a typo, not 1 kg.
    if isinstance(raw, bool) or not isinstance(raw, numbers.Real):
        raise _wrong_type(raw, "a number")
    try:
        value = float(raw)
    except OverflowError:
        raise ConfigError("too large for a float (allowed: a finite number)", value=raw) from None
    if not math.isfinite(value):
        raise ConfigError("not finite (allowed: a finite number)", value=raw)
    return value


def _to_int(raw: Any) -> int:
    if isinstance(raw, bool) or not isinstance(raw, numbers.Integral):
        raise _wrong_type(raw, "an integer")
    return int(raw)


def _to_bool(raw: Any) -> bool:
    if not isinstance(raw, bool):
        raise _wrong_type(raw, "true or false")
    return raw


def _to_str(raw: Any) -> str:
    if not isinstance(raw, str):
        raise _wrong_type(raw, "a string")
    return raw


def _to_path(raw: Any) -> Path:
    if isinstance(raw, PurePath):
        return Path(raw)
    if not isinstance(raw, str):
        raise _wrong_type(raw, "a path string")
    if not raw:
        raise ConfigError("empty path (allowed: a file or directory path)", value=raw)
    return Path(raw)


_SCALARS = {float: _to_float, int: _to_int, bool: _to_bool, str: _to_str, Path: _to_path}


def _coerce(tp: Any, raw: Any) -> Any:
    """Turn a YAML value into the annotated type: lists -> tuples, mappings -> sections."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):  # only `X | None` is used
        (inner,) = [a for a in get_args(tp) if a is not type(None)]
        return None if raw is None else _coerce(inner, raw)
    if origin is tuple:
        return _coerce_tuple(get_args(tp), raw)
    if is_dataclass(tp):
        return _coerce_section(tp, raw)
    return _SCALARS[tp](raw)


def _coerce_tuple(args: tuple[Any, ...], raw: Any) -> tuple[Any, ...]:
    variable = len(args) == 2 and args[1] is Ellipsis
    if not isinstance(raw, (list, tuple)):
        raise _wrong_type(raw, "a list" if variable else f"a list of {len(args)} items")
    if not variable and len(raw) != len(args):
        raise ConfigError(f"has {len(raw)} items (allowed: exactly {len(args)})", value=raw)
    item_types = [args[0]] * len(raw) if variable else list(args)
    out = []
    for i, (item_type, item) in enumerate(zip(item_types, raw)):
        try:
            out.append(_coerce(item_type, item))
        except ConfigError as err:
            raise err.under(f"[{i}]") from None
    return tuple(out)


def _coerce_section(cls: type, raw: Any) -> Any:
    if isinstance(raw, cls):
        return raw
    names = [f.name for f in fields(cls)]
    if not isinstance(raw, Mapping):
        raise _wrong_type(raw, f"a mapping with keys {', '.join(names)}")
    for key in raw:
        if not isinstance(key, str):
            raise ConfigError(f"key is not a string (allowed: {', '.join(names)})", key=repr(key))
        if key not in names:
            close = difflib.get_close_matches(key, names, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            shown = key if key.isprintable() and key.strip() == key and key else repr(key)  # keep one line
            raise ConfigError(f"unknown key{hint} (allowed: {', '.join(names)})", key=shown)
    for f in fields(cls):
        if f.name not in raw and f.default is MISSING:
            rules = f.metadata.get("spec")
            allowed = f", allowed: {rules.describe()}" if rules and rules.describe() else ""
            raise ConfigError(f"missing key (required{allowed})", key=f.name)
    return cls(**raw)


def _plain(value: Any) -> Any:
    if is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, PurePath):
        return str(value)
    return value


def config_hash(section: Any) -> str:
    """sha256 hex of the canonical JSON of a config's values (not of its file's text).

    Key order, comments and number spelling in the YAML do not change it; any value does.
    """
    text = json.dumps(_plain(section), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


# --------------------------------------------------------------------------------------------
# Shared invariant helpers
# --------------------------------------------------------------------------------------------

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


def _increasing(key: str, pair: tuple[float, float]) -> Iterator[tuple[str, Any, str]]:
    if not pair[0] < pair[1]:
        yield key, pair, "upside down (allowed: [min, max] with min < max)"


def _contains_zero(key: str, pair: tuple[float, float]) -> Iterator[tuple[str, Any, str]]:
    if not pair[0] <= 0.0 <= pair[1]:
        yield key, pair, "must contain 0 (the zero posture; tail pointing backward)"


def _triangle(key: str, diag: tuple[float, ...]) -> Iterator[tuple[str, Any, str]]:
    # Principal inertias of a real body satisfy Ix <= Iy + Iz (and cyclic); a typo usually breaks it.
    small, mid, large = sorted(diag)
    if large > (small + mid) * (1 + 1e-9):
        yield key, diag, "not a physical inertia (allowed: each principal value <= sum of the other two)"


# --------------------------------------------------------------------------------------------
# Robot (robots/*.yaml)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BodyConfig(_Section):
    """The body without the tail: one rigid body in flight (kind a1 adds legs for landing)."""

    kind: str = spec(choices=("a1", "cuboid"))
    mass: float = spec(gt=0)
    inertia_diag: Vec3 = spec(gt=0)
    box_size: Vec3 = spec(gt=0)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        yield from _triangle("inertia_diag", self.inertia_diag)


@dataclass(frozen=True)
class TailConfig(_Section):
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
        yield from _triangle("link_inertia_diag", self.link_inertia_diag)
        yield from _increasing("length_range", self.length_range)
        for key in ("pitch_range_deg", "yaw_range_deg"):
            yield from _increasing(key, getattr(self, key))
            yield from _contains_zero(key, getattr(self, key))
        if self.landing_length < self.length_range[0]:
            yield ("landing_length_fraction", self.landing_length_fraction,
                   f"gives {self.landing_length:g} m, shorter than length_range min {self.length_range[0]:g} m")


@dataclass(frozen=True)
class LegsConfig(_Section):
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
            yield from _increasing(key, pair)
        for i, diag in enumerate(self.link_inertia_diag):
            yield from _triangle(f"link_inertia_diag[{i}]", diag)
        for key in ("flight_posture", "landing_posture"):
            for i, (angle, (lo, hi)) in enumerate(zip(getattr(self, key), ranges)):
                if not lo <= angle <= hi:
                    yield f"{key}[{i}]", angle, f"outside its joint range [{lo:g}, {hi:g}]"


@dataclass(frozen=True)
class ImuMountConfig(_Section):
    """Where the IMU sits on the body (the estimator rotates its readings into the body frame)."""

    mount_position: Vec3 = spec()
    mount_rpy_deg: Vec3 = spec(ge=-180, le=180)


@dataclass(frozen=True)
class LandingConfig(_Section):
    """Cushion the legless test platform lands on (simulation contact model)."""

    cushion_stiffness: float = spec(gt=0)
    cushion_damping: float = spec(ge=0)


@dataclass(frozen=True)
class RobotConfig(_Section):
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


# --------------------------------------------------------------------------------------------
# Devices (devices/*.yaml)
# --------------------------------------------------------------------------------------------

#: LPMS-BE1 SET_IMU_TRANSMIT_DATA fields (protocols.md 1.5): name -> (bit, number of values).
LPMS_OUTPUT_FIELDS: dict[str, tuple[int, int]] = {
    "acc_raw": (0, 3), "acc_calibrated": (1, 3), "gyro_raw": (3, 3),
    "gyro_bias_calibrated": (5, 3), "gyro_align_calibrated": (7, 3), "angular_velocity": (10, 3),
    "quaternion": (11, 4), "euler": (12, 3), "linear_acc": (13, 3), "temperature": (16, 1),
}
LPMS_BAUDS = (115200, 230400, 256000, 460800, 921600)
LPMS_STREAM_RATES = (5, 10, 50, 100, 250, 500)
_LPMS_FRAME_OVERHEAD = 11 + 4  # header, LRC, CR LF + the always-32-bit timestamp (protocols.md 1.6)


@dataclass(frozen=True)
class LpmsConfig(_Section):
    """LPMS-BE1 settings the driver writes to the sensor and the decoder must know."""

    port: str = spec(nonempty=True)
    baud: int = spec(choices=LPMS_BAUDS)
    sensor_id: int = spec(ge=0, le=0xFFFF)
    stream_rate_hz: int = spec(choices=LPMS_STREAM_RATES)
    output_fields: tuple[str, ...] = spec(choices=tuple(LPMS_OUTPUT_FIELDS), unique=True, nonempty=True)
    precision: str = spec(choices=("float32", "fixed16"))
    units: str = spec(choices=("rad", "deg"))
    baud_encoding: str = spec(choices=("auto", "literal", "index"))
    startup_timeout_s: float = spec(gt=0)
    rate_tolerance: float = spec(gt=0, lt=1)
    mount_rpy_deg: Vec3 = spec(ge=-180, le=180)

    @property
    def output_mask(self) -> int:
        """The SET_IMU_TRANSMIT_DATA bitmask for output_fields."""
        return sum(1 << LPMS_OUTPUT_FIELDS[name][0] for name in self.output_fields)

    @property
    def frame_bytes(self) -> int:
        """Bytes of one streamed data frame on the wire."""
        per_value = 4 if self.precision == "float32" else 2
        return _LPMS_FRAME_OVERHEAD + per_value * sum(LPMS_OUTPUT_FIELDS[n][1] for n in self.output_fields)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        needed = self.frame_bytes * 10 * self.stream_rate_hz  # 8N1: 10 bits per byte
        if needed > self.baud:
            yield ("stream_rate_hz", self.stream_rate_hz,
                   f"needs {needed} bit/s for {self.frame_bytes}-byte frames, above baud {self.baud} "
                   f"(allowed: a higher baud, fewer output_fields, fixed16 or a lower rate)")


@dataclass(frozen=True)
class MitRanges(_Section):
    """MIT-mode encoding ranges: must equal the motor FIRMWARE's constants (protocols.md 2.5)."""

    p_max: float = spec(gt=0)
    v_max: float = spec(gt=0)
    t_max: float = spec(gt=0)
    kp_max: float = spec(gt=0)
    kd_max: float = spec(gt=0)


@dataclass(frozen=True)
class AkMotorConfig(_Section):
    """One AK60-6 on the bus: id, sign and zero of its output shaft."""

    name: str = spec(nonempty=True)
    can_id: int = spec(ge=1, le=0x7FF)  # 11-bit standard id; 0 is the master id replies come from
    direction: int = spec(choices=(1, -1))
    zero_offset: float = spec()


@dataclass(frozen=True)
class AkConfig(_Section):
    """The two tail motors behind the differential, and the limits the daemon enforces."""

    bus: str = spec(nonempty=True)
    mit_ranges: MitRanges = spec()
    motors: tuple[AkMotorConfig, AkMotorConfig] = spec()  # the differential's motor a, motor b
    torque_limit: float = spec(gt=0)
    velocity_limit: float = spec(gt=0)
    temperature_offset_c: float = spec()
    temperature_limit_c: float = spec(gt=0)
    reply_timeout_s: float = spec(gt=0)
    zero_settle_s: float = spec(ge=0)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        for key in ("can_id", "name"):
            seen = [getattr(m, key) for m in self.motors]
            if len(set(seen)) != len(seen):
                yield f"motors[1].{key}", seen[1], f"used twice (allowed: a different {key} per motor)"
        r = self.mit_ranges
        if self.torque_limit > r.t_max:
            yield "torque_limit", self.torque_limit, f"above the firmware range mit_ranges.t_max = {r.t_max:g}"
        if self.velocity_limit > r.v_max:
            yield "velocity_limit", self.velocity_limit, f"above the firmware range mit_ranges.v_max = {r.v_max:g}"
        for i, m in enumerate(self.motors):
            if abs(m.zero_offset) >= r.p_max:
                yield f"motors[{i}].zero_offset", m.zero_offset, f"outside mit_ranges.p_max = ±{r.p_max:g}"


@dataclass(frozen=True)
class DifferentialConfig(_Section):
    """Bevel differential: how the two motor angles combine into tail pitch and yaw."""

    motor_to_joint: tuple[Vec2, Vec2] = spec()

    @property
    def matrix(self) -> np.ndarray:
        """motor_to_joint as a 2x2 array: (pitch, yaw) = matrix @ (a, b); motor torques = matrix.T @ joint torques."""
        return np.array(self.motor_to_joint, dtype=float)

    @property
    def inverse(self) -> np.ndarray:
        """joint_to_motor, the 2x2 inverse: motor angles (a, b) = inverse @ (pitch, yaw)."""
        return np.linalg.inv(self.matrix)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        m = self.matrix
        det = float(np.linalg.det(m))
        if abs(det) <= 1e-9 * max(float(np.abs(m).max()) ** 2, 1e-300):
            yield "motor_to_joint", self.motor_to_joint, f"singular (det = {det:g}; allowed: an invertible matrix)"


VESC_CAN_BITRATES = (10_000, 20_000, 50_000, 75_000, 100_000, 125_000, 250_000, 500_000, 1_000_000)


@dataclass(frozen=True)
class VescConfig(_Section):
    """VESC telescoping drive: transport, ids, the length scale and the stall detector."""

    transport: str = spec(choices=("can", "uart"))
    can_id: int = spec(ge=0, le=254)  # 255 is the broadcast id
    host_can_id: int = spec(ge=0, le=254)
    can_bitrate: int = spec(choices=VESC_CAN_BITRATES)
    uart_port: str = spec(nonempty=True)
    uart_baud: int = spec(gt=0)
    motor_poles: int = spec(ge=2)
    worm_ratio: float = spec(gt=0)
    length_per_output_turn: float = spec(gt=0)
    length_source: str = spec(choices=("tachometer", "encoder"))
    extend_positive: bool = spec()
    current_limit: float = spec(gt=0)
    erpm_limit: float = spec(gt=0)
    command_timeout_s: float = spec(gt=0)
    keepalive_period_s: float = spec(gt=0)
    length_kp: float = spec(gt=0)
    length_tolerance: float = spec(gt=0)
    stall_current_fraction: float = spec(gt=0, le=1)
    stall_time_s: float = spec(gt=0)
    stall_min_speed: float = spec(ge=0)
    homing_speed: float = spec(gt=0)
    homing_timeout_s: float = spec(gt=0)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        if self.homing_speed <= self.stall_min_speed:
            yield ("homing_speed", self.homing_speed,
                   f"not above stall_min_speed = {self.stall_min_speed:g} m/s (homing would count as a stall while moving)")
        if self.host_can_id == self.can_id:
            yield "host_can_id", self.host_can_id, "equals can_id (allowed: any other id 0..254)"
        if self.motor_poles % 2:
            yield "motor_poles", self.motor_poles, "odd (allowed: an even number of magnet poles)"
        if self.keepalive_period_s >= self.command_timeout_s:
            yield ("keepalive_period_s", self.keepalive_period_s,
                   f"not below command_timeout_s = {self.command_timeout_s:g} (the VESC would time out between keep-alives)")


# --------------------------------------------------------------------------------------------
# Daemon (onboard.yaml)
# --------------------------------------------------------------------------------------------

CAN_BITRATES = (10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)
AK_CAN_BITRATE = 1_000_000  # AK60-6 MIT mode runs at 1 Mbit/s (protocols.md 2.1)


@dataclass(frozen=True)
class CanConfig(_Section):
    """The one CAN bus the AK motors (standard ids) and the VESC (extended ids) share."""

    interface: str = spec(choices=("socketcan", "slcan", "virtual", "serial"))
    channel: str = spec(nonempty=True)
    bitrate: int = spec(choices=CAN_BITRATES)


@dataclass(frozen=True)
class LoopsConfig(_Section):
    """Fixed-rate loop rates of tailrightd (control is paced by the IMU stream)."""

    control_hz: float = spec(gt=0)
    telemetry_hz: float = spec(gt=0)
    health_hz: float = spec(gt=0)
    deadline_slack: float = spec(gt=0, le=1)


@dataclass(frozen=True)
class DetectorConfig(_Section):
    """Release (free fall: |a| well below 1 g) and touch-down (spike above 1 g) detection."""

    release_accel_g: float = spec(gt=0, lt=1)
    release_samples: int = spec(ge=1)
    touchdown_accel_g: float = spec(gt=1)
    touchdown_samples: int = spec(ge=1)
    touchdown_min_flight_s: float = spec(ge=0)


@dataclass(frozen=True)
class PhasesConfig(_Section):
    """Phase machine timing: when to retract, how long to stand, damping while idle."""

    retract_tolerance_deg: float = spec(gt=0, le=180)
    retract_lead_s: float = spec(ge=0)
    stance_time_s: float = spec(ge=0)
    idle_damping: float = spec(ge=0)
    prepare_speed_dps: float = spec(gt=0, le=360)


@dataclass(frozen=True)
class TimeoutsConfig(_Section):
    """How long a device may stay silent before the daemon faults."""

    imu_silence_s: float = spec(gt=0)
    motor_reply_s: float = spec(gt=0)
    vesc_reply_s: float = spec(gt=0)


@dataclass(frozen=True)
class PathsConfig(_Section):
    """Daemon data locations, kept as written (absolute on the robot), not resolved."""

    library: Path = spec()
    library_dir: Path = spec()
    log_dir: Path = spec()
    param_file: Path = spec()


@dataclass(frozen=True)
class LinkConfig(_Section):
    """MAVLink link to the ground station (telemetry, FTP plan upload, optional signing)."""

    url: str = spec(nonempty=True)  # a pymavlink connection string, e.g. udpout:host:port
    system_id: int = spec(ge=1, le=255)
    component_id: int = spec(ge=1, le=255)
    telemetry_hz: float = spec(gt=0)
    key_file: str = spec()  # "" = unsigned link


@dataclass(frozen=True)
class _DeviceFiles(_Section):
    imu: str = spec(nonempty=True)
    tail_motors: str = spec(nonempty=True)
    differential: str = spec(nonempty=True)
    vesc: str = spec(nonempty=True)


@dataclass(frozen=True)
class _OnboardFile(_Section):
    """onboard.yaml as written: the robot and the devices are file references."""

    robot: str = spec(nonempty=True)
    devices: _DeviceFiles = spec()
    can: CanConfig = spec()
    loops: LoopsConfig = spec()
    detector: DetectorConfig = spec()
    phases: PhasesConfig = spec()
    timeouts: TimeoutsConfig = spec()
    paths: PathsConfig = spec()
    link: LinkConfig = spec()


_GYRO_FIELDS = ("gyro_raw", "gyro_bias_calibrated", "gyro_align_calibrated", "angular_velocity")


@dataclass(frozen=True)
class OnboardConfig(_Section):
    """Everything tailrightd needs, with the referenced robot and device files loaded."""

    robot: RobotConfig
    imu: LpmsConfig
    tail_motors: AkConfig
    differential: DifferentialConfig
    vesc: VescConfig
    can: CanConfig
    loops: LoopsConfig
    detector: DetectorConfig
    phases: PhasesConfig
    timeouts: TimeoutsConfig
    paths: PathsConfig
    link: LinkConfig
    source: Path

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        yield from self._rate_invariants()
        yield from self._bus_invariants()
        yield from self._imu_invariants()
        yield from self._tail_invariants()

    def _rate_invariants(self) -> Iterator[tuple[str, Any, str]]:
        control, stream = self.loops.control_hz, self.imu.stream_rate_hz
        if control > stream:
            yield ("loops.control_hz", control,
                   f"above the IMU stream rate imu.stream_rate_hz = {stream} that paces the control loop")
        for key, rate in (("loops.telemetry_hz", self.loops.telemetry_hz), ("loops.health_hz", self.loops.health_hz),
                          ("link.telemetry_hz", self.link.telemetry_hz)):
            if rate > control:
                yield key, rate, f"above loops.control_hz = {control:g} (allowed: <= the control rate)"
        if self.timeouts.imu_silence_s < 1.0 / stream:
            yield ("timeouts.imu_silence_s", self.timeouts.imu_silence_s,
                   f"shorter than one IMU period 1/{stream} s (every sample gap would count as silence)")

    def _bus_invariants(self) -> Iterator[tuple[str, Any, str]]:
        if self.can.bitrate != AK_CAN_BITRATE:
            yield "can.bitrate", self.can.bitrate, f"the AK60-6 tail motors need {AK_CAN_BITRATE}"
        if self.vesc.transport == "can" and self.vesc.can_bitrate != self.can.bitrate:
            yield ("vesc.can_bitrate", self.vesc.can_bitrate,
                   f"differs from can.bitrate = {self.can.bitrate} of the shared bus (set it in VESC Tool)")

    def _imu_invariants(self) -> Iterator[tuple[str, Any, str]]:
        if self.imu.units != "rad":
            yield "imu.units", self.imu.units, "the daemon needs rad (allowed: rad)"
        fields_ = set(self.imu.output_fields)
        for need, options in (("an orientation", ("quaternion",)), ("an angular rate", _GYRO_FIELDS),
                              ("a gravity-including acceleration", ("acc_calibrated", "acc_raw"))):
            if not fields_ & set(options):
                yield ("imu.output_fields", self.imu.output_fields,
                       f"lacks {need} for the daemon (allowed: include one of {', '.join(options)})")
        if self.imu.mount_rpy_deg != self.robot.imu.mount_rpy_deg:
            yield ("imu.mount_rpy_deg", self.imu.mount_rpy_deg,
                   f"differs from the robot's imu.mount_rpy_deg = {list(self.robot.imu.mount_rpy_deg)}")

    def _tail_invariants(self) -> Iterator[tuple[str, Any, str]]:
        tail, ak, diff = self.robot.tail, self.tail_motors, self.differential
        motor_torque = np.abs(diff.matrix.T) @ np.array(tail.torque_limit)
        if motor_torque.max() > ak.torque_limit * (1 + 1e-9):
            yield ("robot.tail.torque_limit", tail.torque_limit,
                   f"needs {motor_torque.max():g} N m per motor through the differential, "
                   f"above tail_motors.torque_limit = {ak.torque_limit:g}")
        joint_max = np.array([max(map(abs, tail.pitch_range)), max(map(abs, tail.yaw_range))])
        offsets = np.array([abs(m.zero_offset) for m in ak.motors])
        motor_angle = np.abs(diff.inverse) @ joint_max + offsets
        if motor_angle.max() >= ak.mit_ranges.p_max:
            yield ("robot.tail.pitch_range_deg", tail.pitch_range_deg,
                   f"with yaw_range_deg needs motor angles up to {motor_angle.max():.3g} rad, beyond "
                   f"tail_motors.mit_ranges.p_max = {ak.mit_ranges.p_max:g} (the position field would wrap)")


# --------------------------------------------------------------------------------------------
# YAML reading and the public loaders
# --------------------------------------------------------------------------------------------

class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate keys (a silent override otherwise) and reads 1e-3 as a float."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
                seen.add(key)
            except TypeError:  # unhashable key: the base class reports it
                continue
            if duplicate:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping", node.start_mark, f"duplicate key {key!r}", key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


# PyYAML follows YAML 1.1, where "1e-3" (no dot) is a string; people write timeouts that way.
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _read_yaml(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"cannot read ({err})", file=path) from None
    try:
        data = yaml.load(text, Loader=_StrictLoader)  # noqa: S506 -- a SafeLoader subclass
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        raise ConfigError(f"YAML syntax error: {err.problem or err.context}",
                          file=path, line=None if mark is None else mark.line + 1) from None
    except (yaml.YAMLError, ValueError, RecursionError) as err:  # e.g. an impossible date
        raise ConfigError(f"YAML error: {err}", file=path) from None
    if data is None:
        raise ConfigError("empty file (allowed: a YAML mapping)", file=path)
    return data


def _load_file(cls: type, path: Path) -> Any:
    try:
        return _coerce_section(cls, _read_yaml(path))
    except ConfigError as err:
        raise err if err.file is not None else err.in_file(path) from None


def load_robot(name_or_path: str | os.PathLike[str]) -> RobotConfig:
    """Load a robot by name ("a1_tail" -> <config dir>/robots/a1_tail.yaml) or by path."""
    path = Path(name_or_path)
    if isinstance(name_or_path, str) and path.suffix not in (".yaml", ".yml") and len(path.parts) == 1:
        robots = config_dir() / "robots"
        path = robots / f"{name_or_path}.yaml"
        if not path.is_file():
            known = sorted(p.stem for p in robots.glob("*.yaml"))
            raise ConfigError(f"unknown robot (allowed: {', '.join(known)} in {robots})", value=name_or_path)
    return _load_file(RobotConfig, path)


DEVICE_KINDS: dict[str, type] = {
    "imu": LpmsConfig, "tail_motors": AkConfig, "differential": DifferentialConfig, "vesc": VescConfig,
}


def load_device(kind: str, path: str | os.PathLike[str]) -> Any:
    """Load one device file: kind "imu" | "tail_motors" | "differential" | "vesc"."""
    if kind not in DEVICE_KINDS:
        raise ConfigError(f"unknown device kind (allowed: {', '.join(DEVICE_KINDS)})", value=kind)
    return _load_file(DEVICE_KINDS[kind], Path(path))


def load_onboard(path: str | os.PathLike[str] | None = None) -> OnboardConfig:
    """Load onboard.yaml and the robot and device files it references (relative to itself)."""
    path = Path(path) if path is not None else config_dir() / "onboard.yaml"
    refs: _OnboardFile = _load_file(_OnboardFile, path)
    written = {"robot": refs.robot} | {kind: getattr(refs.devices, kind) for kind in DEVICE_KINDS}
    files = {kind: path.parent / ref for kind, ref in written.items()}  # absolute refs stay absolute
    for kind, file in files.items():
        if not file.is_file():
            key = "robot" if kind == "robot" else f"devices.{kind}"
            raise ConfigError(f"referenced file {file} does not exist", key=key, value=written[kind], file=path)
    parts = {"robot": load_robot(files["robot"])} | {kind: load_device(kind, files[kind]) for kind in DEVICE_KINDS}
    sections = {f.name: getattr(refs, f.name) for f in fields(refs) if f.name not in ("robot", "devices")}
    try:  # only the cross-file invariants can fail here
        return OnboardConfig(**parts, **sections, source=path.absolute())
    except ConfigError as err:
        raise _blame(err, files, path) from None


def _blame(err: ConfigError, files: dict[str, Path], onboard_path: Path) -> ConfigError:
    """Attribute a cross-file error to the file that holds the offending key."""
    root, _, rest = err.key.partition(".")
    if root in files and rest:
        return err._copy(key=rest, file=files[root])
    return err.in_file(onboard_path)


def with_overrides(cfg: Any, overrides: Mapping[str, Any]) -> Any:
    """Return `cfg` with dotted keys replaced and revalidated: `with_overrides(robot, {"tail.mass": 1.75})`.

    For planning grids over scaled parameters; a bad key or value raises ConfigError like a file would.
    """
    for dotted, value in overrides.items():
        cfg = _replace_path(cfg, dotted.split("."), value)
    return cfg


def _replace_path(section: Any, parts: list[str], value: Any) -> Any:
    head, rest = parts[0], parts[1:]
    names = [f.name for f in fields(section)]
    if head not in names:
        close = difflib.get_close_matches(head, names, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"unknown key{hint} (allowed: {', '.join(names)})", key=head)
    if rest:
        child = getattr(section, head)
        if not is_dataclass(child):
            raise ConfigError("not a mapping, cannot go deeper", key=head, value=child)
        try:
            value = _replace_path(child, rest, value)
        except ConfigError as err:
            raise err.under(head) from None
    return dataclasses.replace(section, **{head: value})
