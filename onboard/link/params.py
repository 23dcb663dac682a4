"""The MAVLink parameter protocol for the daemon's tunables in onboard.yaml.

Why: field tuning (detector thresholds, phase timing) must not need ssh and a YAML editor, yet a
ground station must not be able to set a value that disarms a safety function: a release
threshold near 1 g releases a robot hanging still, a touch-down threshold the flight itself
reaches ends the flight early, a telemetry rate near zero blinds the operator. So every parameter
maps to one dotted onboard.yaml key and has a SAFE RANGE kept here (closed, the reason beside
it), intersected with the config schema (`onboard.config` field specs); a new value is accepted
only if `config.with_overrides` also accepts the whole configuration with it (cross-field
invariants included, e.g. a timeout shorter than one IMU period is refused).

    name            key                              safe range   why
    DET_REL_ACC_G   detector.release_accel_g         0.1..0.5 g   a still robot reads 1 g: releasing needs
                                                                  a 50 % accelerometer error; >= 0.1 g above
                                                                  free-fall noise and tail-swing accelerations
    DET_REL_SAMP    detector.release_samples         5..50        >= 10 ms at 500 Hz: one noisy sample never
                                                                  releases; <= 0.1 s late on the plan
    DET_TD_ACC_G    detector.touchdown_accel_g       2.5..6 g     worst in flight 2.15 g over a 70-drop sweep;
                                                                  the A1's feet give 5-10 g at contact
    DET_TD_SAMP     detector.touchdown_samples       1..2         the contact spike lasts 2-4 ms (1-2 samples)
    DET_TD_MIN_S    detector.touchdown_min_flight_s  0.05..0.4 s  the rig's let-go shock is ignored; below the
                                                                  fall time from the lowest drop (1 m: 0.45 s)
    PH_RET_TOL_DEG  phases.retract_tolerance_deg     0.5..10 deg  retracting far from level lands tilted
    PH_RET_LEAD_S   phases.retract_lead_s            0..0.2 s
    PH_STANCE_S     phases.stance_time_s             0.2..10 s
    PH_IDLE_DAMP    phases.idle_damping              0.01..1      N m s/rad: an undamped tail swings freely
    TO_IMU_S        timeouts.imu_silence_s           ..0.2 s      (and >= one IMU period, the config's rule)
    TO_MOTOR_S      timeouts.motor_reply_s           ..0.1 s      a silent motor faults within 50 ticks
    TO_VESC_S       timeouts.vesc_reply_s            ..1 s
    LNK_TELEM_HZ    link.telemetry_hz                1..50 Hz     the operator sees the robot at least 1 Hz

Wire: every value is MAV_PARAM_TYPE_REAL32 (no int encoding ambiguity between ground stations);
the integer ones (*_SAMP) must be whole numbers. Ranges are compared in float32, as the value
was sent: the float32 nearest 0.2 (0.20000000298) is 0.2, the documented ceiling of TO_IMU_S. PARAM_REQUEST_LIST, PARAM_REQUEST_READ and
PARAM_SET are always answered with PARAM_VALUE; a refused set (out of range, not whole, armed,
rejected by the config) is answered with the unchanged value plus a STATUSTEXT saying why.

Persistence: the values set over the link are written to paths.param_file as YAML (dotted key ->
value) atomically (temp file, fsync, os.replace, fsync of the directory) and applied over
onboard.yaml at start by `ParamStore.apply`; an entry that is unknown or no longer valid is
skipped with a reason, never fatal.
"""
from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, get_type_hints

import numpy as np
import yaml

from onboard.common.atomic_file import write_atomic
from onboard.config import ConfigError, OnboardConfig, Spec, with_overrides

NAME_CHARS = 16


@dataclass(frozen=True)
class ParamDef:
    """One tunable: its MAVLink name, its onboard.yaml key and its allowed interval."""

    name: str
    key: str
    low: float
    high: float
    low_open: bool = False   # True: low itself is not allowed (a schema `gt`)
    high_open: bool = False  # True: high itself is not allowed (a schema `lt`)
    integer: bool = False

    def problem(self, value: float) -> str:
        """Why `value` is not allowed, or "" if it is."""
        if not math.isfinite(value):
            return f"{self.name} = {value}: not finite"
        if self.integer and value != round(value):
            return f"{self.name} = {float32(value):g}: not a whole number"
        with np.errstate(over="ignore"):     # beyond float32: inf, out of any range
            v, low, high = np.float32(value), np.float32(self.low), np.float32(self.high)   # as sent
        below = v <= low if self.low_open else v < low
        above = v >= high if self.high_open else v > high
        if below or above:
            return f"{self.name} = {float32(value):g} out of range {self.describe()}"
        return ""

    def describe(self) -> str:
        return f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"


# name, dotted key, safe range (low, high), closed (see the module docstring for why each)
_TABLE: tuple[tuple[str, str, float, float], ...] = (
    ("DET_REL_ACC_G", "detector.release_accel_g", 0.1, 0.5),
    ("DET_REL_SAMP", "detector.release_samples", 5, 50),
    ("DET_TD_ACC_G", "detector.touchdown_accel_g", 2.5, 6.0),
    ("DET_TD_SAMP", "detector.touchdown_samples", 1, 2),
    ("DET_TD_MIN_S", "detector.touchdown_min_flight_s", 0.05, 0.4),
    ("PH_RET_TOL_DEG", "phases.retract_tolerance_deg", 0.5, 10.0),
    ("PH_RET_LEAD_S", "phases.retract_lead_s", 0.0, 0.2),
    ("PH_STANCE_S", "phases.stance_time_s", 0.2, 10.0),
    ("PH_IDLE_DAMP", "phases.idle_damping", 0.01, 1.0),
    ("TO_IMU_S", "timeouts.imu_silence_s", -math.inf, 0.2),
    ("TO_MOTOR_S", "timeouts.motor_reply_s", -math.inf, 0.1),
    ("TO_VESC_S", "timeouts.vesc_reply_s", -math.inf, 1.0),
    ("LNK_TELEM_HZ", "link.telemetry_hz", 1.0, 50.0),
)


def _schema_field(cfg_type: type, key: str) -> tuple[Spec, Any]:
    section_name, name = key.split(".")
    section_cls = get_type_hints(cfg_type)[section_name]
    fld = {f.name: f for f in dataclasses.fields(section_cls)}[name]
    return fld.metadata.get("spec", Spec()), get_type_hints(section_cls)[name]


def build_table(cfg_type: type = OnboardConfig) -> tuple[ParamDef, ...]:
    """The parameter table: each safe range intersected with the config schema's."""
    out = []
    for name, key, safe_low, safe_high in _TABLE:
        spec, ftype = _schema_field(cfg_type, key)
        low, low_open = float(safe_low), False
        schema_low = spec.gt if spec.gt is not None else spec.ge
        if schema_low is not None and schema_low >= low:
            low, low_open = float(schema_low), spec.gt is not None
        high, high_open = float(safe_high), False
        schema_high = spec.lt if spec.lt is not None else spec.le
        if schema_high is not None and schema_high <= high:
            high, high_open = float(schema_high), spec.lt is not None
        out.append(ParamDef(name, key, low, high, low_open, high_open, ftype is int))
    assert all(len(p.name) <= NAME_CHARS for p in out)
    return tuple(out)


def _get(cfg: OnboardConfig, key: str) -> float:
    section, name = key.split(".")
    return float(getattr(getattr(cfg, section), name))


def float32(value: float) -> float:
    """The value a REAL32 parameter can carry, spelled shortest (2.7 stays 2.7, not 2.7000000477)."""
    with np.errstate(over="ignore"):
        return float(np.format_float_positional(np.float32(value), unique=True, trim="0"))


def _typed(p: ParamDef, value: float) -> int | float:
    return int(round(value)) if p.integer else float32(value)


@dataclass
class ParamStore:
    """The param file: dotted key -> value, written atomically, read leniently."""

    path: Path
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def read(self) -> dict[str, Any]:
        try:
            data = yaml.safe_load(self.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return {}
        except (OSError, UnicodeDecodeError, yaml.YAMLError):
            return {"__unreadable__": str(self.path)}
        return data if isinstance(data, dict) else {"__unreadable__": str(self.path)}

    def write(self, values: Callable[[], dict[str, int | float]]) -> None:
        """Replace the file with `values()`, called under the lock: when writes from worker threads
        finish out of order, the last one still writes the newest values."""
        with self._lock:
            text = yaml.safe_dump(dict(sorted(values().items())), default_flow_style=False)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            write_atomic(self.path, text.encode("utf-8"))

    def apply(self, cfg: OnboardConfig, table: tuple[ParamDef, ...]) -> tuple[OnboardConfig, dict[str, int | float],
                                                                                  tuple[str, ...]]:
        """`cfg` with the persisted values applied one by one; (config, accepted values, skip reasons)."""
        by_key = {p.key: p for p in table}
        accepted: dict[str, int | float] = {}
        problems: list[str] = []
        for key, raw in self.read().items():
            p = by_key.get(key)
            if key == "__unreadable__":
                problems.append(f"{raw}: unreadable parameter file, using onboard.yaml values")
                continue
            if p is None:
                problems.append(f"{self.path}: unknown key {key!r} skipped")
                continue
            if isinstance(raw, bool) or not isinstance(raw, (int, float)):
                problems.append(f"{self.path}: {key} = {raw!r} is not a number, skipped")
                continue
            why = p.problem(float(raw))
            try:
                cfg = cfg if why else with_overrides(cfg, {key: _typed(p, raw)})
            except ConfigError as exc:
                why = str(exc)
            if why:
                problems.append(f"{self.path}: {why}; skipped")
                continue
            accepted[key] = _typed(p, raw)
        return cfg, accepted, tuple(problems)


@dataclass(frozen=True)
class ParamValue:
    name: str
    value: float
    index: int
    count: int


@dataclass(frozen=True)
class ParamReply:
    """PARAM_VALUEs to send, a STATUSTEXT if something was refused, and a file write to run off-loop."""

    values: tuple[ParamValue, ...] = ()
    text: str = ""
    persist: Callable[[], None] | None = None


class ParamServer:
    """Answers the parameter protocol over the current OnboardConfig; reports changes by callback."""

    def __init__(self, cfg: OnboardConfig, store: ParamStore, is_armed: Callable[[], bool] = lambda: False,
                 on_change: Callable[[OnboardConfig], None] = lambda cfg: None,
                 table: tuple[ParamDef, ...] | None = None) -> None:
        self.table = build_table() if table is None else table
        self._index = {p.name: i for i, p in enumerate(self.table)}
        self.store, self.is_armed, self.on_change = store, is_armed, on_change
        self.config, self._overrides, self.load_problems = store.apply(cfg, self.table)
        self.refused = 0

    def _value(self, i: int) -> ParamValue:
        p = self.table[i]
        return ParamValue(p.name, float32(_get(self.config, p.key)), i, len(self.table))

    def request_list(self) -> ParamReply:
        return ParamReply(tuple(self._value(i) for i in range(len(self.table))))

    def request_read(self, name: str, index: int) -> ParamReply:
        """MAVLink: an index >= 0 selects by index, -1 by name."""
        i = (index if index < len(self.table) else None) if index >= 0 else self._index.get(name)
        if i is None:
            self.refused += 1
            return ParamReply(text=f"param {name if index < 0 else index!r} unknown")
        return ParamReply((self._value(i),))

    def set(self, name: str, value: float) -> ParamReply:
        i = self._index.get(name)
        if i is None:
            self.refused += 1
            return ParamReply(text=f"param {name!r} unknown")
        p = self.table[i]
        why = "refused while armed" if self.is_armed() else p.problem(value)
        new_cfg = self.config
        if not why:
            try:
                new_cfg = with_overrides(self.config, {p.key: _typed(p, value)})
            except ConfigError as exc:
                why = str(exc)
        if why:
            self.refused += 1
            return ParamReply((self._value(i),), text=f"{p.name}: {why}" if not why.startswith(p.name) else why)
        self.config = new_cfg
        self._overrides[p.key] = _typed(p, value)
        self.on_change(new_cfg)
        return ParamReply((self._value(i),), persist=lambda: self.store.write(self._overrides.copy))
