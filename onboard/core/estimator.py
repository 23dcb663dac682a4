"""The daemon's state estimate: body attitude and rate from the IMU, tail state from the drives.

Body: the LPMS reports its own (sensor) frame; the body frame follows through the mount
rotation R_bs (robot.imu.mount_rpy_deg, sensor frame in the body frame, intrinsic Z-Y-X from
[roll, pitch, yaw]): q_wb = q_ws (x) conj(q_bs), omega_b = R_bs omega_s, a_b = R_bs a_s.
Tail: joints (pitch, yaw) and their rates from the two motors through the differential, the
length and its rate from the VESC's tachometer.

Scalar arithmetic on preallocated slots: this runs every 2 ms on a Pi 3B+, where one numpy call
costs more than the whole update. A sample that lacks a field or holds a non-finite value is
counted and not used: the previous estimate stays, and its age shows it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

from onboard.common.so3 import Quat, qconj, qfrom_ypr, qmul, qto_rot
from onboard.drivers.transmission import Differential

Vec3 = tuple[float, float, float]

NAN = math.nan


@dataclass
class EstimatorCounters:
    samples: int = 0
    rejected: int = 0        # missing field or non-finite value
    tail_updates: int = 0


class Estimate:
    """The latest estimate; the estimator overwrites its slots in place every tick."""

    __slots__ = ("t", "sensor_timestamp", "quat", "omega", "acc", "pitch", "yaw", "dpitch", "dyaw",
                 "length", "dlength", "motor_torque", "motor_temp", "tail_t")

    def __init__(self) -> None:
        self.t = -math.inf                   # time of the IMU sample (injected clock)
        self.sensor_timestamp = 0
        self.quat: Quat = (0.0, 0.0, 0.0, 1.0)  # body to world, (x, y, z, w)
        self.omega: Vec3 = (0.0, 0.0, 0.0)      # body rate, body frame, rad/s
        self.acc: Vec3 = (NAN, NAN, NAN)        # specific force, body frame, m/s^2
        self.pitch = NAN
        self.yaw = NAN
        self.dpitch = NAN
        self.dyaw = NAN
        self.length = NAN
        self.dlength = NAN
        self.motor_torque: tuple[float, float] = (NAN, NAN)
        self.motor_temp: tuple[float, float] = (NAN, NAN)
        self.tail_t = -math.inf              # time of the older of the two motor replies


class Estimator:
    """IMU samples and drive states -> Estimate (see the module docstring for the frames)."""

    def __init__(self, mount_rpy_deg: Sequence[float], differential: Differential) -> None:
        self.differential = differential
        g = differential.matrix.ravel().tolist()
        self._joints = (*differential.directions, *differential.zero_offsets, *g)
        roll, pitch, yaw = (math.radians(float(v)) for v in mount_rpy_deg)
        q_bs = qfrom_ypr(yaw, pitch, roll)
        self._identity = all(abs(float(v)) == 0.0 for v in mount_rpy_deg)
        self._q_sb: Quat = qconj(q_bs)
        self._r_bs = qto_rot(q_bs)
        self.estimate = Estimate()
        self.counters = EstimatorCounters()

    def _rotate(self, v: Sequence[float]) -> Vec3:
        r = self._r_bs
        return (r[0] * v[0] + r[1] * v[1] + r[2] * v[2],
                r[3] * v[0] + r[4] * v[1] + r[5] * v[2],
                r[6] * v[0] + r[7] * v[1] + r[8] * v[2])

    def update_imu(self, sample: Any) -> bool:
        """Take one lpms.ImuSample; False (counted, estimate unchanged) if it cannot be used."""
        quat = sample.quat
        gyro = sample.gyro
        if gyro is None:
            gyro = sample.angular_velocity or sample.gyro_bias_calibrated or sample.gyro_raw
        acc = sample.acc
        if acc is None:
            acc = sample.acc_raw
        if quat is None or gyro is None or acc is None:
            self.counters.rejected += 1
            return False
        # A NaN or inf makes a sum non-finite (builtin sum loops in C; the checks inline).
        sq, sg, sa = sum(quat, 0.0), sum(gyro, 0.0), sum(acc, 0.0)
        if sq - sq != 0.0 or sg - sg != 0.0 or sa - sa != 0.0:
            self.counters.rejected += 1
            return False
        e = self.estimate
        if self._identity:
            e.quat, e.omega, e.acc = tuple(quat), tuple(gyro), tuple(acc)
        else:
            e.quat = qmul(quat, self._q_sb)
            e.omega = self._rotate(gyro)
            e.acc = self._rotate(acc)
        e.t = sample.t
        e.sensor_timestamp = sample.timestamp
        self.counters.samples += 1
        return True

    def update_tail(self, motor_a: Any, motor_b: Any, length: float | None, length_rate: float) -> None:
        """Motor states (ak60_device.MotorState or None) and the VESC length (None: unknown)."""
        e = self.estimate
        if motor_a is not None and motor_b is not None:
            # Differential.joint_angles and joint_velocities, inline (the same arithmetic)
            da, db, oa, ob, g0, g1, g2, g3 = self._joints
            a, b = da * (motor_a.position - oa), db * (motor_b.position - ob)
            e.pitch, e.yaw = g0 * a + g1 * b, g2 * a + g3 * b
            a, b = da * motor_a.velocity, db * motor_b.velocity
            e.dpitch, e.dyaw = g0 * a + g1 * b, g2 * a + g3 * b
            e.motor_torque = (motor_a.torque, motor_b.torque)
            ca, cb = motor_a.temperature_c, motor_b.temperature_c
            e.motor_temp = (NAN if ca is None else float(ca), NAN if cb is None else float(cb))
            ta, tb = motor_a.t, motor_b.t
            e.tail_t = ta if ta < tb else tb
        else:
            e.pitch = e.yaw = e.dpitch = e.dyaw = NAN
            e.motor_torque = (NAN, NAN)
            e.tail_t = -math.inf
        if length is None:
            e.length = e.dlength = NAN
        else:
            e.length, e.dlength = length, length_rate
        self.counters.tail_updates += 1
