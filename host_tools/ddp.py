"""Constrained multiple-shooting DDP (HM-DDP style) for problems given as batched callbacks.

The solver knows nothing about the system (Crocoddyl's split): a `Problem` is data — horizon,
dimensions, and callbacks that evaluate the dynamics, costs and constraints over the WHOLE
horizon at once (numpy arrays with a leading node axis), so a model can vectorise them.
`solve(problem)` returns a `Result` of plain arrays (xs, us, feed-forward, gains).

Algorithm (Tang, Chu, Au: "HM-DDP", arXiv:2109.07131, with Crocoddyl's FDDP forward pass):

- Gauss-Newton DDP on the tangent space: the backward pass uses the cost Hessians and the
  dynamics Jacobians only; Levenberg-Marquardt regularisation of Quu grows on a failed step or
  a non-positive-definite Quu and shrinks after a success.
- Multiple shooting: the states are decision variables; the gaps
  f_k = step(x_k, u_k) ⊖ x_{k+1} enter the backward pass, and the nonlinear rollout leaves
  (1 - alpha) f_k of each gap, so a full step gives a dynamically feasible trajectory.
- Line search: backtracking with an Armijo test on the l1 merit J_aug + nu * sum |f| against the
  exact quadratic model of the step; nu grows only as far as needed to make the step a descent.
- Input box: box-QP (projected Newton) in the backward pass; clamped inputs get zero feedback.
- State inequalities g(x_k) <= 0 (nodes 1..N): augmented-Lagrangian outer loop until the
  violation is below `al_switch_tol`, then a relaxed-barrier polish with decreasing weight until
  the violation is <= `tol` and the true cost stops changing.

Conventions: `diff(x, y)` is y ⊖ x in the tangent space at x, `integrate(x, dx)` is x ⊕ dx;
all callbacks take and return arrays with a leading axis of any length M (M = N for the
derivative calls, M = 1 in the sequential rollout).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from host_tools.ddp_backward import BackwardResult, SweepData, backward_pass, step_model, sweep_data
from host_tools.ddp_penalty import AugmentedLagrangian, RelaxedBarrier

Array = np.ndarray

__all__ = [
    "IterationRecord",
    "Problem",
    "Result",
    "RunningDerivs",
    "SolverOptions",
    "StateConstraints",
    "TerminalDerivs",
    "WarmStart",
    "euclidean_diff",
    "euclidean_integrate",
    "solve",
]


def euclidean_diff(x: Array, y: Array) -> Array:
    """y ⊖ x for a vector space."""
    return y - x


def euclidean_integrate(x: Array, dx: Array) -> Array:
    """x ⊕ dx for a vector space."""
    return x + dx


@dataclass(frozen=True)
class RunningDerivs:
    """Running cost and its derivatives at nodes 0..N-1 (tangent coordinates for x)."""

    l: Array  # (N,)
    lx: Array  # (N, ndx)
    lu: Array  # (N, nu)
    lxx: Array  # (N, ndx, ndx)
    luu: Array  # (N, nu, nu)
    lux: Array  # (N, nu, ndx)


@dataclass(frozen=True)
class TerminalDerivs:
    """Terminal cost and its derivatives at node N."""

    lf: float
    lfx: Array  # (ndx,)
    lfxx: Array  # (ndx, ndx)


@dataclass(frozen=True)
class StateConstraints:
    """Inequalities g(x) <= 0 applied at nodes 1..N.

    `g(xs (M, nx)) -> (M, nc)`; `derivs(xs) -> (g (M, nc), G (M, nc, ndx))` with G the
    Jacobian on the tangent space. `names` (optional, length nc) label them in messages.
    """

    nc: int
    g: Callable[[Array], Array]
    derivs: Callable[[Array], tuple[Array, Array]]
    names: tuple[str, ...] = ()


@dataclass(frozen=True)
class Problem:
    """An optimal-control problem as data: min sum_k l(x_k, u_k) + lf(x_N).

    Callbacks (batched over the leading node axis):
      step(xs (M, nx), us (M, nu)) -> xs_next (M, nx)
      step_derivs(xs (N, nx), us (N, nu)) -> (xs_next (N, nx), A (N, ndx, ndx), B (N, ndx, nu))
      running_cost(xs (N, nx), us (N, nu)) -> l (N,)
      running_derivs(xs, us) -> RunningDerivs
      terminal_cost(x (nx,)) -> float
      terminal_derivs(x (nx,)) -> TerminalDerivs
      diff(x (M, nx), y (M, nx)) -> y ⊖ x (M, ndx);  integrate(x (M, nx), dx (M, ndx)) -> (M, nx)
    `u_lower`/`u_upper` (nu,) bound the inputs (use +-inf for an unbounded one; None for none).
    `rollout` (optional) is the line search's closed-loop rollout in one call, for a model that
    can run it natively; without it the solver loops over `step` node by node:
      rollout(xs (N+1, nx), us (N, nu), kff (N, nu), K (N, nu, ndx), remain (N, ndx))
        -> (xs_new (N+1, nx), us_new (N, nu), xs_next (N, nx)) with xs_new[0] = xs[0],
      us_new[k] = clip(us[k] + kff[k] + K[k] @ diff(xs[k], xs_new[k]), u_lower, u_upper),
      xs_next[k] = step(xs_new[k], us_new[k]), xs_new[k+1] = integrate(xs_next[k], remain[k]).
    """

    N: int
    nx: int
    ndx: int
    nu: int
    x0: Array
    step: Callable[[Array, Array], Array]
    step_derivs: Callable[[Array, Array], tuple[Array, Array, Array]]
    running_cost: Callable[[Array, Array], Array]
    running_derivs: Callable[[Array, Array], RunningDerivs]
    terminal_cost: Callable[[Array], float]
    terminal_derivs: Callable[[Array], TerminalDerivs]
    diff: Callable[[Array, Array], Array] = euclidean_diff
    integrate: Callable[[Array, Array], Array] = euclidean_integrate
    u_lower: Array | None = None
    u_upper: Array | None = None
    constraints: StateConstraints | None = None
    rollout: Callable[[Array, Array, Array, Array, Array], tuple[Array, Array, Array]] | None = None

    def __post_init__(self) -> None:
        for name in ("N", "nx", "ndx", "nu"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"Problem.{name} must be >= 1, got {getattr(self, name)}")
        x0 = np.asarray(self.x0, dtype=float)
        if x0.shape != (self.nx,):
            raise ValueError(f"Problem.x0 must have shape ({self.nx},), got {x0.shape}")
        object.__setattr__(self, "x0", x0)
        if (self.u_lower is None) != (self.u_upper is None):
            raise ValueError("Problem.u_lower and u_upper must be given together or not at all")
        if self.u_lower is not None:
            lo = np.asarray(self.u_lower, dtype=float)
            hi = np.asarray(self.u_upper, dtype=float)
            if lo.shape != (self.nu,) or hi.shape != (self.nu,):
                raise ValueError(
                    f"Problem.u_lower/u_upper must have shape ({self.nu},), got {lo.shape}/{hi.shape}"
                )
            if np.any(lo > hi):
                raise ValueError(f"Problem.u_lower must be <= u_upper, got {lo} > {hi}")
            object.__setattr__(self, "u_lower", lo)
            object.__setattr__(self, "u_upper", hi)
        if self.constraints is not None and self.constraints.nc < 1:
            raise ValueError(f"StateConstraints.nc must be >= 1, got {self.constraints.nc}")


@dataclass(frozen=True)
class SolverOptions:
    """Tuning of `solve`; the defaults suit well-scaled problems (cost O(1..100))."""

    max_iter: int = 500  # total DDP iterations (backward passes) over all phases
    max_inner: int = 100  # iterations per AL / barrier stage
    tol: float = 1e-5  # final max violation (state constraints, bounds, gaps)
    stop_tol: float = 1e-9  # inner convergence: Newton decrement <= stop_tol * (1 + |J|)
    al_inner_rel: float = 1e-3  # AL stages stop early: decrement <= this * violation * (1 + |J|)
    barrier_inner_rel: float = 0.1  # barrier stages stop early: decrement <= this * weight
    gap_tol: float = 1e-9  # inner convergence: max |gap|
    reg_init: float = 1e-9
    reg_min: float = 1e-9
    reg_max: float = 1e10
    reg_factor: float = 10.0
    reg_fail_floor: float = 1e-6  # first value after a failure, so the ladder from 1e-9 is short
    armijo: float = 1e-4
    alpha_min: float = 1.0 / 1024.0
    al_penalty0: float = 10.0
    al_penalty_factor: float = 10.0
    al_penalty_max: float = 1e9
    al_shrink: float = 0.25  # penalty grows when the violation did not shrink by this factor
    al_switch_tol: float = 1e-3  # violation at which the barrier polish takes over
    max_outer: int = 30
    polish: bool = True
    barrier_weight0: float = 1e-4
    barrier_decrease: float = 0.1
    barrier_weight_min: float = 1e-9
    cost_tol: float = 1e-6  # relative true-cost change between barrier stages to stop

    def __post_init__(self) -> None:
        positive = ("tol", "stop_tol", "gap_tol", "reg_max", "armijo", "alpha_min", "al_penalty0",
                    "al_switch_tol", "barrier_weight0", "barrier_weight_min", "cost_tol")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"SolverOptions.{name} must be > 0, got {getattr(self, name)}")
        for name in ("max_iter", "max_inner", "max_outer"):
            if getattr(self, name) < 1:
                raise ValueError(f"SolverOptions.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("barrier_decrease", "al_shrink", "armijo", "alpha_min"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"SolverOptions.{name} must be in (0, 1), got {getattr(self, name)}")
        if not (self.reg_factor > 1.0 and self.al_penalty_factor > 1.0):
            raise ValueError(
                f"SolverOptions.reg_factor and al_penalty_factor must be > 1, got "
                f"{self.reg_factor} and {self.al_penalty_factor}"
            )
        if not 0.0 <= self.reg_min <= self.reg_init <= self.reg_max:
            raise ValueError(
                f"SolverOptions needs 0 <= reg_min <= reg_init <= reg_max, got "
                f"{self.reg_min}, {self.reg_init}, {self.reg_max}"
            )


@dataclass(frozen=True)
class WarmStart:
    """A neighbouring solution to start from; multipliers (N, nc) for nodes 1..N.

    With `barrier_weight` set the solve resumes in the barrier polish at that weight (how a
    `Result` of a converged constrained solve hands itself on); otherwise it starts with the
    augmented Lagrangian using `multipliers`/`penalty` where given.
    """

    xs: Array
    us: Array
    multipliers: Array | None = None
    penalty: float | None = None
    barrier_weight: float | None = None


@dataclass(frozen=True)
class IterationRecord:
    iteration: int
    cost: float  # true cost J (without penalty terms)
    violation: float  # max state-constraint violation
    gap: float  # max |gap|
    alpha: float  # accepted step, 0.0 for a rejected step or the convergence check
    reg: float
    phase: str  # "ddp", "al" or "barrier"


@dataclass(frozen=True)
class Result:
    """A solve's trajectory and policy, as plain arrays.

    Tracking law: u_k = us[k] + K[k] @ diff(xs[k], x) (x ⊖ xs[k] on the tangent space). K and
    k_ff come from the last backward pass — at a converged solve, the one at the solution — so
    they include the curvature of the final penalty (AL or barrier) and zero rows for inputs
    clamped at a bound. `multipliers` are the AL multipliers of the last subproblem, or the
    barrier's estimate t * beta'(-g); `warm_start()` hands the solve on to a neighbour.
    """

    xs: Array  # (N+1, nx)
    us: Array  # (N, nu)
    k_ff: Array  # (N, nu) feed-forward of the last backward pass
    K: Array  # (N, nu, ndx) feedback gains on the tangent state
    cost: float
    max_violation: float  # max of state-constraint violation, input-bound violation, |gap|
    iterations: int
    converged: bool
    status: str
    log: list[IterationRecord]
    multipliers: Array | None = None  # (N, nc) at nodes 1..N
    penalty: float | None = None
    barrier_weight: float | None = None

    def warm_start(self) -> WarmStart:
        return WarmStart(self.xs, self.us, self.multipliers, self.penalty, self.barrier_weight)


def _check(name: str, arr: Array, shape: tuple[int, ...]) -> Array:
    arr = np.asarray(arr, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} returned shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} returned non-finite values")
    return arr


@dataclass
class _Derivs:
    """Derivatives of the penalised problem at the current iterate (stacked for the sweep)."""

    A: Array
    B: Array
    gaps: Array
    Lx: Array
    Lxx: Array
    lu: Array
    luu: Array
    lux: Array
    sweep: SweepData


@dataclass
class _Iterate:
    xs: Array
    us: Array
    gaps: Array
    cost: float  # true cost
    merit: float  # cost + penalty terms
    violation: float  # state constraints


class _Solver:
    """One solve: holds the iterate, the regularisation and the active penalty."""

    def __init__(self, problem: Problem, options: SolverOptions, warm: WarmStart | None):
        self.p = problem
        self.o = options
        self.reg = options.reg_init
        self.nu_merit = 0.0
        self.log: list[IterationRecord] = []
        self.iterations = 0
        self.last_bw: BackwardResult | None = None
        self.phase = "ddp"
        self.penalty: AugmentedLagrangian | RelaxedBarrier | None = None
        self.barrier_scale = 1.0
        self.outer = 0
        self.prev_violation = math.inf
        xs, us = self._initial_guess(warm)
        self.kff_warm = np.zeros((problem.N, problem.nu))
        self._start_phase(warm)
        self.cur = self._evaluate(xs, us, None)
        self.prev_cost = self.cur.cost
        self.derivs: _Derivs | None = None
        self._model_cache: tuple[Array, Array, tuple[Array, ...]] | None = None

    # ---- setup -------------------------------------------------------------------------

    def _initial_guess(self, warm: WarmStart | None) -> tuple[Array, Array]:
        p = self.p
        if warm is None:
            xs = np.tile(p.x0, (p.N + 1, 1))
            us = np.zeros((p.N, p.nu))
        else:
            xs = np.array(warm.xs, dtype=float)
            us = np.array(warm.us, dtype=float)
            if xs.shape != (p.N + 1, p.nx) or us.shape != (p.N, p.nu):
                raise ValueError(
                    f"WarmStart xs/us must have shapes ({p.N + 1}, {p.nx})/({p.N}, {p.nu}), "
                    f"got {xs.shape}/{us.shape}"
                )
        xs[0] = p.x0
        if p.u_lower is not None:
            us = np.clip(us, p.u_lower, p.u_upper)
        return xs, us

    def _start_phase(self, warm: WarmStart | None) -> None:
        p, o = self.p, self.o
        if p.constraints is None:
            return
        nc = p.constraints.nc
        lam = np.zeros((p.N, nc))
        if warm is not None and warm.multipliers is not None:
            lam = _check("WarmStart.multipliers", warm.multipliers, (p.N, nc)).clip(min=0.0)
        self.barrier_scale = max(1.0, float(lam.max()))
        if warm is not None and warm.barrier_weight is not None:
            self._set_barrier(float(warm.barrier_weight))
            return
        mu = o.al_penalty0 if warm is None or warm.penalty is None else float(warm.penalty)
        self.phase = "al"
        self.penalty = AugmentedLagrangian(lam, mu)

    def _set_barrier(self, weight: float) -> None:
        """Relaxation delta = weight / scale keeps the solution feasible for multipliers < 2 scale."""
        self.phase = "barrier"
        self.penalty = RelaxedBarrier(weight, weight / self.barrier_scale)

    # ---- evaluation --------------------------------------------------------------------

    def _constraint_values(self, xs: Array) -> Array | None:
        cons = self.p.constraints
        if cons is None:
            return None
        return np.asarray(cons.g(xs[1:]), dtype=float).reshape(self.p.N, cons.nc)

    def _evaluate(self, xs: Array, us: Array, xnext: Array | None) -> _Iterate:
        """Costs, violation and gaps of a trajectory (gaps from `xnext` when the rollout has it)."""
        p = self.p
        if xnext is None:
            xnext = p.step(xs[:-1], us)
        gaps = p.diff(xs[1:], xnext)
        cost = float(np.sum(p.running_cost(xs[:-1], us)) + p.terminal_cost(xs[-1]))
        merit = cost
        violation = 0.0
        g = self._constraint_values(xs)
        if g is not None:
            violation = float(max(0.0, g.max()))
            if self.penalty is not None:
                merit += self.penalty.value(g)
        return _Iterate(xs, us, gaps, cost, merit, violation)

    def _derivatives(self) -> _Derivs:
        """The iterate's derivatives plus the active penalty's; the problem's own part is kept
        for the next stage (a penalty change leaves the trajectory and so A, B, l where they were)."""
        xs, us = self.cur.xs, self.cur.us
        cached = self._model_cache
        if cached is None or cached[0] is not xs or cached[1] is not us:
            cached = self._model_cache = (xs, us, self._problem_derivatives(xs, us))
        A, B, gaps, Lx0, Lxx0, lu, luu, lux = cached[2]
        Lx, Lxx = Lx0, Lxx0
        if self.penalty is not None:
            Lx, Lxx = Lx0.copy(), Lxx0.copy()
            self._add_penalty(xs, Lx, Lxx)
        sweep = sweep_data(Lx, Lxx, lu, luu, lux, A, B, gaps)
        return _Derivs(A, B, gaps, Lx, Lxx, lu, luu, lux, sweep)

    def _problem_derivatives(self, xs: Array, us: Array) -> tuple[Array, ...]:
        p = self.p
        N, ndx, nu = p.N, p.ndx, p.nu
        xnext, A, B = p.step_derivs(xs[:-1], us)
        xnext = _check("step_derivs (xs_next)", xnext, (N, p.nx))
        A = _check("step_derivs (A)", A, (N, ndx, ndx))
        B = _check("step_derivs (B)", B, (N, ndx, nu))
        gaps = _check("diff", p.diff(xs[1:], xnext), (N, ndx))
        rd = p.running_derivs(xs[:-1], us)
        td = p.terminal_derivs(xs[-1])
        Lx = np.empty((N + 1, ndx))
        Lxx = np.empty((N + 1, ndx, ndx))
        Lx[:N] = _check("running_derivs.lx", rd.lx, (N, ndx))
        Lxx[:N] = _check("running_derivs.lxx", rd.lxx, (N, ndx, ndx))
        Lx[N] = _check("terminal_derivs.lfx", td.lfx, (ndx,))
        Lxx[N] = _check("terminal_derivs.lfxx", td.lfxx, (ndx, ndx))
        lu = _check("running_derivs.lu", rd.lu, (N, nu))
        luu = _check("running_derivs.luu", rd.luu, (N, nu, nu))
        lux = _check("running_derivs.lux", rd.lux, (N, nu, ndx))
        return A, B, gaps, Lx, Lxx, lu, luu, lux

    def _add_penalty(self, xs: Array, Lx: Array, Lxx: Array) -> None:
        """Gauss-Newton chain rule of the penalty onto nodes 1..N."""
        cons = self.p.constraints
        N, ndx = self.p.N, self.p.ndx
        g, G = cons.derivs(xs[1:])
        g = _check("constraints.derivs (g)", g, (N, cons.nc))
        G = _check("constraints.derivs (G)", G, (N, cons.nc, ndx))
        dg, hg = self.penalty.grad_hess(g)
        Lx[1:] += np.einsum("kc,kcd->kd", dg, G)
        Lxx[1:] += np.matmul(G.transpose(0, 2, 1) * hg[:, None, :], G)

    # ---- one DDP iteration -------------------------------------------------------------

    def _backward(self, d: _Derivs) -> BackwardResult | None:
        p = self.p
        lo = hi = None
        if p.u_lower is not None:
            lo = p.u_lower - self.cur.us
            hi = p.u_upper - self.cur.us
        while self.reg <= self.o.reg_max:
            bw = backward_pass(d.sweep, self.reg, lo, hi, self.kff_warm)
            if bw is not None:
                return bw
            self._increase_reg()
        return None

    def _increase_reg(self) -> None:
        self.reg = max(self.reg * self.o.reg_factor, self.o.reg_fail_floor)

    def _rollout(self, alpha: float, bw: BackwardResult) -> _Iterate | None:
        """FDDP nonlinear rollout: closed-loop inputs, each gap shrunk to (1 - alpha) of itself."""
        p = self.p
        xs, us = self.cur.xs, self.cur.us
        remain = -(1.0 - alpha) * self.cur.gaps
        with np.errstate(all="ignore"):
            if p.rollout is not None:
                xs_new, us_new, xnext = p.rollout(xs, us, alpha * bw.kff, bw.K, remain)
            else:
                xs_new, us_new, xnext = self._rollout_steps(alpha, bw, remain)
            if not (np.all(np.isfinite(xs_new)) and np.all(np.isfinite(us_new))):
                return None
            trial = self._evaluate(xs_new, us_new, xnext)
        if not (math.isfinite(trial.merit) and np.all(np.isfinite(trial.gaps))):
            return None
        return trial

    def _rollout_steps(self, alpha: float, bw: BackwardResult,
                       remain: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rollout node by node through the problem's step (when it has no rollout of its own)."""
        p = self.p
        xs, us = self.cur.xs, self.cur.us
        keep_gaps = alpha < 1.0 and bool(np.any(remain != 0.0))
        xs_new = np.empty_like(xs)
        us_new = np.empty_like(us)
        xnext = np.empty((p.N, p.nx))
        xs_new[0] = xs[0]
        kff, K = alpha * bw.kff, bw.K
        has_feedback = np.any(K != 0.0, axis=(1, 2)).tolist()  # saturated nodes have none
        boxed = p.u_lower is not None
        for k in range(p.N):
            u = us[k] + kff[k]
            if has_feedback[k]:
                u = u + K[k] @ p.diff(xs[k : k + 1], xs_new[k : k + 1])[0]
            if boxed:
                u = np.minimum(np.maximum(u, p.u_lower), p.u_upper)
            us_new[k] = u
            xn = p.step(xs_new[k : k + 1], u[None, :])
            xnext[k] = xn[0]
            xs_new[k + 1] = p.integrate(xn, remain[k : k + 1])[0] if keep_gaps else xn[0]
        return xs_new, us_new, xnext
        keep_gaps = alpha < 1.0 and bool(np.any(remain != 0.0))
        xs_new = np.empty_like(xs)
        us_new = np.empty_like(us)
        xnext = np.empty((p.N, p.nx))
        xs_new[0] = xs[0]
        kff, K = alpha * bw.kff, bw.K
        has_feedback = np.any(K != 0.0, axis=(1, 2)).tolist()  # saturated nodes have none
        boxed = p.u_lower is not None
        with np.errstate(all="ignore"):
            for k in range(p.N):
                u = us[k] + kff[k]
                if has_feedback[k]:
                    u = u + K[k] @ p.diff(xs[k : k + 1], xs_new[k : k + 1])[0]
                if boxed:
                    u = np.minimum(np.maximum(u, p.u_lower), p.u_upper)
                us_new[k] = u
                xn = p.step(xs_new[k : k + 1], u[None, :])
                xnext[k] = xn[0]
                xs_new[k + 1] = p.integrate(xn, remain[k : k + 1])[0] if keep_gaps else xn[0]
            if not (np.all(np.isfinite(xs_new)) and np.all(np.isfinite(us_new))):
                return None
            trial = self._evaluate(xs_new, us_new, xnext)
        if not (math.isfinite(trial.merit) and np.all(np.isfinite(trial.gaps))):
            return None
        return trial

    def _line_search(self, bw: BackwardResult, d1: float, d2: float) -> tuple[_Iterate, float] | None:
        """Backtracking on the l1 merit merit + nu * sum|gap| with an Armijo test on the model."""
        G = float(np.sum(np.abs(self.cur.gaps)))
        if G > 0.0:
            need = (d1 + 0.5 * max(d2, 0.0)) / (0.9 * G)
            self.nu_merit = max(self.nu_merit, need * 1.01)
        phi0 = self.cur.merit + self.nu_merit * G
        alpha = 1.0
        while alpha >= self.o.alpha_min:
            trial = self._rollout(alpha, bw)
            if trial is not None:
                phi = trial.merit + self.nu_merit * float(np.sum(np.abs(trial.gaps)))
                model = alpha * d1 + 0.5 * alpha * alpha * d2 - alpha * self.nu_merit * G
                if phi - phi0 <= self.o.armijo * min(model, 0.0):
                    return trial, alpha
            alpha *= 0.5
        return None

    def _record(self, alpha: float) -> None:
        self.log.append(
            IterationRecord(
                self.iterations,
                self.cur.cost,
                self.cur.violation,
                float(np.max(np.abs(self.cur.gaps))),
                alpha,
                self.reg,
                self.phase,
            )
        )

    def _inner_tol(self) -> float:
        """Newton-decrement threshold of the current stage.

        Early AL and barrier stages are only waypoints, so they are solved as far as their
        own inexactness warrants (violation, barrier weight), not to machine precision.
        """
        o = self.o
        scale = 1.0 + abs(self.cur.merit)
        if isinstance(self.penalty, AugmentedLagrangian):
            return max(o.stop_tol, o.al_inner_rel * self.cur.violation) * scale
        if isinstance(self.penalty, RelaxedBarrier):
            return max(o.stop_tol * scale, o.barrier_inner_rel * self.penalty.weight)
        return o.stop_tol * scale

    def _inner(self) -> str:
        """DDP iterations on the current penalised problem: 'converged', 'limit' or 'failed'.

        A stage gets `max_inner` iterations; plain DDP (no state constraints) gets `max_iter`.
        """
        o = self.o
        budget = o.max_iter if self.phase == "ddp" else o.max_inner
        for _ in range(budget):
            if self.iterations >= o.max_iter:
                return "limit"
            self.iterations += 1
            if self.derivs is None:
                self.derivs = self._derivatives()
            d = self.derivs
            bw = self._backward(d)
            if bw is None:
                self._record(0.0)
                return "failed"
            self.last_bw = bw
            self.kff_warm = bw.kff
            gap_max = float(np.max(np.abs(d.gaps)))
            if bw.stop <= self._inner_tol() and gap_max <= o.gap_tol:
                self._record(0.0)
                return "converged"
            d1, d2 = step_model(d.Lx, d.Lxx, d.lu, d.luu, d.lux, d.A, d.B, d.gaps, bw.kff, bw.K)
            found = self._line_search(bw, d1, d2)
            if found is None:
                self._increase_reg()
                self._record(0.0)
                if self.reg > o.reg_max:
                    return "failed"
                continue
            self.cur, alpha = found
            self.derivs = None
            self.reg = max(self.reg / o.reg_factor, o.reg_min)
            self._record(alpha)
        return "limit"

    # ---- phases ------------------------------------------------------------------------

    def _reprice(self) -> None:
        """Re-evaluate the merit after the penalty changed (the trajectory stays)."""
        self.cur = self._evaluate(self.cur.xs, self.cur.us, None)
        self.derivs = None

    def run(self) -> Result:
        """Stages until one of them ends the solve: DDP alone, or AL stages then barrier stages."""
        while True:
            inner = self._inner()
            if inner == "failed":
                return self._result(False, "failed: regularisation exceeded reg_max")
            if self.iterations >= self.o.max_iter and inner != "converged":
                return self._result(False, f"stopped: max_iter={self.o.max_iter} reached")
            if self.phase == "ddp":  # its budget is max_iter, so here it converged
                return self._result(True, "converged")
            done = self._after_al(inner) if self.phase == "al" else self._after_barrier(inner)
            if done is not None:
                return done

    def _after_al(self, inner: str) -> Result | None:
        o = self.o
        v = self.cur.violation
        self.outer += 1
        if v <= o.al_switch_tol and o.polish:
            self.prev_cost = self.cur.cost
            self.barrier_scale = max(1.0, float(self.penalty.lam.max()))
            self._set_barrier(o.barrier_weight0)
            self._reprice()
            return None
        if v <= o.tol and not o.polish and inner == "converged":
            return self._result(True, "converged")
        if self.outer >= o.max_outer:
            return self._result(False, f"stopped: max_outer={o.max_outer} AL updates")
        self._update_multipliers(v, self.prev_violation)
        self.prev_violation = v
        return None

    def _after_barrier(self, inner: str) -> Result | None:
        o = self.o
        v = self.cur.violation
        change = abs(self.cur.cost - self.prev_cost) / max(1.0, abs(self.cur.cost))
        weight = self.penalty.weight
        at_min = weight <= o.barrier_weight_min
        if v <= o.tol and inner == "converged" and (change <= o.cost_tol or at_min):
            return self._result(True, "converged")
        if at_min:
            return self._result(
                False,
                f"stopped: barrier weight at minimum {weight:g} with violation {v:.3g} "
                f"(tol {o.tol:g}), last stage {inner}",
            )
        self.prev_cost = self.cur.cost
        self._set_barrier(max(weight * o.barrier_decrease, o.barrier_weight_min))
        self._reprice()
        return None

    def _update_multipliers(self, violation: float, prev_violation: float) -> None:
        al = self.penalty
        g = self._constraint_values(self.cur.xs)
        mu = al.mu
        if violation > self.o.al_shrink * prev_violation:
            mu = min(mu * self.o.al_penalty_factor, self.o.al_penalty_max)
        self.penalty = replace(al, lam=al.multipliers(g), mu=mu)
        self._reprice()

    def _result(self, converged: bool, status: str) -> Result:
        p = self.p
        bw = self.last_bw
        kff = bw.kff if bw is not None else np.zeros((p.N, p.nu))
        K = bw.K if bw is not None else np.zeros((p.N, p.nu, p.ndx))
        bound_violation = 0.0
        if p.u_lower is not None:
            us = self.cur.us
            bound_violation = float(
                max(0.0, np.max(p.u_lower - us), np.max(us - p.u_upper))
            )
        max_violation = max(
            self.cur.violation, bound_violation, float(np.max(np.abs(self.cur.gaps)))
        )
        multipliers = penalty = weight = None
        if self.penalty is not None:
            g = self._constraint_values(self.cur.xs)
            if isinstance(self.penalty, AugmentedLagrangian):
                multipliers, penalty = self.penalty.lam.copy(), self.penalty.mu
            else:
                multipliers, weight = self.penalty.multipliers(g), self.penalty.weight
        return Result(
            xs=self.cur.xs.copy(),
            us=self.cur.us.copy(),
            k_ff=kff.copy(),
            K=K.copy(),
            cost=self.cur.cost,
            max_violation=max_violation,
            iterations=self.iterations,
            converged=converged,
            status=status,
            log=list(self.log),
            multipliers=multipliers,
            penalty=penalty,
            barrier_weight=weight,
        )


def solve(
    problem: Problem, options: SolverOptions | None = None, warm: WarmStart | None = None
) -> Result:
    """Solve `problem` from zero inputs and x0 repeated, or from `warm` (see `WarmStart`)."""
    return _Solver(problem, options or SolverOptions(), warm).run()
