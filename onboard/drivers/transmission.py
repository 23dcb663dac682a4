"""Tail mechanism maths: the differential bevel gearbox and the telescoping length drive.

Pure functions of configuration, no I/O. Scalar paths use plain floats (two motors every
2 ms on a Pi 3B+: a numpy call costs more than the arithmetic); `matrix` / `inverse` give
numpy arrays for batch work (log review, planning).

Coordinates:
  raw       what the AK60-6 reports / is commanded with (output shaft, rad, its own sign/zero)
  motor     a_i = direction_i * (raw_i - zero_offset_i): the gearbox's input angles
  joint     (pitch, yaw) = G @ motor, G = DifferentialConfig.motor_to_joint
Torques follow from power conservation (tau_joint . dq = tau_motor . da): tau_motor = G^T tau_joint.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:
    from onboard.config import AkConfig, DifferentialConfig, VescConfig

Pair = tuple[float, float]


class Differential:
    """2x2 differential between the two tail motors and the (pitch, yaw) joints."""

    __slots__ = ("_g", "_gi", "directions", "zero_offsets")

    def __init__(self, motor_to_joint: Sequence[Sequence[float]],
                 directions: Sequence[float] = (1, 1),
                 zero_offsets: Sequence[float] = (0.0, 0.0)) -> None:
        g = np.asarray(motor_to_joint, dtype=float)
        if g.shape != (2, 2) or not np.all(np.isfinite(g)):
            raise ValueError(f"differential.motor_to_joint must be a finite 2x2 matrix, got "
                             f"{motor_to_joint!r}")
        det = float(np.linalg.det(g))
        if abs(det) < 1e-9 * max(1.0, float(np.abs(g).max()) ** 2):
            raise ValueError(f"differential.motor_to_joint {g.tolist()} is singular "
                             f"(det {det:.3g}): joints cannot be recovered from the motors")
        for i, d in enumerate(directions):
            if d not in (1, -1):
                raise ValueError(f"motors[{i}].direction = {d!r}: allowed 1 or -1")
        if len(directions) != 2 or len(zero_offsets) != 2:
            raise ValueError("the differential needs exactly two motors (directions, zero_offsets)")
        gi = np.linalg.inv(g)
        self._g = tuple(float(x) for x in g.ravel())
        self._gi = tuple(float(x) for x in gi.ravel())
        self.directions = (float(directions[0]), float(directions[1]))
        self.zero_offsets = (float(zero_offsets[0]), float(zero_offsets[1]))

    @classmethod
    def from_config(cls, differential: DifferentialConfig, ak: AkConfig) -> "Differential":
        """From a DifferentialConfig and the AkConfig (motors in the order motor_a, motor_b)."""
        motors = ak.motors
        if len(motors) != 2:
            raise ValueError(f"tail_motors.motors has {len(motors)} entries; the differential "
                             "needs exactly 2")
        return cls(differential.motor_to_joint, tuple(m.direction for m in motors),
                   tuple(m.zero_offset for m in motors))

    @property
    def matrix(self) -> np.ndarray:
        """G (motor -> joint), 2x2."""
        return np.array(self._g).reshape(2, 2)

    @property
    def inverse(self) -> np.ndarray:
        """G^-1 (joint -> motor), 2x2."""
        return np.array(self._gi).reshape(2, 2)

    # -- angles -------------------------------------------------------------------------
    def motor_from_raw(self, raw_a: float, raw_b: float) -> Pair:
        d, o = self.directions, self.zero_offsets
        return d[0] * (raw_a - o[0]), d[1] * (raw_b - o[1])

    def raw_from_motor(self, a: float, b: float) -> Pair:
        d, o = self.directions, self.zero_offsets
        return d[0] * a + o[0], d[1] * b + o[1]

    def joint_angles(self, raw_a: float, raw_b: float) -> Pair:
        """(pitch, yaw) from the two raw (unwrapped) motor positions."""
        a, b = self.motor_from_raw(raw_a, raw_b)
        g = self._g
        return g[0] * a + g[1] * b, g[2] * a + g[3] * b

    def raw_angles(self, pitch: float, yaw: float) -> Pair:
        """Raw motor positions that put the joints at (pitch, yaw)."""
        gi = self._gi
        return self.raw_from_motor(gi[0] * pitch + gi[1] * yaw, gi[2] * pitch + gi[3] * yaw)

    # -- rates and torques (no offsets) -------------------------------------------------
    def joint_velocities(self, raw_va: float, raw_vb: float) -> Pair:
        d, g = self.directions, self._g
        a, b = d[0] * raw_va, d[1] * raw_vb
        return g[0] * a + g[1] * b, g[2] * a + g[3] * b

    def raw_velocities(self, dpitch: float, dyaw: float) -> Pair:
        d, gi = self.directions, self._gi
        return (d[0] * (gi[0] * dpitch + gi[1] * dyaw),
                d[1] * (gi[2] * dpitch + gi[3] * dyaw))

    def raw_torques(self, tau_pitch: float, tau_yaw: float) -> Pair:
        """Raw motor torque commands for joint torques: tau_motor = G^T tau_joint."""
        d, g = self.directions, self._g
        return (d[0] * (g[0] * tau_pitch + g[2] * tau_yaw),
                d[1] * (g[1] * tau_pitch + g[3] * tau_yaw))

    def joint_torques(self, raw_ta: float, raw_tb: float) -> Pair:
        """Joint torques from measured raw motor torques: tau_joint = G^-T tau_motor."""
        d, gi = self.directions, self._gi
        a, b = d[0] * raw_ta, d[1] * raw_tb
        return gi[0] * a + gi[2] * b, gi[1] * a + gi[3] * b


class LengthGearing:
    """Telescoping drive: tachometer counts <-> motor turns <-> worm output turns <-> metres.

    Tachometer: 6 counts per electrical revolution, i.e. 3 * magnet poles per motor turn;
    ERPM = mechanical RPM * pole pairs (vesc/PROTOCOL.md section 8). `sign` is +1 when the counts grow as
    the tail extends (VescConfig.extend_positive).
    """

    __slots__ = ("motor_poles", "worm_ratio", "length_per_output_turn", "sign",
                 "counts_per_motor_turn", "metres_per_count", "mps_per_erpm")

    def __init__(self, motor_poles: int, worm_ratio: float, length_per_output_turn: float,
                 extend_positive: bool) -> None:
        if not (isinstance(motor_poles, int) and motor_poles >= 2 and motor_poles % 2 == 0):
            raise ValueError(f"vesc.motor_poles = {motor_poles!r}: must be an even integer >= 2 "
                             "(magnet poles, not pole pairs)")
        for name, v in (("worm_ratio", worm_ratio),
                        ("length_per_output_turn", length_per_output_turn)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"vesc.{name} = {v!r}: must be a finite number > 0")
        self.motor_poles = motor_poles
        self.worm_ratio = float(worm_ratio)
        self.length_per_output_turn = float(length_per_output_turn)
        self.sign = 1.0 if extend_positive else -1.0
        self.counts_per_motor_turn = 3 * motor_poles
        self.metres_per_count = (self.sign * self.length_per_output_turn
                                 / (self.worm_ratio * self.counts_per_motor_turn))
        pole_pairs = motor_poles // 2
        self.mps_per_erpm = (self.sign * self.length_per_output_turn
                             / (60.0 * pole_pairs * self.worm_ratio))

    @classmethod
    def from_config(cls, vesc: VescConfig) -> "LengthGearing":
        return cls(vesc.motor_poles, vesc.worm_ratio, vesc.length_per_output_turn,
                   vesc.extend_positive)

    def metres(self, counts: float) -> float:
        """Length change for a tachometer change (signed: positive = extension)."""
        return counts * self.metres_per_count

    def counts(self, metres: float) -> float:
        """Tachometer change for a length change (exact inverse of `metres`)."""
        return metres / self.metres_per_count

    def speed(self, erpm: float) -> float:
        """Extension speed (m/s, positive = extending) for an ERPM."""
        return erpm * self.mps_per_erpm

    def erpm(self, speed: float) -> float:
        """ERPM for an extension speed (exact inverse of `speed`)."""
        return speed / self.mps_per_erpm
