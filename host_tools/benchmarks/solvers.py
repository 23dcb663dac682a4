"""The reference problem's four cases: our DDP vs IPOPT (compiled derivatives) vs Crocoddyl BoxFDDP.

IPOPT is measured the way a user who reaches for it runs it at its best: exact Hessian, MUMPS,
the NLP's derivatives compiled to native code once (host_tools.ipopt_compiled; the one-off
build + compile is printed separately and cached, never inside a solve). The CasADi-VM IPOPT
(expanded SX, no compilation: what this benchmark used to compare against) is kept as a
labelled extra, one run per case. IPOPT and Crocoddyl start from zero torques; ours starts from
the cheapest of 13 open-loop swings (problem.screened_warm_start, inside its timed wall time):
the problem has several local minima, and from zero torques our DDP lands in a worse one on
roll-50 (69.1 vs 61.8; shown as "from zero torques"). The figures are the final attitude
error, cost (recomputed with the same TailProblem for all), largest violation (state
constraints, input box, dynamics gaps), iterations and the median wall time of REPEATS solves
(TAILRIGHT_BENCH_REPEATS overrides 3), the solvers taking turns within each repeat so a busy
machine slows them alike. Targets (issue 18): our time <= 0.1 s and <= 0.2 x compiled IPOPT's,
our cost <= 1.01 x IPOPT's, violation <= 1e-4. Also: library build time per plan (a 3 x 3
grid, 2 worker processes, warm starts) against one cold solve, load time of a 100-plan library
against reading + hashing its bytes, and the 3-DoF plan's touch-down error against 2-DoF +
separate retraction. A side-by-side table goes to stderr.
"""
from __future__ import annotations

import hashlib
import math
import os
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable


from host_tools import ddp
from host_tools import plan as PL
from host_tools import problem as P
from host_tools.bench import Figure, format_row
from host_tools.library_build import build_library
from host_tools.model import TailModel
from host_tools.ipopt_compiled import CompiledIpopt
from host_tools.reference_solvers import CrocoddylSolver, IpoptSolver, SolveReport, report
from onboard.config import load_robot
from onboard.plans.tlib import load_library, write_library

ROBOT = "a1_tail"


def _repeats() -> int:
    return max(1, int(os.environ.get("TAILRIGHT_BENCH_REPEATS", "3")))


def _interleaved(solvers: dict[str, Callable[[], SolveReport]], repeats: int) -> dict[str, SolveReport]:
    """Each solver once per round, `repeats` rounds; the median wall time of each."""
    runs: dict[str, list[SolveReport]] = {name: [] for name in solvers}
    for _ in range(repeats):
        for name, solve in solvers.items():
            runs[name].append(solve())
    return {name: replace(r[-1], solve_time_s=statistics.median(x.solve_time_s for x in r)) for name, r in runs.items()}


def _ours(prob: P.TailProblem, init: str = "screen") -> SolveReport:
    """Our solve as `tailright plan --reference` runs it: the swing screening is timed with it."""
    dprob = prob.to_ddp()
    t0 = time.perf_counter()
    warm = P.screened_warm_start(prob) if init == "screen" else None
    res = ddp.solve(dprob, warm=warm)
    seconds = time.perf_counter() - t0
    return report("ours" if init == "screen" else "ours-zero", prob, res.xs, res.us, res.iterations, seconds,
                  res.status)


def _case_figures(case: str, ours: SolveReport, jit: SolveReport, croc: SolveReport, vm: SolveReport) -> list[Figure]:
    n = _repeats()
    return [
        Figure(f"{case}: our solve time", ours.solve_time_s, "s", "IPOPT (compiled) solve time", jit.solve_time_s,
               f"median of {n}; target <= 0.2, ours <= 0.1 s"),
        Figure(f"{case}: our solve time", ours.solve_time_s, "s", "Crocoddyl BoxFDDP time", croc.solve_time_s,
               f"median of {n}"),
        Figure(f"{case}: our solve time", ours.solve_time_s, "s", "extra: IPOPT in the CasADi VM", vm.solve_time_s,
               "one run, expanded SX, not compiled"),
        Figure(f"{case}: our cost", ours.cost, "", "IPOPT cost", jit.cost, "target <= 1.01"),
        Figure(f"{case}: our cost", ours.cost, "", "Crocoddyl cost", croc.cost,
               f"crocoddyl violation {croc.max_violation:.2g} (penalties)"),
        Figure(f"{case}: our final attitude error", ours.final_error_deg, "deg", "IPOPT final error",
               jit.final_error_deg, f"target <= IPOPT + 0.1 deg; crocoddyl {croc.final_error_deg:.3f} deg"),
        Figure(f"{case}: our largest violation", ours.max_violation, "", "target", 1e-4,
               f"IPOPT {jit.max_violation:.2g}, crocoddyl {croc.max_violation:.2g}"),
        Figure(f"{case}: our iterations", ours.iterations, "", "IPOPT iterations", jit.iterations,
               f"crocoddyl {croc.iterations}; ours {ours.status}, IPOPT {jit.status}, crocoddyl {croc.status}"),
    ]


def _table(rows: list[tuple[str, dict[str, SolveReport]]]) -> str:
    head = f"{'case':<8} {'solver':<10} {'err deg':>8} {'cost':>12} {'violation':>10} {'iter':>5} {'time s':>8}"
    lines = [head]
    for case, reps in rows:
        for r in reps.values():
            lines.append(f"{case:<8} {r.solver:<10} {r.final_error_deg:8.3f} {r.cost:12.6f} {r.max_violation:10.2e} "
                         f"{r.iterations:5d} {r.solve_time_s:8.3f}")
        o, j, c, v = reps["ours"], reps["ipopt-jit"], reps["crocoddyl"], reps["ipopt-vm"]
        lines.append(f"{'':<8} {'ratios':<10} time ours/ipopt-jit {o.solve_time_s / j.solve_time_s:.3f}, "
                     f"ours/croc {o.solve_time_s / c.solve_time_s:.3f}, ours/ipopt-vm {o.solve_time_s / v.solve_time_s:.3f}; "
                     f"cost ours/ipopt-jit {o.cost / j.cost:.6f}, ours/croc {o.cost / c.cost:.6f}")
    return "\n".join(lines)


def reference_figures(repeats: int | None = None) -> list[Figure]:
    repeats = repeats or _repeats()
    robot = load_robot(ROBOT)
    model = TailModel.from_robot(robot, "2dof")
    probs = {case: P.reference_problem(model, ypr) for case, ypr in P.REFERENCE_CASES.items()}
    first = next(iter(probs.values()))  # one NLP per solver, x0 through the bounds
    t0 = time.perf_counter()
    jit = CompiledIpopt(first)
    jit_s = time.perf_counter() - t0
    print(f"# IPOPT (compiled): NLP built in {jit.build_s:.1f} s, compiled in {jit.compile_s:.1f} s "
          f"({'native' if jit.compiled else 'no compiler: CasADi VM'}; cached for the next run), not timed",
          file=sys.stderr)
    t0 = time.perf_counter()
    vm = IpoptSolver(first)
    print(f"# IPOPT (VM): NLP expanded to SX in {time.perf_counter() - t0:.1f} s, not timed", file=sys.stderr)
    croc = CrocoddylSolver()
    figures = [Figure("IPOPT (compiled) one-off build + compile", jit_s, "s", "not in any solve time", math.nan,
                      "cached: a second run loads it")]
    rows = []
    for solve in (lambda: _ours(first), lambda: jit.solve(first), lambda: croc.solve(first)):
        solve()  # untimed: the first call in a process loads the compiled code and builds its maps
    for case, prob in probs.items():
        reps = _interleaved({"ours": lambda: _ours(prob), "ipopt-jit": lambda: jit.solve(prob),
                             "crocoddyl": lambda: croc.solve(prob)}, repeats)
        reps["ipopt-vm"] = replace(vm.solve(prob), solver="ipopt-vm")
        z = _ours(prob, "zero")
        reps["ours-zero"] = z
        rows.append((case, reps))
        figures += _case_figures(case, reps["ours"], reps["ipopt-jit"], reps["crocoddyl"], reps["ipopt-vm"])
        figures.append(Figure(f"{case}: our cost from zero torques", z.cost, "", "IPOPT cost", reps["ipopt-jit"].cost,
                              f"no screening: {z.iterations} iterations, {z.solve_time_s:.3f} s (one run)"))
    print(_table(rows), file=sys.stderr)
    return figures


def library_figures() -> list[Figure]:
    robot = load_robot(ROBOT)
    models = PL.Models(robot)
    cold = PL.solve_plan(robot, (0.0, 15.0, 20.0), 1.85, "2dof", models=models)
    pitches, rolls = (0.0, 15.0, 30.0), (0.0, 20.0, 40.0)
    build = build_library(robot, (1.85,), pitches, rolls, "2dof", jobs=2)   # no plan cache: every point solved
    results, wall = build.results, build.wall_s
    good = [r.plan for r in results if r.ok]
    per_plan = wall / len(results)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "lib100.tlib"
        plans = [replace(good[i % len(good)], name=f"p{i:03d}") for i in range(100)]
        write_library(path, PL.one_plan_library(robot, plans), robot=robot)
        load_s = min(_timed(lambda: load_library(path, robot)) for _ in range(5))
        raw_s = min(_timed(lambda: hashlib.sha256(path.read_bytes()).digest()) for _ in range(5))
        size = path.stat().st_size
    cmp = PL.compare_retraction(robot, P.REFERENCE_CASES["sim-a"], 1.85, models)
    return [
        Figure("library build time per plan (3x3 grid, 2 jobs)", per_plan, "s", "one cold flight plan solve",
               cold.solve_time_s, f"{len(good)}/{len(results)} converged, wall {wall:.1f} s incl. worker start"),
        Figure("load + validate a 100-plan library", load_s, "s", "read + sha256 of its bytes", raw_s,
               f"{size / 1e6:.1f} MB, N=284 flight plans"),
        Figure("sim-a 1.85 m: 3-DoF plan error at touch-down", cmp.error_3dof_deg, "deg",
               "2-DoF plan + open-loop retraction", cmp.error_2dof_retract_deg, "both on the 3-DoF model"),
        Figure("sim-a 1.85 m: 2-DoF plan with planned retraction", cmp.error_2dof_scheduled_deg, "deg",
               "2-DoF plan + open-loop retraction", cmp.error_2dof_retract_deg, "touch-down error, 3-DoF model"),
    ]


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def run() -> list[Figure]:
    return reference_figures() + library_figures()


if __name__ == "__main__":
    for fig in run():
        print(format_row(fig))
