"""MCAP metadata records the daemon writes at each session's start (besides "config", "library"
and the logger's own "clock"), and their names: what review and the Foxglove layout read."""
from __future__ import annotations

from typing import Any

LIMITS_METADATA = "limits"


def limits_metadata(cfg: Any) -> dict[str, str]:
    """The limits a session runs under (an OnboardConfig), as metadata "limits": what review and
    the Foxglove layout draw the limit lines from."""
    tail = cfg.robot.tail
    lo, hi = tail.length_range
    values = {"torque_limit_pitch_nm": tail.torque_limit[0], "torque_limit_yaw_nm": tail.torque_limit[1],
              "motor_torque_limit_nm": cfg.tail_motors.torque_limit, "retract_speed_m_s": tail.retract_speed,
              "landing_length_m": tail.landing_length, "length_min_m": lo, "length_max_m": hi,
              "length_tolerance_m": cfg.vesc.length_tolerance,
              "retract_tolerance_deg": cfg.phases.retract_tolerance_deg}
    return {k: repr(float(v)) for k, v in values.items()}
