"""Tracking law of the flight phase: tau = tau_ref + K (x (-) x_ref) on the plan's tangent state.

Per plan (once, at release, when the plan and the release heading are known) `PlanTracker`
precomputes everything a tick needs: cubic Hermite coefficients of the configuration part of the
reference (position, rotation on SO(3) as a tangent vector at each knot, tail joints) with the
velocity parts as derivatives, and the knot-to-knot slopes of everything interpolated linearly
(velocities, feed-forward inputs, gains), as plain floats per segment. A tick then costs a
few cubics and lerps, a handful of scalar quaternion products and one (nu x ndx) mat-vec, all
in Python floats: on a Pi one numpy call on a small array costs more than that arithmetic.

Conventions (the plan's, `onboard/plans/records.py`):
  x  = (p, quat xyzw, q_t, dp world, omega body, dq_t)
  dx = (dp, dtheta, dq_t, ddp, domega, ddq_t), dtheta body frame: R = R_ref Exp(dtheta),
       so dtheta = log(q_ref^-1 (x) q). u = u_ref + K dx (the DDP's sign: K acts on x - x_ref).
  p and dp are not measured in flight: their error is taken as zero (the reference is used).
  The plan is made for its own initial heading; the reference is rotated about world z by the
  release heading (q_ref_world = Rz(h) (x) q_ref) before the error is formed.

Where the joint PD runs (decided): on the Pi, with the motors in pure torque mode (MIT kp = kd
= 0, t_ff = the law's torque). Why:
  * K couples body attitude and body rate to the tail torques; only the Pi knows the attitude,
    so at least that part must run here, at the IMU's 500 Hz.
  * The joint block of K is a full, time-varying 2x2 matrix in (pitch, yaw); the motors see
    motor angles through the differential, where it becomes G^T K_q G: the MIT PD of each motor
    can only hold the diagonal, must be >= 0 (DDP gains need not be), is quantised to 0.12 N m /
    rad, and would need p_des in raw motor coordinates with the +-12.5 rad wrap. Splitting the
    law across two loops with different delays also changes the closed loop the DDP designed.
  * The latency the motor loop would save is small against the tail's dynamics: a joint
    stiffness of ~100 N m/rad on ~0.3 kg m^2 is ~18 rad/s; one 2 ms tick plus a CAN round trip
    (~3 ms) costs ~0.05 rad of phase, which the DDP's margins absorb.
  The motors' own PD is used where it is the right tool: pure damping (IDLE, STANCE, FAULT; it
  keeps damping at the motor's loop rate even if the Pi stops commanding) and holding the zero
  pose while ARMED (a fixed set point and positive gains).
"""
from __future__ import annotations

import array
import functools
import math
from typing import Any, NamedTuple, Sequence

import numpy as np

from onboard.common import so3
from onboard.common.so3 import Quat
from onboard.common.so3 import qconj as _conj, qexp as _qexp, qlog as _qlog, qmul as _qmul


# -- the tangent convention, shared with the planner -------------------------------------------

def _layout(nx: int) -> int:
    """Number of tail coordinates (2 or 3) of a state of size nx."""
    if nx not in (17, 19):
        raise ValueError(f"state size {nx} is neither 2-DoF (17) nor 3-DoF (19)")
    return (nx - 13) // 2


def state_integrate(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """x (+) dx: R Exp(dtheta) for the attitude (body-frame right perturbation), + for the rest."""
    x = np.asarray(x, dtype=float)
    dx = np.asarray(dx, dtype=float)
    nq = _layout(x.shape[-1])
    out = x.copy()
    out[0:3] += dx[0:3]
    out[3:7] = so3.quat_mul(x[3:7], so3.quat_exp(dx[3:6]))
    out[7:7 + nq] += dx[6:6 + nq]
    out[7 + nq:] += dx[6 + nq:]
    return out


def state_difference(x_ref: np.ndarray, x: np.ndarray) -> np.ndarray:
    """x (-) x_ref, the inverse of state_integrate: dtheta = log(q_ref^-1 (x) q)."""
    x_ref = np.asarray(x_ref, dtype=float)
    x = np.asarray(x, dtype=float)
    nq = _layout(x.shape[-1])
    dx = np.empty(x.shape[-1] - 1)
    dx[0:3] = x[0:3] - x_ref[0:3]
    dx[3:6] = so3.quat_log(so3.quat_mul(so3.quat_conj(x_ref[3:7]), x[3:7]))
    dx[6:6 + nq] = x[7:7 + nq] - x_ref[7:7 + nq]
    dx[6 + nq:] = x[7 + nq:] - x_ref[7 + nq:]
    return dx


def right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """J_r^-1(phi) (..., 3, 3): d/dt log(R_k^-1 R) = J_r^-1 omega for body rate omega."""
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)[..., None, None]
    s = so3.skew(phi)
    small = theta < 1e-5
    safe = np.where(small, 1.0, theta)
    coef = np.where(small, 1.0 / 12.0,
                    1.0 / safe**2 - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(np.where(small, 1.0, safe))))
    return np.eye(3) + 0.5 * s + coef * (s @ s)


# -- the tracker --------------------------------------------------------------------------------

class ControlOutput(NamedTuple):
    """The law's raw output; core.safety.TailSafety.tracking limits and mixes it."""

    tau_pitch: float           # N m, joint
    tau_yaw: float
    length_rate: float         # m/s (0 for a 2-DoF plan)
    attitude_error: float      # rad, |dtheta| to the reference


def _hermite(p0: np.ndarray, p1: np.ndarray, d0: np.ndarray, d1: np.ndarray) -> np.ndarray:
    """Coefficients (..., 4, n) of the cubic in tau in [0, 1] with these end values and slopes."""
    return np.stack([p0, d0, 3.0 * (p1 - p0) - 2.0 * d0 - d1, 2.0 * (p0 - p1) + d0 + d1], axis=-2)


def _coefficients(xs: np.ndarray, us: np.ndarray, K: np.ndarray, h: np.ndarray, quats_w: np.ndarray,
                  nq: int) -> tuple[np.ndarray, ...]:
    """Per segment (n knot intervals, then the held final state as segment n, tau = 0): cubic
    Hermite coefficients (4, [p(3), r(3), q_t]) of the configuration, with r the rotation
    tangent at the segment's first knot; start and change of the linear parts [dp, omega, dq_t,
    u]; start and change of the gains. The final state: the last configuration, no
    feed-forward once the plan is over, the last gains."""
    v = 7 + nq  # index of dp
    pos = np.concatenate([xs[:, 0:3], xs[:, 7:7 + nq]], axis=1)
    dpos = np.concatenate([xs[:, v:v + 3], xs[:, v + 6:v + 6 + nq]], axis=1)
    omega = xs[:, v + 3:v + 6]
    hcol = h[:, None]
    phi = so3.quat_log(so3.quat_mul(so3.quat_conj(quats_w[:-1]), quats_w[1:]))
    w1 = np.einsum("kij,kj->ki", right_jacobian_inv(phi), omega[1:])
    c_pos = _hermite(pos[:-1], pos[1:], hcol * dpos[:-1], hcol * dpos[1:])
    c_rot = _hermite(np.zeros_like(phi), phi, hcol * omega[:-1], hcol * w1)
    c_conf = np.concatenate([c_pos[..., :3], c_rot, c_pos[..., 3:]], axis=-1)  # (n, 4, 6 + nq)
    # Linear parts: velocities (dp, omega, dq_t), inputs, gains; u and K are held at the end.
    vel = xs[:, v:]
    u_ext = np.concatenate([us, us[-1:]], axis=0)
    lin = np.concatenate([vel, u_ext], axis=1)
    k_ext = np.concatenate([K, K[-1:]], axis=0)
    final_conf = np.zeros((1, 4, c_conf.shape[2]))
    final_conf[0, 0] = np.concatenate([xs[-1, 0:3], np.zeros(3), xs[-1, 7:7 + nq]])
    final_lin = lin[-1:].copy()
    final_lin[0, vel.shape[1]:] = 0.0
    c_conf = np.concatenate([c_conf, final_conf])
    lin0 = np.concatenate([lin[:-1], final_lin])
    dlin = np.concatenate([lin[1:] - lin[:-1], np.zeros_like(final_lin)])
    dk = np.concatenate([k_ext[1:] - k_ext[:-1], np.zeros_like(K[-1:])])
    return c_conf, lin0, dlin, k_ext, dk


def _measured(nq: int) -> list[int]:
    """Tangent entries the law reads: dtheta, dq_t, domega, ddq_t. Position and linear velocity
    are not measured in flight (their error is zero), so their gain columns never matter."""
    return [3, 4, 5, *range(6, 6 + nq), *range(9 + nq, 12 + 2 * nq)]


def _laws(knot_quat: Sequence[Quat], c_conf: np.ndarray, lin0: np.ndarray, dlin: np.ndarray,
          k0: np.ndarray, dk: np.ndarray, nq: int) -> tuple[array.array, int]:
    """Per segment, what `_law_2dof` / `_law_3dof` read, as one flat row of floats: knot quat,
    rotation-tangent cubics (3 x 4 coefficients), joint cubics (nq x 4), (start, slope) pairs of
    omega(3), dq_t(nq), u(nu), one gain row per input (the measured columns at the start, then
    their slopes). All rows in one array('d') with their stride: 8 bytes a number, where a
    tuple of Python floats costs ~32 (a 330-plan library: ~40 MB instead of ~190 MB)."""
    cols = _measured(nq)
    n1, nu = k0.shape[0], k0.shape[1]
    parts = [np.asarray(knot_quat, dtype=float)[:n1],
             c_conf[:, :, 3:6].transpose(0, 2, 1).reshape(n1, 12),
             c_conf[:, :, 6:6 + nq].transpose(0, 2, 1).reshape(n1, 4 * nq),
             np.stack([lin0[:, 3:], dlin[:, 3:]], axis=2).reshape(n1, -1)]
    parts += [np.concatenate([k0[:, i, cols], dk[:, i, cols]], axis=1) for i in range(nu)]
    rows = np.ascontiguousarray(np.concatenate(parts, axis=1), dtype=np.float64)
    return array.array("d", rows.tobytes()), rows.shape[1]


def _attitude_error(ax: float, ay: float, az: float, aw: float, rx: float, ry: float, rz: float,
                    quat: Sequence[float]) -> tuple[Quat, float, float, float]:
    """q_ref = kq (x) Exp(r) (kq = (ax, ay, az, aw)) and dtheta = log(q_ref^-1 (x) quat):
    so3.qexp, qmul, qconj, qmul and qlog in one function (the calls cost about a third of this
    arithmetic)."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    k = 0.5 - angle * angle / 48.0 if angle < 1e-6 else math.sin(0.5 * angle) / angle
    bx, by, bz, bw = rx * k, ry * k, rz * k, math.cos(0.5 * angle)
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    w = aw * bw - ax * bx - ay * by - az * bz
    qx, qy, qz, qw = quat
    ex = w * qx - x * qw - y * qz + z * qy
    ey = w * qy + x * qz - y * qw - z * qx
    ez = w * qz - x * qy + y * qx - z * qw
    ew = w * qw + x * qx + y * qy + z * qz
    if ew < 0.0:
        ex, ey, ez, ew = -ex, -ey, -ez, -ew
    s = math.sqrt(ex * ex + ey * ey + ez * ez)
    k = 2.0 / max(ew, 1e-12) if s < 1e-9 else 2.0 * math.atan2(s, ew) / s
    return (x, y, z, w), ex * k, ey * k, ez * k


# The law of one tick, per tail layout: e = the measured tangent error, u = u_ref + (K0 + tau dK) e.
# Returns (q_ref, dx (the full tangent, zeros for p and dp), u_ref, u, |dtheta|). Written out
# per layout: slices, zips, comprehensions and sum(map(...)) over these few floats cost more
# than the arithmetic (the general form took ~16 us on x86, this ~7).

def _law_2dof(law: Sequence[float], tau: float, quat: Sequence[float], omega: Sequence[float],
              q_t: Sequence[float], dq_t: Sequence[float]) -> tuple[Any, ...]:
    (qx, qy, qz, qw, a0, a1, a2, a3, b0, b1, b2, b3, c0, c1, c2, c3,
     p0, p1, p2, p3, y0, y1, y2, y3,
     wx, dwx, wy, dwy, wz, dwz, vp, dvp, vy, dvy, ua, dua, ub, dub, *gains) = law
    q_ref, d0, d1, d2 = _attitude_error(qx, qy, qz, qw, a0 + tau * (a1 + tau * (a2 + tau * a3)),
                                        b0 + tau * (b1 + tau * (b2 + tau * b3)),
                                        c0 + tau * (c1 + tau * (c2 + tau * c3)), quat)
    ka, kb = gains[:20], gains[20:]
    ep = q_t[0] - (p0 + tau * (p1 + tau * (p2 + tau * p3)))
    ey = q_t[1] - (y0 + tau * (y1 + tau * (y2 + tau * y3)))
    ox, oy, oz = omega
    ewx, ewy, ewz = ox - (wx + tau * dwx), oy - (wy + tau * dwy), oz - (wz + tau * dwz)
    evp, evy = dq_t[0] - (vp + tau * dvp), dq_t[1] - (vy + tau * dvy)
    ra, rb = ua + tau * dua, ub + tau * dub
    k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, s0, s1, s2, s3, s4, s5, s6, s7, s8, s9 = ka
    la = ra + ((k0 + tau * s0) * d0 + (k1 + tau * s1) * d1 + (k2 + tau * s2) * d2 + (k3 + tau * s3) * ep
               + (k4 + tau * s4) * ey + (k5 + tau * s5) * ewx + (k6 + tau * s6) * ewy
               + (k7 + tau * s7) * ewz + (k8 + tau * s8) * evp + (k9 + tau * s9) * evy)
    k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, s0, s1, s2, s3, s4, s5, s6, s7, s8, s9 = kb
    lb = rb + ((k0 + tau * s0) * d0 + (k1 + tau * s1) * d1 + (k2 + tau * s2) * d2 + (k3 + tau * s3) * ep
               + (k4 + tau * s4) * ey + (k5 + tau * s5) * ewx + (k6 + tau * s6) * ewy
               + (k7 + tau * s7) * ewz + (k8 + tau * s8) * evp + (k9 + tau * s9) * evy)
    return (q_ref, (0.0, 0.0, 0.0, d0, d1, d2, ep, ey, 0.0, 0.0, 0.0, ewx, ewy, ewz, evp, evy), (ra, rb),
            (la, lb), math.sqrt(d0 * d0 + d1 * d1 + d2 * d2))


def _law_3dof(law: Sequence[float], tau: float, quat: Sequence[float], omega: Sequence[float],
              q_t: Sequence[float], dq_t: Sequence[float]) -> tuple[Any, ...]:
    (qx, qy, qz, qw, a0, a1, a2, a3, b0, b1, b2, b3, c0, c1, c2, c3,
     p0, p1, p2, p3, y0, y1, y2, y3, l0, l1, l2, l3,
     wx, dwx, wy, dwy, wz, dwz, vp, dvp, vy, dvy, vl, dvl,
     ua, dua, ub, dub, uc, duc, *gains) = law
    q_ref, d0, d1, d2 = _attitude_error(qx, qy, qz, qw, a0 + tau * (a1 + tau * (a2 + tau * a3)),
                                        b0 + tau * (b1 + tau * (b2 + tau * b3)),
                                        c0 + tau * (c1 + tau * (c2 + tau * c3)), quat)
    ka, kb, kc = gains[:24], gains[24:48], gains[48:]
    ep = q_t[0] - (p0 + tau * (p1 + tau * (p2 + tau * p3)))
    ey = q_t[1] - (y0 + tau * (y1 + tau * (y2 + tau * y3)))
    el = q_t[2] - (l0 + tau * (l1 + tau * (l2 + tau * l3)))
    ox, oy, oz = omega
    ewx, ewy, ewz = ox - (wx + tau * dwx), oy - (wy + tau * dwy), oz - (wz + tau * dwz)
    evp, evy, evl = dq_t[0] - (vp + tau * dvp), dq_t[1] - (vy + tau * dvy), dq_t[2] - (vl + tau * dvl)
    ra, rb, rc = ua + tau * dua, ub + tau * dub, uc + tau * duc
    k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, k10, k11, s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11 = ka
    la = ra + ((k0 + tau * s0) * d0 + (k1 + tau * s1) * d1 + (k2 + tau * s2) * d2 + (k3 + tau * s3) * ep
               + (k4 + tau * s4) * ey + (k5 + tau * s5) * el + (k6 + tau * s6) * ewx
               + (k7 + tau * s7) * ewy + (k8 + tau * s8) * ewz + (k9 + tau * s9) * evp
               + (k10 + tau * s10) * evy + (k11 + tau * s11) * evl)
    k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, k10, k11, s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11 = kb
    lb = rb + ((k0 + tau * s0) * d0 + (k1 + tau * s1) * d1 + (k2 + tau * s2) * d2 + (k3 + tau * s3) * ep
               + (k4 + tau * s4) * ey + (k5 + tau * s5) * el + (k6 + tau * s6) * ewx
               + (k7 + tau * s7) * ewy + (k8 + tau * s8) * ewz + (k9 + tau * s9) * evp
               + (k10 + tau * s10) * evy + (k11 + tau * s11) * evl)
    k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, k10, k11, s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11 = kc
    lc = rc + ((k0 + tau * s0) * d0 + (k1 + tau * s1) * d1 + (k2 + tau * s2) * d2 + (k3 + tau * s3) * ep
               + (k4 + tau * s4) * ey + (k5 + tau * s5) * el + (k6 + tau * s6) * ewx
               + (k7 + tau * s7) * ewy + (k8 + tau * s8) * ewz + (k9 + tau * s9) * evp
               + (k10 + tau * s10) * evy + (k11 + tau * s11) * evl)
    return (q_ref, (0.0, 0.0, 0.0, d0, d1, d2, ep, ey, el, 0.0, 0.0, 0.0, ewx, ewy, ewz, evp, evy, evl),
            (ra, rb, rc), (la, lb, lc), math.sqrt(d0 * d0 + d1 * d1 + d2 * d2))


class PlanTracker:
    """A plan made ready to track at one release heading: reference(s) and update(s, estimate).

    `s` is the time since release (s). Before 0 the first knot is used; after the last knot the
    final state is held with zero feed-forward (the plan is over; feedback keeps the attitude)
    and the last gains.
    """

    def __init__(self, plan: Any, heading: float = 0.0) -> None:
        t = np.asarray(plan.t, dtype=float)
        xs = np.asarray(plan.xs, dtype=float)
        us = np.asarray(plan.us, dtype=float)
        K = np.asarray(plan.K, dtype=float)
        n = us.shape[0]
        nq = _layout(xs.shape[1])
        nu, ndx = K.shape[1], K.shape[2]
        if t.shape != (n + 1,) or xs.shape[0] != n + 1 or K.shape[0] != n or ndx != xs.shape[1] - 1 or n < 1:
            raise ValueError(f"plan {getattr(plan, 'name', '?')!r}: inconsistent shapes t {t.shape}, "
                             f"xs {xs.shape}, us {us.shape}, K {K.shape}")
        self.name = getattr(plan, "name", "")
        self.nq, self.nu, self.ndx, self.n = nq, nu, ndx, n
        self.heading = heading
        self.t = t
        self.h = np.diff(t)
        self.t_end = float(t[-1])
        self._uniform = bool(np.allclose(self.h, self.h[0], rtol=1e-9, atol=0.0))
        self._dt = float(self.h[0])

        rz = so3.quat_from_heading(heading)
        quats = so3.quat_normalize(xs[:, 3:7])
        quats_w = so3.quat_mul(rz, quats)
        # Consecutive knots on the same hemisphere, so each segment rotates the short way.
        for k in range(1, n + 1):
            if np.dot(quats_w[k], quats_w[k - 1]) < 0.0:
                quats_w[k] = -quats_w[k]
        knot_quat = quats_w.tolist()
        self._final_quat = tuple(knot_quat[-1])
        self._final_conj = _conj(self._final_quat)

        c_conf, lin0, dlin, k_ext, dk = _coefficients(xs, us, K, self.h, quats_w, nq)
        # Plain Python floats per segment, and only what the law reads: a tick evaluates a
        # few cubics and lerps and the gain rows; each numpy call would cost more than that
        # arithmetic on a Pi. The full reference (`reference`, for tests and tools) is
        # recomputed from the plan on demand: a library's trackers live in the daemon's memory.
        self._laws, self._stride = _laws(knot_quat, c_conf, lin0, dlin, k_ext, dk, nq)
        self._plan_arrays = (xs, us, K, quats_w)
        self._nv = 6 + nq           # dp, omega, dq_t: where u starts in the linear part
        self._law = _law_2dof if nq == 2 else _law_3dof

        self._t_list = array.array("d", t.tobytes())     # knot times and steps, 8 bytes each
        self._h_list = array.array("d", self.h.tobytes())
        # The last tick's internals, for the log (`internals`; copies as arrays: dx, u_ref, u).
        self._dx: tuple[float, ...] = (0.0,) * ndx
        self._u_ref: tuple[float, ...] = (0.0,) * nu
        self._u: tuple[float, ...] = (0.0,) * nu
        self.q_ref: Quat = tuple(knot_quat[0])

    # -- reference --------------------------------------------------------------------------
    def _segment(self, s: float) -> tuple[int, float]:
        """Segment index and tau in [0, 1); index n (the held final state) from t_end on."""
        if s <= 0.0:
            return 0, 0.0
        if s >= self.t_end:
            return self.n, 0.0
        if self._uniform:
            k = min(int(s / self._dt), self.n - 1)
        else:
            k = min(int(np.searchsorted(self.t, s, side="right")) - 1, self.n - 1)
        return k, (s - self._t_list[k]) / self._h_list[k]

    def _attitude(self, k: int, r: Sequence[float]) -> Quat:
        """The reference attitude: knot k's quaternion turned by the interpolated tangent r."""
        return _qmul(tuple(self._plan_arrays[3][k].tolist()), _qexp(r[0], r[1], r[2]))

    @functools.cached_property
    def _reference_arrays(self) -> tuple[np.ndarray, ...]:
        xs, us, K, quats_w = self._plan_arrays
        return _coefficients(xs, us, K, self.h, quats_w, self.nq)

    def reference(self, s: float) -> tuple[Quat, np.ndarray, np.ndarray]:
        """(q_ref world, configuration [p, r, q_t], linear part [dp, omega, dq_t, u, K flat]) at s."""
        k, tau = self._segment(s)
        c_conf, lin0, dlin, k_ext, dk = self._reference_arrays
        c = c_conf[k]
        pos = c[0] + tau * (c[1] + tau * (c[2] + tau * c[3]))
        lin = np.concatenate([lin0[k] + tau * dlin[k], (k_ext[k] + tau * dk[k]).ravel()])
        return self._attitude(k, pos[3:6].tolist()), pos, lin

    def reference_state(self, s: float) -> np.ndarray:
        """The full reference state x_ref(s) in the plan's coordinates (world heading applied)."""
        q_ref, pos, lin = self.reference(s)
        nq = self.nq
        x = np.empty(13 + 2 * nq)
        x[0:3] = pos[0:3]
        x[3:7] = q_ref
        x[7:7 + nq] = pos[6:6 + nq]
        x[7 + nq:] = lin[:self._nv]
        return x

    # -- law --------------------------------------------------------------------------------
    def target_error(self, quat: Sequence[float]) -> float:
        """Angle (rad) from the body attitude to the plan's final attitude (the retract test)."""
        lx, ly, lz = _qlog(_qmul(_conj(self._final_quat), quat))
        return math.sqrt(lx * lx + ly * ly + lz * lz)

    def plan_frame_error(self, rz_inv: Sequence[float], quat: Sequence[float]) -> tuple[Quat, float]:
        """(q_plan = rz_inv (x) quat, target_error(q_plan)): the body attitude in the plan's frame
        (rz_inv undoes the release heading) and its angle to the final attitude, in one call
        (the daemon's tick needs both)."""
        ax, ay, az, aw = rz_inv
        bx, by, bz, bw = quat
        x = aw * bx + ax * bw + ay * bz - az * by
        y = aw * by - ax * bz + ay * bw + az * bx
        z = aw * bz + ax * by - ay * bx + az * bw
        w = aw * bw - ax * bx - ay * by - az * bz
        lx, ly, lz = _qlog(_qmul(self._final_conj, (x, y, z, w)))
        return (x, y, z, w), math.sqrt(lx * lx + ly * ly + lz * lz)

    def update(self, s: float, quat: Sequence[float], omega: Sequence[float],
               q_t: Sequence[float], dq_t: Sequence[float]) -> ControlOutput:
        """One control tick: estimate (body quat xyzw, body rate, tail joints and rates) -> commands.

        Only what the law reads is evaluated (`_laws`: the measured error entries' gains, the
        reference's rotation, joint, rate and input parts), in straight-line float arithmetic.
        """
        k, tau = self._segment(s)
        st = self._stride
        q_ref, self._dx, u_ref, u, att_err = self._law(self._laws[k * st:k * st + st], tau, quat, omega, q_t, dq_t)
        self._u_ref, self._u, self.q_ref = u_ref, u, q_ref
        return ControlOutput(u[0], u[1], u[2] if self.nu == 3 else 0.0, att_err)

    @property
    def dx(self) -> np.ndarray:
        """Last tangent error (a copy)."""
        return np.array(self._dx)

    @property
    def u_ref(self) -> np.ndarray:
        """Last feed-forward (a copy)."""
        return np.array(self._u_ref)

    @property
    def u(self) -> np.ndarray:
        """Last law output before saturation (a copy)."""
        return np.array(self._u)

    def internals(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """The last tick's (dx, u_ref, u) as the tuples update() made: the daemon logs them every
        tick, where three array copies would cost more than the law's arithmetic."""
        return self._dx, self._u_ref, self._u
