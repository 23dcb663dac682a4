"""One AK60-6 MIT-mode command, in the motor's raw coordinates (what the codec encodes)."""
from __future__ import annotations

from typing import NamedTuple


class MitSetpoint(NamedTuple):
    """tau = kp (p - p_m) + kd (v - v_m) + t_ff, inside the motor."""

    p: float
    v: float
    kp: float
    kd: float
    t_ff: float


NO_SETPOINT = MitSetpoint(0.0, 0.0, 0.0, 0.0, 0.0)
