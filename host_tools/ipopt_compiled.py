"""IPOPT on the reference problem with its derivatives compiled to native code: the strongest
IPOPT anchor for `make bench`.

The same NLP as `reference_solvers.IpoptSolver` (direct multiple shooting, hard constraints,
exact Hessian of the Lagrangian, MUMPS) with the derivatives built the way a tuned
multiple-shooting NLP is: per node, CasADi SX gives the cost gradient, the step's Jacobian and
the node Lagrangian's Hessian (sigma l_k + lam_k' step(x_k, u_k) + mu_k cone(x_k)); MX maps
evaluate them over the horizon and place their nonzeros into the NLP's sparse gradient,
constraint Jacobian and (upper-triangular) Hessian, whose patterns are fixed by the node blocks
(every variable belongs to exactly one node). The five NLP functions are generated as one C
file, compiled once with the system compiler into the model cache (model_compile.cached_build,
~1 min at -O1) and handed to nlpsol as `grad_f`, `jac_g`, `hess_lag`. Expanding the whole NLP
to SX instead (CasADi's `expand` + `jit`) writes ~1 GB of C for N = 200.
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from host_tools import problem as P
from host_tools.model_compile import Compiler, cached_build
from host_tools.reference_solvers import SolveReport, _attitude_error_sx, solve_nlp

FLAGS = ("-O1", "-fPIC", "-shared")
NAMES = ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")


def _node_functions(prob: P.TailProblem) -> dict[str, ca.Function]:
    """Per-node SX: running cost (with its weights as inputs), step, terminal cost, and their
    gradient / Jacobian / Lagrangian Hessian on (x, u)."""
    m = prob.model
    nx, nu, nq = m.nx, m.nu, m.nq
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    lam, mu, sigma = ca.SX.sym("lam", nx), ca.SX.sym("mu"), ca.SX.sym("sigma")
    wa, wv, wr, uref = ca.SX.sym("wa"), ca.SX.sym("wv", m.nv), ca.SX.sym("wr", nu), ca.SX.sym("uref", nu)
    v, du = x[nq:], u - uref
    cost = wa * _attitude_error_sx(prob.target, x[3:7]) + 0.5 * ca.sum1(wv * v**2) + 0.5 * ca.sum1(wr * du**2)
    step = m.casadi_function("step")(x, u, prob.dt)
    cone = ca.cos(x[7]) * ca.cos(x[8])
    z = ca.vertcat(x, u)
    w = [wa, wv, wr, uref]
    lag = sigma * cost + ca.dot(lam, step) + mu * cone
    vf = ca.DM(prob.terminal_velocity_weight)
    term = prob.terminal_attitude_weight * _attitude_error_sx(prob.target, x[3:7]) + 0.5 * ca.sum1(vf * v**2)
    return {
        "cost": ca.Function("node_cost", [x, u, *w], [cost]),
        "grad": ca.Function("node_grad", [x, u, *w], [ca.gradient(cost, z)]),
        "step": ca.Function("step_node", [x, u], [step]),
        "jac": ca.Function("node_jac", [x, u], [ca.densify(ca.jacobian(step, z))]),
        "hess": ca.Function("node_hess", [x, u, lam, mu, sigma, *w], [ca.densify(ca.hessian(lag, z)[0])]),
        "cone": ca.Function("node_cone", [x], [cone]),
        "cone_grad": ca.Function("cone_grad", [x], [ca.gradient(cone, x)[7:9]]),
        "term": ca.Function("term", [x], [term]),
        "term_grad": ca.Function("term_grad", [x], [ca.gradient(term, x)]),
        "term_hess": ca.Function("term_hess", [x, mu, sigma],
                                 [ca.densify(ca.hessian(sigma * term + mu * cone, x)[0])]),
    }


def _assemble(shape: tuple[int, int], rows: np.ndarray, cols: np.ndarray, source: ca.MX) -> ca.MX:
    """Sparse (rows, cols) <- source's nonzeros in that order (each position once)."""
    order = np.lexsort((rows, cols))  # CasADi stores column by column
    sp = ca.Sparsity.triplet(shape[0], shape[1], rows[order].tolist(), cols[order].tolist())
    if sp.nnz() != len(rows):
        raise ValueError("NLP assembly: a position was given twice")
    return ca.MX(sp, source[order.tolist()])


class CompiledIpopt:
    """IPOPT with compiled derivatives for one problem structure; x0 enters through the bounds."""

    def __init__(self, prob: P.TailProblem, tol: float = 1e-8, max_iter: int = 3000,
                 compiler: Compiler | None = None) -> None:
        self.prob = prob
        t0 = time.perf_counter()
        fns = self._nlp_functions(prob)
        self.build_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        fns, self.compiled = self._compile(fns, compiler or prob.model.compiler)
        self.compile_s = time.perf_counter() - t0
        nw = fns["nlp_f"].size1_in(0)
        wsym = ca.MX.sym("w", nw)
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": tol,
                "ipopt.max_iter": max_iter, "grad_f": fns["nlp_grad_f"], "jac_g": fns["nlp_jac_g"],
                "hess_lag": fns["nlp_hess_l"], "calc_lam_p": False}
        nlp = {"x": wsym, "f": fns["nlp_f"](wsym, ca.MX(0, 1)), "g": fns["nlp_g"](wsym, ca.MX(0, 1))}
        self.solver = ca.nlpsol("reorientation_compiled", "ipopt", nlp, opts)

    @staticmethod
    def _nlp_functions(prob: P.TailProblem) -> dict[str, ca.Function]:
        m = prob.model
        N, nx, nu = prob.N, m.nx, m.nu
        nz, nw, ng = nx + nu, nx * (N + 1) + nu * N, nx * N + N
        f = _node_functions(prob)
        w, p = ca.MX.sym("w", nw), ca.MX(0, 1)
        X = ca.reshape(w[: nx * (N + 1)], nx, N + 1)
        U = ca.reshape(w[nx * (N + 1) :], nu, N)
        du_ref = np.zeros((N, nu)) if prob.input_reference is None else prob.input_reference
        W = [ca.DM(prob.attitude_weight).T, ca.DM(prob.velocity_weight.T), ca.DM(prob.input_weight.T),
             ca.DM(du_ref.T)]
        xs, xn = X[:, :-1], X[:, 1:]
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng)
        cost = ca.sum2(f["cost"].map(N)(xs, U, *W)) + f["term"](X[:, -1])
        g = ca.vertcat(ca.vec(f["step"].map(N)(xs, U) - xn), ca.vec(f["cone"].map(N)(xn)))
        # positions: node k's (x_k, u_k) in w, its dynamics rows, its cone row (on x_{k+1})
        xi = lambda k: k * nx + np.arange(nx)  # noqa: E731
        zi = lambda k: np.concatenate([xi(k), nx * (N + 1) + k * nu + np.arange(nu)])  # noqa: E731
        grad_src = ca.vertcat(ca.vec(f["grad"].map(N)(xs, U, *W)), f["term_grad"](X[:, -1]))
        grad_rows = np.concatenate([*(zi(k) for k in range(N)), xi(N)])
        grad = _assemble((nw, 1), grad_rows, np.zeros(nw, dtype=int), grad_src)
        jr, jc = [], []
        for k in range(N):  # step Jacobian (column-major block), then -I on x_{k+1}
            rows = k * nx + np.arange(nx)
            jr.append(np.tile(rows, nz)); jc.append(np.repeat(zi(k), nx))  # noqa: E702
        jr.append(np.arange(nx * N)); jc.append(nx + np.arange(nx * N))  # noqa: E702
        cone_rows = nx * N + np.arange(N)
        jr.append(np.repeat(cone_rows, 2)); jc.append(np.concatenate([xi(k + 1)[7:9] for k in range(N)]))  # noqa: E702
        jac_src = ca.vertcat(ca.vec(f["jac"].map(N)(xs, U)), -ca.DM.ones(nx * N),
                             ca.vec(f["cone_grad"].map(N)(xn)))
        jac = _assemble((ng, nw), np.concatenate(jr), np.concatenate(jc), jac_src)
        lam_dyn = ca.reshape(lam_g[: nx * N], nx, N)
        mu_node = ca.horzcat(ca.MX(1, 1), lam_g[nx * N : nx * N + N - 1].T)  # the cone at x_k, k >= 1
        hess_src = ca.vertcat(ca.vec(f["hess"].map(N)(xs, U, lam_dyn, mu_node, lam_f, *W)),
                              ca.vec(f["term_hess"](X[:, -1], lam_g[-1], lam_f)))
        r_loc, c_loc = np.meshgrid(np.arange(nz), np.arange(nz), indexing="ij")
        keep_n = (r_loc <= c_loc).T.ravel()  # column-major order of a dense block
        rx, cx = np.meshgrid(np.arange(nx), np.arange(nx), indexing="ij")
        keep_t = (rx <= cx).T.ravel()
        hr, hc, take = [], [], []
        for k in range(N):
            idx = zi(k)
            hr.append(np.tile(idx, nz)[keep_n]); hc.append(np.repeat(idx, nz)[keep_n])  # noqa: E702
            take.append(k * nz * nz + np.flatnonzero(keep_n))
        hr.append(np.tile(xi(N), nx)[keep_t]); hc.append(np.repeat(xi(N), nx)[keep_t])  # noqa: E702
        take.append(N * nz * nz + np.flatnonzero(keep_t))
        hess = _assemble((nw, nw), np.concatenate(hr), np.concatenate(hc), hess_src[np.concatenate(take).tolist()])
        return {
            "nlp_f": ca.Function("nlp_f", [w, p], [cost], ["x", "p"], ["f"]),
            "nlp_g": ca.Function("nlp_g", [w, p], [g], ["x", "p"], ["g"]),
            "nlp_grad_f": ca.Function("nlp_grad_f", [w, p], [cost, grad], ["x", "p"], ["f", "grad_f_x"]),
            "nlp_jac_g": ca.Function("nlp_jac_g", [w, p], [g, jac], ["x", "p"], ["g", "jac_g_x"]),
            "nlp_hess_l": ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [hess],
                                      ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]),
        }

    @staticmethod
    def _compile(fns: dict[str, ca.Function], compiler: Compiler) -> tuple[dict[str, ca.Function], bool]:
        """One C file for the five functions, compiled once (cached); the VM Functions without a compiler."""
        cc = compiler.compiler_path() if compiler.enabled else None
        if cc is None:
            return fns, False
        with tempfile.TemporaryDirectory(prefix="tailright_nlp_") as tmp:
            gen = ca.CodeGenerator("reference_nlp.c", {"with_header": False})
            for name in NAMES:
                gen.add(fns[name])
            for name in ("nlp_f", "nlp_g"):  # adj1_*: nlpsol's Lagrangian gradient for the multipliers
                gen.add(fns[name].reverse(1))
            gen.generate(tmp + os.sep)
            so, _ = cached_build(Path(tmp, "reference_nlp.c"), "reference_nlp", cc, FLAGS, compiler.cache_dir,
                                 ca.__version__)
        return {name: ca.external(name, str(so)) for name in NAMES}, True

    def solve(self, prob: P.TailProblem) -> SolveReport:
        """Solve `prob` (same structure as the one built for, any x0) from zero torques."""
        m, N = prob.model, prob.N
        nx, nu = m.nx, m.nu
        lbx = np.full((N + 1, nx), -np.inf)
        ubx = np.full((N + 1, nx), np.inf)
        lbx[0] = ubx[0] = prob.x0
        lbx[1:, 7 : 7 + prob.nt] = prob.joint_lower
        ubx[1:, 7 : 7 + prob.nt] = prob.joint_upper
        lb = np.concatenate([lbx.ravel(), np.tile(prob.u_lower, N)])
        ub = np.concatenate([ubx.ravel(), np.tile(prob.u_upper, N)])
        lbg = np.concatenate([np.zeros(nx * N), np.full(N, prob.cone_min_cos)])
        ubg = np.concatenate([np.zeros(nx * N), np.full(N, np.inf)])
        w0 = np.concatenate([np.tile(prob.x0, N + 1), np.zeros(N * nu)])
        return solve_nlp("ipopt-jit", prob, self.solver, w0, lb, ub, lbg, ubg, N, nx, nu)
