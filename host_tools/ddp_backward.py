"""Backward pass, input box-QP and quadratic step model of the multiple-shooting DDP.

This is the sequential hot path of `host_tools.ddp`. It runs in C (host_tools/ddp_native.c)
when a compiler is there and nu <= 3; the numpy path here (small matrices, arrays indexed by
node, no per-node Python objects) is the fallback and the reference the C is tested against. Conventions (all on the tangent space):

- `gaps[k] = step(x_k, u_k) ⊖ x_{k+1}` lives at node k+1, so the linearised dynamics read
  dx_{k+1} = A_k dx_k + B_k du_k + gaps[k] (Gauss-Newton: no second-order dynamics terms).
- `Lx (N+1, ndx)`, `Lxx (N+1, ndx, ndx)` stack the running state derivatives of nodes 0..N-1
  and the terminal ones at index N.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

from host_tools import ddp_native

_BOXQP_MAX_ITER = 50
_BOXQP_ARMIJO = 0.1


@dataclass(frozen=True)
class BackwardResult:
    """Policy du_k = kff[k] + K[k] dx_k and the Newton decrement `stop` = -sum_k Qu_k . kff_k."""

    kff: np.ndarray
    K: np.ndarray
    stop: float


# Faces of an n-box as (codes, free indices, clamped indices), codes 0 free / 1 at lower /
# 2 at upper; fewest clamped first (the likely ones: usually one input saturates).
_FACES = {
    n: [
        (f, [i for i in range(n) if f[i] == 0], [i for i in range(n) if f[i] != 0])
        for f in sorted(itertools.product((0, 1, 2), repeat=n), key=lambda f: sum(map(bool, f)))
    ]
    for n in (1, 2, 3)
}


def box_qp(
    H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Minimise 1/2 x'Hx + g'x on lo <= x <= hi (H positive definite).

    Returns the minimiser and the mask of free (unclamped) coordinates at it; the caller gives
    clamped coordinates zero feedback. For n <= 3 it checks the faces of the box for the one
    whose minimiser satisfies the KKT conditions (exact, plain floats: numpy calls would cost
    more than the arithmetic); above that, or if round-off defeats every face, it runs
    projected Newton (Tassa et al. 2014) from x0.
    """
    if len(g) in _FACES:
        found = _box_qp_faces(H, g, lo, hi)
        if found is not None:
            return np.array(found[0]), np.array([c == 0 for c in found[1]])
    x = _box_qp_newton(H, g, lo, hi, x0)
    grad = g + H @ x
    free = ~(((x <= lo) & (grad > 0.0)) | ((x >= hi) & (grad < 0.0)))
    return x, free


def _solve_small(M: list[list[float]], r: list[float]) -> list[float]:
    """Cramer's rule for the 0..3-dimensional positive-definite face systems."""
    n = len(r)
    if n == 0:
        return []
    if n == 1:
        return [r[0] / M[0][0]]
    if n == 2:
        (a, b), (c, d) = M
        det = a * d - b * c
        return [(d * r[0] - b * r[1]) / det, (a * r[1] - c * r[0]) / det]
    (a, b, c), (d, e, f), (g, h, i) = M
    c0, c1, c2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * c0 + b * c1 + c * c2
    x0 = (r[0] * c0 + b * (f * r[2] - r[1] * i) + c * (r[1] * h - e * r[2])) / det
    x1 = (a * (r[1] * i - f * r[2]) + r[0] * (f * g - d * i) + c * (d * r[2] - r[1] * g)) / det
    x2 = (a * (e * r[2] - r[1] * h) + b * (r[1] * g - d * r[2]) + r[0] * c2) / det
    return [x0, x1, x2]


def _box_qp_faces(
    H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[list[float], tuple[int, ...]] | None:
    """The face (codes) whose minimiser meets the KKT conditions, and that minimiser."""
    Hl, gl, lol, hil = H.tolist(), g.tolist(), lo.tolist(), hi.tolist()
    n = len(gl)
    tol = 1e-10 * (1.0 + max(map(abs, gl)))
    rng = range(n)
    # First guess: clamp what the unconstrained minimiser violates; it is usually right.
    xu = _solve_small(Hl, [-v for v in gl])
    guess = tuple(1 if xu[i] < lol[i] else 2 if xu[i] > hil[i] else 0 for i in rng)
    first = (guess, [i for i in rng if not guess[i]], [i for i in rng if guess[i]])
    for face, free, clamped in [first, *_FACES[n]]:
        x = [lol[i] if c == 1 else hil[i] if c == 2 else 0.0 for i, c in zip(rng, face)]
        if not all(math.isfinite(x[i]) for i in clamped):
            continue
        rhs = [-(gl[i] + sum(Hl[i][j] * x[j] for j in clamped)) for i in free]
        for i, v in zip(free, _solve_small([[Hl[i][j] for j in free] for i in free], rhs)):
            x[i] = v
        if not all(lol[i] <= x[i] <= hil[i] for i in free):
            continue
        ok = True
        for i in clamped:
            grad = gl[i] + sum(Hl[i][j] * x[j] for j in rng)
            if (grad < -tol) if face[i] == 1 else (grad > tol):
                ok = False
                break
        if ok:
            return x, face
    return None


def _box_qp_newton(
    H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x0: np.ndarray
) -> np.ndarray:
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
    return x


def _inverse_pd(H: np.ndarray) -> np.ndarray | None:
    """Inverse of a symmetric matrix if it is positive definite, else None.

    Closed forms (Sylvester's criterion, adjugate) for n <= 3: numpy's LAPACK wrappers cost
    ~10 us per call, which dominates a 200-node sweep with 2x2 blocks.
    """
    n = H.shape[0]
    if n == 1:
        h = float(H[0, 0])
        return np.array(((1.0 / h,),)) if h > 0.0 else None
    if n == 2:
        (a, b), (_, d) = H.tolist()
        det = a * d - b * b
        if a <= 0.0 or det <= 0.0:
            return None
        return np.array(((d, -b), (-b, a))) / det
    if n == 3:
        (a, b, c), (_, e, f), (_, _, i) = H.tolist()
        m2 = a * e - b * b
        c0, c1, c2 = e * i - f * f, c * f - b * i, b * f - c * e
        det = a * c0 + b * c1 + c * c2
        if a <= 0.0 or m2 <= 0.0 or det <= 0.0:
            return None
        adj = ((c0, c1, c2), (c1, a * i - c * c, b * c - a * f), (c2, b * c - a * f, m2))
        return np.array(adj) / det
    try:
        np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        return None
    return np.linalg.inv(H)


@dataclass(frozen=True)
class SweepData:
    """Per-node derivatives of one iteration, C-contiguous, for the sweeps (native or numpy).

    `blocks` (numpy path only, built on first use) are the same in homogeneous coordinates
    z = (du, dx, 1): Lb[k] is the cost's quadratic form in z, Fb[k] = [[B, A, gap], [0, 0, 1]]
    maps z to (dx_{k+1}, 1), and Vb_N the terminal value form in (dx, 1). Then every node's
    Q = Lb + Fb' V Fb is two matrix products, which is what makes the Python loop cheap.
    """

    Lx: np.ndarray  # (N+1, ndx)
    Lxx: np.ndarray  # (N+1, ndx, ndx)
    lu: np.ndarray  # (N, nu)
    luu: np.ndarray  # (N, nu, nu)
    lux: np.ndarray  # (N, nu, ndx)
    A: np.ndarray  # (N, ndx, ndx)
    B: np.ndarray  # (N, ndx, nu)
    gaps: np.ndarray  # (N, ndx)

    @property
    def native_args(self) -> tuple[np.ndarray, ...]:
        return self.A, self.B, self.gaps, self.Lx, self.Lxx, self.lu, self.luu, self.lux

    @functools.cached_property
    def blocks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Lb (N, nz, nz), Fb (N, ndx+1, nz), Fbt = Fb', Vb_N (ndx+1, ndx+1)), nz = nu+ndx+1."""
        Lx, Lxx, lu, luu, lux, A, B, gaps = (self.Lx, self.Lxx, self.lu, self.luu, self.lux, self.A,
                                             self.B, self.gaps)
        N, ndx, nu = B.shape
        nz = nu + ndx + 1
        Lb = np.zeros((N, nz, nz))
        Lb[:, :nu, :nu] = luu
        Lb[:, :nu, nu : nu + ndx] = lux
        Lb[:, nu : nu + ndx, :nu] = lux.transpose(0, 2, 1)
        Lb[:, nu : nu + ndx, nu : nu + ndx] = Lxx[:N]
        Lb[:, :nu, -1] = lu
        Lb[:, -1, :nu] = lu
        Lb[:, nu : nu + ndx, -1] = Lx[:N]
        Lb[:, -1, nu : nu + ndx] = Lx[:N]
        Fb = np.zeros((N, ndx + 1, nz))
        Fb[:, :ndx, :nu] = B
        Fb[:, :ndx, nu : nu + ndx] = A
        Fb[:, :ndx, -1] = gaps
        Fb[:, ndx, -1] = 1.0
        Vb_N = np.zeros((ndx + 1, ndx + 1))
        Vb_N[:ndx, :ndx] = Lxx[N]
        Vb_N[:ndx, -1] = Lx[N]
        Vb_N[-1, :ndx] = Lx[N]
        return Lb, Fb, np.ascontiguousarray(Fb.transpose(0, 2, 1)), Vb_N


def sweep_data(
    Lx: np.ndarray,
    Lxx: np.ndarray,
    lu: np.ndarray,
    luu: np.ndarray,
    lux: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    gaps: np.ndarray,
) -> SweepData:
    c = np.ascontiguousarray
    return SweepData(*(c(a, dtype=float) for a in (Lx, Lxx, lu, luu, lux, A, B, gaps)))


def _clamped_gains(
    Hinv: np.ndarray,
    H: np.ndarray,
    Quz: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    warm: np.ndarray,
) -> np.ndarray:
    """Gains [K k] under the box: box-QP for k, zero feedback rows for the clamped inputs."""
    nu = len(lo)
    found = _box_qp_faces(H, Quz[:, -1], lo, hi) if nu in _FACES else None
    if found is None:
        k, free = box_qp(H, Quz[:, -1], lo, hi, warm)
        free_idx = np.flatnonzero(free).tolist()
    else:
        k, face = found
        free_idx = [i for i in range(nu) if face[i] == 0]
    Kb = np.zeros_like(Quz)
    if len(free_idx) == nu:
        Kb[:, :-1] = -Hinv @ Quz[:, :-1]
    elif len(free_idx) == 1:
        i = free_idx[0]
        Kb[i, :-1] = Quz[i, :-1] * (-1.0 / H[i, i])
    elif free_idx:
        Kb[free_idx, :-1] = -_inverse_pd(H[np.ix_(free_idx, free_idx)]) @ Quz[free_idx, :-1]
    Kb[:, -1] = k
    return Kb


def backward_pass(
    data: SweepData,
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
    N, ndx, nu = data.B.shape
    native = ddp_native.kernels() if 1 <= nu <= ddp_native.MAX_NU else None
    if native is not None:
        status, kff, K, qu = native.backward(N, ndx, nu, data.native_args, reg, du_lo, du_hi)
        if status == 0:
            return BackwardResult(kff, K, -float(np.sum(qu * kff)))
        if status > -1000000:
            return None  # not positive definite at node -1 - status
        # the C box-QP found no face at some node: the numpy path has projected Newton
    return _backward_numpy(data, reg, du_lo, du_hi, kff_warm)


def _backward_numpy(
    data: SweepData,
    reg: float,
    du_lo: np.ndarray | None,
    du_hi: np.ndarray | None,
    kff_warm: np.ndarray,
) -> BackwardResult | None:
    Lb, Fb, Fbt, Vb_N = data.blocks
    N, ndx1, nz = Fb.shape
    nu = nz - ndx1
    ndx = ndx1 - 1
    gains = np.empty((N, nu, ndx + 1))  # [K k] per node, split once at the end
    Qu = np.empty((N, nu))
    reg_eye = reg * np.eye(nu)
    boxed = du_lo is not None
    if boxed:
        lo_rows, hi_rows = du_lo.tolist(), du_hi.tolist()
    Vb = Vb_N
    for k in range(N - 1, -1, -1):
        Qb = Lb[k] + Fbt[k] @ (Vb @ Fb[k])
        Quu = Qb[:nu, :nu]
        Quz = Qb[:nu, nu:]
        Hinv = _inverse_pd(Quu + reg_eye)
        if Hinv is None:
            return None
        Kb = -Hinv @ Quz
        if boxed and any(
            v < a or v > b for v, a, b in zip(Kb[:, -1].tolist(), lo_rows[k], hi_rows[k])
        ):
            Kb = _clamped_gains(Hinv, Quu + reg_eye, Quz, du_lo[k], du_hi[k], kff_warm[k])
            Vb = Qb[nu:, nu:] + Kb.T @ (Quu @ Kb + Quz) + Quz.T @ Kb
        else:
            # Quu Kb + Quz = -reg Kb for the unclamped gains: one product instead of three
            Vb = Qb[nu:, nu:] + (Quz - reg * Kb).T @ Kb
        Vb += Vb.T
        Vb *= 0.5
        gains[k] = Kb
        Qu[k] = Quz[:, -1]
    kff = gains[:, :, -1].copy()
    K = gains[:, :, :-1].copy()
    stop = -float(np.sum(Qu * kff))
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
    native = ddp_native.kernels()
    if native is not None:
        c = np.ascontiguousarray
        args = tuple(c(a, dtype=float) for a in (A, B, gaps, Lx, Lxx, lu, luu, lux, kff, K))
        return native.step_model(N, ndx, nu, args)
    return _step_model_numpy(Lx, Lxx, lu, luu, lux, A, B, gaps, kff, K)


def _step_model_numpy(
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
