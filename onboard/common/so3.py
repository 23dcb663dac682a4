"""Rotations as unit quaternions stored (x, y, z, w), as the design paper writes them.

One module so the daemon, the planner and the harness agree on every convention:
body-to-world rotations, body-frame angular velocity (dq/dt = 1/2 q (x) (omega, 0)),
intrinsic Z-Y-X Euler angles printed [yaw, pitch, roll]. All functions take (..., 4)
or (..., 3) arrays and broadcast; none allocates more than it returns.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

Quat = tuple[float, float, float, float]

_EPS = 1e-12


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with w >= 0 (the same rotation, one sign, so plans compare)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a (x) b: rotate by b first, then by a."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) mapping body vectors to world vectors."""
    q = np.asarray(q, dtype=float)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - z * w)
    r[..., 0, 2] = 2 * (x * z + y * w)
    r[..., 1, 0] = 2 * (x * y + z * w)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - x * w)
    r[..., 2, 0] = 2 * (x * z - y * w)
    r[..., 2, 1] = 2 * (y * z + x * w)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def quat_exp(v: np.ndarray) -> np.ndarray:
    """Quaternion of a rotation vector (axis * angle)."""
    v = np.asarray(v, dtype=float)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle -> 1/2 as angle -> 0 (Taylor series keeps it exact near zero).
    small = angle < 1e-6
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / safe)
    return np.concatenate([v * k, np.cos(half)], axis=-1)


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector of a quaternion, on the shortest path (angle in [0, pi])."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., 3:4] < 0.0, -q, q)
    vec = q[..., :3]
    s = np.linalg.norm(vec, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., 3:4])
    small = s < 1e-9
    k = np.where(small, 2.0 / np.maximum(q[..., 3:4], _EPS), angle / np.where(small, 1.0, s))
    return vec * k


def geodesic_angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation taking q1 to q2: the attitude error the paper reports."""
    d = np.abs(np.sum(np.asarray(q1, dtype=float) * np.asarray(q2, dtype=float), axis=-1))
    return 2.0 * np.arccos(np.clip(d, -1.0, 1.0))


def quat_from_ypr(yaw: float | np.ndarray, pitch: float | np.ndarray, roll: float | np.ndarray) -> np.ndarray:
    """Intrinsic Z-Y-X Euler angles (rad) to a quaternion: Rz(yaw) Ry(pitch) Rx(roll)."""
    cy, sy = np.cos(np.asarray(yaw) / 2), np.sin(np.asarray(yaw) / 2)
    cp, sp = np.cos(np.asarray(pitch) / 2), np.sin(np.asarray(pitch) / 2)
    cr, sr = np.cos(np.asarray(roll) / 2), np.sin(np.asarray(roll) / 2)
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


def quat_to_ypr(q: np.ndarray) -> np.ndarray:
    """Quaternion to intrinsic Z-Y-X Euler angles (..., 3) as [yaw, pitch, roll] in rad."""
    q = np.asarray(q, dtype=float)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    return np.stack([yaw, pitch, roll], axis=-1)


def heading(q: np.ndarray) -> np.ndarray:
    """Heading (rad) of the body x axis projected on the world xy-plane; 0 if it points up or down."""
    r = quat_to_rot(q)
    return np.arctan2(r[..., 1, 0], r[..., 0, 0])


def quat_from_heading(yaw: float | np.ndarray) -> np.ndarray:
    """Rotation about world z by yaw."""
    yaw = np.asarray(yaw, dtype=float)
    zeros = np.zeros_like(yaw)
    return np.stack([zeros, zeros, np.sin(yaw / 2), np.cos(yaw / 2)], axis=-1)


def remove_heading(q: np.ndarray) -> np.ndarray:
    """The tilt part of q: q with its heading rotation about world z taken out (yaw of Z-Y-X = 0)."""
    return quat_normalize(quat_mul(quat_conj(quat_from_heading(heading(q))), q))


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate body vector(s) v into the world frame."""
    return np.einsum("...ij,...j->...i", quat_to_rot(q), np.asarray(v, dtype=float))


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix [v]x, so skew(a) @ b == cross(a, b)."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], axis=-1),
            np.stack([v[..., 2], z, -v[..., 0]], axis=-1),
            np.stack([-v[..., 1], v[..., 0], z], axis=-1),
        ],
        axis=-2,
    )


# -- scalar versions for the control tick (a numpy call costs more than this arithmetic on a Pi) --

def qmul(a: Sequence[float], b: Sequence[float]) -> Quat:
    """Hamilton product a (x) b of two (x, y, z, w) quaternions, scalar code."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def qexp(x: float, y: float, z: float) -> Quat:
    """Quaternion of the rotation vector (x, y, z), scalar code."""
    angle = math.sqrt(x * x + y * y + z * z)
    k = 0.5 - angle * angle / 48.0 if angle < 1e-6 else math.sin(0.5 * angle) / angle
    return (x * k, y * k, z * k, math.cos(0.5 * angle))


def qlog(q: Sequence[float]) -> tuple[float, float, float]:
    """Rotation vector of q on the shortest path, scalar code."""
    x, y, z, w = q
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    k = 2.0 / max(w, 1e-12) if s < 1e-9 else 2.0 * math.atan2(s, w) / s
    return (x * k, y * k, z * k)


def qconj(q: Sequence[float]) -> Quat:
    """Inverse of a unit quaternion, scalar code."""
    return (-q[0], -q[1], -q[2], q[3])


def qfrom_ypr(yaw: float, pitch: float, roll: float) -> Quat:
    """Intrinsic Z-Y-X Euler angles (rad) to a quaternion, Rz(yaw) Ry(pitch) Rx(roll), scalar code."""
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def qto_rot(q: Sequence[float]) -> tuple[float, ...]:
    """Row-major 3x3 rotation matrix (body to world) of a unit quaternion, scalar code."""
    x, y, z, w = q
    return (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y))
