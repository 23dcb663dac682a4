"""`tailright library`: a grid of flight plans solved in parallel, warm-started from neighbours.

    tailright library --robot a1_tail --roll -60:60:10 --pitch -45:45:7.5 --height 1.0,1.85
                      [--tail 2dof|3dof] [--jobs N] [--max-iter N] -o a1.tlib

Yaw is not a grid axis: every plan starts at heading 0 and ends level at its release heading,
and the daemon rotates the chosen plan about world z by the heading it measures at release
(onboard.plans.index). The grid is (height, pitch, roll).

Order (wavefront). Per height, the point nearest level (pitch 0, roll 0) is solved cold first
(the easiest problem); when a point converges, each of its not-yet-queued grid neighbours (the
8 around it in pitch x roll) is queued, warm-started from it (`Result.warm_start`: states,
inputs, multipliers and the barrier weight, measured 2-3x fewer iterations than a cold start
one grid step away). Heights have different horizons (touch-down times) and so cannot share
warm starts: each height is its own wave. A point whose every converged neighbour is gone
(failures around it) starts cold, so one failure never cuts off the rest of the grid. A warm
start that has not converged after WARM_MAX_ITER iterations is dropped for a cold start of the
point (a neighbour's barrier state sometimes stalls the polish where a cold start converges).
The waves run in a ProcessPoolExecutor (CasADi and numpy release nothing to threads here).

A point that does not converge, ends with a violation above 1e-4, or that the .tlib checks
refuse is reported on stderr and left out; exit status 0 when every point made it, 1 when the
library was written without some, 2 when nothing converged (no file written).
"""
from __future__ import annotations

import argparse
import math
import os
import re
import sys
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, replace
from typing import Any, Callable, TextIO


from host_tools import ddp
from host_tools import plan as PL
from host_tools.cli import load_robot_or_say
from onboard.plans.records import LibraryError, Plan
from onboard.plans.tlib import write_library
from onboard.plans.validation import Limits, check_plan

VIOLATION_TOL = PL.VIOLATION_TOL
WARM_MAX_ITER = 150  # a warm start that needs more is worse than the point's own cold start


@dataclass(frozen=True)
class GridPoint:
    height: float
    pitch: float  # deg
    roll: float  # deg
    index: tuple[int, int, int]  # (height, pitch, roll) indices

    @property
    def name(self) -> str:
        return f"h{self.height:g}_p{self.pitch:+g}_r{self.roll:+g}"

    @property
    def ypr(self) -> tuple[float, float, float]:
        return (0.0, self.pitch, self.roll)


@dataclass(frozen=True)
class PointResult:
    point: GridPoint
    plan: Plan | None
    warm: ddp.WarmStart | None
    status: str
    ok: bool
    iterations: int
    solve_time_s: float


def parse_axis(text: str, what: str) -> tuple[float, ...]:
    """'a:b:step' (inclusive of b when it lands on the grid) or 'v1,v2,...'."""
    try:
        if ":" in text:
            a, b, s = (float(v) for v in text.split(":"))
            if not s > 0 or b < a:
                raise ValueError
            n = int(math.floor((b - a) / s + 1e-9)) + 1
            vals = tuple(round(a + i * s, 9) for i in range(n))
        else:
            vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--{what} {text!r}: need start:stop:step (step > 0, stop >= start) or a comma list of numbers"
        ) from None
    if not vals or not all(math.isfinite(v) for v in vals) or len(set(vals)) != len(vals):
        raise argparse.ArgumentTypeError(f"--{what} {text!r}: values must be finite and distinct")
    return vals


def grid(heights: tuple[float, ...], pitches: tuple[float, ...], rolls: tuple[float, ...]) -> list[GridPoint]:
    return [GridPoint(h, p, r, (i, j, k)) for i, h in enumerate(heights) for j, p in enumerate(pitches)
            for k, r in enumerate(rolls)]


def neighbours(point: GridPoint, by_index: dict[tuple[int, int, int], GridPoint]) -> list[GridPoint]:
    """The up-to-8 grid neighbours in pitch x roll at the same height, nearest (edge) first."""
    i, j, k = point.index
    steps = sorted(((dj, dk) for dj in (-1, 0, 1) for dk in (-1, 0, 1) if dj or dk), key=lambda d: abs(d[0]) + abs(d[1]))
    return [by_index[(i, j + dj, k + dk)] for dj, dk in steps if (i, j + dj, k + dk) in by_index]


def seeds(points: list[GridPoint]) -> list[GridPoint]:
    """Per height, the point nearest level: the easiest problem, solved cold."""
    out = []
    for h in sorted({p.height for p in points}):
        out.append(min((p for p in points if p.height == h), key=lambda p: (math.hypot(p.pitch, p.roll), p.index)))
    return out


# ---------------------------------------------------------------------------- worker side
# One context per worker process (set by the pool initializer): the robot and its models, so
# the CasADi graphs are built once per process, not once per plan.
_WORKER: dict[str, Any] = {}


def _init_worker(robot: Any, tail: str, max_iter: int | None) -> None:
    # The parent's RobotConfig itself (pickled), not its name: every plan is made for exactly
    # the parameters whose hash the library records, even if the YAML changes meanwhile.
    _WORKER.update(robot=robot, models=PL.Models(robot), tail=tail,
                   options=PL.solver_options(False, max_iter))


def _attempt(point: GridPoint, warm: ddp.WarmStart | None, options: ddp.SolverOptions) -> tuple[Any, bool, str]:
    w = _WORKER
    out = PL.solve_plan(w["robot"], point.ypr, point.height, w["tail"], models=w["models"], options=options,
                        warm=warm, name=point.name)
    res = out.result
    status = res.status if res.max_violation <= VIOLATION_TOL else f"{res.status}, violation {res.max_violation:.3g}"
    return out, PL.usable(out), status


def restart_barrier(warm: ddp.WarmStart, options: ddp.SolverOptions) -> ddp.WarmStart:
    """A neighbour's solution as the start, the relaxed barrier restarted at its first weight.

    Resumed at the neighbour's last weight (1e-7 and below) the barrier is stiff for a problem
    that differs from the one it converged on. Measured on six neighbour pairs of the 3-DoF grid
    (iterations): resumed 550 in total (one solve 394), restarted 207, cold 309."""
    if warm.barrier_weight is None:
        return warm
    return replace(warm, barrier_weight=options.barrier_weight0)


def solve_point(point: GridPoint, warm: ddp.WarmStart | None) -> PointResult:
    """Solve one grid point in a worker (after _init_worker).

    A warm start gets at most WARM_MAX_ITER iterations; if it does not converge the point is
    solved again from its own screened guess (a neighbour's barrier state can stall the polish:
    seen on 2-DoF plans at 1 m, where the cold solve converged). A point whose zero-pose plan
    ends far from level, or did not converge, also tries other tail start poses
    (plan.better_start); neighbours are warm-started from the zero-pose solution only, which is
    the problem their own zero-pose solves share."""
    w = _WORKER
    t0 = time.perf_counter()
    options: ddp.SolverOptions = w["options"]
    iterations = 0
    try:
        if warm is not None:
            capped = replace(options, max_iter=min(options.max_iter, WARM_MAX_ITER))
            zero, ok, status = _attempt(point, restart_barrier(warm, options), capped)
            iterations = zero.result.iterations
        if warm is None or not ok:
            zero, ok, status = _attempt(point, None, options)
            iterations += zero.result.iterations
            status += "" if warm is None else " (after a warm start that did not converge)"
        out = PL.better_start(w["robot"], point.ypr, point.height, w["tail"], zero, models=w["models"],
                              options=options, name=point.name)
    except (ValueError, RuntimeError, ArithmeticError) as exc:
        return PointResult(point, None, None, f"error: {exc}", False, iterations, time.perf_counter() - t0)
    if out is not zero:
        status = f"tail starts at pitch {math.degrees(out.plan.xs[0, 7]):+.0f} deg; zero pose: {status}"
    plan_ok = PL.usable(out)
    if plan_ok:
        try:
            check_plan(out.plan, Limits.from_robot(w["robot"]), where=point.name)
        except LibraryError as exc:
            plan_ok, status = False, f"refused by the .tlib checks: {exc}"
    return PointResult(point, out.plan if plan_ok else None, zero.result.warm_start() if ok else None, status,
                       plan_ok, iterations, time.perf_counter() - t0)


# ---------------------------------------------------------------------------- scheduling
class Progress:
    """One line on stderr: bar, counts, elapsed and ETA (from the mean time per finished plan)."""

    def __init__(self, total: int, stream: TextIO, width: int = 30, unit: str = "plans") -> None:
        self.total, self.stream, self.width, self.unit = total, stream, width, unit
        self.start = time.perf_counter()
        self.done = self.failed = 0

    def update(self, ok: bool) -> None:
        self.done += 1
        self.failed += 0 if ok else 1
        elapsed = time.perf_counter() - self.start
        eta = elapsed / self.done * (self.total - self.done)
        fill = int(self.width * self.done / self.total)
        self.stream.write(f"\r[{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} {self.unit}, "
                          f"{self.failed} failed, {_clock(elapsed)} elapsed, ETA {_clock(eta)} ")
        self.stream.flush()

    def close(self) -> None:
        self.stream.write("\n")
        self.stream.flush()


def _clock(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def run_wavefront(points: list[GridPoint], submit: Callable[[GridPoint, ddp.WarmStart | None], Future],
                  on_done: Callable[[PointResult], None] = lambda r: None) -> list[PointResult]:
    """Solve every point: seeds cold, then each converged point's neighbours warm from it."""
    by_index = {p.index: p for p in points}
    queued: set[tuple[int, int, int]] = set()
    running: dict[Future, GridPoint] = {}
    results: dict[tuple[int, int, int], PointResult] = {}

    def launch(p: GridPoint, warm: ddp.WarmStart | None) -> None:
        queued.add(p.index)
        running[submit(p, warm)] = p

    for s in seeds(points):
        launch(s, None)
    while running:
        finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
        for fut in finished:
            p = running.pop(fut)
            r = fut.result()
            results[p.index] = r
            on_done(r)
            if r.ok:
                for n in neighbours(p, by_index):
                    if n.index not in queued:
                        launch(n, r.warm)
        if not running:  # points cut off by failures around them: restart the wave cold
            rest = [p for p in points if p.index not in queued]
            for s in seeds(rest):
                launch(s, None)
    return [results[p.index] for p in points]


def build_library(robot: Any, heights: tuple[float, ...], pitches: tuple[float, ...], rolls: tuple[float, ...],
                  tail: str = "2dof", jobs: int = 1, max_iter: int | None = None,
                  progress: TextIO | None = None) -> tuple[list[PointResult], float]:
    """Solve the grid; returns every point's result (grid order) and the wall time."""
    points = grid(heights, pitches, rolls)
    bar = Progress(len(points), progress) if progress is not None else None
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, jobs), initializer=_init_worker,
                             initargs=(robot, tail, max_iter)) as pool:
        results = run_wavefront(points, lambda p, w: pool.submit(solve_point, p, w),
                                (lambda r: bar.update(r.ok)) if bar else (lambda r: None))
    if bar:
        bar.close()
    return results, time.perf_counter() - t0


# ---------------------------------------------------------------------------- CLI
def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register `tailright library`."""
    p = subparsers.add_parser("library", help="solve a grid of flight plans into a plan library (.tlib)")
    # `--roll -60:60:10`: argparse takes "-60:60:10" for an option unless it looks like a negative
    # number; widen this parser's notion of one to ranges and lists (no option here starts -<digit>).
    p._negative_number_matcher = re.compile(r"^-\d[\d.:,eE+-]*$")
    p.add_argument("--robot", default="a1_tail", help="robot name or YAML path (default a1_tail)")
    p.add_argument("--roll", type=lambda s: parse_axis(s, "roll"), required=True, help="deg: start:stop:step or list")
    p.add_argument("--pitch", type=lambda s: parse_axis(s, "pitch"), required=True, help="deg: start:stop:step or list")
    p.add_argument("--height", type=lambda s: parse_axis(s, "height"), default=(1.85,), help="m, list (default 1.85)")
    p.add_argument("--tail", choices=("2dof", "3dof"), default="3dof",
                   help="plan model (default 3dof: the plans choose the length; on the sweep of issue 6 "
                        "they land level more often than 2-DoF plans on a fixed retraction schedule)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes (default: CPUs)")
    p.add_argument("--max-iter", type=int, default=None, help="solver iteration cap per plan")
    p.add_argument("-o", "--output", required=True, help="library file to write")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    robot = load_robot_or_say(args.robot, "library")
    if robot is None:
        return 2
    if args.jobs < 1:
        print(f"tailright library: --jobs {args.jobs} must be >= 1", file=sys.stderr)
        return 2
    results, wall = build_library(robot, args.height, args.pitch, args.roll, args.tail, args.jobs,
                                  args.max_iter, progress=sys.stderr)
    good = [r for r in results if r.ok]
    bad = [r for r in results if not r.ok]
    for r in bad:
        print(f"left out {r.point.name}: {r.status} ({r.iterations} iterations)", file=sys.stderr)
    print(f"{len(good)}/{len(results)} plans converged in {wall:.1f} s wall "
          f"({wall / max(len(results), 1):.2f} s per plan with {args.jobs} jobs)")
    if not good:
        print("tailright library: no plan converged; nothing written", file=sys.stderr)
        return 2
    meta = {
        "command": "library", "tail": args.tail,
        "grid": {"height_m": list(args.height), "pitch_deg": list(args.pitch), "roll_deg": list(args.roll),
                 "yaw_deg": "release heading"},
        "left_out": [{"name": r.point.name, "status": r.status} for r in bad],
        "solver": {"max_iter": args.max_iter, "violation_tol": VIOLATION_TOL},
        "start_search": {"beyond_deg": PL.START_SEARCH_DEG, "gain_deg": PL.START_GAIN_DEG,
                         "pitch_yaw_deg_by_body_pitch_sign": {str(k): [list(p) for p in v]
                                                              for k, v in PL.START_POSES.items()}},
        "build_wall_s": round(wall, 3),
    }
    write_library(args.output, PL.one_plan_library(robot, [r.plan for r in good], meta), robot=robot)
    print(f"wrote {args.output}: {len(good)} plans for {robot.name} ({robot.hash()[:12]}...)")
    return 0 if not bad else 1
