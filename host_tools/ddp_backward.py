"""Backward pass, input box-QP and quadratic step model of the multiple-shooting DDP.

This is the sequential hot path of `host_tools.ddp`: plain numpy on small matrices, arrays
indexed by node, no per-node Python objects. Conventions (all on the tangent space):

- `gaps[k] = step(x_k, u_k) ⊖ x_{k+1}` lives at node k+1, so the linearised dynamics read
  dx_{k+1} = A_k dx_k + B_k du_k + gaps[k] (Gauss-Newton: no second-order dynamics terms).
- `Lx (N+1, ndx)`, `Lxx (N+1, ndx, ndx)` stack the running state derivatives of nodes 0..N-1
  and the terminal ones at index N.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_BOXQP_MAX_ITER = 50
_BOXQP_ARMIJO = 0.1


@dataclass(frozen=True)
class BackwardResult:
    """Policy du_k = kff[k] + K[k] dx_k and the Newton decrement `stop` = -sum_k Qu_k . kff_k."""

    kff: np.ndarray
    K: np.ndarray
    stop: float


def box_qp(
    H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Minimise 1/2 x'Hx + g'x on lo <= x <= hi by projected Newton (Tassa et al. 2014).

    H must be positive definite. Returns the minimiser and the mask of free (unclamped)
    coordinates at it; the caller gives clamped coordinates zero feedback.
    """
    x = np.clip(x0, lo, hi)
    val = 0.5 * x @ H @ x + g @ x
    for _ in range(_BOXQP_MAX_ITER):
        grad = g + H @ x
        free = ~(((x <= lo) & (grad > 0.0)) | ((x >= hi) & (grad < 0.0)))
        if not free.any():
            break
        step = np.zeros_like(x)
        step[free] = -np.linalg.solve(H[np.ix_(free, free)], grad[free])
        if -(grad @ step) <= 1e-14 * (1.0 + abs(val)):
            break
        alpha = 1.0
        while alpha > 1e-10:
            xc = np.clip(x + alpha * step, lo, hi)
            vc = 0.5 * xc @ H @ xc + g @ xc
            if vc - val <= _BOXQP_ARMIJO * (grad @ (xc - x)):
                break
            alpha *= 0.5
        else:
            break
        x, val = xc, vc
    grad = g + H @ x
    free = ~(((x <= lo) & (grad > 0.0)) | ((x >= hi) & (grad < 0.0)))
    return x, free


def _box_gains(
    H: np.ndarray,
    Qu: np.ndarray,
    Qux: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    warm: np.ndarray,
    sol: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Feed-forward and gain under the box; `sol` = H^-1 [Qu Qux] is the unconstrained answer."""
    k = -sol[:, 0]
    if np.all(k >= lo) and np.all(k <= hi):
        return k, -sol[:, 1:]
    k, free = box_qp(H, Qu, lo, hi, warm)
    K = np.zeros_like(Qux)
    if free.any():
        K[free] = -np.linalg.solve(H[np.ix_(free, free)], Qux[free])
    return k, K


def backward_pass(
    Lx: np.ndarray,
    Lxx: np.ndarray,
    lu: np.ndarray,
    luu: np.ndarray,
    lux: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    gaps: np.ndarray,
    reg: float,
    du_lo: np.ndarray | None,
    du_hi: np.ndarray | None,
    kff_warm: np.ndarray,
) -> BackwardResult | None:
    """Riccati-like sweep with gaps; None when Quu + reg I is not positive definite somewhere.

    `du_lo/du_hi (N, nu)` bound the input step (box minus current input) or are both None.
    Regularisation enters only the gains (Levenberg-Marquardt on Quu); the value function is
    propagated with the unregularised Quu (Tassa et al. 2012), so the gains at a converged
    point with reg -> 0 are the exact ones.
    """
    N, ndx, nu = B.shape
    kff = np.zeros((N, nu))
    K = np.zeros((N, nu, ndx))
    At = np.ascontiguousarray(A.transpose(0, 2, 1))
    Bt = np.ascontiguousarray(B.transpose(0, 2, 1))
    reg_eye = reg * np.eye(nu)
    boxed = du_lo is not None
    Vx = Lx[N]
    Vxx = Lxx[N]
    stop = 0.0
    for k in range(N - 1, -1, -1):
        Vp = Vx + Vxx @ gaps[k]
        BtV = Bt[k] @ Vxx
        Qx = Lx[k] + At[k] @ Vp
        Qu = lu[k] + Bt[k] @ Vp
        Qxx = Lxx[k] + At[k] @ Vxx @ A[k]
        Qux = lux[k] + BtV @ A[k]
        Quu = luu[k] + BtV @ B[k]
        H = Quu + reg_eye
        try:
            np.linalg.cholesky(H)
        except np.linalg.LinAlgError:
            return None
        sol = np.linalg.solve(H, np.column_stack((Qu, Qux)))
        if boxed:
            kk, Kk = _box_gains(H, Qu, Qux, du_lo[k], du_hi[k], kff_warm[k], sol)
        else:
            kk, Kk = -sol[:, 0], -sol[:, 1:]
        kff[k] = kk
        K[k] = Kk
        stop -= Qu @ kk
        Vx = Qx + Kk.T @ (Quu @ kk + Qu) + Qux.T @ kk
        Vxx = Qxx + Kk.T @ (Quu @ Kk + Qux) + Qux.T @ Kk
        Vxx = 0.5 * (Vxx + Vxx.T)
    return BackwardResult(kff, K, float(stop))


def step_model(
    Lx: np.ndarray,
    Lxx: np.ndarray,
    lu: np.ndarray,
    luu: np.ndarray,
    lux: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    gaps: np.ndarray,
    kff: np.ndarray,
    K: np.ndarray,
) -> tuple[float, float]:
    """Quadratic model of the cost change along the full step: dJ(alpha) = alpha d1 + alpha^2 d2 / 2.

    The full step (alpha = 1) closes all gaps; with the FDDP rollout a step alpha moves every
    state and input by alpha times the full one (to first order), so this is exact for LQ.
    """
    N, ndx, nu = B.shape
    dX = np.zeros((N + 1, ndx))
    dU = np.empty((N, nu))
    for k in range(N):
        du = kff[k] + K[k] @ dX[k]
        dU[k] = du
        dX[k + 1] = A[k] @ dX[k] + B[k] @ du + gaps[k]
    d1 = float(np.sum(Lx * dX) + np.sum(lu * dU))
    d2 = float(
        np.einsum("ki,kij,kj->", dX, Lxx, dX)
        + 2.0 * np.einsum("ki,kij,kj->", dU, lux, dX[:-1])
        + np.einsum("ki,kij,kj->", dU, luu, dU)
    )
    return d1, d2
