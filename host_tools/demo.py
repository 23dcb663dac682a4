"""`tailright demo` (what `make demo` runs): the main job end to end on the embedded defaults.

First the planner's model is checked against MuJoCo and physics (a few seconds), then one of
the paper's scenarios is dropped in simulation: plan, upload over MAVLink FTP to the unchanged
daemon on emulated devices, arm, release, land; the summary goes to the terminal and the review
figures to runs/demo/review.
"""
from __future__ import annotations

import argparse
from typing import Any

from onboard.config import load_robot

SCENARIOS = ("sim-a", "sim-b", "a1-exp", "roll-50")


def _run(args: argparse.Namespace) -> int:
    from host_tools.model_check import run_checks
    from sim_harness.drop import demo

    report = run_checks(load_robot("a1_tail"))
    print(report.text())
    print()
    dropped = demo(args.out, scenario=args.scenario)
    return 0 if report.passed and dropped == 0 else 1


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser("demo", help="what `make demo` runs: model check, then a paper scenario dropped in simulation")
    p.add_argument("--scenario", choices=SCENARIOS, default="sim-b",
                   help="paper scenario (default sim-b: consecutive motion and landing, [40, 40, 30] deg, 1.85 m)")
    p.add_argument("-o", "--out", default="runs/demo", help="output directory (log, review figures)")
    p.set_defaults(func=_run)
    return p
