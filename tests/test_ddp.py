"""Tests of the constrained multiple-shooting DDP on problems with independently known solutions."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear, minimize

from host_tools.ddp import (
    Problem,
    RunningDerivs,
    SolverOptions,
    StateConstraints,
    TerminalDerivs,
    WarmStart,
    solve,
)
from host_tools.ddp_backward import box_qp
from host_tools.ddp_penalty import AugmentedLagrangian, RelaxedBarrier

# ---------------------------------------------------------------------------------------
# Linear-quadratic problems: cost 1/2 (x - r)'Q(x - r) + 1/2 u'Ru, terminal 1/2 (x - r)'Qf(x - r)


def lq_problem(A, B, Q, R, Qf, x0, N, target, u_lower=None, u_upper=None, constraints=None):
    nx, nu = B.shape

    def step(xs, us):
        return xs @ A.T + us @ B.T

    def step_derivs(xs, us):
        M = len(xs)
        return step(xs, us), np.broadcast_to(A, (M, nx, nx)), np.broadcast_to(B, (M, nx, nu))

    def running_cost(xs, us):
        e = xs - target
        return 0.5 * np.einsum("ki,ij,kj->k", e, Q, e) + 0.5 * np.einsum("ki,ij,kj->k", us, R, us)

    def running_derivs(xs, us):
        M = len(xs)
        e = xs - target
        return RunningDerivs(
            running_cost(xs, us),
            e @ Q,
            us @ R,
            np.broadcast_to(Q, (M, nx, nx)),
            np.broadcast_to(R, (M, nu, nu)),
            np.zeros((M, nu, nx)),
        )

    def terminal_cost(x):
        e = x - target
        return 0.5 * e @ Qf @ e

    def terminal_derivs(x):
        return TerminalDerivs(terminal_cost(x), Qf @ (x - target), Qf)

    return Problem(
        N=N, nx=nx, ndx=nx, nu=nu, x0=x0, step=step, step_derivs=step_derivs,
        running_cost=running_cost, running_derivs=running_derivs,
        terminal_cost=terminal_cost, terminal_derivs=terminal_derivs,
        u_lower=u_lower, u_upper=u_upper, constraints=constraints,
    )  # fmt: skip


def random_lq(seed=0, nx=4, nu=2, N=30):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(nx, nx))
    A = M / (1.1 * np.max(np.abs(np.linalg.eigvals(M))))  # spectral radius 1/1.1: stable
    B = rng.normal(size=(nx, nu))
    S = rng.normal(size=(nx, nx))
    Q = S @ S.T / nx + 0.1 * np.eye(nx)
    R = np.diag(rng.uniform(0.5, 2.0, nu))
    Qf = 10.0 * np.eye(nx)
    x0 = rng.normal(size=nx)
    target = rng.normal(size=nx)
    return A, B, Q, R, Qf, x0, N, target


def riccati_reference(A, B, Q, R, Qf, x0, N, target):
    """Affine Riccati recursion for V_k(x) = 1/2 x'P x + p'x; u_k = K_k x_k + k_k."""
    P, p = Qf, -Qf @ target
    Ks, ks = [], []
    for _ in range(N):
        Quu = R + B.T @ P @ B
        Kk = -np.linalg.solve(Quu, B.T @ P @ A)
        kk = -np.linalg.solve(Quu, B.T @ p)
        p = -Q @ target + A.T @ p + Kk.T @ B.T @ p
        P = Q + A.T @ P @ A + A.T @ P @ B @ Kk
        P = 0.5 * (P + P.T)
        Ks.append(Kk)
        ks.append(kk)
    Ks, ks = Ks[::-1], ks[::-1]
    xs = [x0]
    us = []
    for k in range(N):
        us.append(Ks[k] @ xs[-1] + ks[k])
        xs.append(A @ xs[-1] + B @ us[-1])
    return np.array(xs), np.array(us), np.array(Ks)


def condensed(A, B, N, x0):
    """X = Sx + Su U for X = (x_1..x_N), U = (u_0..u_{N-1}) stacked."""
    nx, nu = B.shape
    Sx = np.zeros((N, nx))
    Su = np.zeros((N, nx, N, nu))
    x = x0
    for k in range(N):
        x = A @ x
        Sx[k] = x
        for j in range(k + 1):
            Su[k, :, j, :] = np.linalg.matrix_power(A, k - j) @ B
    return Sx.reshape(-1), Su.reshape(N * nx, N * nu)


def lq_least_squares(A, B, Q, R, Qf, x0, N, target):
    """Residual matrix/vector of the condensed LQ cost (u_0 cost only on inputs; x_0 is fixed)."""
    nx, nu = B.shape
    Sx, Su = condensed(A, B, N, x0)
    LQ, LR, LF = (np.linalg.cholesky(M).T for M in (Q, R, Qf))
    W = np.zeros((N * nx, N * nx))
    for k in range(N):
        W[k * nx : (k + 1) * nx, k * nx : (k + 1) * nx] = LF if k == N - 1 else LQ
    rows = np.vstack([W @ Su, np.kron(np.eye(N), LR)])
    rhs = np.concatenate([W @ (np.tile(target, N) - Sx), np.zeros(N * nu)])
    const = 0.5 * (x0 - target) @ Q @ (x0 - target)
    return rows, rhs, const


def test_lq_matches_riccati_in_one_iteration():
    data = random_lq()
    res = solve(lq_problem(*data))
    xs_ref, us_ref, K_ref = riccati_reference(*data)
    assert res.converged, res.status
    assert res.iterations <= 2
    assert [r.alpha for r in res.log] == [1.0, 0.0]
    np.testing.assert_allclose(res.xs, xs_ref, atol=1e-8)
    np.testing.assert_allclose(res.us, us_ref, atol=1e-8)
    np.testing.assert_allclose(res.K, K_ref, atol=1e-8)
    assert res.max_violation < 1e-10
    assert np.max(np.abs(res.k_ff)) < 1e-8  # the check iteration finds nothing left to do


def test_input_box_matches_bounded_least_squares():
    A, B, Q, R, Qf, x0, N, target = random_lq(seed=3, nx=4, nu=2, N=30)
    x0 = 3.0 * x0
    lo, hi = np.array([-0.4, -0.3]), np.array([0.5, 0.3])
    res = solve(lq_problem(A, B, Q, R, Qf, x0, N, target, lo, hi))
    rows, rhs, const = lq_least_squares(A, B, Q, R, Qf, x0, N, target)
    ref = lsq_linear(rows, rhs, bounds=(np.tile(lo, N), np.tile(hi, N)), method="bvls", tol=1e-14)
    u_ref = ref.x.reshape(N, 2)
    active = (np.isclose(u_ref, lo) | np.isclose(u_ref, hi)).sum()
    assert active >= 3, "the test needs active bounds"
    assert res.converged, res.status
    np.testing.assert_allclose(res.us, u_ref, atol=1e-6)
    assert res.cost == pytest.approx(0.5 * np.sum((rows @ ref.x - rhs) ** 2) + const, rel=1e-9)
    at_bound = np.isclose(res.us, lo, atol=1e-9) | np.isclose(res.us, hi, atol=1e-9)
    assert np.all(res.K[at_bound] == 0.0), "clamped inputs get no feedback"


# ---------------------------------------------------------------------------------------
# State constraints: 1-D double integrator under a ceiling


def ceiling_problem(ceiling=0.7, N=30, dt=0.1):
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt * dt], [dt]])
    Q = np.diag([1.0, 0.01])
    R = np.array([[0.01]])
    Qf = np.diag([10.0, 1.0])
    target = np.array([1.0, 0.0])
    x0 = np.array([0.0, 0.0])
    cons = StateConstraints(
        nc=1,
        g=lambda xs: xs[:, :1] - ceiling,
        derivs=lambda xs: (xs[:, :1] - ceiling, np.broadcast_to([[[1.0, 0.0]]], (len(xs), 1, 2))),
        names=("ceiling",),
    )
    return (A, B, Q, R, Qf, x0, N, target), cons, ceiling


@pytest.mark.parametrize("polish", [True, False], ids=["al+barrier", "al-only"])
def test_state_constraint_matches_slsqp(polish):
    data, cons, ceiling = ceiling_problem()
    A, B, Q, R, Qf, x0, N, target = data
    res = solve(lq_problem(*data, constraints=cons), SolverOptions(polish=polish))
    rows, rhs, const = lq_least_squares(*data)
    Sx, Su = condensed(A, B, N, x0)
    pos = np.arange(N) * 2

    ref = minimize(
        lambda U: 0.5 * np.sum((rows @ U - rhs) ** 2) + const,
        np.zeros(N),
        jac=lambda U: rows.T @ (rows @ U - rhs),
        constraints=[{"type": "ineq", "fun": lambda U: ceiling - (Sx + Su @ U)[pos],
                      "jac": lambda U: -Su[pos]}],
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 500},
    )  # fmt: skip
    assert ref.success
    assert np.max((Sx + Su @ ref.x)[pos]) > ceiling - 1e-8, "the ceiling must be active"
    assert res.converged, res.status
    assert res.max_violation <= 1e-5
    assert res.cost == pytest.approx(ref.fun, rel=1e-4)
    phases = [r.phase for r in res.log]
    assert phases[0] == "al" and phases[-1] == ("barrier" if polish else "al")
    assert res.multipliers is not None and res.multipliers.max() > 0.0
    assert (res.barrier_weight is not None) == polish


def test_nonlinear_constraint_with_input_box_matches_slsqp():
    """Planar point mass kept inside the unit disk (g = |p|^2 - 1), inputs boxed, target outside."""
    dt, N = 0.1, 25
    I2 = np.eye(2)
    A = np.block([[I2, dt * I2], [0 * I2, I2]])
    B = np.vstack([0.5 * dt * dt * I2, dt * I2])
    Q, R, Qf = np.diag([1.0, 1.0, 0.01, 0.01]), 0.05 * I2, np.diag([20.0, 20.0, 1.0, 1.0])
    target, x0 = np.array([1.5, 0.8, 0.0, 0.0]), np.array([-0.5, 0.0, 0.0, 0.0])
    lo, hi = np.array([-1.5, -1.5]), np.array([1.5, 1.5])

    def g(xs):
        return np.sum(xs[:, :2] ** 2, axis=1, keepdims=True) - 1.0

    def derivs(xs):
        G = np.zeros((len(xs), 1, 4))
        G[:, 0, :2] = 2.0 * xs[:, :2]
        return g(xs), G

    data = (A, B, Q, R, Qf, x0, N, target)
    cons = StateConstraints(nc=1, g=g, derivs=derivs, names=("disk",))
    res = solve(lq_problem(*data, u_lower=lo, u_upper=hi, constraints=cons))

    rows, rhs, const = lq_least_squares(*data)
    Sx, Su = condensed(A, B, N, x0)
    pos = np.array([[4 * k, 4 * k + 1] for k in range(N)])

    def disk(U):
        X = Sx + Su @ U
        return 1.0 - X[pos[:, 0]] ** 2 - X[pos[:, 1]] ** 2

    def disk_jac(U):
        X = Sx + Su @ U
        return -2.0 * (X[pos[:, 0], None] * Su[pos[:, 0]] + X[pos[:, 1], None] * Su[pos[:, 1]])

    ref = minimize(
        lambda U: 0.5 * np.sum((rows @ U - rhs) ** 2) + const,
        np.zeros(2 * N),
        jac=lambda U: rows.T @ (rows @ U - rhs),
        bounds=list(zip(np.tile(lo, N), np.tile(hi, N))),
        constraints=[{"type": "ineq", "fun": disk, "jac": disk_jac}],
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 1000},
    )
    assert ref.success, ref.message
    assert np.min(disk(ref.x)) < 1e-8, "the disk must be active"
    at_bound = np.isclose(ref.x, np.tile(lo, N)) | np.isclose(ref.x, np.tile(hi, N))
    assert np.any(at_bound), "a bound must be active"
    assert res.converged, res.status
    assert res.max_violation <= 1e-5
    assert res.cost == pytest.approx(ref.fun, rel=1e-4)
    np.testing.assert_allclose(res.us, ref.x.reshape(N, 2), atol=1e-3)


@pytest.mark.parametrize("polish", [True, False], ids=["al+barrier", "al-only"])
def test_warm_start_from_constrained_solution(polish):
    data, cons, _ = ceiling_problem()
    problem = lq_problem(*data, constraints=cons)
    options = SolverOptions(polish=polish)
    first = solve(problem, options)
    again = solve(problem, options, warm=first.warm_start())
    assert again.converged, again.status
    assert again.iterations <= 2
    assert again.cost == pytest.approx(first.cost, rel=1e-9)


# ---------------------------------------------------------------------------------------
# Rigid body on SO(3): quaternion (x, y, z, w) + body rate, right perturbation q exp(dtheta)


def qmul(a, b):
    av, aw = a[..., :3], a[..., 3:]
    bv, bw = b[..., :3], b[..., 3:]
    vec = aw * bv + bw * av + np.cross(av, bv)
    return np.concatenate([vec, aw * bw - np.sum(av * bv, -1, keepdims=True)], -1)


def qconj(q):
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def qexp(v):
    th = np.linalg.norm(v, axis=-1, keepdims=True)
    s = np.where(th > 1e-12, np.sin(0.5 * th) / np.where(th > 1e-12, th, 1.0), 0.5)
    return np.concatenate([s * v, np.cos(0.5 * th)], -1)


def qlog(q):
    q = np.where(q[..., 3:] < 0.0, -q, q)
    n = np.linalg.norm(q[..., :3], axis=-1, keepdims=True)
    th = 2.0 * np.arctan2(n, q[..., 3:])
    return np.where(n > 1e-12, th / np.where(n > 1e-12, n, 1.0), 2.0) * q[..., :3]


def so3_diff(x, y):
    return np.concatenate([qlog(qmul(qconj(x[:, :4]), y[:, :4])), y[:, 4:] - x[:, 4:]], -1)


def so3_integrate(x, dx):
    return np.concatenate([qmul(x[:, :4], qexp(dx[:, :3])), x[:, 4:] + dx[:, 3:]], -1)


INERTIA = np.array([0.12, 0.39, 0.45])
DT = 0.02


def so3_step(xs, us):
    w = xs[:, 4:]
    w_new = w + DT * (us - np.cross(w, w * INERTIA)) / INERTIA
    q_new = qmul(xs[:, :4], qexp(w_new * DT))
    return np.concatenate([q_new / np.linalg.norm(q_new, axis=-1, keepdims=True), w_new], -1)


def fd_step_derivs(xs, us, eps=1e-6):
    """Central differences on the tangent space (the model's job in real use)."""
    fx = so3_step(xs, us)
    M = len(xs)
    A = np.empty((M, 6, 6))
    B = np.empty((M, 6, 3))
    for j in range(6):
        e = np.zeros((M, 6))
        e[:, j] = eps
        plus = so3_diff(fx, so3_step(so3_integrate(xs, e), us))
        minus = so3_diff(fx, so3_step(so3_integrate(xs, -e), us))
        A[:, :, j] = (plus - minus) / (2 * eps)
    for j in range(3):
        e = np.zeros((M, 3))
        e[:, j] = eps
        B[:, :, j] = (so3_diff(fx, so3_step(xs, us + e)) - so3_diff(fx, so3_step(xs, us - e))) / (2 * eps)
    return fx, A, B


def attitude_problem(q_goal, N=50, x0=None):
    wq, ww, ru, Wq, Ww = 0.05, 0.01, 0.02, 200.0, 20.0
    goal = np.concatenate([q_goal, np.zeros(3)])[None, :]

    def residual(xs):  # tangent error to the goal and its Jacobian w.r.t. the state tangent
        r = so3_diff(np.repeat(goal, len(xs), 0), xs)
        J = np.empty((len(xs), 6, 6))
        for j in range(6):
            e = np.zeros((len(xs), 6))
            e[:, j] = 1e-6
            J[:, :, j] = (so3_diff(np.repeat(goal, len(xs), 0), so3_integrate(xs, e)) - so3_diff(
                np.repeat(goal, len(xs), 0), so3_integrate(xs, -e))) / 2e-6
        return r, J

    W = np.diag([wq] * 3 + [ww] * 3)
    Wf = np.diag([Wq] * 3 + [Ww] * 3)

    def running_cost(xs, us):
        r = so3_diff(np.repeat(goal, len(xs), 0), xs)
        return 0.5 * np.einsum("ki,ij,kj->k", r, W, r) + 0.5 * ru * np.sum(us * us, 1)

    def running_derivs(xs, us):
        r, J = residual(xs)
        M = len(xs)
        return RunningDerivs(
            running_cost(xs, us),
            np.einsum("kji,jl,kl->ki", J, W, r),
            ru * us,
            np.einsum("kji,jl,klm->kim", J, W, J),
            np.broadcast_to(ru * np.eye(3), (M, 3, 3)),
            np.zeros((M, 3, 6)),
        )

    def terminal_cost(x):
        r = so3_diff(goal, x[None])[0]
        return 0.5 * r @ Wf @ r

    def terminal_derivs(x):
        r, J = residual(x[None])
        return TerminalDerivs(terminal_cost(x), J[0].T @ Wf @ r[0], J[0].T @ Wf @ J[0])

    start = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]) if x0 is None else x0
    return Problem(
        N=N, nx=7, ndx=6, nu=3, x0=start, step=so3_step, step_derivs=fd_step_derivs,
        running_cost=running_cost, running_derivs=running_derivs,
        terminal_cost=terminal_cost, terminal_derivs=terminal_derivs,
        diff=so3_diff, integrate=so3_integrate,
    )  # fmt: skip


Q_GOAL = qexp(np.array([0.9, -0.6, 0.5]))


@pytest.fixture(scope="module")
def attitude_solution():
    problem = attitude_problem(Q_GOAL)
    return problem, solve(problem)


def rollout(problem, x0, res, feedback):
    xs = [x0]
    for k in range(problem.N):
        u = res.us[k]
        if feedback:
            u = u + res.K[k] @ problem.diff(res.xs[k : k + 1], xs[-1][None])[0]
        xs.append(problem.step(xs[-1][None], u[None])[0])
    return np.array(xs)


def test_attitude_converges_from_zero_inputs(attitude_solution):
    problem, res = attitude_solution
    assert res.converged, res.status
    assert res.max_violation < 1e-9
    err = np.linalg.norm(qlog(qmul(qconj(Q_GOAL), res.xs[-1, :4])))
    assert err < np.deg2rad(1.0)
    assert np.linalg.norm(res.xs[-1, 4:]) < 0.05
    rest = np.tile(problem.x0, (problem.N, 1))
    zero_input_cost = np.sum(problem.running_cost(rest, np.zeros((problem.N, 3))))
    assert res.cost < 0.05 * (zero_input_cost + problem.terminal_cost(problem.x0))


def test_attitude_gains_track_the_reoptimised_solution(attitude_solution):
    problem, res = attitude_solution
    eps = 0.03
    x0 = so3_integrate(problem.x0[None], np.array([[eps, -eps, 0.5 * eps, 0.0, 0.2, 0.0]]))[0]
    open_loop = rollout(problem, x0, res, feedback=False)
    closed_loop = rollout(problem, x0, res, feedback=True)
    reopt = solve(attitude_problem(Q_GOAL, x0=x0), warm=WarmStart(res.xs, res.us))
    assert reopt.converged

    def terminal_error(xs):
        return np.linalg.norm(so3_diff(reopt.xs[-1:], xs[-1:]))

    # the DDP policy is the first-order expansion of the optimal one: its error is O(eps^2)
    assert terminal_error(closed_loop) < 0.1 * terminal_error(open_loop)
    assert terminal_error(closed_loop) < 0.2 * eps


def test_infeasible_state_guess_gaps_close():
    problem = attitude_problem(Q_GOAL, N=40)
    rng = np.random.default_rng(7)
    xs0 = so3_integrate(np.tile(problem.x0, (41, 1)), rng.normal(scale=0.5, size=(41, 6)))
    us0 = np.zeros((40, 3))
    gap0 = np.max(np.abs(so3_diff(xs0[1:], so3_step(xs0[:-1], us0))))
    res = solve(problem, warm=WarmStart(xs0, us0))
    assert res.converged, res.status
    gaps = [gap0] + [r.gap for r in res.log]
    assert gaps[0] > 0.1
    assert gaps[-1] < 1e-12
    for prev, rec in zip(gaps[:-1], res.log):  # FDDP: each step leaves (1 - alpha) of the gap
        if rec.alpha > 0.0:
            assert rec.gap == pytest.approx((1.0 - rec.alpha) * prev, abs=1e-9)


def test_warm_start_from_solution(attitude_solution):
    problem, res = attitude_solution
    again = solve(problem, warm=res.warm_start())
    assert again.converged
    assert again.iterations <= 2
    np.testing.assert_allclose(again.us, res.us, atol=1e-6)


# ---------------------------------------------------------------------------------------
# Pieces


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 5),  # 1..3: face enumeration, 4..5: projected Newton
)
def test_box_qp_satisfies_kkt(seed, n):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    g = rng.normal(scale=3.0, size=n)
    lo = -rng.uniform(0.0, 1.0, n)
    hi = rng.uniform(0.0, 1.0, n)
    x, free = box_qp(H, g, lo, hi, np.zeros(n))
    grad = g + H @ x
    assert np.all(x >= lo) and np.all(x <= hi)
    np.testing.assert_allclose(grad[free], 0.0, atol=1e-9)
    clamped = ~free
    assert np.all((np.isclose(x, lo) & (grad >= 0)) | (np.isclose(x, hi) & (grad <= 0)) | free)
    assert np.all(np.isclose(x[clamped], lo[clamped]) | np.isclose(x[clamped], hi[clamped]))


@pytest.mark.parametrize(
    "penalty",
    [AugmentedLagrangian(np.array([[0.0, 0.5, 2.0]]), 10.0), RelaxedBarrier(1e-2, 0.05)],
    ids=["al", "barrier"],
)
@pytest.mark.parametrize("g0", [-0.3, -0.05, -0.01, 0.02, 0.3])
def test_penalty_derivatives_match_finite_differences(penalty, g0):
    g = np.full((1, 3), g0) + np.array([[0.0, 1e-3, -2e-3]])
    h = 1e-6
    grad, hess = penalty.grad_hess(g)
    for i in range(3):
        e = np.zeros_like(g)
        e[0, i] = h
        fd = (penalty.value(g + e) - penalty.value(g - e)) / (2 * h)
        assert grad[0, i] == pytest.approx(fd, rel=1e-5, abs=1e-8)
        fd2 = (penalty.grad_hess(g + e)[0][0, i] - penalty.grad_hess(g - e)[0][0, i]) / (2 * h)
        assert hess[0, i] == pytest.approx(fd2, rel=1e-4, abs=1e-6)


def test_relaxed_barrier_is_c2_at_the_switch():
    b = RelaxedBarrier(1.0, 0.1)
    g = np.array([[-0.1 - 1e-9, -0.1 + 1e-9]])
    v = [b.value(g[:, :1]), b.value(g[:, 1:])]
    grad, hess = b.grad_hess(g)
    assert v[0] == pytest.approx(v[1], abs=1e-7)
    assert grad[0, 0] == pytest.approx(grad[0, 1], rel=1e-6)
    assert hess[0, 0] == pytest.approx(hess[0, 1], rel=1e-6)


def test_problem_rejects_bad_shapes():
    data = random_lq()
    with pytest.raises(ValueError, match="x0 must have shape"):
        lq_problem(*data[:5], np.zeros(3), *data[6:])
    with pytest.raises(ValueError, match="u_lower must be <= u_upper"):
        lq_problem(*data, u_lower=np.array([1.0, 0.0]), u_upper=np.array([0.0, 1.0]))


def test_callback_with_wrong_shape_is_named():
    problem = lq_problem(*random_lq())
    bad = dataclasses.replace(problem, step_derivs=lambda xs, us: (xs, xs, xs))
    with pytest.raises(ValueError, match=r"step_derivs \(A\) returned shape"):
        solve(bad)


@pytest.mark.parametrize(
    "bad", [{"tol": 0.0}, {"barrier_decrease": 1.0}, {"max_iter": 0}, {"reg_init": 1e-12}]
)
def test_bad_options_are_named(bad):
    with pytest.raises(ValueError, match="SolverOptions"):
        SolverOptions(**bad)


def test_options_bound_iterations():
    problem = attitude_problem(Q_GOAL, N=20)
    res = solve(problem, SolverOptions(max_iter=2))
    assert not res.converged
    assert res.iterations == 2
    assert "max_iter" in res.status
