"""The `.tlib` plan-library file: trajectory plans made on the host, flown by the daemon.

The format is defined here, on the side that must trust it. A file is

    offset 0   magic      b"TLIB"
    offset 4   version    u16 little-endian (FORMAT_VERSION; loaders accept SUPPORTED_VERSIONS)
    offset 6   reserved   u16, must be 0
    offset 8   header_len u32 little-endian
    offset 12  header     UTF-8 JSON object, header_len bytes
               padding    zero bytes up to the next multiple of 8 (so arrays are 8-aligned)
               payload    raw little-endian float64 arrays, header["payload_bytes"] bytes
    last 32    SHA-256 of every byte before it

The header describes the robot (name and RobotConfig.hash()), creation time, tool version, free
`meta`, and per plan its scalars and, per array, dtype "<f8", shape, offset and byte length
into the payload. Arrays are laid out back to back in plan order and ARRAY_ORDER, so a header
cannot describe overlapping, gapped or out-of-bounds arrays without being refused.

Loading refuses anything it cannot vouch for with a LibraryError that names the plan, the field,
the value and what is allowed: a plan the daemon flies must fit this robot's limits.
No pickle and no object arrays: loading is one read, one hash, and np.frombuffer views.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
import struct
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from onboard.common.atomic_file import write_atomic

if TYPE_CHECKING:
    from onboard.config import RobotConfig

MAGIC = b"TLIB"
FORMAT_VERSION = 1
SUPPORTED_VERSIONS = frozenset({1})
PREAMBLE = struct.Struct("<4sHHI")
DIGEST_BYTES = 32
MAX_FILE_BYTES = 512 * 1024 * 1024  # a Pi 3B+ has 1 GB of RAM: refuse before reading more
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

ARRAY_ORDER = ("t", "xs", "us", "K", "length")

# State layout (host_tools.model's): p(3), quat xyzw(4), q_t, dp(3), omega(3), dq_t.
QUAT_SLICE = slice(3, 7)
PITCH_INDEX = 7
YAW_INDEX = 8
LENGTH_INDEX = 9  # 3-DoF only


class LibraryError(ValueError):
    """A plan library that must not be flown; the message says what is wrong and what is allowed."""


@dataclass(frozen=True)
class TailDims:
    nx: int
    ndx: int
    nu: int


TAIL_DIMS = {"2dof": TailDims(nx=17, ndx=16, nu=2), "3dof": TailDims(nx=19, ndx=18, nu=3)}


@dataclass(frozen=True)
class Plan:
    """One optimised flight: reference states, feed-forward inputs and feedback gains."""

    name: str
    tail: str
    init_quat: np.ndarray
    height: float
    t: np.ndarray
    xs: np.ndarray
    us: np.ndarray
    K: np.ndarray
    length: np.ndarray
    retract_start: float
    touchdown_time: float
    figures: dict[str, float] = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return int(np.shape(self.us)[0])

    def __eq__(self, other: object) -> bool:
        # Arrays compare exactly, element by element: what a round trip must preserve.
        if not isinstance(other, Plan):
            return NotImplemented
        arrays = ("init_quat", "t", "xs", "us", "K", "length")
        scalars = ("name", "tail", "height", "retract_start", "touchdown_time", "figures")
        return all(getattr(self, s) == getattr(other, s) for s in scalars) and all(
            np.array_equal(getattr(self, a), getattr(other, a)) for a in arrays
        )


@dataclass(frozen=True)
class Library:
    """Plans for one robot, as written by the host and validated on load."""

    plans: tuple[Plan, ...]
    robot_name: str
    robot_hash: str
    created_utc: str
    tool_version: str
    meta: dict[str, Any] = field(default_factory=dict)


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


# ---------------------------------------------------------------------------------------------
# Encoding


def encode_library(library: Library, *, robot: RobotConfig | None = None, limits: Limits | None = None) -> bytes:
    """The file bytes of `library`; refuses (LibraryError) what a loader would refuse."""
    limits = _resolve_limits(robot, limits)
    _check_library_fields(library, robot)
    for i, plan in enumerate(library.plans):
        check_plan(plan, limits, where=f"plan {i} {plan.name!r}")
    chunks: list[bytes] = []
    offset = 0
    plan_headers = []
    for plan in library.plans:
        arrays = {}
        for key in ARRAY_ORDER:
            raw = np.ascontiguousarray(getattr(plan, key), dtype="<f8")
            arrays[key] = {"dtype": "<f8", "shape": list(raw.shape), "offset": offset, "nbytes": raw.nbytes}
            chunks.append(raw.tobytes())
            offset += raw.nbytes
        plan_headers.append(_plan_header(plan, arrays))
    header = {
        "format": "tailright-plan-library",
        "robot": {"name": library.robot_name, "hash": library.robot_hash},
        "created_utc": library.created_utc,
        "tool_version": library.tool_version,
        "meta": library.meta,
        "payload_bytes": offset,
        "plans": plan_headers,
    }
    try:
        header_bytes = json.dumps(header, ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode()
    except (TypeError, ValueError) as exc:
        raise LibraryError(f"library header cannot be written as strict JSON: {exc}") from exc
    body = PREAMBLE.pack(MAGIC, FORMAT_VERSION, 0, len(header_bytes)) + header_bytes
    body += b"\0" * (-len(body) % 8) + b"".join(chunks)
    return body + hashlib.sha256(body).digest()


def _plan_header(plan: Plan, arrays: dict[str, Any]) -> dict[str, Any]:
    return {
        "name": plan.name,
        "tail": plan.tail,
        "init_quat": [float(v) for v in plan.init_quat],
        "height": float(plan.height),
        "retract_start": float(plan.retract_start),
        "touchdown_time": float(plan.touchdown_time),
        "figures": {str(k): float(v) for k, v in plan.figures.items()},
        "arrays": arrays,
    }


def write_library(path: str | os.PathLike[str], library: Library, *, robot: RobotConfig | None = None,
                  limits: Limits | None = None) -> None:
    """Write atomically: a reader (or a power cut) sees the old file or the new one, never half."""
    write_atomic(path, encode_library(library, robot=robot, limits=limits))


# ---------------------------------------------------------------------------------------------
# Decoding


def load_library(path: str | os.PathLike[str], robot: RobotConfig | None = None, *,
                 limits: Limits | None = None) -> Library:
    """Read and fully validate a library file; every failure is a LibraryError naming the file."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise LibraryError(f"{p}: file is {size} bytes, more than the {MAX_FILE_BYTES} allowed")
        data = p.read_bytes()
    except OSError as exc:
        raise LibraryError(f"{p}: cannot read plan library: {exc}") from exc
    try:
        return decode_library(data, robot=robot, limits=limits)
    except LibraryError as exc:
        raise LibraryError(f"{p}: {exc}") from exc


def decode_library(data: bytes, *, robot: RobotConfig | None = None, limits: Limits | None = None) -> Library:
    """Parse and validate file bytes. With `robot`, also check its hash and its limits."""
    data = bytes(data)
    limits = _resolve_limits(robot, limits)
    header_len = _check_preamble(data)
    _check_digest(data)
    header = _parse_header(data[PREAMBLE.size:PREAMBLE.size + header_len])
    payload_start = PREAMBLE.size + header_len
    payload_start += -payload_start % 8
    if any(data[PREAMBLE.size + header_len:payload_start]):
        raise LibraryError("padding between header and payload is not all zero bytes")
    payload_bytes = _get(header, "payload_bytes", int, "header")
    expected = payload_start + payload_bytes + DIGEST_BYTES
    if payload_bytes < 0 or expected != len(data):
        raise LibraryError(
            f"header says payload_bytes={payload_bytes}, so the file should be {expected} bytes, "
            f"but it is {len(data)} bytes"
        )
    library = _library_from_header(header, data, payload_start, payload_bytes)
    _check_library_fields(library, robot)
    for i, plan in enumerate(library.plans):
        check_plan(plan, limits, where=f"plan {i} {plan.name!r}")
    return library


def _resolve_limits(robot: RobotConfig | None, limits: Limits | None) -> Limits | None:
    if limits is not None or robot is None:
        return limits
    return Limits.from_robot(robot)


def _check_preamble(data: bytes) -> int:
    minimum = PREAMBLE.size + DIGEST_BYTES
    if len(data) < minimum:
        raise LibraryError(f"file is {len(data)} bytes, shorter than the {minimum}-byte minimum (truncated?)")
    magic, version, reserved, header_len = PREAMBLE.unpack_from(data)
    if magic != MAGIC:
        raise LibraryError(f"bad magic {magic!r}: not a plan library (expected {MAGIC!r})")
    if version not in SUPPORTED_VERSIONS:
        raise LibraryError(
            f"format version {version} is not supported (this loader reads {sorted(SUPPORTED_VERSIONS)})"
        )
    if reserved != 0:
        raise LibraryError(f"reserved preamble field is {reserved}, must be 0")
    if PREAMBLE.size + header_len + DIGEST_BYTES > len(data):
        raise LibraryError(f"header_len {header_len} runs past the end of the {len(data)}-byte file (truncated?)")
    return header_len


def _check_digest(data: bytes) -> None:
    stored = data[-DIGEST_BYTES:]
    actual = hashlib.sha256(memoryview(data)[:-DIGEST_BYTES]).digest()  # no 8 MB copy
    if stored != actual:
        raise LibraryError(
            f"SHA-256 mismatch: file is corrupted or truncated (stored {stored.hex()[:16]}..., "
            f"computed {actual.hex()[:16]}...)"
        )


def _reject_constant(name: str) -> Any:
    raise LibraryError(f"header JSON contains {name}; only finite numbers are allowed")


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise LibraryError(f"header JSON has duplicate key {key!r}")
        out[key] = value
    return out


def _parse_header(raw: bytes) -> dict[str, Any]:
    try:
        header = json.loads(raw.decode("utf-8"), parse_constant=_reject_constant,
                            object_pairs_hook=_no_duplicate_keys)
    except UnicodeDecodeError as exc:
        raise LibraryError(f"header is not UTF-8: {exc}") from exc
    except LibraryError:
        raise
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, or an integer too long to parse
        raise LibraryError(f"header is not valid JSON: {exc}") from exc
    if not isinstance(header, dict):
        raise LibraryError(f"header must be a JSON object, got {type(header).__name__}")
    if header.get("format") != "tailright-plan-library":
        raise LibraryError(f"header format is {header.get('format')!r}, expected 'tailright-plan-library'")
    return header


_TYPE_NAMES = {int: "an integer", float: "a number", str: "a string", dict: "an object", list: "a list"}


def _get(obj: dict[str, Any], key: str, kind: type, where: str) -> Any:
    """obj[key] checked to be of `kind` (JSON ints count as numbers; bools never do)."""
    if key not in obj:
        raise LibraryError(f"{where}: missing field {key!r}")
    value = obj[key]
    ok = isinstance(value, kind) and not isinstance(value, bool)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        ok, value = True, _to_float(value, key, where)
    if not ok:
        raise LibraryError(f"{where}: field {key!r} must be {_TYPE_NAMES[kind]}, got {value!r}")
    return value


def _to_float(value: int, key: str, where: str) -> float:
    try:
        return float(value)
    except OverflowError as exc:
        raise LibraryError(f"{where}: field {key!r} = {value} is too large for a float64") from exc


def _library_from_header(header: dict[str, Any], data: bytes, payload_start: int, payload_bytes: int) -> Library:
    robot = _get(header, "robot", dict, "header")
    plans_json = _get(header, "plans", list, "header")
    cursor = 0
    plans = []
    for i, entry in enumerate(plans_json):
        where = f"plan {i}"
        if not isinstance(entry, dict):
            raise LibraryError(f"{where}: entry must be an object, got {entry!r}")
        plan, cursor = _plan_from_header(entry, data, payload_start, payload_bytes, cursor, where)
        plans.append(plan)
    if cursor != payload_bytes:
        raise LibraryError(f"arrays cover {cursor} payload bytes, header says payload_bytes={payload_bytes}")
    return Library(
        plans=tuple(plans),
        robot_name=_get(robot, "name", str, "header robot"),
        robot_hash=_get(robot, "hash", str, "header robot"),
        created_utc=_get(header, "created_utc", str, "header"),
        tool_version=_get(header, "tool_version", str, "header"),
        meta=_get(header, "meta", dict, "header"),
    )


def _plan_from_header(entry: dict[str, Any], data: bytes, payload_start: int, payload_bytes: int,
                      cursor: int, where: str) -> tuple[Plan, int]:
    name = _get(entry, "name", str, where)
    where = f"{where} {name!r}"
    arrays_json = _get(entry, "arrays", dict, where)
    if set(arrays_json) != set(ARRAY_ORDER):
        raise LibraryError(f"{where}: arrays are {sorted(arrays_json)}, expected exactly {sorted(ARRAY_ORDER)}")
    arrays = {}
    for key in ARRAY_ORDER:
        arrays[key], cursor = _array_view(arrays_json[key], data, payload_start, payload_bytes, cursor,
                                          f"{where} array {key!r}")
    quat_json = _get(entry, "init_quat", list, where)
    if len(quat_json) != 4:
        raise LibraryError(f"{where}: init_quat must be 4 numbers (x, y, z, w), got {quat_json!r}")
    init_quat = np.array([_get({"init_quat": v}, "init_quat", float, where) for v in quat_json])
    init_quat.setflags(write=False)
    figures = _get(entry, "figures", dict, where)
    plan = Plan(
        name=name,
        tail=_get(entry, "tail", str, where),
        init_quat=init_quat,
        height=_get(entry, "height", float, where),
        t=arrays["t"], xs=arrays["xs"], us=arrays["us"], K=arrays["K"], length=arrays["length"],
        retract_start=_get(entry, "retract_start", float, where),
        touchdown_time=_get(entry, "touchdown_time", float, where),
        figures={k: _get(figures, k, float, f"{where} figures") for k in figures},
    )
    return plan, cursor


def _array_view(desc: Any, data: bytes, payload_start: int, payload_bytes: int, cursor: int,
                where: str) -> tuple[np.ndarray, int]:
    """A read-only float64 view of one array; it must start exactly where the previous one ended."""
    if not isinstance(desc, dict):
        raise LibraryError(f"{where}: descriptor must be an object, got {desc!r}")
    dtype = _get(desc, "dtype", str, where)
    if dtype != "<f8":
        raise LibraryError(f"{where}: dtype {dtype!r} is not allowed (only '<f8')")
    shape = _get(desc, "shape", list, where)
    if not 1 <= len(shape) <= 3 or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape):
        raise LibraryError(f"{where}: shape {shape!r} must be 1 to 3 non-negative integers")
    offset = _get(desc, "offset", int, where)
    nbytes = _get(desc, "nbytes", int, where)
    count = math.prod(shape)
    if nbytes != 8 * count:
        raise LibraryError(f"{where}: nbytes {nbytes} does not match shape {shape} of float64 ({8 * count} bytes)")
    if offset != cursor:
        raise LibraryError(f"{where}: offset {offset} must be {cursor} (arrays are stored back to back in order)")
    if offset + nbytes > payload_bytes:
        raise LibraryError(f"{where}: bytes [{offset}, {offset + nbytes}) run past the {payload_bytes}-byte payload")
    view = np.frombuffer(data, dtype="<f8", count=count, offset=payload_start + offset).reshape(shape)
    return view, offset + nbytes


# ---------------------------------------------------------------------------------------------
# Content checks (shared by the writer and the loader)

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
