"""Plan library: time to load and validate a 100-plan file, and to choose a plan at release.

Both run on the robot: the load at daemon start (and on every upload), the choice inside the
control tick that detects release, so it is measured against the 2 ms control period.
"""
from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from host_tools.bench import Figure
from onboard.common import so3
from onboard.plans.index import PlanIndex
from onboard.plans.records import TAIL_DIMS, Library, Plan
from onboard.plans.tlib import load_library, write_library
from onboard.plans.validation import Limits

LIMITS = Limits(torque_limit=(9.0, 9.0), length_range=(0.12, 0.49), retract_speed=2.0)


def _plan(i: int, pitch: float, roll: float, n: int, rng: np.random.Generator) -> Plan:
    dims = TAIL_DIMS["2dof"]
    q0 = so3.quat_normalize(so3.quat_from_ypr(0.0, pitch, roll))
    xs = rng.normal(0.0, 0.1, (n + 1, dims.nx))
    xs[:, 3:7] = q0
    return Plan(name=f"g{i:03d}", tail="2dof", init_quat=q0, height=1.85, t=np.linspace(0.0, 0.4, n + 1),
                xs=xs, us=rng.uniform(-9.0, 9.0, (n, dims.nu)), K=rng.normal(0.0, 30.0, (n, dims.nu, dims.ndx)),
                length=np.full(n + 1, 0.49), retract_start=0.3, touchdown_time=0.61,
                figures={"cost": 1.0, "iterations": 40.0})


def grid_library(n_plans: int = 100, n: int = 200, seed: int = 0) -> Library:
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n_plans)))
    angles = np.linspace(-1.2, 1.2, side)
    plans = tuple(_plan(i, angles[i // side], angles[i % side], n, rng) for i in range(n_plans))
    return Library(plans=plans, robot_name="a1_tail", robot_hash="0" * 64, created_utc="2026-01-01T00:00:00+00:00",
                   tool_version="bench", meta={})


def _median_time(fn, repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def run() -> list[Figure]:
    library = grid_library()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.tlib"
        write_library(path, library, limits=LIMITS)
        size_mb = path.stat().st_size / 1e6
        load_s = _median_time(lambda: load_library(path, limits=LIMITS), 7)
    index = PlanIndex.from_library(library)
    q = so3.quat_from_ypr(0.7, 0.33, -0.41)
    select_s = _median_time(lambda: index.select(q, height=1.8), 2000)
    return [
        Figure("tlib load+validate 100x2dof N=200", load_s * 1e3, "ms", "daemon start budget", 1000.0,
               f"{size_mb:.1f} MB file, this host; a Pi 3B+ is several times slower"),
        Figure("select_plan 100 plans (PlanIndex)", select_s * 1e6, "us", "control period", 2000.0,
               "median of 2000 calls, this host"),
    ]
