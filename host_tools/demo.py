"""`tailright demo`: the most complete end-to-end job that works, on the embedded defaults.

Today that is the model check (the planner's tSRBD against MuJoCo and physics) followed by a
short MuJoCo free fall of the tailed A1; it becomes the simulated drop once that lands.
"""
from __future__ import annotations

import argparse
from typing import Any

from onboard.config import load_robot


def _run(args: argparse.Namespace) -> int:
    from host_tools.model_check import run_checks
    from sim_harness.mjsim import freefall_summary

    robot = load_robot(args.robot)
    report = run_checks(robot)
    print(report.text())
    print()
    print(freefall_summary(robot, seconds=0.6, height=1.0).format())
    return 0 if report.passed else 1


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser("demo", help="what `make demo` runs: model check and a MuJoCo free fall")
    p.add_argument("--robot", default="a1_tail", help="robot name in firmware_cfg/robots (default a1_tail)")
    p.set_defaults(func=_run)
    return p
