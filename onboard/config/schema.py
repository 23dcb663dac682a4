"""The checking machinery every config section shares: field specs, coercion, errors, hashing.

Why so strict: the daemon acts on these numbers (torque ranges, CAN ids, loop rates). A wrong
value must stop it at start-up with ONE message naming the file, the key path, the value and what
is allowed -- never surface in flight as a silently scaled torque or a starved control loop.

How: every section dataclass (`onboard.config.robot`, `.devices`, `.daemon`) mirrors its YAML
mapping key for key.
Each field declares its type by its annotation and its allowed values with `spec(...)`; one
generic validator (`Section.__post_init__`) coerces and checks them, then runs the class's
cross-field `_invariants`. Validation runs on every construction, so `dataclasses.replace` and
`with_overrides` variants are checked like loaded files.
"""

from __future__ import annotations

import difflib
import functools
import hashlib
import json
import math
import numbers
import reprlib
import types
from collections.abc import Iterator, Mapping
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from pathlib import Path, PurePath
from typing import Any, Union, get_args, get_origin, get_type_hints

__all__ = [
    "ConfigError", "Spec", "spec", "Section", "coerce_section", "config_hash", "Vec2", "Vec3",
    "increasing", "contains_zero", "triangle",
]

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


class Section:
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
        return coerce_section(tp, raw)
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


def coerce_section(cls: type, raw: Any) -> Any:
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


def increasing(key: str, pair: tuple[float, float]) -> Iterator[tuple[str, Any, str]]:
    if not pair[0] < pair[1]:
        yield key, pair, "upside down (allowed: [min, max] with min < max)"


def contains_zero(key: str, pair: tuple[float, float]) -> Iterator[tuple[str, Any, str]]:
    if not pair[0] <= 0.0 <= pair[1]:
        yield key, pair, "must contain 0 (the zero posture; tail pointing backward)"


def triangle(key: str, diag: tuple[float, ...]) -> Iterator[tuple[str, Any, str]]:
    # Principal inertias of a real body satisfy Ix <= Iy + Iz (and cyclic); a typo usually breaks it.
    small, mid, large = sorted(diag)
    if large > (small + mid) * (1 + 1e-9):
        yield key, diag, "not a physical inertia (allowed: each principal value <= sum of the other two)"
