"""Symbolic tSRBD: equations of motion and discrete steps as CasADi SX expressions.

Everything the numeric model evaluates is built here once per (parameters, tail, scheme):
the mass matrix and bias of the Lagrangian, the forward dynamics, the 3-DoF length-rate jump,
one discrete step and its tangent-space Jacobians.

Equations of motion. Coordinates q = (p, R, q_t), velocities v = (dp world, omega body, dq_t).
T(R, q_t, v) is the kinetic energy of body + tail, V the potential. Because omega is a
body-frame quasi-velocity, the rotational rows are the Euler-Poincare equations
    d/dt (dT/domega) - (dT/domega) x omega - grad_theta L = 0,
where grad_theta is the derivative along the right perturbation R <- R (I + [theta]x) at
theta = 0; the other rows are ordinary Lagrange equations. With pi = dT/dv = M v this gives
    M vdot + b = S^T tau,   b = (dpi/dq) qdot - (-dV/dp, pi_w x omega + grad_theta L, dL/dq_t).
M is solved by eliminating the translation block (it is (m_b + m_t) I exactly) with a Schur
complement and an unpivoted symbolic Cholesky on the rest (5x5 / 6x6, SPD away from the
point-mass singularity at yaw = +-90 deg).
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from host_tools.model_params import ModelParams

SCHEMES = ("rk4", "rk4_mujoco", "rk4_mujoco3")


@dataclass(frozen=True)
class Layout:
    """Index layout of state, tangent and input for one tail variant."""

    nt: int  # tail coordinates: 2 (pitch, yaw) or 3 (+ length)

    @property
    def nq(self) -> int:  # p, quat, q_t
        return 7 + self.nt

    @property
    def nv(self) -> int:  # dp, omega, dq_t
        return 6 + self.nt

    @property
    def nx(self) -> int:
        return self.nq + self.nv

    @property
    def ndx(self) -> int:
        return 2 * self.nv

    @property
    def nu(self) -> int:
        return self.nt


# ---------------------------------------------------------------- quaternion algebra (x, y, z, w)
def qmul(a: ca.SX, b: ca.SX) -> ca.SX:
    ax, ay, az, aw = a[0], a[1], a[2], a[3]
    bx, by, bz, bw = b[0], b[1], b[2], b[3]
    return ca.vertcat(
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def skew(v: ca.SX) -> ca.SX:
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]),
        ca.horzcat(v[2], 0, -v[0]),
        ca.horzcat(-v[1], v[0], 0),
    )


def rot(q: ca.SX) -> ca.SX:
    """Rotation of q / |q|: RK4 stages carry a slightly non-unit quaternion (4 coordinates)."""
    v = q[0:3]
    w = q[3]
    n2 = ca.dot(q, q)
    sv = skew(v)
    return ca.SX.eye(3) + (2.0 / n2) * (w * sv + sv @ sv)


def quat_exp(phi: ca.SX) -> ca.SX:
    """exp of a rotation vector, smooth through 0 (no sqrt of 0 in any branch, so AD is finite)."""
    n2 = ca.dot(phi, phi)
    small = n2 < 1e-12
    angle = ca.sqrt(ca.if_else(small, 1.0, n2))
    k = ca.if_else(small, 0.5 - n2 / 48.0, ca.sin(angle / 2) / angle)
    w = ca.if_else(small, 1.0 - n2 / 8.0, ca.cos(angle / 2))
    return ca.vertcat(k * phi, w)


def rot_y(a: ca.SX) -> ca.SX:
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))


def rot_z(a: ca.SX) -> ca.SX:
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


# ---------------------------------------------------------------- kinematics and energies
def tail_offset(par: ModelParams, qt: ca.SX, length: float) -> ca.SX:
    """Tail end mass relative to the body CoM, body frame: r + Ry(pitch) Rz(yaw) (-l, 0, 0)."""
    ell = qt[2] if qt.numel() == 3 else length
    r_bt = rot_y(qt[0]) @ rot_z(qt[1])
    return ca.DM(par.tail_base) + r_bt @ ca.vertcat(-ell, 0, 0)


def tail_omega(qt: ca.SX, w: ca.SX, dqt: ca.SX) -> ca.SX:
    """Angular velocity of the tail frame, in the tail frame."""
    r_bt = rot_y(qt[0]) @ rot_z(qt[1])
    w_rel = ca.vertcat(0, dqt[0], 0) + dqt[1] * (rot_y(qt[0]) @ ca.vertcat(0, 0, 1))
    return r_bt.T @ (w + w_rel)


@dataclass(frozen=True)
class Symbols:
    """The state split into named symbolic parts plus the perturbation theta."""

    p: ca.SX
    quat: ca.SX
    qt: ca.SX
    dp: ca.SX
    w: ca.SX
    dqt: ca.SX
    theta: ca.SX

    @property
    def x(self) -> ca.SX:
        return ca.vertcat(self.p, self.quat, self.qt, self.dp, self.w, self.dqt)

    @property
    def v(self) -> ca.SX:
        return ca.vertcat(self.dp, self.w, self.dqt)


def make_symbols(lay: Layout) -> Symbols:
    return Symbols(
        p=ca.SX.sym("p", 3),
        quat=ca.SX.sym("quat", 4),
        qt=ca.SX.sym("qt", lay.nt),
        dp=ca.SX.sym("dp", 3),
        w=ca.SX.sym("w", 3),
        dqt=ca.SX.sym("dqt", lay.nt),
        theta=ca.SX.sym("theta", 3),
    )


def energies(par: ModelParams, s: Symbols, length: float) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """(T, V, tail end world position, tail end world velocity) with R <- R (I + [theta]x)."""
    r_wb = rot(s.quat) @ (ca.SX.eye(3) + skew(s.theta))
    off = tail_offset(par, s.qt, length)
    doff = ca.jtimes(off, s.qt, s.dqt)
    v_tail = s.dp + r_wb @ (ca.cross(s.w, off) + doff)
    w_tail = tail_omega(s.qt, s.w, s.dqt)
    i_b = ca.diag(ca.DM(par.body_inertia))
    i_l = ca.diag(ca.DM(par.link_inertia))
    kin = 0.5 * par.body_mass * ca.dot(s.dp, s.dp) + 0.5 * ca.dot(s.w, i_b @ s.w)
    kin += 0.5 * par.tail_mass * ca.dot(v_tail, v_tail) + 0.5 * ca.dot(w_tail, i_l @ w_tail)
    p_tail = s.p + r_wb @ off
    pot = par.gravity * (par.body_mass * s.p[2] + par.tail_mass * p_tail[2])
    return kin, pot, p_tail, v_tail


@dataclass(frozen=True)
class Eom:
    """Mass matrix and bias (Coriolis, centrifugal, gravity) as SX of the state symbols."""

    mass: ca.SX
    bias: ca.SX


def equations_of_motion(par: ModelParams, s: Symbols, length: float) -> Eom:
    kin, pot, _, _ = energies(par, s, length)
    lag = kin - pot
    v = s.v
    pi = ca.gradient(kin, v)
    mass = ca.jacobian(pi, v)
    pi_w = pi[3:6]
    dpi = ca.jtimes(pi, s.theta, s.w) + ca.jtimes(pi, s.qt, s.dqt)
    gen_force = ca.vertcat(
        -ca.gradient(pot, s.p),
        ca.cross(pi_w, s.w) + ca.gradient(lag, s.theta),
        ca.gradient(lag, s.qt),
    )
    zero = ca.DM.zeros(3)
    bias = ca.substitute(dpi - gen_force, s.theta, zero)
    return Eom(mass=ca.substitute(mass, s.theta, zero), bias=bias)


# ---------------------------------------------------------------- linear algebra
def chol_solve(a: ca.SX, b: ca.SX) -> ca.SX:
    """Solve a x = b for SPD a by an unpivoted symbolic Cholesky (exact, no branching)."""
    n = a.shape[0]
    low = [[None] * n for _ in range(n)]
    for j in range(n):
        d = a[j, j] - sum((low[j][k] ** 2 for k in range(j)), ca.SX(0))
        low[j][j] = ca.sqrt(d)
        for i in range(j + 1, n):
            off = a[i, j] - sum((low[i][k] * low[j][k] for k in range(j)), ca.SX(0))
            low[i][j] = off / low[j][j]
    y = [None] * n
    for i in range(n):
        y[i] = (b[i, :] - sum((low[i][k] * y[k] for k in range(i)), ca.SX.zeros(1, b.shape[1]))) / low[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum((low[k][i] * x[k] for k in range(i + 1, n)), ca.SX.zeros(1, b.shape[1]))) / low[i][i]
    return ca.vertcat(*x)


def solve_unconstrained(m_total: float, m_rr: ca.SX, rhs: ca.SX) -> ca.SX:
    """Solve M_rr z = rhs where M_rr[0:3, 0:3] = m_total I (translation), by a Schur complement."""
    c = m_rr[0:3, 3:]
    d = m_rr[3:, 3:]
    red = d - (c.T @ c) / m_total
    z_rest = chol_solve(red, rhs[3:, :] - (c.T @ rhs[0:3, :]) / m_total)
    z_lin = (rhs[0:3, :] - c @ z_rest) / m_total
    return ca.vertcat(z_lin, z_rest)


# ---------------------------------------------------------------- continuous dynamics
@dataclass(frozen=True)
class Continuous:
    """Continuous-time pieces as SX Functions of (qpos, v[, tau])."""

    lay: Layout
    accel: ca.Function  # (qpos, v, tau) -> vdot, reduced derivation (3-DoF: l'' = 0)
    accel_full: ca.Function  # the same from the full M, b (cross-check; not used in steps)
    mass: ca.Function  # (qpos) -> M (nv x nv)
    bias: ca.Function  # (qpos, v) -> b
    drive_force: ca.Function  # (qpos, v, tau) -> force along l (3-DoF), 0 for 2-DoF
    jump: ca.Function  # (qpos, v, v_l) -> v after the length-rate jump (identity for 2-DoF)


@dataclass(frozen=True)
class Internal:
    """Shape dynamics about the system CoM: v_int = (omega, dq_t), independent of p, dp, R.

    With c the system CoM, T = 1/2 m |c'|^2 + T_int(q_t, omega, dq_t) and V = m g c_z, so c is
    in free fall and (omega, q_t) follow T_int alone. This is the structure the steps use: the
    accelerations never depend on p, dp or the attitude, which keeps the expressions (and their
    Jacobians) about three times smaller than differentiating the full Lagrangian.
    """

    mass: ca.SX  # (3 + nt) square
    bias: ca.SX


def internal_equations(par: ModelParams, s: Symbols, length: float) -> Internal:
    off = tail_offset(par, s.qt, length)
    doff = ca.jtimes(off, s.qt, s.dqt)
    rel = ca.cross(s.w, off) + doff
    w_tail = tail_omega(s.qt, s.w, s.dqt)
    kin = 0.5 * par.reduced_mass * ca.dot(rel, rel) + 0.5 * ca.dot(s.w, ca.diag(ca.DM(par.body_inertia)) @ s.w)
    kin += 0.5 * ca.dot(w_tail, ca.diag(ca.DM(par.link_inertia)) @ w_tail)
    v = ca.vertcat(s.w, s.dqt)
    pi = ca.gradient(kin, v)
    mass = ca.jacobian(pi, v)
    bias = ca.jtimes(pi, s.qt, s.dqt) - ca.vertcat(ca.cross(pi[0:3], s.w), ca.gradient(kin, s.qt))
    return Internal(mass=mass, bias=bias)


def body_linear_accel(par: ModelParams, s: Symbols, length: float, acc_int: ca.SX) -> ca.SX:
    """p'' = c'' - (m_t/m) d^2/dt^2 (R s(q_t)), c'' = -g e_z: the body CoM about a falling CoM."""
    off = tail_offset(par, s.qt, length)
    doff = ca.jtimes(off, s.qt, s.dqt)
    wdot, qdd = acc_int[0:3], acc_int[3:]
    ddoff = ca.jtimes(off, s.qt, qdd) + ca.jtimes(doff, s.qt, s.dqt)
    rel_acc = ca.cross(wdot, off) + ca.cross(s.w, ca.cross(s.w, off)) + 2 * ca.cross(s.w, doff) + ddoff
    return ca.vertcat(0, 0, -par.gravity) - (par.tail_mass / par.total_mass) * (rot(s.quat) @ rel_acc)


def body_linear_jump(par: ModelParams, s: Symbols, length: float, dv_int: ca.SX) -> ca.SX:
    """dp change that keeps the system CoM velocity (linear momentum) across a velocity jump."""
    off = tail_offset(par, s.qt, length)
    rel = ca.cross(dv_int[0:3], off) + ca.jtimes(off, s.qt, dv_int[3:])
    return -(par.tail_mass / par.total_mass) * (rot(s.quat) @ rel)


def build_continuous(par: ModelParams, lay: Layout, length: float) -> Continuous:
    s = make_symbols(lay)
    qpos, v = ca.vertcat(s.p, s.quat, s.qt), s.v
    tau = ca.SX.sym("tau", 2)
    v_l = ca.SX.sym("v_l")
    nr = 5  # omega, dpitch, dyaw: the internal coordinates the Lagrange equations govern
    it = internal_equations(par, s, length)
    acc_r = chol_solve(it.mass[0:nr, 0:nr], ca.vertcat(ca.SX.zeros(3), tau) - it.bias[0:nr])
    acc_int = ca.vertcat(acc_r, 0) if lay.nt == 3 else acc_r
    acc = ca.vertcat(body_linear_accel(par, s, length, acc_int), acc_int)

    eom = equations_of_motion(par, s, length)
    nrf = 8  # dp, omega, dpitch, dyaw in the full coordinates
    gen = ca.vertcat(ca.SX.zeros(6), tau) - eom.bias[0:nrf]
    acc_full_r = solve_unconstrained(par.total_mass, eom.mass[0:nrf, 0:nrf], gen)
    if lay.nt == 3:
        acc_full = ca.vertcat(acc_full_r, 0)
        force = eom.mass[nrf, :] @ acc + eom.bias[nrf]
        dv_r = chol_solve(it.mass[0:nr, 0:nr], -it.mass[0:nr, nr]) * (v_l - s.dqt[2])
        dv_int = ca.vertcat(dv_r, v_l - s.dqt[2])
        v_new = v + ca.vertcat(body_linear_jump(par, s, length, dv_int), dv_int)
    else:
        acc_full, force, v_new = acc_full_r, ca.SX(0), v
    return Continuous(
        lay=lay,
        accel=ca.Function("accel", [qpos, v, tau], [acc]),
        accel_full=ca.Function("accel_full", [qpos, v, tau], [acc_full]),
        mass=ca.Function("mass", [qpos], [eom.mass]),
        bias=ca.Function("bias", [qpos, v], [eom.bias]),
        drive_force=ca.Function("drive_force", [qpos, v, tau], [force]),
        jump=ca.Function("jump", [qpos, v, v_l], [v_new]),
    )


def quat_rate(quat: ca.SX, w: ca.SX) -> ca.SX:
    """dq/dt = 1/2 q (x) (omega, 0), omega in the body frame."""
    return 0.5 * qmul(quat, ca.vertcat(w, 0))


def state_rate(cont: Continuous, x: ca.SX, tau: ca.SX) -> ca.SX:
    """xdot for x = (p, quat, q_t, dp, omega, dq_t) with the quaternion as four coordinates."""
    lay = cont.lay
    qpos, v = x[0 : lay.nq], x[lay.nq :]
    quat, w = qpos[3:7], v[3:6]
    return ca.vertcat(v[0:3], quat_rate(quat, w), v[6:], cont.accel(qpos, v, tau))


# ---------------------------------------------------------------- discrete steps
def split_input(lay: Layout, x: ca.SX, u: ca.SX, cont: Continuous) -> tuple[ca.SX, ca.SX]:
    """(state after the 3-DoF length-rate jump, joint torques)."""
    tau = u[0:2]
    if lay.nt == 2:
        return x, tau
    qpos, v = x[0 : lay.nq], x[lay.nq :]
    return ca.vertcat(qpos, cont.jump(qpos, v, u[2])), tau


def step_rk4(cont: Continuous, x: ca.SX, u: ca.SX, h: ca.SX) -> ca.SX:
    """The reference scheme: classic RK4, quaternion as 4 coordinates, renormalised after."""
    lay = cont.lay
    x0, tau = split_input(lay, x, u, cont)
    k1 = state_rate(cont, x0, tau)
    k2 = state_rate(cont, x0 + 0.5 * h * k1, tau)
    k3 = state_rate(cont, x0 + 0.5 * h * k2, tau)
    k4 = state_rate(cont, x0 + h * k3, tau)
    xn = x0 + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    quat = xn[3:7] / ca.norm_2(xn[3:7])
    return ca.vertcat(xn[0:3], quat, xn[7:])


def integrate_pos(lay: Layout, qpos: ca.SX, v: ca.SX, h: ca.SX, rotvec: ca.SX | None = None) -> ca.SX:
    """MuJoCo's mj_integratePos for a free joint + hinges/slide: q <- normalize(q) (x) exp(phi),
    phi = omega h unless the rotation vector is given; the rest is added."""
    phi = v[3:6] * h if rotvec is None else rotvec
    quat = qmul(qpos[3:7] / ca.norm_2(qpos[3:7]), quat_exp(phi))
    return ca.vertcat(qpos[0:3] + h * v[0:3], quat, qpos[7:] + h * v[6:])


def dexp_inv(theta: ca.SX, w: ca.SX) -> ca.SX:
    """Rate of theta with q = q0 (x) exp(theta) and body rate w (exact, smooth through 0):
    w + 1/2 theta x w + c(|theta|) theta x (theta x w), c = (1 - (t/2) cot(t/2)) / t^2."""
    t2 = ca.dot(theta, theta)
    small = t2 < 1e-4
    t = ca.sqrt(ca.if_else(small, 1.0, t2))
    c_big = (1 - (t / 2) * ca.cos(t / 2) / ca.sin(t / 2)) / (t * t)
    c = ca.if_else(small, 1.0 / 12 + t2 / 720 + t2 * t2 / 30240, c_big)
    tw = ca.cross(theta, w)
    return w + 0.5 * tw + c * ca.cross(theta, tw)


RK4_A = (0.5, 0.5, 1.0)
RK4_B = (1.0 / 6, 1.0 / 3, 1.0 / 3, 1.0 / 6)


def step_rk4_mujoco(cont: Continuous, x: ca.SX, u: ca.SX, h: ca.SX) -> ca.SX:
    """mj_RungeKutta(N=4) of MuJoCo >= 4.0: Runge-Kutta-Munthe-Kaas for the free joint's
    orientation (stage rotation vectors theta_i = h a_i k_{i-1}, k_i = dexp_inv(theta_i, omega_i),
    final exp(h sum b_i k_i)), classic RK for every other coordinate. Fourth order."""
    lay = cont.lay
    x0, tau = split_input(lay, x, u, cont)
    q0, v0 = x0[0 : lay.nq], x0[lay.nq :]
    vs, accs, ks = [v0], [cont.accel(q0, v0, tau)], [v0[3:6]]
    for a in RK4_A:
        theta = h * a * ks[-1]
        q = integrate_pos(lay, q0, a * vs[-1], h, rotvec=theta)
        v = v0 + a * h * accs[-1]
        vs.append(v)
        accs.append(cont.accel(q, v, tau))
        ks.append(dexp_inv(theta, v[3:6]))
    v_comb = sum(b * v for b, v in zip(RK4_B, vs))
    a_comb = sum(b * a for b, a in zip(RK4_B, accs))
    theta = h * sum(b * k for b, k in zip(RK4_B, ks))
    return ca.vertcat(integrate_pos(lay, q0, v_comb, h, rotvec=theta), v0 + h * a_comb)


def step_rk4_mujoco3(cont: Continuous, x: ca.SX, u: ca.SX, h: ca.SX) -> ca.SX:
    """mj_RungeKutta(N=4) of MuJoCo 3.x: stage and final positions by integrate_pos of the
    combined velocity; no Munthe-Kaas correction, so second order in the orientation."""
    lay = cont.lay
    x0, tau = split_input(lay, x, u, cont)
    q0, v0 = x0[0 : lay.nq], x0[lay.nq :]
    vs, accs = [v0], [cont.accel(q0, v0, tau)]
    for a in RK4_A:
        q = integrate_pos(lay, q0, a * vs[-1], h)
        v = v0 + a * h * accs[-1]
        vs.append(v)
        accs.append(cont.accel(q, v, tau))
    v_comb = sum(b * v for b, v in zip(RK4_B, vs))
    a_comb = sum(b * a for b, a in zip(RK4_B, accs))
    return ca.vertcat(integrate_pos(lay, q0, v_comb, h), v0 + h * a_comb)


STEPS = {"rk4": step_rk4, "rk4_mujoco": step_rk4_mujoco, "rk4_mujoco3": step_rk4_mujoco3}


# ---------------------------------------------------------------- tangent space
def retraction_jacobian(lay: Layout, x: ca.SX) -> ca.SX:
    """d(x (+) dx)/d(dx) at dx = 0 (nx x ndx): quaternion block 1/2 q (x) (dtheta, 0)."""
    e = ca.SX.zeros(lay.nx, lay.ndx)
    e[0:3, 0:3] = ca.SX.eye(3)
    quat = x[3:7]
    for i in range(3):
        unit = ca.DM.zeros(4)
        unit[i] = 0.5
        e[3:7, 3 + i] = qmul(quat, unit)
    nt = lay.nt
    e[7 : 7 + nt, 6 : 6 + nt] = ca.SX.eye(nt)
    e[lay.nq :, lay.nv :] = ca.SX.eye(lay.nv)
    return e


def difference_jacobian(lay: Layout, y: ca.SX) -> ca.SX:
    """d(z (-) y)/dz at z = y (ndx x nx) for unit y: quaternion block 2 vec(y* (x) dz)."""
    p = ca.SX.zeros(lay.ndx, lay.nx)
    p[0:3, 0:3] = ca.SX.eye(3)
    conj = ca.vertcat(-y[3:6], y[6])
    for j in range(4):
        unit = ca.DM.zeros(4)
        unit[j] = 1.0
        p[3:6, 3 + j] = 2.0 * qmul(conj, unit)[0:3]
    nt = lay.nt
    p[6 : 6 + nt, 7 : 7 + nt] = ca.SX.eye(nt)
    p[lay.nv :, lay.nq :] = ca.SX.eye(lay.nv)
    return p


def build_step_functions(cont: Continuous, scheme: str) -> tuple[ca.Function, ca.Function]:
    """(step(x, u, h) -> x_next, derivs(x, u, h) -> (x_next, A, B)) for one scheme."""
    if scheme not in STEPS:
        raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    lay = cont.lay
    x = ca.SX.sym("x", lay.nx)
    u = ca.SX.sym("u", lay.nu)
    h = ca.SX.sym("h")
    xn = STEPS[scheme](cont, x, u, h)
    proj = difference_jacobian(lay, xn)
    a = proj @ ca.jacobian(xn, x) @ retraction_jacobian(lay, x)
    b = proj @ ca.jacobian(xn, u)
    step = ca.Function("step", [x, u, h], [xn], ["x", "u", "h"], ["x_next"])
    derivs = ca.Function("derivs", [x, u, h], [xn, a, b], ["x", "u", "h"], ["x_next", "A", "B"])
    return step, derivs


def build_observables(par: ModelParams, lay: Layout, length: float) -> ca.Function:
    """x -> (system CoM, its velocity, angular momentum about it (world), tail scale, tail point)."""
    s = make_symbols(lay)
    zero = ca.DM.zeros(3)
    _, _, p_tail, v_tail = energies(par, s, length)
    p_tail = ca.substitute(p_tail, s.theta, zero)
    v_tail = ca.substitute(v_tail, s.theta, zero)
    m_b, m_t, m = par.body_mass, par.tail_mass, par.total_mass
    com = (m_b * s.p + m_t * p_tail) / m
    vcom = (m_b * s.dp + m_t * v_tail) / m
    r_wb = rot(s.quat)
    r_wt = r_wb @ rot_y(s.qt[0]) @ rot_z(s.qt[1])
    spin_tail = ca.diag(ca.DM(par.link_inertia)) @ tail_omega(s.qt, s.w, s.dqt)
    rho, drho = p_tail - com, v_tail - vcom
    h_world = (
        r_wb @ (ca.diag(ca.DM(par.body_inertia)) @ s.w)
        + m_b * ca.cross(s.p - com, s.dp - vcom)
        + m_t * ca.cross(rho, drho)
        + r_wt @ spin_tail
    )
    scale = m_t * ca.norm_2(rho) * ca.norm_2(drho) + ca.norm_2(spin_tail)
    return ca.Function(
        "observables",
        [s.x],
        [com, vcom, h_world, scale, p_tail],
        ["x"],
        ["com", "com_velocity", "angular_momentum", "tail_momentum_scale", "tail_point"],
    )
