"""DDP backward-pass speed at the reference problem's size (N=200, ndx=16, nu=2).

The backward pass is the solver's sequential sweep (C, host_tools/ddp_native.c; its numpy
fallback without a compiler); the anchor is Crocoddyl's C++ backward pass on an LQR problem of
the same dimensions (when crocoddyl is installed).
Data are random but seeded; the timing is the best of several runs (the machine is shared).
"""

from __future__ import annotations

import math
import time

import numpy as np

from host_tools.bench import Figure
from host_tools.ddp_backward import backward_pass, sweep_data

N, NDX, NU = 200, 16, 2
REPEATS = 15


def _sweep(seed: int = 0):
    rng = np.random.default_rng(seed)
    A = np.eye(NDX) + 0.01 * rng.normal(size=(N, NDX, NDX))
    B = 0.01 * rng.normal(size=(N, NDX, NU))
    S = rng.normal(size=(N + 1, NDX, NDX))
    Lxx = S @ S.transpose(0, 2, 1)
    Lx = rng.normal(size=(N + 1, NDX))
    lu = rng.normal(size=(N, NU))
    luu = np.broadcast_to(np.eye(NU), (N, NU, NU)).copy()
    lux = np.zeros((N, NU, NDX))
    gaps = 0.01 * rng.normal(size=(N, NDX))
    return sweep_data(Lx, Lxx, lu, luu, lux, A, B, gaps)


def _best_ms(fn) -> float:
    best = math.inf
    for _ in range(REPEATS):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return 1e3 * best


def _crocoddyl_ms() -> float:
    try:
        import crocoddyl  # optional (the bench extra): the figure is NaN without it
    except ImportError:
        return math.nan
    model = crocoddyl.ActionModelLQR(NDX, NU)
    problem = crocoddyl.ShootingProblem(np.zeros(NDX), [model] * N, model)
    solver = crocoddyl.SolverFDDP(problem)
    solver.setCandidate([np.zeros(NDX)] * (N + 1), [np.zeros(NU)] * N, False)
    solver.calcDiff()
    return _best_ms(solver.backwardPass)


def run() -> list[Figure]:
    data = _sweep()
    warm = np.zeros((N, NU))
    free_ms = _best_ms(lambda: backward_pass(data, 1e-9, None, None, warm))
    free = backward_pass(data, 1e-9, None, None, warm)
    # a box that clamps about half of the nodes' inputs (the bang-bang parts of a plan)
    bound = float(np.median(np.abs(free.kff)))
    lo, hi = np.full((N, NU), -bound), np.full((N, NU), bound)
    box_ms = _best_ms(lambda: backward_pass(data, 1e-9, lo, hi, warm))
    croc = _crocoddyl_ms()
    return [
        Figure(
            "ddp backward pass (N=200, ndx=16, nu=2)", free_ms, "ms",
            "crocoddyl FDDP backwardPass", croc,
            "" if math.isfinite(croc) else "crocoddyl not installed",
        ),
        Figure(
            "ddp backward pass, box-QP, ~half clamped", box_ms, "ms",
            "ddp backward pass, no box", free_ms,
        ),
    ]  # fmt: skip
