"""What the VESC is told to do: one set-point, a kind and a value.

The length controller produces them and the driver sends them (and repeats the last one as the
keep-alive), so the law and the wire meet in this one small type.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class SetpointKind(enum.Enum):
    CURRENT = "current"     # A, motor current (0 = coast; the worm holds the length)
    RPM = "rpm"             # electrical RPM, the VESC's own speed loop
    BRAKE = "brake"         # A, braking current (magnitude)


@dataclass(frozen=True, slots=True)
class Setpoint:
    kind: SetpointKind
    value: float


RELEASE = Setpoint(SetpointKind.CURRENT, 0.0)
