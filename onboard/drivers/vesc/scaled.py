"""VESC scaled integers: the firmware's "float16/32" is a big-endian int ÷ scale.

Every set-point, on CAN (can_frames) or in a COMM packet (comm), is encoded through
scaled_int32, so rounding, saturation and the NaN refusal are the same on both paths.
"""

from __future__ import annotations


INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1


def scaled_int32(value: float, scale: float, name: str) -> int:
    """round(value * scale) saturated to int32; NaN is refused (it has no safe meaning).

    Rounding, not the firmware's truncation: 3.3 A * 1000 is 3299.9999... in binary and
    would otherwise be sent as 3.299 A.
    """
    if value != value:
        raise ValueError(f"{name} is NaN; a finite number is required")
    scaled = value * scale
    if scaled >= INT32_MAX:
        return INT32_MAX
    if scaled <= INT32_MIN:
        return INT32_MIN
    return round(scaled)
