"""The DDP's native paths against their numpy/Python references: the C backward pass and step
model (host_tools/ddp_native.c) and the model's compiled closed-loop rollout."""
from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from host_tools import ddp, ddp_native
from host_tools import problem as P
from host_tools.model import TailModel
from onboard.config import load_robot
from host_tools.ddp_backward import _backward_numpy, _step_model_numpy, backward_pass, step_model, sweep_data

needs_native = pytest.mark.skipif(ddp_native.kernels() is None, reason=ddp_native.unavailable_reason())


@pytest.fixture(scope="module")
def model_2dof():
    return TailModel.from_robot(load_robot("a1_tail"), "2dof")


def _random_sweep(seed: int, nu: int, N: int = 40, ndx: int = 7):
    rng = np.random.default_rng(seed)
    A = np.eye(ndx) + 0.1 * rng.normal(size=(N, ndx, ndx))
    A[:, :, 0] = 0.0  # structural zeros, which the C skips
    B = 0.1 * rng.normal(size=(N, ndx, nu))
    S = rng.normal(size=(N + 1, ndx, ndx))
    T = rng.normal(size=(N, nu, nu))
    args = (rng.normal(size=(N + 1, ndx)), S @ S.transpose(0, 2, 1), rng.normal(size=(N, nu)),
            T @ T.transpose(0, 2, 1) + 0.1 * np.eye(nu), 0.1 * rng.normal(size=(N, nu, ndx)), A, B,
            0.1 * rng.normal(size=(N, ndx)))
    return args


@needs_native
@pytest.mark.parametrize("nu", [1, 2, 3])
@pytest.mark.parametrize("bound", [None, 0.05, 0.3])
@pytest.mark.parametrize("seed", range(4))
def test_native_backward_and_model_match_numpy(nu, bound, seed):
    args = _random_sweep(seed, nu)
    data = sweep_data(*args)
    N = data.B.shape[0]
    lo = hi = None
    if bound is not None:  # asymmetric, and one input unbounded above
        lo, hi = np.full((N, nu), -bound), np.full((N, nu), 2 * bound)
        hi[:, 0] = np.inf
    warm = np.zeros((N, nu))
    ours, ref = backward_pass(data, 1e-6, lo, hi, warm), _backward_numpy(data, 1e-6, lo, hi, warm)
    np.testing.assert_allclose(ours.kff, ref.kff, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours.K, ref.K, rtol=1e-9, atol=1e-10)
    assert ours.stop == pytest.approx(ref.stop, rel=1e-9)
    model_args = (*args, ours.kff, ours.K)
    np.testing.assert_allclose(step_model(*model_args), _step_model_numpy(*model_args), rtol=1e-9)


@needs_native
def test_native_backward_reports_indefinite_quu():
    args = list(_random_sweep(0, 2))
    args[3] = -np.broadcast_to(np.eye(2), args[3].shape).copy() * 1e3  # luu strongly negative
    data = sweep_data(*args)
    warm = np.zeros((data.B.shape[0], 2))
    assert backward_pass(data, 0.0, None, None, warm) is None
    assert _backward_numpy(data, 0.0, None, None, warm) is None


@pytest.mark.parametrize("env, reason", [({"TAILRIGHT_NATIVE_DDP": "0"}, "TAILRIGHT_NATIVE_DDP=0"),
                                         ({"PATH": "", "CC": ""}, "no C compiler found")])
def test_without_native_kernels_the_numpy_path_solves(env, reason):
    """Disabled, or no compiler on PATH: the kernels are None with the reason, and a solve runs."""
    code = ("import numpy as np; from host_tools import ddp, ddp_native\n"
            "assert ddp_native.kernels() is None; print(ddp_native.unavailable_reason())\n"
            "p = ddp.Problem(N=5, nx=1, ndx=1, nu=1, x0=np.ones(1), step=lambda x, u: x + u,\n"
            "    step_derivs=lambda x, u: (x + u, np.ones((5, 1, 1)), np.ones((5, 1, 1))),\n"
            "    running_cost=lambda x, u: 0.5 * (x[:, 0] ** 2 + u[:, 0] ** 2),\n"
            "    running_derivs=lambda x, u: ddp.RunningDerivs(0.5 * (x[:, 0] ** 2 + u[:, 0] ** 2), x, u,\n"
            "        np.ones((5, 1, 1)), np.ones((5, 1, 1)), np.zeros((5, 1, 1))),\n"
            "    terminal_cost=lambda x: 0.5 * float(x[0] ** 2),\n"
            "    terminal_derivs=lambda x: ddp.TerminalDerivs(0.5 * float(x[0] ** 2), x.copy(), np.eye(1)))\n"
            "assert ddp.solve(p).converged\n")
    full_env = {k: v for k, v in os.environ.items() if k not in ("TAILRIGHT_NATIVE_DDP", "CC")} | env
    out = subprocess.run([sys.executable, "-c", code], env=full_env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert reason in out.stdout


def test_compiled_rollout_matches_python_loop(model_2dof):
    """Problem.rollout (one native call) against the solver's node-by-node loop."""
    prob = P.reference_problem(model_2dof, P.REFERENCE_CASES["sim-b"], N=40)
    dprob = prob.to_ddp()
    xs, us = P.screened_initial_guess(prob)
    rng = np.random.default_rng(3)
    xs = dprob.integrate(xs, 0.01 * rng.normal(size=(xs.shape[0], model_2dof.ndx)))
    kff = rng.normal(size=us.shape)
    K = rng.normal(size=(prob.N, model_2dof.nu, model_2dof.ndx))
    remain = 1e-3 * rng.normal(size=(prob.N, model_2dof.ndx))
    fast = dprob.rollout(xs, us, kff, K, remain)
    slow = _python_rollout(replace(dprob, rollout=None), xs, us, kff, K, remain)
    for a, b in zip(fast, slow):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    assert np.any(np.abs(fast[1]) == prob.u_upper[0])  # some inputs were clamped


def _python_rollout(p, xs, us, kff, K, remain):
    xs_new, us_new, xnext = np.empty_like(xs), np.empty_like(us), np.empty((p.N, p.nx))
    xs_new[0] = xs[0]
    for k in range(p.N):
        u = np.clip(us[k] + kff[k] + K[k] @ p.diff(xs[k : k + 1], xs_new[k : k + 1])[0], p.u_lower, p.u_upper)
        us_new[k] = u
        xnext[k] = p.step(xs_new[k : k + 1], u[None])[0]
        xs_new[k + 1] = p.integrate(xnext[k : k + 1], remain[k : k + 1])[0]
    return xs_new, us_new, xnext


def test_solve_with_and_without_compiled_rollout_agree(model_2dof):
    prob = P.reference_problem(model_2dof, P.REFERENCE_CASES["a1-exp"], N=60)
    dprob = prob.to_ddp()
    warm = ddp.WarmStart(*P.screened_initial_guess(prob))
    fast = ddp.solve(dprob, warm=warm)
    slow = ddp.solve(replace(dprob, rollout=None), warm=warm)
    assert fast.converged and slow.converged
    assert fast.cost == pytest.approx(slow.cost, rel=1e-8)
    np.testing.assert_allclose(fast.us, slow.us, atol=1e-6)
