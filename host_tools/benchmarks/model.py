"""tSRBD step Jacobians for a whole horizon (N = 200, dt = 2 ms), as the DDP planner calls them.

Figures: native (C, cached) against the CasADi VM evaluating the same graph, against central
finite differences with the native batched step (2 ndx steps per node), and a thread map
against the serial one. The states are a seeded random horizon; timing is the best of several
runs (the machine is shared). The one-off compile (about 7 s at -O1 for the 2-DoF graph) is
not timed here: it is cached under host_tools.model_compile.default_cache_dir().
"""
from __future__ import annotations

import math
import time

import numpy as np

from host_tools.bench import Figure
from host_tools.model import TailModel
from host_tools.model_compile import Compiler
from onboard.config import load_robot

N, DT = 200, 0.002
REPEATS = 10


def _horizon(m: TailModel, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x0 = m.initial_state((15, 25, 35))
    xs = np.tile(x0, (N, 1))
    xs[:, 7:9] = rng.uniform(-0.5, 0.5, (N, 2))
    xs[:, m.nq :] = rng.normal(size=(N, m.nv))
    us = rng.uniform(-9, 9, (N, m.nu))
    if m.nu == 3:
        xs[:, 9] = rng.uniform(0.12, 0.49, N)
        us[:, 2] = rng.uniform(-2, 2, N)
    return xs, us


def _best_ms(fn, repeats: int = REPEATS) -> float:
    fn()  # warm-up: map construction, cache load
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best * 1e3


def _finite_differences(m: TailModel, xs: np.ndarray, us: np.ndarray, eps: float = 1e-6) -> None:
    base = m.step(xs, us, DT)
    for i in range(m.ndx):
        e = np.zeros(m.ndx)
        e[i] = eps
        m.diff(base, m.step(m.integrate(xs, e), us, DT)) - m.diff(base, m.step(m.integrate(xs, -e), us, DT))
    for i in range(m.nu):
        e = np.zeros(m.nu)
        e[i] = eps
        m.diff(base, m.step(xs, us + e, DT)) - m.diff(base, m.step(xs, us - e, DT))


def run() -> list[Figure]:
    robot = load_robot("a1_tail")
    figures = []
    for tail in ("2dof", "3dof"):
        native = TailModel.from_robot(robot, tail, "rk4")
        vm = TailModel.from_robot(robot, tail, "rk4", compiler=Compiler(enabled=False))
        xs, us = _horizon(native)
        t_native = _best_ms(lambda: native.step_derivs(xs, us, DT))
        t_vm = _best_ms(lambda: vm.step_derivs(xs, us, DT), repeats=3)
        t_fd = _best_ms(lambda: _finite_differences(native, xs, us), repeats=3)
        how = "native" if native.compiler.compiler_path() else "VM (no C compiler)"
        figures.append(Figure(f"model step_derivs N=200 {tail} rk4, {how}", t_native, "ms",
                              "same graph in the CasADi VM", t_vm))
        figures.append(Figure(f"model step_derivs N=200 {tail} rk4, {how}", t_native, "ms",
                              "central FD, native batched step", t_fd,
                              note=f"{2 * (native.ndx + native.nu)} batched steps"))
    threaded = TailModel.from_robot(robot, "2dof", "rk4", parallel="thread")
    serial = TailModel.from_robot(robot, "2dof", "rk4")
    xs, us = _horizon(serial)
    figures.append(Figure("model step_derivs N=200 2dof, thread map (2)",
                          _best_ms(lambda: threaded.step_derivs(xs, us, DT)), "ms",
                          "serial map", _best_ms(lambda: serial.step_derivs(xs, us, DT))))
    return figures
