"""`make bench`: every speed and memory figure beside its anchor, measured side by side in one run.

Each area contributes a module in host_tools/benchmarks with `run() -> list[Figure]`. A figure is
printed with its anchor (the other solver, the budget, the paper's number) and the ratio, so a
regression is visible at a glance. Benchmarks measure; tests never assert wall-clock times.
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from typing import Callable

MODULES: tuple[str, ...] = (
    "host_tools.benchmarks.model",
    "host_tools.benchmarks.ddp",
    "host_tools.benchmarks.solvers",
    "host_tools.benchmarks.can_codecs",
    "host_tools.benchmarks.a1_legs",
    "host_tools.benchmarks.plan_library",
    "host_tools.benchmarks.engine",
    "host_tools.benchmarks.onboard_core",
    "host_tools.benchmarks.daemon_tick",
    "host_tools.benchmarks.upload",
    "host_tools.benchmarks.realtime",
)


@dataclass(frozen=True)
class Figure:
    name: str
    value: float
    unit: str
    anchor_name: str
    anchor_value: float
    note: str = ""

    @property
    def ratio(self) -> float:
        if self.anchor_value == 0 or not math.isfinite(self.anchor_value):
            return math.nan
        return self.value / self.anchor_value


def per_call_us(fn: Callable[[], object], calls: int = 20000) -> tuple[float, float]:
    """Median and p99 (us) of individually timed calls, after a warm-up (includes ~0.1 us of
    timer overhead): the tail matters for a control tick, so no averaging over a batch."""
    clock = time.perf_counter_ns
    for _ in range(500):
        fn()
    times = [0] * calls
    for i in range(calls):
        t0 = clock()
        fn()
        times[i] = clock() - t0
    times.sort()
    return times[calls // 2] * 1e-3, times[min(calls - 1, int(0.99 * calls))] * 1e-3


def format_row(f: Figure) -> str:
    return (f"{f.name:<48} {f.value:>12.4g} {f.unit:<6} | {f.anchor_name:<28} "
            f"{f.anchor_value:>12.4g} | x{f.ratio:>8.3f}  {f.note}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench", description=__doc__.splitlines()[0])
    parser.add_argument("--only", action="append", default=[], help="module suffix to run (repeatable)")
    parser.add_argument("--json", action="store_true", help="print figures as JSON")
    args = parser.parse_args(argv)
    figures: list[Figure] = []
    for name in MODULES:
        if args.only and not any(name.endswith(o) for o in args.only):
            continue
        print(f"# {name}", file=sys.stderr, flush=True)
        figures.extend(importlib.import_module(name).run())
    if args.json:
        print(json.dumps([asdict(f) | {"ratio": f.ratio} for f in figures], indent=2))
    else:
        print(f"{'figure':<48} {'value':>12} {'unit':<6} | {'anchor':<28} {'anchor':>12} | ratio")
        for f in figures:
            print(format_row(f))
    return 0


if __name__ == "__main__":
    sys.exit(main())
