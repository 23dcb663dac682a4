"""`tailright library`: a grid of flight plans solved on the task engine, warm-started from neighbours.

    tailright library --robot a1_tail --roll -60:60:10 --pitch -45:45:7.5 --height 1.0,1.85
                      [--tail 2dof|3dof] [--jobs N | --cluster tcp://HOST:8786] [--max-iter N]
                      [--plan-cache DIR | --no-plan-cache] -o a1.tlib

Yaw is not a grid axis: every plan starts at heading 0 and ends level at its release heading,
and the daemon rotates the chosen plan about world z by the heading it measures at release
(onboard.plans.index). The grid is (height, pitch, roll).

Warm starts (a fixed tree). Per height, the point nearest level (pitch 0, roll 0) is the seed,
solved cold (the easiest problem). Every other point is warm-started from ONE fixed neighbour,
its parent (`parents`): the point one grid step nearer the seed along each axis on which it is
farthest from it (an edge neighbour where one axis dominates, the diagonal one where both do).
So the points fall into waves by grid distance from the seed (Chebyshev, in grid steps), and
each point of wave d starts from a point of wave d-1 (`Result.warm_start`: states, inputs,
multipliers and the barrier weight; measured 2-3x fewer iterations than a cold start one grid
step away). The source is a function of the grid alone, never of which solve finished first,
so the same grid gives the same plans on any cluster with any number of workers; a point whose
parent did not converge starts cold. Heights have different horizons (touch-down times) and so
cannot share warm starts: each height is its own tree. A warm start that has not converged
after WARM_MAX_ITER iterations is dropped for a cold start of the point (a neighbour's barrier
state sometimes stalls the polish where a cold start converges).

Cache and resume (host_tools.plan_cache). Every point's key hashes what determines its plan,
including its parent's key (the warm-start source); results are stored as they arrive, so a
build that is interrupted (Ctrl-C, a kill, a lost machine) resumes where it stopped, and a
rebuild with one more height solves only that height's points. The tasks form one graph on
the engine (a point depends on its parent's task unless the parent came from the cache); the
client writes the cache, the workers only solve.

A point that does not converge, ends with a violation above 1e-4, or that the .tlib checks
refuse is reported on stderr and left out; exit status 0 when every point made it, 1 when the
library was written without some, 2 when nothing converged (no file written), 130 when
interrupted (what was solved is in the cache).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from typing import Any, Callable, TextIO

from host_tools import ddp
from host_tools import plan as PL
from host_tools.cli import HEIGHT_RANGE_M, load_robot_or_say, max_iter_arg, writable_output
from host_tools.engine import Engine, EngineError, EngineSpec, Progress, add_engine_args
from host_tools.plan_cache import Entry, PlanCache, code_version, default_root, plan_key
from onboard.plans.records import LibraryError
from onboard.plans.tlib import write_library
from onboard.plans.validation import Limits, check_plan

VIOLATION_TOL = PL.VIOLATION_TOL
WARM_MAX_ITER = 150  # a warm start that needs more is worse than the point's own cold start
#: The start-pose search a plan goes through (host_tools.plan.better_start); part of every key.
START_SEARCH = {"beyond_deg": PL.START_SEARCH_DEG, "gain_deg": PL.START_GAIN_DEG,
                "pitch_yaw_deg_by_body_pitch_sign": {str(k): [list(p) for p in v] for k, v in PL.START_POSES.items()}}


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
class PlanJob:
    """What one plan is solved from; travels to a worker with its task."""

    robot: Any
    tail: str
    ypr: tuple[float, float, float]
    height: float
    name: str
    options: ddp.SolverOptions
    warm_from: str = "cold"  # the key of the plan whose zero-pose solution warm-starts this one

    def key(self) -> str:
        return plan_key(self.robot, self.tail, self.ypr, self.height, self.options, self.warm_from, START_SEARCH)


@dataclass(frozen=True)
class PointResult:
    point: GridPoint
    plan: Any  # the flown outcome's Plan (None after an error); in a library only when ok
    warm: ddp.WarmStart | None
    status: str
    ok: bool
    iterations: int
    solve_time_s: float
    reused: bool = False  # from the plan cache


@dataclass(frozen=True)
class Build:
    results: list[PointResult]  # grid order
    wall_s: float
    solved: int
    reused: int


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


def parse_heights(text: str) -> tuple[float, ...]:
    """--height: a list or range of drop heights, each within cli.HEIGHT_RANGE_M."""
    heights = parse_axis(text, "height")
    low, high = HEIGHT_RANGE_M
    if not all(low <= h <= high for h in heights):
        raise argparse.ArgumentTypeError(f"--height {text!r}: allowed {low:g}..{high:g} m")
    return heights


def grid(heights: tuple[float, ...], pitches: tuple[float, ...], rolls: tuple[float, ...]) -> list[GridPoint]:
    return [GridPoint(h, p, r, (i, j, k)) for i, h in enumerate(heights) for j, p in enumerate(pitches)
            for k, r in enumerate(rolls)]


def seeds(points: list[GridPoint]) -> list[GridPoint]:
    """Per height, the point nearest level: the easiest problem, solved cold."""
    out = []
    for h in sorted({p.height for p in points}):
        out.append(min((p for p in points if p.height == h), key=lambda p: (math.hypot(p.pitch, p.roll), p.index)))
    return out


def _toward(offset: int, wave: int) -> int:
    """One step nearer the seed on an axis where the point is `wave` steps from it."""
    return offset - (1 if offset > 0 else -1) if abs(offset) == wave else offset


def parents(points: list[GridPoint]) -> dict[tuple[int, int, int], GridPoint | None]:
    """Every point's warm-start source (module docstring): None for the seeds."""
    by_index = {p.index: p for p in points}
    seed_of = {s.index[0]: s for s in seeds(points)}
    out: dict[tuple[int, int, int], GridPoint | None] = {}
    for p in points:
        i, j, k = p.index
        s = seed_of[i]
        dj, dk = j - s.index[1], k - s.index[2]
        wave = max(abs(dj), abs(dk))
        out[p.index] = None if wave == 0 else by_index[(i, s.index[1] + _toward(dj, wave),
                                                       s.index[2] + _toward(dk, wave))]
    return out


def wave(point: GridPoint, parent_of: dict[tuple[int, int, int], GridPoint | None]) -> int:
    """Grid steps from the seed along the parent chain."""
    n, p = 0, parent_of[point.index]
    while p is not None:
        n, p = n + 1, parent_of[p.index]
    return n


# ---------------------------------------------------------------------------- worker side
# Per worker process: the robot's models, so the CasADi graphs are built once per process and
# robot, not once per plan. The robot itself travels with every job (the parent's RobotConfig,
# not its name: every plan is made for exactly the parameters whose hash the library records).
_MODELS: dict[str, PL.Models] = {}


def _models(robot: Any) -> PL.Models:
    if robot.hash() not in _MODELS:
        _MODELS[robot.hash()] = PL.Models(robot)
    return _MODELS[robot.hash()]


def restart_barrier(warm: ddp.WarmStart, options: ddp.SolverOptions) -> ddp.WarmStart:
    """A neighbour's solution as the start, the relaxed barrier restarted at its first weight.

    Resumed at the neighbour's last weight (1e-7 and below) the barrier is stiff for a problem
    that differs from the one it converged on. Measured on six neighbour pairs of the 3-DoF grid
    (iterations): resumed 550 in total (one solve 394), restarted 207, cold 309."""
    if warm.barrier_weight is None:
        return warm
    return replace(warm, barrier_weight=options.barrier_weight0)


def _attempt(job: PlanJob, warm: ddp.WarmStart | None, options: ddp.SolverOptions) -> tuple[Any, bool, str]:
    out = PL.solve_plan(job.robot, job.ypr, job.height, job.tail, models=_models(job.robot), options=options,
                        warm=warm, name=job.name)
    res = out.result
    status = res.status if res.max_violation <= VIOLATION_TOL else f"{res.status}, violation {res.max_violation:.3g}"
    return out, PL.usable(out), status


def solve_point(job: PlanJob, parent: Entry | None = None) -> Entry:
    """Solve one plan (on a worker, or in-process for `tailright drop`).

    parent: the warm-start source's outcome (its `warm` is used when it converged). A warm start
    gets at most WARM_MAX_ITER iterations; if it does not converge the point is solved again
    from its own screened guess (a neighbour's barrier state can stall the polish: seen on
    2-DoF plans at 1 m, where the cold solve converged). A point whose zero-pose plan ends far
    from level, or did not converge, also tries other tail start poses (plan.better_start);
    neighbours are warm-started from the zero-pose solution only, which is the problem their
    own zero-pose solves share."""
    t0 = time.perf_counter()
    options, warm = job.options, parent.warm if parent is not None else None
    iterations = 0
    try:
        if warm is not None:
            capped = replace(options, max_iter=min(options.max_iter, WARM_MAX_ITER))
            zero, ok, status = _attempt(job, restart_barrier(warm, options), capped)
            iterations = zero.result.iterations
        if warm is None or not ok:
            zero, ok, status = _attempt(job, None, options)
            iterations += zero.result.iterations
            status += "" if warm is None else " (after a warm start that did not converge)"
        out = PL.better_start(job.robot, job.ypr, job.height, job.tail, zero, models=_models(job.robot),
                              options=options, name=job.name)
    except (ValueError, RuntimeError, ArithmeticError) as exc:
        return Entry(None, None, f"error: {exc}", False, iterations, time.perf_counter() - t0)
    if out is not zero:
        status = f"tail starts at pitch {math.degrees(out.plan.xs[0, 7]):+.0f} deg; zero pose: {status}"
    plan_ok = PL.usable(out)
    if plan_ok:
        try:
            check_plan(out.plan, Limits.from_robot(job.robot), where=job.name)
        except LibraryError as exc:
            plan_ok, status = False, f"refused by the .tlib checks: {exc}"
    return Entry(out.plan, zero.result.warm_start() if ok else None, status, plan_ok, iterations,
                 time.perf_counter() - t0, datetime.now(timezone.utc).isoformat(timespec="seconds"))


def cached_solve(job: PlanJob, cache: PlanCache | None) -> tuple[Entry, bool]:
    """(entry, reused): one cold plan in this process, through the cache (`tailright drop`)."""
    key = job.key()
    hit = cache.get(key) if cache is not None else None
    if hit is not None:
        return _renamed(hit, job.name), True
    entry = solve_point(job)
    if cache is not None:
        cache.put(key, entry)
    return entry, False


def _renamed(entry: Entry, name: str) -> Entry:
    """A cached entry under the name this job gives its plan (names are not in the key)."""
    if entry.plan is None or entry.plan.name == name:
        return entry
    return replace(entry, plan=replace(entry.plan, name=name))


# ---------------------------------------------------------------------------- scheduling
def _result(p: GridPoint, e: Entry, reused: bool = False) -> PointResult:
    return PointResult(p, e.plan, e.warm, e.status, e.ok, e.iterations, e.solve_time_s, reused)


def _jobs(points: list[GridPoint], robot: Any, tail: str, options: ddp.SolverOptions,
          parent_of: dict[tuple[int, int, int], GridPoint | None]) -> dict[tuple[int, int, int], PlanJob]:
    """Every point's job, parents before children (a child's key holds its parent's)."""
    jobs: dict[tuple[int, int, int], PlanJob] = {}
    for p in sorted(points, key=lambda p: (p.index[0], wave(p, parent_of), p.index)):
        par = parent_of[p.index]
        jobs[p.index] = PlanJob(robot, tail, p.ypr, p.height, p.name, options,
                                jobs[par.index].key() if par is not None else "cold")
    return jobs


def build_library(robot: Any, heights: tuple[float, ...], pitches: tuple[float, ...], rolls: tuple[float, ...],
                  tail: str = "2dof", jobs: int = 1, max_iter: int | None = None, progress: TextIO | None = None,
                  *, cluster: str | None = None, cache: PlanCache | None = None,
                  on_result: Callable[[PointResult], None] = lambda r: None) -> Build:
    """Solve the grid on the engine (a LocalCluster of `jobs` workers, or `cluster`), taking
    what the cache holds and storing each new result as it arrives."""
    t0 = time.perf_counter()
    points = grid(heights, pitches, rolls)
    parent_of = parents(points)
    options = PL.solver_options(False, max_iter)
    plan_jobs = _jobs(points, robot, tail, options, parent_of)
    by_index = {p.index: p for p in points}
    done: dict[tuple[int, int, int], PointResult] = {}
    for idx, job in plan_jobs.items():
        hit = cache.get(job.key()) if cache is not None else None
        if hit is not None:
            done[idx] = _result(by_index[idx], _renamed(hit, job.name), reused=True)
    todo = [idx for idx in plan_jobs if idx not in done]
    if todo:
        bar = Progress(len(todo), progress) if progress is not None else None
        spec = EngineSpec(jobs=min(EngineSpec(jobs=jobs).workers(), len(todo)), cluster=cluster)
        with Engine(spec, version_of=code_version) as eng:
            run_id = os.urandom(4).hex()
            futures: dict[tuple[int, int, int], Any] = {}
            for idx in todo:   # parents first: a child's argument is its parent's future or entry
                par = parent_of[idx]
                arg = None if par is None else (futures[par.index] if par.index in futures
                                                else _warm_only(done[par.index]))
                futures[idx] = eng.submit(solve_point, plan_jobs[idx], arg, key=f"plan-{plan_jobs[idx].key()}-{run_id}")
            where = {fut.key: idx for idx, fut in futures.items()}
            for fut, entry in eng.as_completed(futures.values()):
                idx = where[fut.key]
                if cache is not None:
                    cache.put(plan_jobs[idx].key(), entry)
                done[idx] = _result(by_index[idx], entry)
                on_result(done[idx])
                if bar:
                    bar.update(entry.ok)
        if bar:
            bar.close()
    results = [done[p.index] for p in points]
    return Build(results, time.perf_counter() - t0, len(todo), len(points) - len(todo))


def _warm_only(r: PointResult) -> Entry:
    """What a child's task needs of a parent that came from the cache: its warm start."""
    return Entry(None, r.warm, r.status, r.ok, r.iterations, r.solve_time_s)


# ---------------------------------------------------------------------------- CLI
def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register `tailright library`."""
    p = subparsers.add_parser("library", help="solve a grid of flight plans into a plan library (.tlib)")
    p.add_argument("--robot", default="a1_tail", help="robot name or YAML path (default a1_tail)")
    p.add_argument("--roll", type=lambda s: parse_axis(s, "roll"), required=True, help="deg: start:stop:step or list")
    p.add_argument("--pitch", type=lambda s: parse_axis(s, "pitch"), required=True, help="deg: start:stop:step or list")
    p.add_argument("--height", type=parse_heights, default=(1.85,), help="m, list (default 1.85)")
    p.add_argument("--tail", choices=("2dof", "3dof"), default="3dof",
                   help="plan model (default 3dof: the plans choose the length; on the sweep of issue 6 "
                        "they land level more often than 2-DoF plans on a fixed retraction schedule)")
    add_engine_args(p, os.cpu_count() or 1, "plans solved at once")
    p.add_argument("--max-iter", type=max_iter_arg, default=None, help="solver iteration cap per plan")
    p.add_argument("--plan-cache", default=None, help=f"plan cache directory (default {default_root()})")
    p.add_argument("--no-plan-cache", action="store_true", help="solve every point (and store nothing)")
    p.add_argument("-o", "--output", type=writable_output, required=True, help="library file to write")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    robot = load_robot_or_say(args.robot, "library")
    if robot is None:
        return 2
    if args.jobs < 1:
        print(f"tailright library: --jobs {args.jobs} must be >= 1", file=sys.stderr)
        return 2
    cache = None if args.no_plan_cache else PlanCache(args.plan_cache or default_root())
    stored = []
    try:
        build = build_library(robot, args.height, args.pitch, args.roll, args.tail, args.jobs, args.max_iter,
                              progress=sys.stderr, cluster=args.cluster, cache=cache, on_result=stored.append)
    except KeyboardInterrupt:
        where = (f"stored in {cache.root}; run the same command again to resume" if cache
                 else "not stored (--no-plan-cache)")
        print(f"\ntailright library: interrupted; {len(stored)} plans solved in this run, {where}", file=sys.stderr)
        return 130
    except EngineError as exc:
        print(f"tailright library: {exc}", file=sys.stderr)
        return 2
    return _write(args, robot, build, cache)


def _write(args: argparse.Namespace, robot: Any, build: Build, cache: PlanCache | None) -> int:
    results, wall = build.results, build.wall_s
    good = [r for r in results if r.ok]
    bad = [r for r in results if not r.ok]
    for r in bad:
        print(f"left out {r.point.name}: {r.status} ({r.iterations} iterations)", file=sys.stderr)
    where = f"the plan cache {cache.root}" if cache else "no plan cache"
    print(f"{len(good)}/{len(results)} plans converged in {wall:.1f} s wall: {build.solved} solved, "
          f"{build.reused} reused from {where}"
          + (f" ({wall / build.solved:.2f} s per solved plan with {args.cluster or f'{args.jobs} jobs'})"
             if build.solved else ""))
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
                         "pitch_yaw_deg_by_body_pitch_sign": START_SEARCH["pitch_yaw_deg_by_body_pitch_sign"]},
        "build_wall_s": round(wall, 3), "solved": build.solved, "reused": build.reused,
    }
    write_library(args.output, PL.one_plan_library(robot, [r.plan for r in good], meta), robot=robot)
    print(f"wrote {args.output}: {len(good)} plans for {robot.name} ({robot.hash()[:12]}...)")
    return 0 if not bad else 1
