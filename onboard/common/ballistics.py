"""Free fall from rest: the one formula the daemon's touch-down prediction and the planner share.

Both sides must agree on when the robot lands without a plan saying so: the daemon times its
retraction and its touch-down timeout from it, the planner schedules the flight by it.
"""
from __future__ import annotations

import math


def fall_time(height: float, gravity: float) -> float:
    """Seconds to fall `height` metres (>= 0) from rest under `gravity` (> 0): h = g t^2 / 2."""
    return math.sqrt(2.0 * height / gravity)
