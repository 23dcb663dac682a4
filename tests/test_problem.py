"""The reorientation problems as solver data: costs and derivatives, constraints, the reference solve."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from host_tools import ddp
from host_tools import problem as P
from host_tools.model import TailModel
from onboard.common import so3
from onboard.config import load_robot


@pytest.fixture(scope="module")
def robot():
    return load_robot("a1_tail")


@pytest.fixture(scope="module")
def model2(robot):
    return TailModel.from_robot(robot, "2dof")


@pytest.fixture(scope="module")
def model3(robot):
    return TailModel.from_robot(robot, "3dof")


def _random_states(model: TailModel, n: int, rng: np.random.Generator, max_angle: float = 2.5) -> np.ndarray:
    xs = np.tile(model.initial_state(), (n, 1))
    xs[:, 0:3] = rng.normal(size=(n, 3))
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    xs[:, 3:7] = so3.quat_exp(axis * rng.uniform(0.0, max_angle, (n, 1)))
    nt = model.layout.nt
    xs[:, 7] = rng.uniform(-1.0, 2.0, n)
    xs[:, 8] = rng.uniform(-1.0, 1.0, n)
    if nt == 3:
        xs[:, 9] = rng.uniform(0.15, 0.45, n)
    xs[:, model.nq :] = rng.normal(size=(n, model.nv))
    return xs


def _node_cost(prob, xs, us, k, x=None, u=None):
    """l_k with node k's state or input replaced (the weights are per node)."""
    xs, us = xs.copy(), us.copy()
    if x is not None:
        xs[k] = x
    if u is not None:
        us[k] = u
    return prob.running_cost(xs, us)[k]


def _fd_grad_hess(f, x, model, eps=1e-5):
    """Central differences of f(x (+) dx) on the tangent space."""
    ndx = model.ndx
    g = np.zeros(ndx)
    h = np.zeros((ndx, ndx))
    f0 = f(x)
    E = np.eye(ndx) * eps
    for i in range(ndx):
        fp, fm = f(model.integrate(x, E[i])), f(model.integrate(x, -E[i]))
        g[i] = (fp - fm) / (2 * eps)
        h[i, i] = (fp - 2 * f0 + fm) / eps**2
    for i in range(ndx):
        for j in range(i + 1, ndx):
            fpp = f(model.integrate(x, E[i] + E[j]))
            fmm = f(model.integrate(x, -E[i] - E[j]))
            fpm = f(model.integrate(x, E[i] - E[j]))
            fmp = f(model.integrate(x, -E[i] + E[j]))
            h[i, j] = h[j, i] = (fpp - fpm - fmp + fmm) / (4 * eps**2)
    return g, h


def test_attitude_error_is_half_trace_form():
    rng = np.random.default_rng(1)
    q = so3.quat_normalize(rng.normal(size=(20, 4)))
    qd = so3.quat_normalize(rng.normal(size=4))
    R, Rd = so3.quat_to_rot(q), so3.quat_to_rot(qd)
    expected = 0.5 * np.trace(np.eye(3) - Rd.T @ R, axis1=1, axis2=2)
    np.testing.assert_allclose(P.attitude_error(qd, q), expected, atol=1e-12)
    angle = so3.geodesic_angle(qd, q)
    np.testing.assert_allclose(expected, 1.0 - np.cos(angle), atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 1.55), st.integers(0, 2**31))
def test_attitude_error_derivatives_match_finite_differences(angle, seed):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    qd = so3.quat_normalize(rng.normal(size=4))
    q = so3.quat_mul(qd, so3.quat_exp(axis / np.linalg.norm(axis) * angle))
    e, g, h = P.attitude_error_derivs(qd, q[None])
    eps = 1e-4
    f = lambda d: P.attitude_error(qd, so3.quat_mul(q, so3.quat_exp(d))[None])[0]  # noqa: E731
    I = np.eye(3) * eps
    g_fd = np.array([(f(I[i]) - f(-I[i])) / (2 * eps) for i in range(3)])
    h_fd = np.array([[(f(I[i] + I[j]) - f(I[i] - I[j]) - f(-I[i] + I[j]) + f(-I[i] - I[j])) / (4 * eps**2)
                      for j in range(3)] for i in range(3)])
    np.testing.assert_allclose(g[0], g_fd, atol=1e-8)
    np.testing.assert_allclose(h[0], h_fd, atol=1e-5)


def test_attitude_hessian_is_projected_beyond_90_degrees():
    q = so3.quat_exp(np.array([[2.6, 0.0, 0.0]]))
    _, _, h = P.attitude_error_derivs(np.array([0.0, 0.0, 0.0, 1.0]), q)
    lam = np.linalg.eigvalsh(h[0])
    assert lam.min() >= -1e-12
    np.testing.assert_allclose(sorted(lam), sorted([0.0, (1 + np.cos(2.6)) / 2, (1 + np.cos(2.6)) / 2]), atol=1e-12)


@pytest.mark.parametrize("tail", ["2dof", "3dof"])
def test_running_and_terminal_derivatives_match_finite_differences(tail, robot, model2, model3):
    model = model2 if tail == "2dof" else model3
    prob, _ = P.flight_problem(model, robot, (10.0, 20.0, -30.0), 1.85, N=4)
    rng = np.random.default_rng(7)
    xs = _random_states(model, 4, rng, max_angle=1.4)
    us = rng.normal(size=(4, model.nu))
    rd = prob.running_derivs(xs, us)
    np.testing.assert_allclose(rd.l, prob.running_cost(xs, us), rtol=1e-12)
    for k in range(4):
        g, h = _fd_grad_hess(lambda x: _node_cost(prob, xs, us, k, x), xs[k], model)
        np.testing.assert_allclose(rd.lx[k], g, atol=1e-6)
        np.testing.assert_allclose(rd.lxx[k], h, atol=2e-4)
        eps = 1e-6
        lu_fd = [(_node_cost(prob, xs, us, k, u=us[k] + eps * e) - _node_cost(prob, xs, us, k, u=us[k] - eps * e))
                 / (2 * eps) for e in np.eye(model.nu)]
        np.testing.assert_allclose(rd.lu[k], lu_fd, atol=1e-8)
        np.testing.assert_allclose(rd.luu[k], np.diag(prob.input_weight[k]))
    td = prob.terminal_derivs(xs[-1])
    g, h = _fd_grad_hess(prob.terminal_cost, xs[-1], model)
    assert td.lf == pytest.approx(prob.terminal_cost(xs[-1]))
    np.testing.assert_allclose(td.lfx, g, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(td.lfxx, h, rtol=1e-4, atol=0.5)  # w = 2000: FD noise ~ w eps


def test_reference_cost_derivatives_match_finite_differences(model2):
    prob = P.reference_problem(model2, P.REFERENCE_CASES["sim-a"], N=3)
    rng = np.random.default_rng(3)
    xs = _random_states(model2, 3, rng, max_angle=1.2)
    us = np.zeros((3, 2))
    rd = prob.running_derivs(xs, us)
    for k in range(3):
        g, h = _fd_grad_hess(lambda x: _node_cost(prob, xs, us, k, x), xs[k], model2)
        np.testing.assert_allclose(rd.lx[k], g, atol=1e-6)
        np.testing.assert_allclose(rd.lxx[k], h, atol=2e-4)


@pytest.mark.parametrize("tail", ["2dof", "3dof"])
def test_constraint_jacobian_matches_finite_differences(tail, robot, model2, model3):
    model = model2 if tail == "2dof" else model3
    prob, _ = P.flight_problem(model, robot, (0.0, 20.0, 30.0), 1.85, N=5)
    xs = _random_states(model, 5, np.random.default_rng(5))
    g, G = prob.constraint_derivs(xs)
    assert g.shape == (5, prob.n_constraints) and len(prob.constraint_names()) == prob.n_constraints
    eps = 1e-6
    for k in range(5):
        for i in range(model.ndx):
            d = np.zeros(model.ndx)
            d[i] = eps
            xp = np.array([model.integrate(x, d if j == k else 0 * d) for j, x in enumerate(xs)])
            xm = np.array([model.integrate(x, -d if j == k else 0 * d) for j, x in enumerate(xs)])
            np.testing.assert_allclose(G[k, :, i], (prob.constraints(xp)[k] - prob.constraints(xm)[k]) / (2 * eps),
                                       atol=1e-7)


def test_constraints_are_the_joint_box_and_cone(model2):
    prob = P.reference_problem(model2, (0, 0, 0), N=2)
    x = model2.initial_state()
    inside = np.array([x, x])
    assert np.all(prob.constraints(inside) < 0)
    bad = inside.copy()
    bad[0, 7] = np.radians(185.0)  # above the pitch range, and into the cone
    bad[1, 8] = np.radians(-85.0)
    g = prob.constraints(bad)
    names = prob.constraint_names()
    assert g[0, names.index("pitch max")] == pytest.approx(np.radians(5.0))
    assert g[0, names.index("cone")] > 0
    assert g[1, names.index("yaw min")] == pytest.approx(np.radians(5.0))


def test_fast_single_row_paths_equal_the_model(model2, model3):
    rng = np.random.default_rng(11)
    for model in (model2, model3):
        xs = _random_states(model, 6, rng)
        ys = _random_states(model, 6, rng)
        d = P.state_diff(xs, ys)
        np.testing.assert_allclose(d, model.diff(xs, ys), atol=1e-12)
        for k in range(6):
            np.testing.assert_allclose(P.state_diff(xs[k : k + 1], ys[k : k + 1])[0], d[k], atol=1e-12)
            np.testing.assert_allclose(P.state_integrate(xs[k : k + 1], d[k : k + 1])[0],
                                       P.state_integrate(xs[k : k + 2], d[k : k + 2])[0], atol=1e-12)
        np.testing.assert_allclose(P.state_integrate(xs, d)[:, 3:7] * np.sign(ys[:, 6:7] * P.state_integrate(xs, d)[:, 6:7]),
                                   ys[:, 3:7], atol=1e-12)
        us = rng.normal(size=(1, model.nu))
        step = P.SingleStep(model, 0.002)
        np.testing.assert_array_equal(step(xs[:1], us), model.step(xs[:1], us, 0.002))


def test_reference_problem_is_the_benchmark(model2):
    prob = P.reference_problem(model2, P.REFERENCE_CASES["sim-a"])
    assert prob.N == 200 and prob.dt == 0.002
    assert prob.terminal_attitude_weight == 500.0
    np.testing.assert_array_equal(prob.velocity_weight[0], [0, 0, 0, 0.01, 0.01, 0.01, 0.001, 0.001])
    np.testing.assert_array_equal(prob.input_weight[0], [0.001, 0.001])
    np.testing.assert_array_equal(prob.u_upper, [9.0, 9.0])
    np.testing.assert_allclose(prob.joint_upper[0], np.radians([180.0, 80.0]))
    np.testing.assert_allclose(prob.joint_lower[0], np.radians([-90.0, -80.0]))
    assert prob.cone_min_cos == -0.5
    np.testing.assert_allclose(prob.x0[:3], [0, 0, 1.85])


def test_reference_solve_sim_a_converges_to_the_documented_optimum(model2):
    """The full reference problem (N = 200) from zero torques: ~3.6 deg left, feasible."""
    prob = P.reference_problem(model2, P.REFERENCE_CASES["sim-a"])
    res = ddp.solve(prob.to_ddp())
    assert res.converged, res.status
    assert res.max_violation <= 1e-4
    assert prob.max_violation(res.xs, res.us) <= 1e-4
    err = prob.final_error_deg(res.xs)
    assert 2.6 <= err <= 4.6, err
    assert res.cost == pytest.approx(prob.total_cost(res.xs, res.us))
    assert res.cost < prob.total_cost(model2.rollout(prob.x0, np.zeros((200, 2)), 0.002), np.zeros((200, 2)))


def test_flight_problem_horizon_and_retraction_bound(robot, model2, model3):
    p2, s2 = P.flight_problem(model2, robot, (0.0, 30.0, 30.0), 1.85)
    t_td = P.touchdown_time(robot, 1.85)
    assert abs(s2.touchdown_time - t_td) <= 0.001 and p2.N == s2.N
    assert 0.5 < t_td < 0.62  # 1.85 m minus ~0.27 m clearance: the paper saw contact at 0.56 s
    assert s2.length[0] == robot.tail.length_range[1]
    assert s2.length[-1] == pytest.approx(P.landing_length(robot))
    assert np.all(np.diff(s2.length) >= -robot.tail.retract_speed * 0.002 - 1e-12)
    np.testing.assert_allclose(so3.heading(p2.target), np.radians(0.0), atol=1e-12)
    p3, _ = P.flight_problem(model3, robot, (40.0, 30.0, 30.0), 1.0)
    assert p3.joint_upper[-1, 2] == pytest.approx(P.landing_length(robot))
    assert np.all(np.diff(p3.joint_upper[:, 2]) <= 1e-12)
    np.testing.assert_allclose(so3.heading(p3.target), np.radians(40.0), atol=1e-9)


def test_solver_sees_length_rows_scaled_and_3dof_guess_is_length_feasible(robot, model3):
    prob, _ = P.flight_problem(model3, robot, (0.0, 20.0, 30.0), 1.0)
    dp = prob.to_ddp()
    xs = np.tile(prob.x0, (prob.N, 1))
    scale = prob.constraint_scale()
    assert scale[4] == scale[5] == 1.0 / P.LENGTH_SCALE and scale[0] == scale[-1] == 1.0
    np.testing.assert_allclose(dp.constraints.g(xs), prob.constraints(xs) * scale)
    xs0, us0 = P.screened_initial_guess(prob)
    assert np.max(prob.constraints(xs0[1:])[:, 4:6]) <= 1e-9  # the guess rides the length bound down
    assert xs0[-1, 9] == pytest.approx(P.landing_length(robot), abs=1e-9)
    assert np.all(np.abs(us0[:, 2]) <= robot.tail.retract_speed)


def test_screening_finds_the_better_roll_minimum(model2):
    """roll-50 has two local minima (69.1 from zero torques, 61.8); the screened start reaches 61.8."""
    prob = P.reference_problem(model2, P.REFERENCE_CASES["roll-50"])
    res = ddp.solve(prob.to_ddp(), warm=ddp.WarmStart(*P.screened_initial_guess(prob)))
    assert res.converged and res.max_violation <= 1e-4
    assert res.cost < 62.5
    assert P.swing_candidates(prob).shape == (13, 200, 2)


def test_reference_solvers_solve_the_same_problem(model2):
    """IPOPT (hard constraints) and Crocoddyl BoxFDDP (penalties) on a short horizon reach our
    optimum: the benchmark compares like with like."""
    from host_tools.reference_solvers import CrocoddylSolver, IpoptSolver

    prob = P.reference_problem(model2, P.REFERENCE_CASES["a1-exp"], N=40)
    ours = ddp.solve(prob.to_ddp())
    ipopt = IpoptSolver(prob, expand=False).solve(prob)
    croc = CrocoddylSolver().solve(prob)
    for rep in (ipopt, croc):
        assert rep.max_violation <= 1e-4, rep.solver
        assert rep.cost == pytest.approx(ours.cost, rel=1e-4), rep.solver
        assert rep.final_error_deg == pytest.approx(prob.final_error_deg(ours.xs), abs=0.05), rep.solver
    assert ipopt.status == "Solve_Succeeded" and croc.status == "converged"


def test_assembled_ipopt_derivatives_solve_the_same_nlp(model2):
    """The bench's compiled-IPOPT anchor (per-node derivatives placed into the NLP's sparse
    gradient, Jacobian and Hessian) against IPOPT on CasADi's own derivatives: same iterates.
    Run in the CasADi VM here (the native compile is the bench's one-off ~1 min)."""
    from host_tools.ipopt_compiled import CompiledIpopt
    from host_tools.model_compile import Compiler
    from host_tools.reference_solvers import IpoptSolver

    prob = P.reference_problem(model2, P.REFERENCE_CASES["sim-b"], N=30)
    assembled = CompiledIpopt(prob, compiler=Compiler(enabled=False))
    assert not assembled.compiled
    ours, ref = assembled.solve(prob), IpoptSolver(prob, expand=False).solve(prob)
    assert ours.status == ref.status == "Solve_Succeeded"
    assert ours.iterations == ref.iterations
    assert ours.cost == pytest.approx(ref.cost, rel=1e-9)
    np.testing.assert_allclose(ours.us, ref.us, atol=1e-6)
