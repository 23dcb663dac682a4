"""The tailed single-rigid-body model (tSRBD) of the falling A1: dynamics, steps, derivatives.

State x = (p, quat xyzw body->world, q_t, dp world, omega body, dq_t); 2-DoF q_t = (pitch, yaw),
3-DoF q_t = (pitch, yaw, length). Tangent order (dp, dtheta, dq_t, ddp, domega, ddq_t) with the
body-frame right perturbation R <- R exp(dtheta). Input u = (tau_pitch, tau_yaw[, v_l]).
It reproduces the reference problem of `host_tools.problem.reference_problem` (the design paper's tSRBD).

Schemes (named, because they differ by up to ~5e-6 rad over 0.4 s):
  "rk4"          the reference: classic RK4, the quaternion as four coordinates
                 (dq/dt = 1/2 q (x) (omega, 0); a stage's rotation uses q/|q|), renormalised
                 after the step. Fourth order.
  "rk4_mujoco"   MuJoCo >= 4.0's mj_RungeKutta (changelog 4.0.0, commit 9a7f240f0): classic RK
                 for velocities and linear/joint positions, Runge-Kutta-Munthe-Kaas for the free
                 joint's orientation (q_i = q0 (x) exp(h a_i k_{i-1}), k_i = dexp^-1(omega_i),
                 final q0 (x) exp(h sum b_i k_i), exact dexp^-1). Fourth order. Matches mj_step
                 of the installed MuJoCo 4.0.1 per step to 5e-15 rad (tests/test_model.py).
  "rk4_mujoco3"  MuJoCo 3.x's mj_RungeKutta: every stage and the final position is q0
                 integrated with the combined velocity by mj_integratePos (normalize(q) (x)
                 exp(omega h)); no Munthe-Kaas correction, so second order in the orientation:
                 this is the scheme that differs from "rk4" by ~5e-6 rad over the horizon.

3-DoF length drive. The worm gear is not backdrivable, so the length is velocity-controlled:
at the start of a step dl jumps from the state's value to v_l = u[2]. The jump is an internal
impulse of the drive along l, so the momenta of every other coordinate are kept (linear and
angular momentum of the system exactly); the step then integrates with l'' = 0.
`drive_force` reports the force the drive must hold (the l-row of the equations of motion).

Why derivatives this way. DDP needs A, B of the DISCRETE step on the tangent space for the
whole horizon at every iteration. Hand-derived RK4 Jacobians are error-prone and finite
differences cost 2 * ndx steps per node and lose half the digits. CasADi SX builds the whole
step (four dynamics evaluations, the 3-DoF jump, the renormalisation) as one expression graph
and differentiates it exactly by AD; the retraction at both ends is applied by the chain rule
inside the same graph. The graph is compiled once to C with the system compiler and cached
(host_tools.model_compile), then mapped over the horizon in one call, so Python is touched once
per horizon, not per node; inputs and outputs go through numpy memory directly
(host_tools.model_eval). Without a compiler the same graph runs in CasADi's VM. Measured for
N = 200, 2-DoF (host_tools/benchmarks/model.py, 2-core shared box): native 2.0 ms, VM 60-110 ms,
central differences with the native step 35 ms; 3-DoF native 3.3 ms. A thread map gains
nothing at this size. The first-ever call compiles (7 s 2-DoF, 12 s 3-DoF at -O1), then cached.

Structure used (and what could be condensed): the system CoM falls on the parabola and the
attitude/tail ("shape") dynamics depend only on (q_t, omega, dq_t), never on p, dp or the
attitude; the steps differentiate that reduced Lagrangian (model_symbolic.Internal) and
recover p'' from the CoM. The full 16/18-dim state is kept because the reference problem
defines it; a planner could drop (p, dp) (6 states) and carry them as the closed-form parabola.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from host_tools import model_symbolic as ms
from host_tools.model_compile import Compiler
from host_tools.model_eval import BatchEvaluator
from host_tools.model_rollout import ClosedLoopRollout, node_function
from host_tools.model_params import TAILS, ModelParams, planar_effectiveness
from onboard.common import so3

__all__ = ["TailModel", "ModelParams", "planar_effectiveness", "TAILS", "SCHEMES"]

SCHEMES = ms.SCHEMES


@dataclass
class _Functions:
    functions: dict[str, ca.Function]
    evaluators: dict[str, BatchEvaluator] = field(default_factory=dict)
    native: dict[str, ca.Function] = field(default_factory=dict)
    rollouts: dict[tuple[float, bytes, bytes], ClosedLoopRollout] = field(default_factory=dict)


class TailModel:
    """tSRBD with a 2-DoF or 3-DoF tail; every method takes one state (nx,) or a batch (N, nx)."""

    def __init__(
        self,
        params: ModelParams,
        tail: str = "2dof",
        scheme: str = "rk4",
        length: float | None = None,
        compiler: Compiler | None = None,
        parallel: str = "serial",
    ) -> None:
        if tail not in TAILS:
            raise ValueError(f"tail must be one of {TAILS}, got {tail!r}")
        if scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
        if parallel not in ("serial", "thread"):
            raise ValueError(f"parallel must be 'serial' or 'thread', got {parallel!r}")
        lo, hi = params.length_range
        self.length = hi if length is None else float(length)
        if not lo <= self.length <= hi:
            raise ValueError(f"tail length {self.length} m outside length_range [{lo}, {hi}] m")
        self.params, self.tail, self.scheme = params, tail, scheme
        self.compiler = compiler if compiler is not None else Compiler()
        self.parallel = parallel
        self.layout = ms.Layout(2 if tail == "2dof" else 3)
        cont = ms.build_continuous(params, self.layout, self.length)
        step, derivs = ms.build_step_functions(cont, scheme)
        obs = ms.build_observables(params, self.layout, self.length)
        fns = {"step": step, "derivs": derivs, "observables": obs}
        for name in ("accel", "accel_full", "mass", "bias", "drive_force", "jump"):
            fns[name] = getattr(cont, name)
        self._fn = _Functions(functions=fns)

    @classmethod
    def from_robot(
        cls, robot: Any, tail: str = "2dof", scheme: str = "rk4", length: float | None = None, **kw: Any
    ) -> "TailModel":
        """Model of a RobotConfig (onboard.config.load_robot); length defaults to the maximum."""
        return cls(ModelParams.from_robot(robot), tail=tail, scheme=scheme, length=length, **kw)

    # ------------------------------------------------------------ dimensions
    @property
    def nx(self) -> int:
        return self.layout.nx

    @property
    def ndx(self) -> int:
        return self.layout.ndx

    @property
    def nu(self) -> int:
        return self.layout.nu

    @property
    def nq(self) -> int:
        return self.layout.nq

    @property
    def nv(self) -> int:
        return self.layout.nv

    # ------------------------------------------------------------ evaluation plumbing
    def _evaluator(self, name: str) -> BatchEvaluator:
        """Evaluator of a named Function; step and derivs are compiled natively on first use."""
        if name not in self._fn.evaluators:
            fn = self._fn.functions[name]
            if name in ("step", "derivs"):
                fn = self._native(name)
            self._fn.evaluators[name] = BatchEvaluator(fn, self.parallel)
        return self._fn.evaluators[name]

    def _native(self, name: str) -> ca.Function:
        """A named Function compiled natively (once per model), or the VM one without a compiler."""
        if name not in self._fn.native:
            self._fn.native[name] = self.compiler.compile(self._fn.functions[name])
        return self._fn.native[name]

    def closed_loop_rollout(self, dt: float, u_lower: np.ndarray, u_upper: np.ndarray) -> ClosedLoopRollout:
        """The DDP line search's rollout (ddp.Problem.rollout) of this model, inputs clamped to the box."""
        if "rollout_node" not in self._fn.functions:
            self._fn.functions["rollout_node"] = node_function(self._fn.functions["step"], self.layout)
        lo, hi = np.asarray(u_lower, dtype=float), np.asarray(u_upper, dtype=float)
        key = (float(dt), lo.tobytes(), hi.tobytes())  # one per box: its maps per N are kept
        if key not in self._fn.rollouts:
            self._fn.rollouts[key] = ClosedLoopRollout(self._native("rollout_node"), lo, hi, float(dt))
        return self._fn.rollouts[key]

    def casadi_function(self, name: str) -> ca.Function:
        """The symbolic Function behind a method, e.g. to embed the step in another solver:
        step(x, u, h), derivs(x, u, h), accel(qpos, v, tau), accel_full, mass(qpos),
        bias(qpos, v), drive_force(qpos, v, tau), jump(qpos, v, v_l), observables(x)."""
        if name not in self._fn.functions:
            raise ValueError(f"no model function {name!r}; have {sorted(self._fn.functions)}")
        return self._fn.functions[name]

    def _rows(self, name: str, *args: np.ndarray) -> list[np.ndarray]:
        """Outputs as (N, ...) arrays, or without the batch axis for a single state."""
        outs, single = self._evaluator(name)(*args)
        return [o[0] for o in outs] if single else outs

    def _check(self, x: np.ndarray, u: np.ndarray | None = None) -> None:
        x = np.asarray(x)
        if x.shape[-1] != self.nx:
            raise ValueError(f"state must have nx={self.nx} entries ({self.tail}), got shape {x.shape}")
        if u is not None and np.asarray(u).shape[-1] != self.nu:
            raise ValueError(f"input must have nu={self.nu} entries ({self.tail}), got shape {np.shape(u)}")

    # ------------------------------------------------------------ dynamics
    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Continuous xdot (quaternion rate as four coordinates); 3-DoF: dl from x, l'' = 0."""
        self._check(x, u)
        x = np.asarray(x, dtype=float)
        qpos, v = x[..., : self.nq], x[..., self.nq :]
        (acc,) = self._rows("accel", qpos, v, np.asarray(u, dtype=float)[..., :2])
        quat, w = qpos[..., 3:7], v[..., 3:6]
        w4 = np.concatenate([w, np.zeros(w.shape[:-1] + (1,))], axis=-1)
        return np.concatenate([v[..., 0:3], 0.5 * so3.quat_mul(quat, w4), v[..., 6:], acc], axis=-1)

    def step(self, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """One discrete step of the model's scheme; batched over rows."""
        self._check(x, u)
        (xn,) = self._rows("step", x, u, np.full(1, float(dt)))
        return xn

    def rollout(self, x0: np.ndarray, us: np.ndarray, dt: float) -> np.ndarray:
        """States (N+1, nx) from x0 under inputs us (N, nu)."""
        self._check(x0, us)
        xs = np.empty((len(us) + 1, self.nx))
        xs[0] = x0
        for k, u in enumerate(np.asarray(us, dtype=float)):
            xs[k + 1] = self.step(xs[k], u, dt)
        return xs

    def step_derivs(self, xs: np.ndarray, us: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x_next (N, nx), A (N, ndx, ndx), B (N, ndx, nu)) of the step on the tangent space,
        for the whole horizon in one call. A = d(x_{k+1} (-) xbar_{k+1}) / d(dx_k)."""
        self._check(xs, us)
        xs = np.atleast_2d(np.asarray(xs, dtype=float))
        us = np.atleast_2d(np.asarray(us, dtype=float))
        (xn, a, b), _ = self._evaluator("derivs")(xs, us, np.full(1, float(dt)))
        return xn, a, b

    def jump(self, x: np.ndarray, v_l: np.ndarray | float) -> np.ndarray:
        """3-DoF: the state right after the length rate jumps to v_l (momentum-conserving)."""
        self._require_3dof("jump")
        x = np.asarray(x, dtype=float)
        qpos = x[..., : self.nq]
        vl = np.asarray(v_l, dtype=float)[..., None]
        (v,) = self._rows("jump", qpos, x[..., self.nq :], vl)
        return np.concatenate([qpos, v], axis=-1)

    def drive_force(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """3-DoF: force (N, + extends) the length drive holds at the start of the step, after
        the jump to dl = u[2]. The jump's impulse itself is not included."""
        self._require_3dof("drive_force")
        self._check(x, u)
        x1 = self.jump(x, np.asarray(u, dtype=float)[..., 2])
        (f,) = self._rows("drive_force", x1[..., : self.nq], x1[..., self.nq :], np.asarray(u)[..., :2])
        return f[..., 0]

    def mass_matrix(self, x: np.ndarray) -> np.ndarray:
        """M(q) (nv x nv) of the full coordinates (dp world, omega body, dq_t)."""
        self._check(x)
        x = np.asarray(x, dtype=float)
        (m,) = self._rows("mass", x[..., : self.nq])
        return m

    def bias(self, x: np.ndarray) -> np.ndarray:
        """b(q, v): Coriolis, centrifugal and gravity terms, M vdot + b = S^T tau."""
        self._check(x)
        x = np.asarray(x, dtype=float)
        (b,) = self._rows("bias", x[..., : self.nq], x[..., self.nq :])
        return b

    def _require_3dof(self, what: str) -> None:
        if self.tail != "3dof":
            raise ValueError(f"{what} needs the 3dof tail model, this one is {self.tail}")

    # ------------------------------------------------------------ tangent space
    def diff(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """y (-) x on the tangent space (shortest rotation): x (+) diff(x, y) == y."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        dq = so3.quat_log(so3.quat_mul(so3.quat_conj(x[..., 3:7]), y[..., 3:7]))
        return np.concatenate([y[..., 0:3] - x[..., 0:3], dq, y[..., 7:] - x[..., 7:]], axis=-1)

    def integrate(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """x (+) dx: quat <- quat (x) exp(dtheta), everything else added."""
        x, dx = np.asarray(x, dtype=float), np.asarray(dx, dtype=float)
        quat = so3.quat_mul(x[..., 3:7], so3.quat_exp(dx[..., 3:6]))
        return np.concatenate([x[..., 0:3] + dx[..., 0:3], quat, x[..., 7:] + dx[..., 6:]], axis=-1)

    def initial_state(
        self,
        ypr_deg: tuple[float, float, float] = (0.0, 0.0, 0.0),
        height: float = 1.85,
        q_t: np.ndarray | None = None,
    ) -> np.ndarray:
        """At rest, p = (0, 0, height), tail at zero and full length unless q_t is given."""
        yaw, pitch, roll = np.deg2rad(np.asarray(ypr_deg, dtype=float))
        nt = self.layout.nt
        qt = np.zeros(nt) if q_t is None else np.asarray(q_t, dtype=float)
        if q_t is None and nt == 3:
            qt[2] = self.length
        if qt.shape != (nt,):
            raise ValueError(f"q_t must have {nt} entries for the {self.tail} tail, got {qt.shape}")
        quat = so3.quat_normalize(so3.quat_from_ypr(yaw, pitch, roll))
        return np.concatenate([[0.0, 0.0, float(height)], quat, qt, np.zeros(self.nv)])

    # ------------------------------------------------------------ observables
    def _obs(self, x: np.ndarray, i: int) -> np.ndarray:
        self._check(x)
        return self._rows("observables", x)[i]

    def system_com(self, x: np.ndarray) -> np.ndarray:
        """Centre of mass of body + tail, world frame."""
        return self._obs(x, 0)

    def system_com_velocity(self, x: np.ndarray) -> np.ndarray:
        return self._obs(x, 1)

    def angular_momentum(self, x: np.ndarray) -> np.ndarray:
        """Total angular momentum about the system CoM, world frame (0 for a drop from rest)."""
        return self._obs(x, 2)

    def tail_momentum_scale(self, x: np.ndarray) -> np.ndarray:
        """m_t |rho| |rho'| + |I_l omega_tail|, rho the tail end relative to the system CoM.

        An upper bound of the tail's own angular momentum about the CoM: the size against
        which a conservation error of angular_momentum is judged (the body carries minus it)."""
        return self._obs(x, 3)[..., 0]

    def tail_point_world(self, x: np.ndarray) -> np.ndarray:
        """World position of the tail end mass."""
        return self._obs(x, 4)

    # ------------------------------------------------------------ constraints (>= 0 is feasible)
    def joint_box(self, x: np.ndarray) -> np.ndarray:
        """(pitch - min, max - pitch, yaw - min, max - yaw[, l - min, max - l])."""
        qt = np.asarray(x, dtype=float)[..., 7 : 7 + self.layout.nt]
        p = self.params
        rows = [p.pitch_range, p.yaw_range] + ([p.length_range] if self.layout.nt == 3 else [])
        parts = []
        for i, (lo, hi) in enumerate(rows):
            parts += [qt[..., i] - lo, hi - qt[..., i]]
        return np.stack(parts, axis=-1)

    def joint_box_jacobian(self, x: np.ndarray) -> np.ndarray:
        """d joint_box / d dx on the tangent space, (..., 2 nt, ndx) (constant)."""
        nt = self.layout.nt
        jac = np.zeros((2 * nt, self.ndx))
        for i in range(nt):
            jac[2 * i, 6 + i], jac[2 * i + 1, 6 + i] = 1.0, -1.0
        return np.broadcast_to(jac, np.shape(x)[:-1] + jac.shape).copy()

    def cone(self, x: np.ndarray) -> np.ndarray:
        """cos(pitch) cos(yaw) - cone_min_cos: the tail stays out of the forward cone."""
        x = np.asarray(x, dtype=float)
        return np.cos(x[..., 7]) * np.cos(x[..., 8]) - self.params.cone_min_cos

    def cone_jacobian(self, x: np.ndarray) -> np.ndarray:
        """d cone / d dx on the tangent space, (..., ndx)."""
        x = np.asarray(x, dtype=float)
        jac = np.zeros(x.shape[:-1] + (self.ndx,))
        jac[..., 6] = -np.sin(x[..., 7]) * np.cos(x[..., 8])
        jac[..., 7] = -np.cos(x[..., 7]) * np.sin(x[..., 8])
        return jac

    def input_box(self, u: np.ndarray) -> np.ndarray:
        """(tau + limit, limit - tau) per joint[, v_l + speed, speed - v_l]: >= 0 is feasible."""
        u = np.asarray(u, dtype=float)
        lim = list(self.params.torque_limit) + ([self.params.retract_speed] if self.layout.nt == 3 else [])
        parts = []
        for i, b in enumerate(lim):
            parts += [u[..., i] + b, b - u[..., i]]
        return np.stack(parts, axis=-1)

