"""Motor set points of the phases that do not track a plan: damping and holding a pose.

These run inside the AK60-6 motors (MIT mode), so they keep acting at the motor's own loop rate
even when the Pi stops commanding; the tracking law runs on the Pi in pure torque mode instead.
"""
from __future__ import annotations

import math
from onboard.drivers.ak60.setpoint import MitSetpoint
from onboard.drivers.transmission import Differential

SetpointPair = tuple[MitSetpoint, MitSetpoint]


def torque_setpoint(t_ff: float) -> MitSetpoint:
    """Pure torque mode (the tracking law's): no stiffness, no damping in the motor."""
    return MitSetpoint(0.0, 0.0, 0.0, 0.0, t_ff)


def _motor_gain(diff: Differential, joint_gain: float) -> tuple[float, float]:
    # Joint gain D becomes G^T D G on the motors; with the bevel differential G^T G = I / 2, so
    # diagonal. For other G only the diagonal is kept (each motor sees only its own angle).
    g = diff.matrix
    m = joint_gain * (g.T @ g)
    return float(m[0, 0]), float(m[1, 1])


def damp_setpoints(diff: Differential, joint_damping: float) -> SetpointPair:
    """Zero torque plus joint damping (N m s/rad), run inside the motors."""
    kd = _motor_gain(diff, joint_damping)
    return (MitSetpoint(0.0, 0.0, 0.0, kd[0], 0.0), MitSetpoint(0.0, 0.0, 0.0, kd[1], 0.0))


def hold_setpoints(diff: Differential, kp: float, kd: float,
                   pitch: float = 0.0, yaw: float = 0.0) -> SetpointPair:
    """Hold a joint pose (default the zero pose) with the motors' PD (joint gains kp, kd)."""
    p = diff.raw_angles(pitch, yaw)
    kpm, kdm = _motor_gain(diff, kp), _motor_gain(diff, kd)
    return (MitSetpoint(p[0], 0.0, kpm[0], kdm[0], 0.0), MitSetpoint(p[1], 0.0, kpm[1], kdm[1], 0.0))


class PoseHold:
    """The pose the motors hold while preparing and ARMED, and its slew toward a target.

    The zero pose's set points are built once; another pose only replaces their raw positions,
    so a prepare that moves the pose every tick costs no numpy.
    """

    def __init__(self, diff: Differential, kp: float, kd: float, step: float) -> None:
        self._diff = diff
        self._zero = hold_setpoints(diff, kp, kd)
        self.step = step                 # rad per tick: the prepare speed
        self.pose: tuple[float, float] = (0.0, 0.0)
        self.setpoints: SetpointPair = self._zero

    def set(self, pose: tuple[float, float]) -> None:
        self.pose = pose
        za, zb = self._zero
        pa, pb = self._diff.raw_angles(*pose)
        self.setpoints = (za._replace(p=pa), zb._replace(p=pb))

    def slew_toward(self, target: tuple[float, float]) -> None:
        """One step of at most `step` per joint toward `target` (NaN: stay)."""
        (p, y), step = self.pose, self.step
        if not (math.isfinite(target[0]) and math.isfinite(target[1])) or target == (p, y):
            return
        self.set((p + max(-step, min(step, target[0] - p)), y + max(-step, min(step, target[1] - y))))
