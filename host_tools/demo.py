"""`tailright demo` (what `make demo` runs): the main job end to end on the embedded defaults.

First the planner's model is checked against MuJoCo and physics (a few seconds), then one of
the paper's scenarios is dropped in simulation: plan, upload over MAVLink FTP to the unchanged
daemon on emulated devices, arm, release, land; the summary goes to the terminal and the review
figures to runs/demo/review.
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

from host_tools.model_check import run_checks
from host_tools.review import review
from onboard.config import load_robot

SCENARIOS = ("sim-a", "sim-b", "a1-exp", "roll-50")


def drop_and_review(out_dir: str | Path = "runs/demo", scenario: str = "a1-exp",
                    plan_cache: str | Path | None = None) -> int:
    """One paper scenario end to end, the summary on the terminal, the review figures in
    OUT/review. Returns 0 when the drop met the targets."""
    # Not at the top: `tailright` imports every subcommand module to build its parser, and the
    # drop brings MuJoCo.
    from host_tools.drop import PAPER_SCENARIOS, meets_targets, run_drop

    sc = PAPER_SCENARIOS[scenario]
    cache = Path(plan_cache) if plan_cache is not None else Path(tempfile.gettempdir()) / "tailright-plans"
    result = run_drop(sc, out_dir, plan_cache=cache)
    print(result.summary.format())
    if result.log_path is not None:
        rev = review([result.log_path], Path(out_dir) / "review")
        for p in rev["figures"]:
            print(f"wrote {p}")
    return 0 if meets_targets(result.summary) else 1


def _run(args: argparse.Namespace) -> int:
    report = run_checks(load_robot("a1_tail"))
    print(report.text())
    print()
    dropped = drop_and_review(args.out, scenario=args.scenario)
    return 0 if report.passed and dropped == 0 else 1


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser("demo", help="what `make demo` runs: model check, then a paper scenario dropped in simulation")
    p.add_argument("--scenario", choices=SCENARIOS, default="sim-b",
                   help="paper scenario (default sim-b: consecutive motion and landing, [40, 40, 30] deg, 1.85 m)")
    p.add_argument("-o", "--out", default="runs/demo", help="output directory (log, review figures)")
    p.set_defaults(func=_run)
    return p
