"""The A1's leg servo loop: the harness's implementation of onboard.drivers.legs.LegPort.

The A1's motor drivers run a joint PD at the commanded posture with the commanded gains
(velocity target 0); here it is evaluated at every physics step and limited to the joints'
torque limit (33.5 N m). Until the first command the legs are passive (zero torque), as the
A1's drivers are at power-up. Commands are checked like the real port must: 12 finite angles,
finite non-negative gains; a bad command raises ValueError and is not applied.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from onboard.drivers.legs import LegPort

N_JOINTS = 12


class LegServos(LegPort):
    """`plant` must offer `leg_state() -> (q (12,), dq (12,))` and `set_leg_torques(tau (12,))`."""

    def __init__(self, torque_limit: float = 33.5) -> None:
        if not (math.isfinite(torque_limit) and torque_limit > 0):
            raise ValueError(f"legs torque_limit must be a finite number > 0, got {torque_limit!r}")
        self.torque_limit = float(torque_limit)
        self.target: np.ndarray | None = None
        self.kp = 0.0
        self.kd = 0.0
        self.commands = 0
        self.torques = np.zeros(N_JOINTS)

    @classmethod
    def from_config(cls, legs: Any) -> "LegServos":
        return cls(legs.torque_limit)

    def set_posture(self, q: Sequence[float]) -> None:
        arr = np.asarray(q, dtype=float)
        if arr.shape != (N_JOINTS,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"leg posture must be {N_JOINTS} finite angles (rad), got {list(q)!r}")
        self.target = arr.copy()
        self.commands += 1

    def set_gains(self, kp: float, kd: float) -> None:
        for name, v in (("kp", kp), ("kd", kd)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"leg gain {name} must be a finite number >= 0, got {v!r}")
        self.kp, self.kd = float(kp), float(kd)
        self.commands += 1

    def actuate(self, plant: Any) -> None:
        if self.target is None:
            self.torques = np.zeros(N_JOINTS)
        else:
            q, dq = plant.leg_state()
            tau = self.kp * (self.target - q) - self.kd * dq
            self.torques = np.clip(tau, -self.torque_limit, self.torque_limit)
        plant.set_leg_torques(self.torques)

    def sense(self, t: float, plant: Any) -> None:
        """The servo loop reports nothing to the daemon (no leg feedback in this release)."""
