"""Tail reorientation problems as data for `host_tools.ddp`: the reference problem and flight plans.

A `TailProblem` is the model, the initial state, the horizon and per-node weights; `to_ddp()`
turns it into a `ddp.Problem` whose callbacks evaluate the whole horizon at once.

Cost (the design paper's, [PAPER] in firmware_cfg/robots/SOURCES.md), on the tangent space of the state:
    l_k = a_k e(R_d, R_k) + 1/2 v_k' Q_k v_k + 1/2 u_k' R_k u_k,       k = 0..N-1
    l_N = w e(R_d, R_N) + 1/2 v_N' Q_N v_N
with v = u_f = (dp, omega, dq_t) and e(R_d, R) = 1/2 tr(I - R_d' R). With M = R_d' R, the
derivatives along the right perturbation R <- R exp(dtheta) are exactly
    grad e = 1/2 vee(M - M'),   hess e = 1/2 (tr(M) I - (M + M') / 2)
(symmetrised second-order term of 1/2 tr(I - M exp([dtheta]x))). Its eigenvalues are cos(angle)
(along the error axis) and (1 + cos(angle)) / 2: beyond 90 deg of error the Hessian is
indefinite, so it is projected on the positive semi-definite cone (Gauss-Newton needs that).
Per-node weight arrays let one solve hold a phase (the 2-DoF retraction window) still.

Constraints: the torque box (and |dl/dt| <= retract_speed for the 3-DoF tail) as the input box;
the joint box (per-node bounds, so the 3-DoF length can be forced down in time) and the
workspace cone cos(pitch) cos(yaw) >= cone_min_cos as state inequalities g(x) <= 0 at nodes 1..N.

Flight plans (what the robot flies), see `flight_problem`. The robot must land LEVEL AND STILL:
  * horizon: to the predicted touch-down, ballistic from the drop height to the height at which
    the feet touch with the landing posture (`touchdown_time`), rounded to whole 2 ms steps;
  * terminal: w_f = 2000 on e (1 deg of error costs ~0.3), and velocity weights 20 on omega and
    0.2 on dq_t (0.1 rad/s of body rate costs 0.1): a body that is level but still rotating at
    touch-down has not landed level, and a tail still swinging trades momentum with the body
    after the plan ends. The velocity terms are also what make the time-varying LQR gains K hold
    the attitude against model error (1.4x tail mass): with only an attitude term at the end, the
    gains would push the attitude through the target at speed;
  * running: the reference's regularisation (Q = 0.01 on omega, 0.001 on dq_t, R_tau = 0.001)
    and a small attitude weight 0.05 that makes the body head for the target early (reserve time
    for disturbances) without the reference's effect of trading terminal error for speed;
  * 2-DoF: the tail swings at full length until `retract_start` = touch-down - retraction time -
    lead (the daemon's retract_lead_s), then the daemon retracts at retract_speed to the landing
    length. Default ("planned", plan_tail "2dof" on the 3-DoF model): the length rate follows
    that schedule (input reference, weight SCHEDULE_RATE_WEIGHT) so the solver sees the
    retraction's effect on the body and compensates with the two joints. "separate" (the
    2-DoF model, full length): the window after retract_start gets attitude weight 20 and
    velocity weights 20/0.2 per node, so the plan is level and still while the tail retracts
    (a still tail retracted radially disturbs the body least, but still ~9 deg for sim-a);
  * 3-DoF: the length is an input (|dl/dt| <= retract_speed) with weight 0.01 on dl/dt, and its
    upper bound at node k is min(l_max, l_land + 0.9 retract_speed (T - t_k)): whatever the plan does,
    it can still reach the landing length by touch-down, and at node N it is there. The solver
    chooses when to retract and compensates the retraction's disturbance with the joints.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from host_tools import ddp
from host_tools.model import TailModel
from onboard.common import so3
from onboard.common.ballistics import fall_time

REFERENCE_DT = 0.002
REFERENCE_N = 200
REFERENCE_HEIGHT = 1.85
REFERENCE_TERMINAL_WEIGHT = 500.0
REFERENCE_Q = (0.0, 0.0, 0.0, 0.01, 0.01, 0.01, 0.001, 0.001)
REFERENCE_R = 0.001

#: The four cases of the reference problem, [yaw, pitch, roll] in degrees.
#: The 3-DoF length bound descends at this fraction of retract_speed: on the bound the rate
#: command then stays strictly inside its box (at 1.0 an active bound pins the input to its
#: limit too, a degenerate corner on which the AL stalled for 500 iterations, 4 mm short).
RETRACT_BOUND_FRACTION = 0.9
#: Weight on (dl/dt - scheduled rate)^2 of a 2-DoF plan solved on the 3-DoF model: the length
#: follows its schedule to ~1e-6 m/s, so the plan knows what the retraction does to the body.
SCHEDULE_RATE_WEIGHT = 1e4
LENGTH_SCALE = 0.1  # m of tail length that weighs like 1 rad of joint angle in the constraints

REFERENCE_CASES: dict[str, tuple[float, float, float]] = {
    "sim-a": (15.0, 25.0, 35.0),
    "sim-b": (40.0, 40.0, 30.0),
    "a1-exp": (0.0, 30.0, 30.0),
    "roll-50": (0.0, 0.0, -50.0),
}


@dataclass(frozen=True)
class FlightWeights:
    """The flight cost (see the module docstring for why these values)."""

    running_attitude: float = 0.05
    omega: float = 0.01
    dq_t: float = 0.001
    torque: float = 0.001
    length_rate: float = 0.01
    terminal_attitude: float = 2000.0
    terminal_omega: float = 20.0
    terminal_dq_t: float = 0.2
    hold_attitude: float = 20.0
    hold_omega: float = 20.0
    hold_dq_t: float = 0.2
    retract_lead_s: float = 0.05  # the daemon's phases.retract_lead_s: retraction starts this early


@dataclass(frozen=True)
class TailProblem:
    """One reorientation problem: model, x0, horizon, target attitude, weights and bounds.

    Weight arrays are per node: attitude (N,), velocity (N, nv), inputs (N, nu), and the
    terminal ones; joint bounds (N, nt) apply at nodes 1..N.
    """

    model: TailModel
    x0: np.ndarray
    dt: float
    target: np.ndarray  # R_d as a unit quaternion (x, y, z, w)
    attitude_weight: np.ndarray
    velocity_weight: np.ndarray
    input_weight: np.ndarray
    terminal_attitude_weight: float
    terminal_velocity_weight: np.ndarray
    joint_lower: np.ndarray
    joint_upper: np.ndarray
    u_lower: np.ndarray
    u_upper: np.ndarray
    cone_min_cos: float
    input_reference: np.ndarray | None = None  # (N, nu): the input cost is on u - u_ref (None: 0)

    @property
    def N(self) -> int:
        return int(self.attitude_weight.shape[0])

    @property
    def times(self) -> np.ndarray:
        return self.dt * np.arange(self.N + 1)

    @property
    def nt(self) -> int:
        return self.model.layout.nt

    def __post_init__(self) -> None:
        m, n = self.model, self.N
        shapes = {
            "x0": (self.x0, (m.nx,)), "target": (self.target, (4,)),
            "velocity_weight": (self.velocity_weight, (n, m.nv)), "input_weight": (self.input_weight, (n, m.nu)),
            "terminal_velocity_weight": (self.terminal_velocity_weight, (m.nv,)),
            "joint_lower": (self.joint_lower, (n, self.nt)), "joint_upper": (self.joint_upper, (n, self.nt)),
            "u_lower": (self.u_lower, (m.nu,)), "u_upper": (self.u_upper, (m.nu,)),
        }  # fmt: skip
        if self.input_reference is not None:
            shapes["input_reference"] = (self.input_reference, (n, m.nu))
        for name, (arr, shape) in shapes.items():
            if np.shape(arr) != shape:
                raise ValueError(f"TailProblem.{name} must have shape {shape}, got {np.shape(arr)}")
        if n < 1 or not self.dt > 0:
            raise ValueError(f"TailProblem needs N >= 1 and dt > 0, got N={n}, dt={self.dt}")

    # ------------------------------------------------------------------ costs
    def _check_nodes(self, xs: np.ndarray) -> None:
        if xs.shape[0] != self.N:
            raise ValueError(f"running terms are per node: need all N={self.N} nodes, got {xs.shape[0]} rows")

    def running_cost(self, xs: np.ndarray, us: np.ndarray) -> np.ndarray:
        """l_k (N,) at nodes 0..N-1 (the rows are the nodes: weights differ per node)."""
        self._check_nodes(xs)
        e = attitude_error(self.target, xs[:, 3:7])
        v = xs[:, self.model.nq :]
        du = self._du(us)
        return self.attitude_weight * e + 0.5 * np.sum(self.velocity_weight * v * v, axis=1) + 0.5 * np.sum(
            self.input_weight * du * du, axis=1
        )

    def _du(self, us: np.ndarray) -> np.ndarray:
        return us if self.input_reference is None else us - self.input_reference

    def terminal_cost(self, x: np.ndarray) -> float:
        e = attitude_error(self.target, x[None, 3:7])[0]
        v = x[self.model.nq :]
        return float(self.terminal_attitude_weight * e + 0.5 * np.sum(self.terminal_velocity_weight * v * v))

    def running_derivs(self, xs: np.ndarray, us: np.ndarray) -> ddp.RunningDerivs:
        self._check_nodes(xs)
        m = self.model
        n, ndx, nv = xs.shape[0], m.ndx, m.nv
        e, g, h = attitude_error_derivs(self.target, xs[:, 3:7])
        v = xs[:, m.nq :]
        a, qv, r = self.attitude_weight, self.velocity_weight, self.input_weight
        lx = np.zeros((n, ndx))
        lx[:, 3:6] = a[:, None] * g
        lx[:, ndx - nv :] = qv * v
        lxx = np.zeros((n, ndx, ndx))
        lxx[:, 3:6, 3:6] = a[:, None, None] * h
        idx = np.arange(ndx - nv, ndx)
        lxx[:, idx, idx] = qv
        luu = np.zeros((n, m.nu, m.nu))
        iu = np.arange(m.nu)
        luu[:, iu, iu] = r
        du = self._du(us)
        cost = a * e + 0.5 * np.sum(qv * v * v, axis=1) + 0.5 * np.sum(r * du * du, axis=1)
        return ddp.RunningDerivs(cost, lx, r * du, lxx, luu, np.zeros((n, m.nu, ndx)))

    def terminal_derivs(self, x: np.ndarray) -> ddp.TerminalDerivs:
        m = self.model
        ndx, nv = m.ndx, m.nv
        e, g, h = attitude_error_derivs(self.target, x[None, 3:7])
        v = x[m.nq :]
        w, qv = self.terminal_attitude_weight, self.terminal_velocity_weight
        lfx = np.zeros(ndx)
        lfx[3:6] = w * g[0]
        lfx[ndx - nv :] = qv * v
        lfxx = np.zeros((ndx, ndx))
        lfxx[3:6, 3:6] = w * h[0]
        lfxx[np.arange(ndx - nv, ndx), np.arange(ndx - nv, ndx)] = qv
        return ddp.TerminalDerivs(float(w * e[0] + 0.5 * np.sum(qv * v * v)), lfx, lfxx)

    def total_cost(self, xs: np.ndarray, us: np.ndarray) -> float:
        return float(np.sum(self.running_cost(xs[:-1], us)) + self.terminal_cost(xs[-1]))

    # ------------------------------------------------------------------ constraints
    @property
    def n_constraints(self) -> int:
        return 2 * self.nt + 1

    def constraint_names(self) -> tuple[str, ...]:
        joints = ("pitch", "yaw", "length")[: self.nt]
        return tuple(f"{j} {side}" for j in joints for side in ("min", "max")) + ("cone",)

    def constraints(self, xs: np.ndarray) -> np.ndarray:
        """g (M, nc) <= 0 at nodes 1..M (M = N: the solver passes xs[1:])."""
        qt = xs[:, 7 : 7 + self.nt]
        lo, hi = self._bounds(xs.shape[0])
        g = np.empty((xs.shape[0], self.n_constraints))
        g[:, 0 : 2 * self.nt : 2] = lo - qt
        g[:, 1 : 2 * self.nt : 2] = qt - hi
        g[:, -1] = self.cone_min_cos - np.cos(xs[:, 7]) * np.cos(xs[:, 8])
        return g

    def constraint_derivs(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = xs.shape[0]
        G = np.zeros((n, self.n_constraints, self.model.ndx))
        for i in range(self.nt):
            G[:, 2 * i, 6 + i] = -1.0
            G[:, 2 * i + 1, 6 + i] = 1.0
        G[:, -1, :] = -self.model.cone_jacobian(xs)
        return self.constraints(xs), G

    def constraint_scale(self) -> np.ndarray:
        """Row scales of g in the solver: 1 per rad for the angles and the cone, 1 per LENGTH_SCALE
        for the length. Unscaled, a length violation of mm weighs nothing against the attitude
        cost in the augmented Lagrangian and it took ~5x more iterations to close."""
        scale = np.ones(self.n_constraints)
        if self.nt == 3:
            scale[4:6] = 1.0 / LENGTH_SCALE
        return scale

    def _bounds(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        if m == self.N:
            return self.joint_lower, self.joint_upper
        # any other batch (a single state): the loosest bounds, node-independent
        return self.joint_lower.min(axis=0), self.joint_upper.max(axis=0)

    def max_violation(self, xs: np.ndarray, us: np.ndarray) -> float:
        """Largest violation of the state constraints (nodes 1..N), the input box and the dynamics."""
        g = float(np.max(self.constraints(xs[1:]), initial=0.0))
        b = float(np.max(np.concatenate([self.u_lower - us, us - self.u_upper]), initial=0.0))
        gaps = self.model.diff(xs[1:], self.model.step(xs[:-1], us, self.dt))
        return max(g, b, float(np.max(np.abs(gaps))))

    def final_error_deg(self, xs: np.ndarray) -> float:
        return float(np.degrees(so3.geodesic_angle(self.target, xs[-1, 3:7])))

    # ------------------------------------------------------------------ the solver's view
    def to_ddp(self) -> ddp.Problem:
        m, dt = self.model, self.dt
        stepper = SingleStep(m, dt)

        def step(xs: np.ndarray, us: np.ndarray) -> np.ndarray:
            return stepper(xs, us) if xs.shape[0] == 1 else m.step(xs, us, dt)

        scale = self.constraint_scale()

        def g(xs: np.ndarray) -> np.ndarray:
            return self.constraints(xs) * scale

        def derivs(xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            gv, G = self.constraint_derivs(xs)
            return gv * scale, G * scale[None, :, None]

        cons = ddp.StateConstraints(nc=self.n_constraints, g=g, derivs=derivs, names=self.constraint_names())
        return ddp.Problem(
            N=self.N, nx=m.nx, ndx=m.ndx, nu=m.nu, x0=self.x0,
            step=step,
            step_derivs=lambda xs, us: m.step_derivs(xs, us, dt),
            running_cost=self.running_cost, running_derivs=self.running_derivs,
            terminal_cost=self.terminal_cost, terminal_derivs=self.terminal_derivs,
            diff=state_diff, integrate=state_integrate,
            u_lower=self.u_lower, u_upper=self.u_upper, constraints=cons,
            rollout=m.closed_loop_rollout(dt, self.u_lower, self.u_upper),
        )  # fmt: skip


# ---------------------------------------------------------------------------- attitude error
def attitude_error(target: np.ndarray, quats: np.ndarray) -> np.ndarray:
    """e = 1/2 tr(I - R_d' R) = 2 |vec(q_d* q)|^2 for each row of quats (M, 4)."""
    qe = so3.quat_mul(so3.quat_conj(np.asarray(target, dtype=float)), quats)
    qe = qe / np.linalg.norm(qe, axis=-1, keepdims=True)
    return 2.0 * np.sum(qe[:, :3] ** 2, axis=1)


def attitude_error_derivs(target: np.ndarray, quats: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(e (M,), gradient (M, 3), PSD-projected Hessian (M, 3, 3)) on the body-frame tangent."""
    qe = so3.quat_mul(so3.quat_conj(np.asarray(target, dtype=float)), quats)
    M = so3.quat_to_rot(qe / np.linalg.norm(qe, axis=-1, keepdims=True))
    tr = np.trace(M, axis1=1, axis2=2)
    e = 0.5 * (3.0 - tr)
    skew = M - M.transpose(0, 2, 1)
    g = 0.5 * np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], axis=1)
    h = 0.5 * (tr[:, None, None] * np.eye(3) - 0.5 * (M + M.transpose(0, 2, 1)))
    if np.any(tr < 1.0 + 1e-12):  # an error beyond 90 deg: indefinite, project
        lam, vec = np.linalg.eigh(h)
        h = np.einsum("kij,kj,klj->kil", vec, np.maximum(lam, 0.0), vec)
    return e, g, h


# ---------------------------------------------------------------------------- tangent maps
def state_diff(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """y (-) x for rows of full tSRBD states (the model's convention, lean for one row)."""
    if x.shape[0] == 1:
        return _diff1(x[0], y[0])[None, :]
    dq = so3.quat_log(so3.quat_mul(so3.quat_conj(x[:, 3:7]), y[:, 3:7]))
    return np.concatenate([y[:, 0:3] - x[:, 0:3], dq, y[:, 7:] - x[:, 7:]], axis=1)


def state_integrate(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """x (+) dx: quat (x) exp(dtheta), the rest added."""
    if x.shape[0] == 1:
        return _integrate1(x[0], dx[0])[None, :]
    quat = so3.quat_mul(x[:, 3:7], so3.quat_exp(dx[:, 3:6]))
    return np.concatenate([x[:, 0:3] + dx[:, 0:3], quat, x[:, 7:] + dx[:, 6:]], axis=1)


def _qmul(a: list[float], b: list[float]) -> list[float]:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return [aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz]  # fmt: skip


def _diff1(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    # The solver's rollout calls this once per node: scalar arithmetic beats numpy on 4 numbers.
    xq, yq = x[3:7].tolist(), y[3:7].tolist()
    qx, qy, qz, qw = _qmul([-xq[0], -xq[1], -xq[2], xq[3]], yq)
    if qw < 0.0:
        qx, qy, qz, qw = -qx, -qy, -qz, -qw
    s = math.sqrt(qx * qx + qy * qy + qz * qz)
    if not (s >= 1e-12 or qw > 0.0):  # a zero or non-finite quaternion from a diverged trial
        return np.full(x.shape[0] - 1, math.nan)
    k = 2.0 / qw if s < 1e-12 else 2.0 * math.atan2(s, qw) / s
    out = np.empty(x.shape[0] - 1)
    out[0:3] = y[0:3] - x[0:3]
    out[3:6] = (qx * k, qy * k, qz * k)
    out[6:] = y[7:] - x[7:]
    return out


def _integrate1(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    vx, vy, vz = dx[3:6].tolist()
    a = math.sqrt(vx * vx + vy * vy + vz * vz)
    k = 0.5 - a * a / 48.0 if a < 1e-6 else math.sin(0.5 * a) / a
    out = np.empty(x.shape[0])
    out[0:3] = x[0:3] + dx[0:3]
    out[3:7] = _qmul(x[3:7].tolist(), [vx * k, vy * k, vz * k, math.cos(0.5 * a)])
    out[7:] = x[7:] + dx[6:]
    return out


class SingleStep:
    """One step of the model for one state through a preallocated CasADi buffer.

    The solver's rollout is sequential (one node after the other); the batched evaluator's
    argument handling costs ~40 us per call there, this path ~5 us.
    """

    def __init__(self, model: TailModel, dt: float) -> None:
        fn = model.compiler.compile(model.casadi_function("step"))
        ins = [ca.MX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
        dense = ca.Function("step1", ins, [ca.densify(o) for o in fn.call(ins)])
        self._fn = dense
        self._buf, self._run = dense.buffer()
        self._x = np.zeros(model.nx)
        self._u = np.zeros(model.nu)
        self._h = np.array([float(dt)])
        self._out = np.zeros(model.nx)
        for i, a in enumerate((self._x, self._u, self._h)):
            self._buf.set_arg(i, memoryview(a))
        self._buf.set_res(0, memoryview(self._out))

    def __call__(self, xs: np.ndarray, us: np.ndarray) -> np.ndarray:
        self._x[:] = xs[0]
        self._u[:] = us[0]
        self._run()
        return self._out.copy()[None, :]


# ---------------------------------------------------------------------------- initial guess
SCREEN_FRACTIONS = (0.05, 0.1, 0.2)


def swing_candidates(problem: TailProblem) -> np.ndarray:
    """Open-loop input families (C, N, nu): zero, and for each sign of the two joint torques and
    each swing length f N (SCREEN_FRACTIONS), full torque for f N steps then reversed for f N.

    The reference problem has several local minima (roll-50: 69.1 from zero torques, 61.8 from
    a swing with the other pitch sign); which one DDP reaches is decided by the direction of
    the first swing. Rolling out these 13 candidates and starting from the cheapest is a
    coarse global search over that choice for ~20 ms; it reached the best known optimum
    (IPOPT's, or lower) on all four reference cases."""
    N, nu = problem.N, problem.model.nu
    base = np.zeros((N, nu))
    if problem.input_reference is not None:  # a scheduled length rate: follow it
        base = problem.input_reference.copy()
    elif nu == 3:  # the length rides its (time-varying) upper bound down: feasible from the start
        length = np.minimum(problem.x0[9], np.concatenate([[problem.x0[9]], problem.joint_upper[:, 2]]))
        base[:, 2] = np.clip(np.diff(length) / problem.dt, problem.u_lower[2], problem.u_upper[2])
    out = [base]
    for frac in SCREEN_FRACTIONS:
        n = max(1, int(frac * N))
        for s1 in (1.0, -1.0):
            for s2 in (1.0, -1.0):
                us = base.copy()
                us[:n, :2] = [s1 * problem.u_upper[0], s2 * problem.u_upper[1]]
                us[n : 2 * n, :2] = -us[:n, :2]
                out.append(us)
    return np.array(out)


def screened_initial_guess(problem: TailProblem) -> tuple[np.ndarray, np.ndarray]:
    """(xs, us) of the cheapest feasible swing candidate (rolled out together, batched)."""
    m, n = problem.model, problem.N
    U = swing_candidates(problem)
    C = U.shape[0]
    rollout = m.closed_loop_rollout(problem.dt, problem.u_lower, problem.u_upper)
    ref = np.tile(problem.x0, (n + 1, 1))
    zero_u, zero_k, zero_dx = np.zeros((n, m.nu)), np.zeros((n, m.nu, m.ndx)), np.zeros((n, m.ndx))
    X = np.array([rollout(ref, U[i], zero_u, zero_k, zero_dx)[0] for i in range(C)])  # open loop
    best, best_merit = 0, math.inf
    for i in range(C):
        viol = float(np.max(problem.constraints(X[i, 1:]), initial=0.0))
        merit = problem.total_cost(X[i], U[i]) + 1e3 * viol  # prefer swings inside the joint box
        if math.isfinite(merit) and merit < best_merit:
            best, best_merit = i, merit
    return X[best], U[best]


def screened_warm_start(problem: TailProblem) -> ddp.WarmStart:
    """The screened guess as the solver's start, entering the relaxed barrier directly.

    The cheapest swing is inside (or, by the screen's violation penalty, at worst just outside)
    the joint box and cone, so the solve starts as an interior-point method would, at the
    barrier's first weight; the augmented-Lagrangian stages are for starts far outside. Measured
    (iterations, AL first -> barrier first): sim-a 13 -> 11, sim-b 29 -> 16, a1-exp 19 -> 15,
    roll-50 26 -> 22; seven 3-DoF flight plans 704 -> 608 in total, one of which had stalled
    at max_iter with the AL and converges."""
    xs, us = screened_initial_guess(problem)
    return ddp.WarmStart(xs, us, barrier_weight=ddp.SolverOptions().barrier_weight0)


# ---------------------------------------------------------------------------- builders
def _limits(model: TailModel) -> tuple[np.ndarray, np.ndarray, list[tuple[float, float]]]:
    p = model.params
    lim = list(p.torque_limit) + ([p.retract_speed] if model.layout.nt == 3 else [])
    ranges = [p.pitch_range, p.yaw_range] + ([p.length_range] if model.layout.nt == 3 else [])
    return -np.array(lim), np.array(lim), ranges


def reference_problem(
    model: TailModel, ypr_deg: tuple[float, float, float], height: float = REFERENCE_HEIGHT,
    N: int = REFERENCE_N, dt: float = REFERENCE_DT,
) -> TailProblem:
    """The reference problem: the paper's cost with target identity and w = 500; Q, R chosen here.

    `N` may be shortened for tests; the benchmark uses the defaults (N = 200, dt = 2 ms)."""
    if model.layout.nt != 2:
        raise ValueError(f"the reference problem is defined for the 2dof tail, got {model.tail}")
    lo_u, hi_u, ranges = _limits(model)
    q = np.array(REFERENCE_Q)
    return TailProblem(
        model=model, x0=model.initial_state(ypr_deg, height), dt=dt, target=np.array([0.0, 0.0, 0.0, 1.0]),
        attitude_weight=np.ones(N), velocity_weight=np.tile(q, (N, 1)),
        input_weight=np.full((N, 2), REFERENCE_R), terminal_attitude_weight=REFERENCE_TERMINAL_WEIGHT,
        terminal_velocity_weight=np.zeros(model.nv),
        joint_lower=np.tile([r[0] for r in ranges], (N, 1)), joint_upper=np.tile([r[1] for r in ranges], (N, 1)),
        u_lower=lo_u, u_upper=hi_u, cone_min_cos=model.params.cone_min_cos,
    )  # fmt: skip


# ---------------------------------------------------------------------------- flight
def foot_clearance(robot: Any) -> float:
    """Height of the body CoM above the ground when the lowest foot touches, body level.

    A1: hip at the trunk's mid-plane, foot below it by the landing posture's thigh/calf
    geometry, plus the foot radius. A legless platform lands on its box bottom.
    """
    legs = robot.legs
    if legs is None:
        return 0.5 * float(robot.body.box_size[2])
    _, thigh, calf = legs.landing_posture
    drop = legs.thigh_length * math.cos(thigh) + legs.calf_length * math.cos(thigh + calf)
    return float(drop + legs.foot_radius)


def touchdown_time(robot: Any, height: float) -> float:
    """Ballistic time from rest at body height `height` until the feet touch (level body)."""
    fall = height - foot_clearance(robot)
    if fall <= 0:
        raise ValueError(f"drop height {height} m is below the landing clearance {foot_clearance(robot):.3f} m")
    return fall_time(fall, float(robot.gravity))


def landing_length(robot: Any) -> float:
    return float(robot.tail.landing_length)   # the one definition (the config checks it is >= the minimum)


@dataclass(frozen=True)
class FlightSchedule:
    """Times of one flight plan: horizon (to touch-down) and the 2-DoF retraction window."""

    N: int
    dt: float
    touchdown_time: float
    retract_start: float
    length: np.ndarray  # (N+1,) the tail length the plan assumes (2-DoF: the schedule flown)


def flight_schedule(robot: Any, height: float, tail: str, dt: float = REFERENCE_DT,
                    weights: FlightWeights = FlightWeights()) -> FlightSchedule:
    t_td = touchdown_time(robot, height)
    N = max(1, int(round(t_td / dt)))
    t = dt * np.arange(N + 1)
    hi = float(robot.tail.length_range[1])
    l_land = landing_length(robot)
    v = float(robot.tail.retract_speed)
    t_retract = (hi - l_land) / v
    start = max(0.0, N * dt - t_retract - weights.retract_lead_s)
    length = np.clip(hi - v * np.maximum(t - start, 0.0), l_land, hi)
    if tail == "3dof":
        length = np.full(N + 1, hi)  # the solver chooses; replaced by the solution's length
    return FlightSchedule(N=N, dt=dt, touchdown_time=N * dt, retract_start=start, length=length)


def flight_problem(model: TailModel, robot: Any, ypr_deg: tuple[float, float, float], height: float,
                   weights: FlightWeights = FlightWeights(), dt: float = REFERENCE_DT,
                   N: int | None = None, plan_tail: str | None = None,
                   start: tuple[float, float] = (0.0, 0.0)) -> tuple[TailProblem, FlightSchedule]:
    """The problem a flight plan solves (module docstring): level at the release heading, still.

    `start` is the tail's (pitch, yaw) at release, rad: the zero pose, or a pose the daemon moves
    the tail to before arming (plan.START_POSES).

    plan_tail "2dof" with the 3-DoF `model`: the 2-DoF plan with its retraction schedule on the
    model (the length rate follows the schedule: input reference with weight
    SCHEDULE_RATE_WEIGHT); with the 2-DoF model: the full-length plan that holds still while
    a separate retraction happens. `N` overrides the horizon (tests); times scale with it."""
    plan_tail = plan_tail or model.tail
    if plan_tail == "3dof" and model.tail != "3dof":
        raise ValueError("a 3dof plan needs the 3dof model")
    scheduled = plan_tail == "2dof" and model.tail == "3dof"
    sched = flight_schedule(robot, height, plan_tail, dt, weights)
    if N is not None and N != sched.N:
        scale = N / sched.N
        sched = replace(sched, N=N, touchdown_time=N * dt, retract_start=sched.retract_start * scale,
                        length=np.interp(np.linspace(0, 1, N + 1), np.linspace(0, 1, sched.N + 1), sched.length))
    n = sched.N
    x0 = model.initial_state(ypr_deg, height)
    x0[7:9] = start
    target = so3.quat_from_heading(float(so3.heading(x0[3:7])))
    nt, nv = model.layout.nt, model.nv
    t = dt * np.arange(n)
    att = np.full(n, weights.running_attitude)
    vel = np.zeros((n, nv))
    vel[:, 3:6] = weights.omega
    vel[:, 6 : 6 + nt] = weights.dq_t
    inp = np.full((n, model.nu), weights.torque)
    lo_u, hi_u, ranges = _limits(model)
    lower = np.tile([r[0] for r in ranges], (n, 1))
    upper = np.tile([r[1] for r in ranges], (n, 1))
    u_ref = None
    if scheduled:
        inp[:, 2] = SCHEDULE_RATE_WEIGHT
        vel[:, 8] = 0.0
        u_ref = np.zeros((n, model.nu))
        u_ref[:, 2] = np.diff(sched.length) / dt
        x0[9] = sched.length[0]
    elif nt == 2:
        hold = t >= sched.retract_start - 1e-12
        att[hold] = weights.hold_attitude
        vel[hold, 3:6] = weights.hold_omega
        vel[hold, 6 : 6 + nt] = weights.hold_dq_t
    else:  # 3-DoF plan
        inp[:, 2] = weights.length_rate
        vel[:, 8] = 0.0  # dl is the commanded rate, already weighted as an input
        t_nodes = dt * np.arange(1, n + 1)
        l_land = landing_length(robot)
        speed = RETRACT_BOUND_FRACTION * model.params.retract_speed
        upper[:, 2] = np.minimum(ranges[2][1], l_land + speed * (n * dt - t_nodes))
    vf = np.zeros(nv)
    vf[3:6] = weights.terminal_omega
    vf[6 : 6 + 2] = weights.terminal_dq_t
    problem = TailProblem(
        model=model, x0=x0, dt=dt, target=target, attitude_weight=att, velocity_weight=vel,
        input_weight=inp, terminal_attitude_weight=weights.terminal_attitude, terminal_velocity_weight=vf,
        joint_lower=lower, joint_upper=upper, u_lower=lo_u, u_upper=hi_u,
        cone_min_cos=model.params.cone_min_cos, input_reference=u_ref,
    )  # fmt: skip
    return problem, sched
