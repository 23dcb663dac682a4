"""The task engine: library build and sweep throughput on the LocalCluster, side by side with the
process pool the commands used before it, and the scheduler's own cost per task.

Grid (small, so `make bench` stays minutes): 3-DoF plans at 1.0 m, pitch 0/10, roll -30/0/30
(6 plans), then the same with 1.2 m added (6 more); the sweep flies 8 drops (roll +-30, pitch
0/10, 1.0 m, 2 seeds) from that library. Both runners get 2 workers and the same drop function
(host_tools.sweep._one); each is run twice, alternating, and its faster run counts (the machine
is shared: the other run absorbs a burst of someone else's load). The LocalCluster's workers are
spawned and import the drop's modules (seconds), the pool's are forked from a parent that has
them: the steady figure, from the first round of drops on, leaves that start-up out.
"""
from __future__ import annotations

import io
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from host_tools.bench import Figure
from host_tools.engine import Engine, EngineSpec
from host_tools.library_build import build_library
from host_tools.plan import one_plan_library
from host_tools.plan_cache import PlanCache
from onboard.config import load_robot
from onboard.plans.tlib import write_library

JOBS = 2
GRID = ((1.0,), (0.0, 10.0), (-30.0, 0.0, 30.0))
ADDED_HEIGHT = 1.2


def _noop(i: int) -> int:
    return i


class _Stamps(io.StringIO):
    """A progress stream that notes when each drop finished (one bar update, one write)."""

    def __init__(self) -> None:
        super().__init__()
        self.times: list[float] = []

    def write(self, text: str) -> int:
        if "drops" in text:
            self.times.append(time.perf_counter())
        return len(text)


def _steady(times: list[float]) -> float:
    """Seconds per drop once every worker is up: from the first round's end to the last drop."""
    return (times[-1] - times[JOBS - 1]) / (len(times) - JOBS)


def _pool_sweep(spec, library: Path, out: Path) -> tuple[float, float]:
    """(wall s, steady s per drop) on a ProcessPoolExecutor, as `run_sweep` ran before the engine."""
    from host_tools.sweep import _one

    t0 = time.perf_counter()
    scenarios, done = spec.scenarios(), []
    with ProcessPoolExecutor(max_workers=min(JOBS, len(scenarios))) as pool:
        futures = [pool.submit(_one, sc, str(library), str(out)) for sc in scenarios]
        for fut in as_completed(futures):
            fut.result()
            done.append(time.perf_counter())
    return time.perf_counter() - t0, _steady(done)


def _engine_sweep(spec, library: Path, out: Path) -> tuple[float, float]:
    from host_tools.sweep import run_sweep

    stamps = _Stamps()
    return run_sweep(spec, library, out, jobs=JOBS, progress=stamps).wall_s, _steady(stamps.times)


def library_figures(tmp: Path) -> tuple[list[Figure], Path]:
    robot = load_robot("a1_tail")
    cache = PlanCache(tmp / "cache")
    first = build_library(robot, *GRID, "3dof", jobs=JOBS, cache=cache)
    solve_s = sum(r.solve_time_s for r in first.results)
    grown = build_library(robot, GRID[0] + (ADDED_HEIGHT,), *GRID[1:], "3dof", jobs=JOBS, cache=cache)
    again = build_library(robot, GRID[0] + (ADDED_HEIGHT,), *GRID[1:], "3dof", jobs=JOBS, cache=cache)
    lib = tmp / "bench.tlib"
    write_library(lib, one_plan_library(robot, [r.plan for r in grown.results if r.ok], {}), robot=robot)
    n = len(first.results)
    grid = "3dof 1.0 m x pitch 0,10 x roll -30,0,30"
    return [
        Figure("library build: plans per minute (LocalCluster)", 60 * n / first.wall_s, "/min",
               f"solve time alone, {JOBS} workers", 60 * n / (solve_s / JOBS),
               f"{grid}: {n} plans in {first.wall_s:.1f} s wall incl. cluster start"),
        Figure(f"library rebuild with {ADDED_HEIGHT} m added", grown.wall_s, "s", "the first build (as many solves)",
               first.wall_s, f"{grown.solved} solved, {grown.reused} reused from the plan cache; "
               f"{ADDED_HEIGHT} m plans have a longer horizon (more nodes) than 1.0 m ones"),
        Figure("library rebuild, nothing new", again.wall_s, "s", "the first build", first.wall_s,
               f"{again.solved} solved, {again.reused} reused: no cluster started"),
    ], lib


def sweep_figures(tmp: Path, library: Path) -> list[Figure]:
    from host_tools.sweep import SweepSpec

    spec = SweepSpec(rolls=(-30.0, 30.0), pitches=(0.0, 10.0), heights=(1.0,), seeds=2, seed=1)
    n = len(spec.scenarios())
    pool_runs, eng_runs = [], []
    for k in range(2):
        pool_runs.append(_pool_sweep(spec, library, tmp / f"pool{k}"))
        eng_runs.append(_engine_sweep(spec, library, tmp / f"engine{k}"))
        print(f"# sweep {n} drops: process pool {pool_runs[-1][0]:.1f} s, LocalCluster {eng_runs[-1][0]:.1f} s",
              file=sys.stderr)
    pool, eng = [w for w, _ in pool_runs], [w for w, _ in eng_runs]
    pool_steady, eng_steady = min(s for _, s in pool_runs), min(s for _, s in eng_runs)
    with Engine(EngineSpec(jobs=JOBS)) as e:
        list(e.as_completed([e.submit(_noop, -1, key="warm-up")]))
        t0 = time.perf_counter()
        list(e.as_completed([e.submit(_noop, i, key=f"noop-{i}") for i in range(400)]))
        per_task = (time.perf_counter() - t0) / 400
        rtt = []
        for i in range(30):
            t = time.perf_counter()
            e.submit(_noop, i, key=f"rtt-{i}").result()
            rtt.append(time.perf_counter() - t)
    return [
        Figure(f"sweep: drops per minute (LocalCluster, {JOBS} workers)", 60 * n / min(eng), "/min",
               "process pool (before the engine)", 60 * n / min(pool),
               f"{n} drops, best of 2 each, alternating; walls {', '.join(f'{x:.1f}' for x in eng)} s vs "
               f"{', '.join(f'{x:.1f}' for x in pool)} s"),
        Figure("sweep: drops per minute once workers are up", 60 / eng_steady, "/min",
               "process pool, the same", 60 / pool_steady,
               "after the first round of drops (so without worker start-up: spawn + imports vs fork)"),
        Figure("scheduler overhead per task (400 no-op tasks)", per_task * 1e3, "ms", "one sweep drop (wall/worker)",
               1e3 * min(eng) * JOBS / n, f"{JOBS} workers; one task's round trip alone "
               f"{1e3 * statistics.median(rtt):.1f} ms (median of 30)"),
    ]


def run() -> list[Figure]:
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        figures, lib = library_figures(tmp)
        return figures + sweep_figures(tmp, lib)


if __name__ == "__main__":
    from host_tools.bench import format_row

    for f in run():
        print(format_row(f))
