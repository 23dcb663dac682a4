"""LPMS-BE1 data packets (command 9): output fields, the transmit mask, decoding to SI units.

Pure functions: no I/O, no clock. A packet carries no field map, so PacketLayout is built from
the mask, precision and angle unit read back from the sensor (PROTOCOL.md sections 4 and 5);
every decoded sample is checked against physical bounds before anyone may act on it.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import Iterable, NamedTuple, Sequence

from onboard.drivers.lpms.lpbus import LpmsError

GRAVITY = 9.80665  # m/s^2 per g (the sensor reports accelerations in g)
DEG = math.pi / 180.0


class Precision(IntEnum):
    """SET/GET_LPBUS_DATA_PRECISION values."""

    FIXED16 = 0
    FLOAT32 = 1


class AngleUnit(IntEnum):
    """SET/GET_DEGRAD_OUTPUT values."""

    DEG = 0
    RAD = 1



@dataclass(frozen=True, slots=True)
class FieldSpec:
    """One output field of a data packet: its mask bit, number of values and unit kind."""

    name: str
    bit: int
    count: int
    kind: str  # "acc" (g), "gyro" (deg/s or rad/s), "angvel", "quat", "euler", "temp"


# BE1 meaning of the SET_IMU_TRANSMIT_DATA bits (PROTOCOL.md section 4); the BE's one gyro sits in
# the IG1 "gyro 1" positions 3/5/7, the even gyro bits and the magnetometer bits are reserved.
FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("acc_raw", 0, 3, "acc"),
    FieldSpec("acc_calibrated", 1, 3, "acc"),
    FieldSpec("gyro_raw", 3, 3, "gyro"),
    FieldSpec("gyro_bias_calibrated", 5, 3, "gyro"),
    FieldSpec("gyro_align_calibrated", 7, 3, "gyro"),
    FieldSpec("angular_velocity", 10, 3, "angvel"),
    FieldSpec("quaternion", 11, 4, "quat"),
    FieldSpec("euler", 12, 3, "euler"),
    FieldSpec("linear_acc", 13, 3, "acc"),
    FieldSpec("temperature", 16, 1, "temp"),
)
FIELD_BY_NAME = {f.name: f for f in FIELDS}
KNOWN_MASK = sum(1 << f.bit for f in FIELDS)
RESERVED_BITS = (2, 4, 6, 8, 9, 14, 15)

# 16-bit fixed-point divisors per kind and angle unit (PROTOCOL.md section 5; the rad-mode values have one source).
_FIXED16_DIVISOR = {
    ("acc", AngleUnit.DEG): 1000.0,
    ("acc", AngleUnit.RAD): 1000.0,
    ("gyro", AngleUnit.DEG): 10.0,
    ("gyro", AngleUnit.RAD): 100.0,
    ("angvel", AngleUnit.DEG): 100.0,
    ("angvel", AngleUnit.RAD): 100.0,
    ("quat", AngleUnit.DEG): 10000.0,
    ("quat", AngleUnit.RAD): 10000.0,
    ("euler", AngleUnit.DEG): 100.0,
    ("euler", AngleUnit.RAD): 10000.0,
    ("temp", AngleUnit.DEG): 100.0,
    ("temp", AngleUnit.RAD): 100.0,
}


def mask_from_fields(names: Iterable[str]) -> int:
    """Output-field names -> SET_IMU_TRANSMIT_DATA bitmask."""
    mask = 0
    for name in names:
        spec = FIELD_BY_NAME.get(name)
        if spec is None:
            raise LpmsError(f"unknown LPMS output field {name!r}; allowed: {sorted(FIELD_BY_NAME)}")
        mask |= 1 << spec.bit
    return mask


def fields_from_mask(mask: int) -> tuple[str, ...]:
    """SET/GET_IMU_TRANSMIT_DATA bitmask -> field names in packet order; reserved bits refused."""
    if not 0 <= mask <= 0xFFFFFFFF:
        raise LpmsError(f"transmit mask must fit uint32, got {mask!r}")
    unknown = mask & ~KNOWN_MASK
    if unknown:
        bits = [b for b in range(32) if unknown >> b & 1]
        raise LpmsError(
            f"transmit mask 0x{mask:X} sets bits {bits} that are reserved on the LPMS-BE1; "
            f"allowed fields: {[(f.bit, f.name) for f in FIELDS]}"
        )
    return tuple(f.name for f in FIELDS if mask >> f.bit & 1)


@dataclass(frozen=True, slots=True)
class SampleLimits:
    """Physical plausibility bounds; a sample outside them is a corrupt frame, not a motion."""

    acc_g: float = 16.0  # largest BE1 accelerometer range, per axis
    gyro_dps: float = 2000.0  # largest BE1 gyro range, per axis
    margin: float = 1.1
    quat_norm_tol: float = 0.05
    temp_c: tuple[float, float] = (-60.0, 150.0)


class ImuSample(NamedTuple):
    """One decoded LPMS data packet, in SI units and our conventions.

    Vectors are in the sensor frame; `quat` is (x, y, z, w), normalised. Fields not enabled in
    the transmit mask are None. `t` is the host receive time (injected clock), `timestamp` the
    sensor's raw counter. A NamedTuple because it is built 500 times a second on a Pi 3B+ and a
    frozen dataclass costs several times more to construct.
    """

    t: float
    timestamp: int
    acc: tuple[float, float, float] | None = None  # calibrated, m/s^2
    gyro: tuple[float, float, float] | None = None  # alignment+bias calibrated, rad/s
    quat: tuple[float, float, float, float] | None = None
    acc_raw: tuple[float, float, float] | None = None
    gyro_raw: tuple[float, float, float] | None = None
    gyro_bias_calibrated: tuple[float, float, float] | None = None
    angular_velocity: tuple[float, float, float] | None = None
    euler: tuple[float, float, float] | None = None  # roll, pitch, yaw (x, y, z), rad
    linear_acc: tuple[float, float, float] | None = None  # m/s^2
    temperature: float | None = None  # deg C


_SAMPLE_ATTR = {
    "acc_raw": "acc_raw",
    "acc_calibrated": "acc",
    "gyro_raw": "gyro_raw",
    "gyro_bias_calibrated": "gyro_bias_calibrated",
    "gyro_align_calibrated": "gyro",
    "angular_velocity": "angular_velocity",
    "quaternion": "quat",
    "euler": "euler",
    "linear_acc": "linear_acc",
    "temperature": "temperature",
}


class PacketRejected(LpmsError):
    """A data packet that must not be acted on; `reason` is a counter key."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


REJECT_REASONS = ("length", "non_finite", "range", "quat_norm")


class PacketLayout:
    """How to decode command-9 packets for one (mask, precision, unit) sensor setting.

    The packet carries no field map (pitfall 2), so this is built from the values read back
    from the sensor and must be rebuilt after every reconfiguration.
    """

    def __init__(
        self,
        mask: int,
        precision: Precision | int,
        unit: AngleUnit | int,
        limits: SampleLimits = SampleLimits(),
    ) -> None:
        self.mask = mask
        self.precision = Precision(precision)
        self.unit = AngleUnit(unit)
        self.limits = limits
        self.fields = fields_from_mask(mask)
        code = "f" if self.precision is Precision.FLOAT32 else "h"
        specs = [FIELD_BY_NAME[n] for n in self.fields]
        self._struct = struct.Struct("<I" + "".join(code * s.count for s in specs))
        self.data_len = self._struct.size
        self._plan = self._build_plan(specs)
        self._bounds = {attr: _bound(kind, limits, attr) for attr, kind, *_ in self._plan}

    def _build_plan(self, specs: Sequence[FieldSpec]) -> list[tuple[str, str, int, int, float]]:
        """(attr, kind, start, stop, scale-to-SI) per field, over the unpacked tuple."""
        plan = []
        index = 1
        for s in specs:
            scale = _si_scale(s.kind, self.unit)
            if self.precision is Precision.FIXED16:
                scale /= _FIXED16_DIVISOR[(s.kind, self.unit)]
            plan.append((_SAMPLE_ATTR[s.name], s.kind, index, index + s.count, scale))
            index += s.count
        return plan

    def decode(self, data: bytes, t: float = 0.0) -> ImuSample:
        """Decode and check one packet; raises PacketRejected (never returns bad data)."""
        if len(data) != self.data_len:
            raise PacketRejected(
                "length",
                f"packet has {len(data)} bytes, mask 0x{self.mask:X} in "
                f"{self.precision.name} needs {self.data_len}",
            )
        values = self._struct.unpack(data)
        out: dict[str, object] = {}
        for attr, kind, lo, hi, scale in self._plan:
            vec = tuple([v * scale for v in values[lo:hi]])
            out[attr] = self._check(kind, attr, vec)
        return ImuSample(t, values[0], **out)  # type: ignore[arg-type]

    def _check(self, kind: str, attr: str, vec: tuple[float, ...]) -> object:
        # sum() propagates NaN and inf (inf - inf = NaN), so one isfinite covers the vector
        if not math.isfinite(sum(vec)):
            raise PacketRejected("non_finite", f"{attr} = {vec}")
        lim = self.limits
        if kind == "quat":
            w, x, y, z = vec
            norm = math.sqrt(w * w + x * x + y * y + z * z)
            if abs(norm - 1.0) > lim.quat_norm_tol:
                raise PacketRejected(
                    "quat_norm", f"|quat| = {norm:.4f}, must be 1 +- {lim.quat_norm_tol}"
                )
            return (x / norm, y / norm, z / norm, w / norm)
        if kind == "temp":
            lo, hi = lim.temp_c
            if not lo <= vec[0] <= hi:
                raise PacketRejected("range", f"temperature {vec[0]:.2f} C outside [{lo}, {hi}]")
            return vec[0]
        bound = self._bounds[attr]
        if max(vec) > bound or min(vec) < -bound:
            raise PacketRejected("range", f"{attr} = {vec}: |component| > {bound:.3f} (SI)")
        return vec


def _si_scale(kind: str, unit: AngleUnit) -> float:
    if kind == "acc":
        return GRAVITY
    if kind in ("gyro", "angvel", "euler"):
        return DEG if unit is AngleUnit.DEG else 1.0
    return 1.0


def _bound(kind: str, lim: SampleLimits, attr: str) -> float:
    if kind == "acc":
        # linear acc = acc - gravity, so it may exceed the accelerometer range by 1 g
        extra = 1.0 if attr == "linear_acc" else 0.0
        return (lim.acc_g + extra) * GRAVITY * lim.margin
    if kind in ("gyro", "angvel"):
        return lim.gyro_dps * DEG * lim.margin
    return math.pi * lim.margin  # euler, rad


def encode_packet(
    layout: PacketLayout,
    timestamp: int,
    values: dict[str, Sequence[float]],
) -> bytes:
    """Build command-9 packet data in the sensor's own units (g, deg or rad, quat w,x,y,z).

    The inverse of decode for tests and the simulator's emulator; `values` maps field names to
    sensor-unit values. Fixed-point values are rounded and clamped to int16.
    """
    flat: list[float | int] = [timestamp]
    for name in layout.fields:
        spec = FIELD_BY_NAME[name]
        vals = list(values[name])
        if len(vals) != spec.count:
            raise LpmsError(f"field {name} needs {spec.count} values, got {len(vals)}")
        if layout.precision is Precision.FIXED16:
            div = _FIXED16_DIVISOR[(spec.kind, layout.unit)]
            vals = [max(-32768, min(32767, round(v * div))) for v in vals]
        flat.extend(vals)
    return layout._struct.pack(*flat)
