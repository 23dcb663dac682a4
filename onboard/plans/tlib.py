"""The `.tlib` plan-library file: trajectory plans made on the host, flown by the daemon.

The format is defined here, on the side that must trust it. A file is

    offset 0   magic      b"TLIB"
    offset 4   version    u16 little-endian (FORMAT_VERSION; loaders accept SUPPORTED_VERSIONS)
    offset 6   reserved   u16, must be 0
    offset 8   header_len u32 little-endian
    offset 12  header     UTF-8 JSON object, header_len bytes
               padding    zero bytes up to the next multiple of 8
               payload    the arrays' compressed streams, header["payload_bytes"] bytes
    last 32    SHA-256 of every byte before it

The header describes the robot (name and RobotConfig.hash()), creation time, tool version, free
`meta`, and per plan its scalars and, per array, its codec (plans.arrays: "f8z" lossless float64,
"q32z" for the gains), shape, offset and byte length into the payload. Arrays are laid out back
to back in plan order and ARRAY_ORDER, so a header cannot describe overlapping, gapped or
out-of-bounds arrays without being refused. Version 1 stored raw float64 arrays (the README's
library took 51 MB instead of ~23); its files are refused with a line saying to rebuild.

Loading refuses anything it cannot vouch for with a LibraryError that names the plan, the field,
the value and what is allowed: the layout here, the plans' content in validation.py (a plan the
daemon flies must fit this robot's limits); the records themselves are in records.py.
No pickle and no object arrays: loading is one read, one hash, and one bounded inflate per array.
"""
from __future__ import annotations

import hashlib
import json
import os
import struct
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from onboard.common.atomic_file import write_atomic
from onboard.plans import arrays as codecs
from onboard.plans.records import Library, LibraryError, Plan
from onboard.plans.validation import Limits, check_library, resolve_limits

if TYPE_CHECKING:
    from onboard.config import RobotConfig

MAGIC = b"TLIB"
FORMAT_VERSION = 2
SUPPORTED_VERSIONS = frozenset({2})
PREAMBLE = struct.Struct("<4sHHI")
DIGEST_BYTES = 32
MAX_FILE_BYTES = 512 * 1024 * 1024  # a Pi 3B+ has 1 GB of RAM: refuse before reading more
MAX_DECODED_BYTES = 512 * 1024 * 1024  # nor inflate more than that, per array and in all

ARRAY_ORDER = ("t", "xs", "us", "K", "length")
ARRAY_CODECS = {"t": codecs.F8Z, "xs": codecs.F8Z, "us": codecs.F8Z, "K": codecs.Q32Z, "length": codecs.F8Z}


# ---------------------------------------------------------------------------------------------
# Encoding


def encode_library(library: Library, *, robot: RobotConfig | None = None, limits: Limits | None = None) -> bytes:
    """The file bytes of `library`; refuses (LibraryError) what a loader would refuse."""
    check_library(library, robot, resolve_limits(robot, limits))
    chunks: list[bytes] = []
    offset = 0
    plan_headers = []
    for plan in library.plans:
        arrays = {}
        for key in ARRAY_ORDER:
            values = np.asarray(getattr(plan, key), dtype=np.float64)
            blob = codecs.encode(ARRAY_CODECS[key], values)
            arrays[key] = {"codec": ARRAY_CODECS[key], "shape": list(values.shape), "offset": offset,
                           "nbytes": len(blob)}
            chunks.append(blob)
            offset += len(blob)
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
    limits = resolve_limits(robot, limits)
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
    check_library(library, robot, limits)
    return library


def _check_preamble(data: bytes) -> int:
    minimum = PREAMBLE.size + DIGEST_BYTES
    if len(data) < minimum:
        raise LibraryError(f"file is {len(data)} bytes, shorter than the {minimum}-byte minimum (truncated?)")
    magic, version, reserved, header_len = PREAMBLE.unpack_from(data)
    if magic != MAGIC:
        raise LibraryError(f"bad magic {magic!r}: not a plan library (expected {MAGIC!r})")
    if version not in SUPPORTED_VERSIONS:
        older = " (an older format: rebuild the library with this version's `tailright library` or `tailright plan`)" \
            if version < min(SUPPORTED_VERSIONS) else ""
        raise LibraryError(
            f"format version {version} is not supported (this loader reads {sorted(SUPPORTED_VERSIONS)}){older}"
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
    cursor = decoded = 0
    plans = []
    for i, entry in enumerate(plans_json):
        where = f"plan {i}"
        if not isinstance(entry, dict):
            raise LibraryError(f"{where}: entry must be an object, got {entry!r}")
        plan, cursor = _plan_from_header(entry, data, payload_start, payload_bytes, cursor, where)
        decoded += sum(getattr(plan, key).nbytes for key in ARRAY_ORDER)
        if decoded > MAX_DECODED_BYTES:
            raise LibraryError(f"{where}: the plans so far inflate to {decoded} bytes, more than the "
                               f"{MAX_DECODED_BYTES} allowed")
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
        arrays[key], cursor = _array(arrays_json[key], ARRAY_CODECS[key], data, payload_start, payload_bytes,
                                     cursor, f"{where} array {key!r}")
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


def _array(desc: Any, codec: str, data: bytes, payload_start: int, payload_bytes: int, cursor: int,
           where: str) -> tuple[np.ndarray, int]:
    """One array, inflated and read-only; its stream must start exactly where the previous ended."""
    if not isinstance(desc, dict):
        raise LibraryError(f"{where}: descriptor must be an object, got {desc!r}")
    got = _get(desc, "codec", str, where)
    if got != codec:
        raise LibraryError(f"{where}: codec {got!r} is not allowed (this array is stored as {codec!r})")
    shape = _get(desc, "shape", list, where)
    if not 1 <= len(shape) <= 3 or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape):
        raise LibraryError(f"{where}: shape {shape!r} must be 1 to 3 non-negative integers")
    if codecs.decoded_bytes(codec, tuple(shape)) > MAX_DECODED_BYTES:
        raise LibraryError(f"{where}: shape {shape} needs more than the {MAX_DECODED_BYTES} bytes allowed")
    offset = _get(desc, "offset", int, where)
    nbytes = _get(desc, "nbytes", int, where)
    if offset != cursor:
        raise LibraryError(f"{where}: offset {offset} must be {cursor} (arrays are stored back to back in order)")
    if nbytes < 0 or offset + nbytes > payload_bytes:
        raise LibraryError(f"{where}: bytes [{offset}, {offset + nbytes}) run past the {payload_bytes}-byte payload")
    start = payload_start + offset
    return codecs.decode(codec, data[start:start + nbytes], tuple(shape), where), offset + nbytes
