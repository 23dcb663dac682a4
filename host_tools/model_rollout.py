"""The DDP's closed-loop rollout of the tSRBD as one native call per horizon.

The line search of `host_tools.ddp` rolls the nonlinear model out node after node under the
policy u_k = clip(us_k + kff_k + K_k (x_k ⊖ xs_k)), leaving (1 - alpha) of each gap. Done in
Python that is ~30 us of call overhead per node (6 ms per trial for N = 200). Here one node of
it (tangent difference, policy, clamp, the model's step, retraction) is one CasADi SX Function,
compiled once like the model's step (host_tools.model_compile, N-independent), and a CasADi
`mapaccum` over the horizon calls it node after node from C++ (0.4 ms for N = 200).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from host_tools import model_symbolic as ms
from host_tools.model_eval import BatchEvaluator


def _quat_log(q: ca.SX) -> ca.SX:
    """Rotation vector on the shortest path (the numeric so3.quat_log's branches)."""
    sign = ca.if_else(q[3] < 0.0, -1.0, 1.0)
    v, w = sign * q[0:3], sign * q[3]
    s = ca.norm_2(v)
    small = s < 1e-12
    k = ca.if_else(small, 2.0 / w, 2.0 * ca.atan2(s, w) / ca.if_else(small, 1.0, s))
    return k * v


def node_function(step: ca.Function, lay: ms.Layout) -> ca.Function:
    """node(x, x_ref, u_ref, kff, K (row-major nu*ndx), remain, lo, hi, h) -> (x', u, x_next).

    x' = x_next (+) remain is the next node's rolled-out state, u the clamped input and
    x_next = step(x, u, h) (the gap reference of the trial)."""
    nx, ndx, nu = lay.nx, lay.ndx, lay.nu
    x, x_ref = ca.SX.sym("x", nx), ca.SX.sym("x_ref", nx)
    u_ref, kff = ca.SX.sym("u_ref", nu), ca.SX.sym("kff", nu)
    k_vec, remain = ca.SX.sym("K", nu * ndx), ca.SX.sym("remain", ndx)
    lo, hi, h = ca.SX.sym("lo", nu), ca.SX.sym("hi", nu), ca.SX.sym("h")
    q_ref = ca.vertcat(-x_ref[3], -x_ref[4], -x_ref[5], x_ref[6])
    dx = ca.vertcat(x[0:3] - x_ref[0:3], _quat_log(ms.qmul(q_ref, x[3:7])), x[7:] - x_ref[7:])
    gain = ca.reshape(k_vec, ndx, nu).T
    u = ca.fmin(ca.fmax(u_ref + kff + gain @ dx, lo), hi)
    xn = step(x, u, h)
    quat = ms.qmul(xn[3:7], ms.quat_exp(remain[3:6]))
    x_new = ca.vertcat(xn[0:3] + remain[0:3], quat, xn[7:] + remain[6:])
    names = ["x", "x_ref", "u_ref", "kff", "K", "remain", "lo", "hi", "h"]
    return ca.Function("rollout_node", [x, x_ref, u_ref, kff, k_vec, remain, lo, hi, h],
                       [x_new, u, xn], names, ["x_new", "u", "x_next"])


@dataclass
class ClosedLoopRollout:
    """rollout(xs, us, kff, K, remain) -> (xs_new, us_new, x_next) for any N (see ddp.Problem)."""

    node: ca.Function  # compiled node_function
    lo: np.ndarray
    hi: np.ndarray
    dt: float
    _maps: dict[int, tuple[BatchEvaluator, tuple[np.ndarray, ...]]] = field(default_factory=dict)

    def _evaluator(self, n: int) -> tuple[BatchEvaluator, tuple[np.ndarray, ...]]:
        """The mapaccum over n nodes and its constant inputs (box and step, one column per node)."""
        if n not in self._maps:
            # input 0 (x) and output 0 (x_new) carry over from node to node
            fn = BatchEvaluator(self.node.mapaccum("rollout", n, [0], [0]))
            const = (np.tile(self.lo, n)[None], np.tile(self.hi, n)[None], np.full((1, n), self.dt))
            self._maps[n] = (fn, const)
        return self._maps[n]

    def __call__(self, xs: np.ndarray, us: np.ndarray, kff: np.ndarray, K: np.ndarray,
                 remain: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = us.shape[0]
        fn, const = self._evaluator(n)
        flat = lambda a: np.ascontiguousarray(a, dtype=float).reshape(1, -1)  # noqa: E731
        args = (xs[:1], flat(xs[:-1]), flat(us), flat(kff), flat(K), flat(remain), *const)
        (x_new, u, x_next), _ = fn(*args)
        # each output is (1, rows, n): node k's row is column k
        xs_new = np.concatenate([xs[:1], x_new[0].T])
        return xs_new, u[0].T, x_next[0].T
