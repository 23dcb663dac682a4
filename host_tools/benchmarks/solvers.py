"""The reference problem's four cases: our DDP vs CasADi+IPOPT vs Crocoddyl BoxFDDP, one run.

IPOPT and Crocoddyl start from zero torques; ours starts from the cheapest of 13 open-loop
swings (problem.screened_initial_guess, ~20 ms, inside its timed wall time): the problem has
several local minima, and from zero torques our DDP lands in a worse one on roll-50 (69.1 vs
61.8; shown as "from zero torques"). The figures are the final attitude error,
cost (recomputed with the same TailProblem for all three), largest violation (state
constraints, input box, dynamics gaps), iterations and the median wall time of REPEATS solves
(TAILRIGHT_BENCH_REPEATS overrides 5). Targets (issue "Host planning"): our cost <= 1.01 x
IPOPT's, final error <= IPOPT's + 0.1 deg, violation <= 1e-4, time below both. Also: library
build time per plan (a 3 x 3 grid, 2 worker processes, warm starts) against one cold solve,
load time of a 100-plan library against reading + hashing its bytes, and the 3-DoF plan's
touch-down error against 2-DoF + separate retraction. A side-by-side table goes to stderr.
"""
from __future__ import annotations

import hashlib
import os
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path


from host_tools import ddp
from host_tools import plan as PL
from host_tools import problem as P
from host_tools.bench import Figure, format_row
from host_tools.library_build import build_library
from host_tools.model import TailModel
from host_tools.reference_solvers import CrocoddylSolver, IpoptSolver, SolveReport, report
from onboard.config import load_robot
from onboard.plans.tlib import load_library, write_library

ROBOT = "a1_tail"


def _repeats() -> int:
    return max(1, int(os.environ.get("TAILRIGHT_BENCH_REPEATS", "5")))


def _median_solve(solve, repeats: int) -> SolveReport:
    reports = [solve() for _ in range(repeats)]
    t = statistics.median(r.solve_time_s for r in reports)
    return replace(reports[-1], solve_time_s=t)


def _ours(prob: P.TailProblem, init: str = "screen") -> SolveReport:
    """Our solve as `tailright plan --reference` runs it: the swing screening is timed with it."""
    dprob = prob.to_ddp()
    t0 = time.perf_counter()
    warm = ddp.WarmStart(*P.screened_initial_guess(prob)) if init == "screen" else None
    res = ddp.solve(dprob, warm=warm)
    seconds = time.perf_counter() - t0
    return report("ours" if init == "screen" else "ours-zero", prob, res.xs, res.us, res.iterations, seconds,
                  res.status)


def _case_figures(case: str, ours: SolveReport, ipopt: SolveReport, croc: SolveReport) -> list[Figure]:
    f = [
        Figure(f"{case}: our solve time", ours.solve_time_s, "s", "IPOPT solve time", ipopt.solve_time_s,
               f"median of {_repeats()}; target < 1"),
        Figure(f"{case}: our solve time", ours.solve_time_s, "s", "Crocoddyl BoxFDDP time", croc.solve_time_s,
               "target < 1"),
        Figure(f"{case}: our cost", ours.cost, "", "IPOPT cost", ipopt.cost, "target <= 1.01"),
        Figure(f"{case}: our cost", ours.cost, "", "Crocoddyl cost", croc.cost,
               f"crocoddyl violation {croc.max_violation:.2g} (penalties)"),
        Figure(f"{case}: our final attitude error", ours.final_error_deg, "deg", "IPOPT final error",
               ipopt.final_error_deg, f"target <= IPOPT + 0.1 deg; crocoddyl {croc.final_error_deg:.3f} deg"),
        Figure(f"{case}: our largest violation", ours.max_violation, "", "target", 1e-4,
               f"IPOPT {ipopt.max_violation:.2g}, crocoddyl {croc.max_violation:.2g}"),
        Figure(f"{case}: our iterations", ours.iterations, "", "IPOPT iterations", ipopt.iterations,
               f"crocoddyl {croc.iterations}; ours {ours.status}, IPOPT {ipopt.status}, crocoddyl {croc.status}"),
    ]
    return f


def _table(rows: list[tuple[str, SolveReport, SolveReport, SolveReport, SolveReport]]) -> str:
    head = f"{'case':<8} {'solver':<10} {'err deg':>8} {'cost':>12} {'violation':>10} {'iter':>5} {'time s':>8}"
    lines = [head]
    for case, *reps in rows:
        for r in reps:  # ours, ipopt, crocoddyl, ours-zero
            lines.append(f"{case:<8} {r.solver:<10} {r.final_error_deg:8.3f} {r.cost:12.6f} {r.max_violation:10.2e} "
                         f"{r.iterations:5d} {r.solve_time_s:8.3f}")
        o, i, c = reps[:3]
        lines.append(f"{'':<8} {'ratios':<10} time ours/ipopt {o.solve_time_s / i.solve_time_s:.3f}, "
                     f"ours/croc {o.solve_time_s / c.solve_time_s:.3f}; cost ours/ipopt {o.cost / i.cost:.6f}, "
                     f"ours/croc {o.cost / c.cost:.6f}")
    return "\n".join(lines)


def reference_figures(repeats: int | None = None) -> list[Figure]:
    repeats = repeats or _repeats()
    robot = load_robot(ROBOT)
    model = TailModel.from_robot(robot, "2dof")
    probs = {case: P.reference_problem(model, ypr) for case, ypr in P.REFERENCE_CASES.items()}
    t0 = time.perf_counter()
    ipopt = IpoptSolver(next(iter(probs.values())))  # one NLP, x0 through the bounds
    print(f"# IPOPT NLP built (expanded to SX) in {time.perf_counter() - t0:.1f} s, not timed", file=sys.stderr)
    croc = CrocoddylSolver()
    figures, rows = [], []
    for case, prob in probs.items():
        o = _median_solve(lambda: _ours(prob), repeats)
        z = _ours(prob, "zero")
        i = _median_solve(lambda: ipopt.solve(prob), repeats)
        c = _median_solve(lambda: croc.solve(prob), repeats)
        rows.append((case, o, i, c, z))
        figures += _case_figures(case, o, i, c)
        figures.append(Figure(f"{case}: our cost from zero torques", z.cost, "", "IPOPT cost", i.cost,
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
