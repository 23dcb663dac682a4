"""Other solvers on the same reorientation problem, for the benchmark: CasADi + IPOPT, Crocoddyl.

Both get exactly our `TailProblem` (same model, same RK4 step, same cost and constraints) and
start like ours from zero torques with x0 repeated.

IPOPT (`IpoptSolver`): direct multiple shooting with HARD constraints. Decision variables are
every state (the quaternion as 4 coordinates, as the step integrates it) and every input;
the dynamics x_{k+1} = step(x_k, u_k) are equality constraints (the step is the model's CasADi
SX Function mapped over the horizon), the torque box and joint box are variable bounds, the
cone is an inequality; exact Hessian of the Lagrangian by CasADi AD, MUMPS. With
`expand=True` the NLP is expanded to SX once (~30 s, not timed: it is reused for every case,
only x0 changes through the bounds), which makes each solve ~2x faster than the MX graph.

Crocoddyl (`CrocoddylSolver`): SolverBoxFDDP with the torque bounds as its control box and
the joint box + cone as quadratic penalties 1/2 w max(0, g)^2 (Crocoddyl's FDDP has no state
inequalities; w = PENALTY_WEIGHT). A Python `ActionModelAbstract` per node evaluates the SAME
natively compiled CasADi step and tangent Jacobians as ours (one node per call, through a
preallocated buffer: Crocoddyl's C++ loop calls the model node by node), with a Python
`StateAbstract` for the same tangent space (R <- R exp(dtheta)). Why not a
DifferentialActionModel: Crocoddyl's integrators would then do the RK4 themselves from a
Python dynamics callback (4 Python calls per step and their derivatives), slower and a
different discretisation from the reference's; the action model keeps the problem identical.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from host_tools import problem as P
from host_tools.model import TailModel
from onboard.common import so3

PENALTY_WEIGHT = 1e5


@dataclass(frozen=True)
class SolveReport:
    solver: str
    xs: np.ndarray
    us: np.ndarray
    cost: float  # the reference cost J of (xs, us), recomputed with our TailProblem
    final_error_deg: float
    max_violation: float  # state constraints, input box, dynamics gaps
    iterations: int
    solve_time_s: float
    status: str


def solve_nlp(name: str, prob: P.TailProblem, solver: Any, w0: np.ndarray, lbx: np.ndarray, ubx: np.ndarray,
              lbg: np.ndarray, ubg: np.ndarray, N: int, nx: int, nu: int) -> "SolveReport":
    """Run a CasADi NLP solver on the multiple-shooting variables (states, then inputs) and
    report its solution (quaternions renormalised), timing the solve alone."""
    t0 = time.perf_counter()
    sol = solver(x0=w0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    seconds = time.perf_counter() - t0
    stats = solver.stats()
    wopt = np.asarray(sol["x"]).ravel()
    xs = wopt[: nx * (N + 1)].reshape(N + 1, nx).copy()
    xs[:, 3:7] /= np.linalg.norm(xs[:, 3:7], axis=1, keepdims=True)
    us = wopt[nx * (N + 1):].reshape(N, nu)
    return report(name, prob, xs, us, stats["iter_count"], seconds, str(stats["return_status"]))


def report(name: str, prob: P.TailProblem, xs: np.ndarray, us: np.ndarray, iterations: int, seconds: float,
           status: str) -> SolveReport:
    xs = np.asarray(xs, dtype=float)
    us = np.asarray(us, dtype=float)
    return SolveReport(name, xs, us, prob.total_cost(xs, us), prob.final_error_deg(xs),
                       prob.max_violation(xs, us), int(iterations), seconds, status)


# ---------------------------------------------------------------------------- IPOPT
def _attitude_error_sx(target: np.ndarray, q: ca.MX) -> ca.MX:
    """1/2 tr(I - R_d' R(q / |q|)) for each column of q (4, M)."""
    dx, dy, dz, dw = -target[0], -target[1], -target[2], target[3]
    qx, qy, qz, qw = q[0, :], q[1, :], q[2, :], q[3, :]
    ex = dw * qx + dx * qw + dy * qz - dz * qy
    ey = dw * qy - dx * qz + dy * qw + dz * qx
    ez = dw * qz + dx * qy - dy * qx + dz * qw
    ew = dw * qw - dx * qx - dy * qy - dz * qz
    v2 = ex**2 + ey**2 + ez**2
    return 2.0 * v2 / (v2 + ew**2)


class IpoptSolver:
    """One NLP per problem structure (model, N, dt, weights, bounds); x0 enters through bounds."""

    def __init__(self, prob: P.TailProblem, expand: bool = True, tol: float = 1e-8, max_iter: int = 3000) -> None:
        m = prob.model
        N, nx, nu = prob.N, m.nx, m.nu
        self.prob, self.N, self.nx, self.nu = prob, N, nx, nu
        X = ca.MX.sym("X", nx, N + 1)
        U = ca.MX.sym("U", nu, N)
        step = m.casadi_function("step").map(N, "serial")
        x_next = step(X[:, :-1], U, prob.dt)
        V = X[m.nq :, :]
        dU = U if prob.input_reference is None else U - ca.DM(prob.input_reference.T)
        J = (ca.sum2(ca.DM(prob.attitude_weight).T * _attitude_error_sx(prob.target, X[3:7, :-1]))
             + 0.5 * ca.sum2(ca.sum1(ca.DM(prob.velocity_weight.T) * V[:, :-1] ** 2))
             + 0.5 * ca.sum2(ca.sum1(ca.DM(prob.input_weight.T) * dU**2))
             + prob.terminal_attitude_weight * _attitude_error_sx(prob.target, X[3:7, -1])
             + 0.5 * ca.sum1(ca.DM(prob.terminal_velocity_weight) * V[:, -1] ** 2))  # fmt: skip
        cone = ca.cos(X[7, 1:]) * ca.cos(X[8, 1:])
        g = ca.vertcat(ca.vec(x_next - X[:, 1:]), ca.vec(cone))
        w = ca.vertcat(ca.vec(X), ca.vec(U))
        opts = {"expand": expand, "print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.tol": tol, "ipopt.max_iter": max_iter}
        self.solver = ca.nlpsol("reorientation", "ipopt", {"x": w, "f": J, "g": g}, opts)
        self.lbg = np.concatenate([np.zeros(nx * N), np.full(N, prob.cone_min_cos)])
        self.ubg = np.concatenate([np.zeros(nx * N), np.full(N, np.inf)])

    def _bounds(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        prob, N, nx = self.prob, self.N, self.nx
        lbx = np.full((N + 1, nx), -np.inf)
        ubx = np.full((N + 1, nx), np.inf)
        lbx[0] = ubx[0] = x0
        nt = prob.nt
        lbx[1:, 7 : 7 + nt] = prob.joint_lower
        ubx[1:, 7 : 7 + nt] = prob.joint_upper
        lbu = np.tile(prob.u_lower, N)
        ubu = np.tile(prob.u_upper, N)
        return np.concatenate([lbx.ravel(), lbu]), np.concatenate([ubx.ravel(), ubu])

    def solve(self, prob: P.TailProblem) -> SolveReport:
        """Solve `prob` (same structure as the one built for, any x0) from zero torques."""
        N, nx, nu = self.N, self.nx, self.nu
        lb, ub = self._bounds(prob.x0)
        w0 = np.concatenate([np.tile(prob.x0, N + 1), np.zeros(N * nu)])
        return solve_nlp("ipopt", prob, self.solver, w0, lb, ub, self.lbg, self.ubg, N, nx, nu)


# ---------------------------------------------------------------------------- Crocoddyl
class _NodeDerivs:
    """derivs(x, u, h) of one node through a preallocated buffer of the compiled Function."""

    def __init__(self, model: TailModel, dt: float) -> None:
        fn = model.compiler.compile(model.casadi_function("derivs"))
        ins = [ca.MX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
        dense = ca.Function("derivs1", ins, [ca.densify(o) for o in fn.call(ins)])
        self._fn = dense
        self._buf, self._run = dense.buffer()
        nx, ndx, nu = model.nx, model.ndx, model.nu
        self.x, self.u, self.h = np.zeros(nx), np.zeros(nu), np.array([float(dt)])
        # CasADi is column-major: a (ndx, ndx) output fills a Fortran-ordered buffer
        self.xn = np.zeros(nx)
        self.A = np.zeros((ndx, ndx), order="F")
        self.B = np.zeros((ndx, nu), order="F")
        for i, a in enumerate((self.x, self.u, self.h)):
            self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate((self.xn, self.A, self.B)):
            self._buf.set_res(i, memoryview(a.reshape(-1, order="F")) if a.ndim == 2 else memoryview(a))

    def __call__(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self.x[:] = x
        self.u[:] = u
        self._run()
        return self.xn, self.A, self.B


def crocoddyl_problem(prob: P.TailProblem, penalty: float = PENALTY_WEIGHT):
    """A crocoddyl.ShootingProblem equal to `prob` (constraints as penalties)."""
    import crocoddyl  # optional (the bench extra): the IPOPT reference works without it

    m = prob.model

    class TailState(crocoddyl.StateAbstract):
        """The tSRBD state manifold: quaternion with right perturbation, the rest Euclidean."""

        def __init__(self) -> None:
            crocoddyl.StateAbstract.__init__(self, m.nx, m.ndx)

        def zero(self):
            return m.initial_state()

        def rand(self):
            return m.initial_state()

        def diff(self, x0, x1):
            return P.state_diff(np.asarray(x0)[None], np.asarray(x1)[None])[0]

        def integrate(self, x, dx):
            return P.state_integrate(np.asarray(x)[None], np.asarray(dx)[None])[0]

        def Jdiff(self, x0, x1, firstsecond=crocoddyl.Jcomponent.both):
            jl, jr = _jdiff(np.asarray(x0), np.asarray(x1), m.ndx)
            if firstsecond == crocoddyl.Jcomponent.both:
                return [jl, jr]
            return jl if firstsecond == crocoddyl.Jcomponent.first else jr

        def Jintegrate(self, x, dx, firstsecond=crocoddyl.Jcomponent.both):
            jx, jd = _jintegrate(np.asarray(dx), m.ndx)
            if firstsecond == crocoddyl.Jcomponent.both:
                return [jx, jd]
            return jx if firstsecond == crocoddyl.Jcomponent.first else jd

    state = TailState()
    stepper = P.SingleStep(m, prob.dt)
    derivs = _NodeDerivs(m, prob.dt)
    ndx, nu, nv, nt = m.ndx, m.nu, m.nv, prob.nt

    class TailAction(crocoddyl.ActionModelAbstract):
        """Node k of the problem (terminal when k == N): cost, step and their derivatives."""

        def __init__(self, k: int) -> None:
            crocoddyl.ActionModelAbstract.__init__(self, state, nu, 0)
            self.k = k
            self.terminal = k == prob.N
            if not self.terminal:
                self.u_lb, self.u_ub = prob.u_lower.copy(), prob.u_upper.copy()
                self.att = float(prob.attitude_weight[k])
                self.qv = prob.velocity_weight[k].copy()
                self.r = prob.input_weight[k].copy()
                self.u_ref = np.zeros(nu) if prob.input_reference is None else prob.input_reference[k].copy()
                self.lo, self.hi = prob.joint_lower[k - 1], prob.joint_upper[k - 1]  # bounds of node k
            else:
                self.att, self.qv, self.r = prob.terminal_attitude_weight, prob.terminal_velocity_weight, np.zeros(nu)
                self.u_ref = np.zeros(nu)
                self.lo, self.hi = prob.joint_lower[-1], prob.joint_upper[-1]
            self.penalised = k > 0  # x0 is fixed: no constraint at node 0, as in ours

        def _g(self, x):
            qt = x[7 : 7 + nt]
            return np.concatenate([self.lo - qt, qt - self.hi, [prob.cone_min_cos - math.cos(x[7]) * math.cos(x[8])]])

        def _cost(self, x, u):
            e = P.attitude_error(prob.target, x[None, 3:7])[0]
            v = x[m.nq :]
            c = self.att * e + 0.5 * float(self.qv @ (v * v))
            if u is not None:
                du = u - self.u_ref
                c += 0.5 * float(self.r @ (du * du))
            if self.penalised:
                viol = np.maximum(self._g(x), 0.0)
                c += 0.5 * penalty * float(viol @ viol)
            return c

        def calc(self, data, x, u=None):
            x = np.asarray(x)
            if self.terminal or u is None:
                data.xnext[:] = x
                data.cost = self._cost(x, None)
                return
            u = np.asarray(u)
            data.xnext[:] = stepper(x[None], u[None])[0]
            data.cost = self._cost(x, u)

        def calcDiff(self, data, x, u=None):
            x = np.asarray(x)
            _, g, h = P.attitude_error_derivs(prob.target, x[None, 3:7])
            v = x[m.nq :]
            Lx = np.zeros(ndx)
            Lxx = np.zeros((ndx, ndx))
            Lx[3:6] = self.att * g[0]
            Lxx[3:6, 3:6] = self.att * h[0]
            Lx[ndx - nv :] = self.qv * v
            Lxx[np.arange(ndx - nv, ndx), np.arange(ndx - nv, ndx)] += self.qv
            if self.penalised:
                gv = self._g(x)
                G = np.zeros((len(gv), ndx))
                for i in range(nt):
                    G[i, 6 + i], G[nt + i, 6 + i] = -1.0, 1.0
                G[-1, 6] = math.sin(x[7]) * math.cos(x[8])
                G[-1, 7] = math.cos(x[7]) * math.sin(x[8])
                active = gv > 0.0
                Lx += penalty * G[active].T @ gv[active]
                Lxx += penalty * G[active].T @ G[active]
            data.Lx[:] = Lx
            data.Lxx[:, :] = Lxx
            if self.terminal or u is None:
                return
            u = np.asarray(u)
            _, A, B = derivs(x, u)
            data.Fx[:, :] = A
            data.Fu[:, :] = B
            data.Lu[:] = self.r * (u - self.u_ref)
            data.Luu[:, :] = np.diag(self.r)

        def createData(self):
            return crocoddyl.ActionDataAbstract(self)

    running = [TailAction(k) for k in range(prob.N)]
    return crocoddyl.ShootingProblem(prob.x0, running, TailAction(prob.N)), (running, state)


def _jdiff(x0: np.ndarray, x1: np.ndarray, ndx: int) -> tuple[np.ndarray, np.ndarray]:
    """d(x1 (-) x0)/d(dx0), d(x1 (-) x0)/d(dx1): -J_l^-1(phi), J_r^-1(phi) on the rotation block."""
    phi = P.state_diff(x0[None], x1[None])[0, 3:6]
    jr_inv = _right_jacobian_inv(phi)
    jl_inv = _right_jacobian_inv(-phi)
    j0, j1 = -np.eye(ndx), np.eye(ndx)
    j0[3:6, 3:6] = -jl_inv
    j1[3:6, 3:6] = jr_inv
    return j0, j1


def _jintegrate(dx: np.ndarray, ndx: int) -> tuple[np.ndarray, np.ndarray]:
    """d(x (+) dx)/dx = Exp(-dtheta) on the rotation block, d/d(dx) = J_r(dtheta)."""
    phi = dx[3:6]
    jx, jd = np.eye(ndx), np.eye(ndx)
    jx[3:6, 3:6] = so3.quat_to_rot(so3.quat_exp(-phi))
    jd[3:6, 3:6] = np.linalg.inv(_right_jacobian_inv(phi))
    return jx, jd


def _right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    t = float(np.linalg.norm(phi))
    s = so3.skew(phi)
    if t < 1e-6:
        return np.eye(3) + 0.5 * s + s @ s / 12.0
    return np.eye(3) + 0.5 * s + (1.0 / t**2 - (1.0 + math.cos(t)) / (2.0 * t * math.sin(t))) * (s @ s)


class CrocoddylSolver:
    """Crocoddyl BoxFDDP on the problem, constraints as penalties (module docstring)."""

    def __init__(self, penalty: float = PENALTY_WEIGHT, max_iter: int = 1000) -> None:
        self.penalty, self.max_iter = penalty, max_iter

    def solve(self, prob: P.TailProblem) -> SolveReport:
        import crocoddyl  # optional, as in crocoddyl_problem

        problem, keep = crocoddyl_problem(prob, self.penalty)
        solver = crocoddyl.SolverBoxFDDP(problem)
        xs0 = [prob.x0.copy() for _ in range(prob.N + 1)]
        us0 = [np.zeros(prob.model.nu) for _ in range(prob.N)]
        t0 = time.perf_counter()
        done = solver.solve(xs0, us0, self.max_iter, False)
        seconds = time.perf_counter() - t0
        xs = np.array(solver.xs)
        us = np.array(solver.us)
        status = "converged" if done else f"stopped after {solver.iter} iterations"
        del keep  # the Python action models must outlive the solve (Crocoddyl holds raw pointers)
        return report("crocoddyl", prob, xs, us, solver.iter, seconds, status)
