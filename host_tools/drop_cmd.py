"""`tailright drop` and `tailright sweep`: the simulated drop of the robot, one or a grid.

    tailright drop --robot a1_tail --init-ypr 0,30,30 --height 1.0 [--library a1.tlib]
                   [--tail 2dof|3dof] [--tail-mass-scale 1.4] [--inertia-scale 1.0]
                   [--realtime] [--seed N] [--json] [-o runs/NAME]
    tailright drop --scenario a1-exp          (one of the paper's cases: sim-a sim-b a1-exp roll-50)
    tailright sweep --library a1.tlib [--roll -60:60:30] [--pitch -45:45:45] [--height 1.0,1.85]
                    [--seeds 1] [--jobs N | --cluster tcp://HOST:8786] [--json] [-o runs/sweep]

The drop plans (or uses the library), uploads the library to the emulated robot over its
MAVLink link as `tailright upload` does, lets the daemon arm, fall, fly, land and stand, and
prints the summary (host_tools.drop.DropSummary); the MCAP log is OUT/flight.mcap with the
ground truth beside it for `tailright review`. Exit status: 0 when the drop met the targets
(tilt and |yaw error| <= 5 deg at touch-down, detected within 5 ms, standing 1 s later, no
false events), 1 when it ran but missed one, 2 on bad arguments.

The drop (host_tools.drop, on sim_harness's MuJoCo plant) is imported only when a command runs:
`tailright` imports this module to build its parser, and MuJoCo need not load for that.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Any

from host_tools.cli import bounded, height_arg
from host_tools.engine import EngineError, add_engine_args
from host_tools.library_build import parse_axis, parse_heights
from host_tools.plan_cache import default_root
from host_tools.plan import parse_ypr
from onboard.config import ConfigError


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (v > 0 and v < 100):
        raise argparse.ArgumentTypeError(f"{text!r}: need a number > 0")
    return v


def _scenario(args: argparse.Namespace) -> Any:
    # MuJoCo only when the command runs (module docstring)
    from host_tools.drop import PAPER_SCENARIOS, Scenario, SensorModel

    if args.scenario:
        base = PAPER_SCENARIOS[args.scenario]
    else:
        base = Scenario(name="drop", robot=args.robot, init_ypr_deg=args.init_ypr, height=args.height)
    changes: dict[str, Any] = {"seed": args.seed, "tail": args.tail}
    for key in ("tail_mass_scale", "inertia_scale"):
        if getattr(args, key) is not None:
            changes[key] = getattr(args, key)
    if args.latency_samples is not None:
        changes["sensor"] = SensorModel(latency_samples=args.latency_samples)
    return dataclasses.replace(base, **changes)


def _out_dir(args: argparse.Namespace, sc: Any) -> Path:
    if args.output:
        return Path(args.output)
    y, p, r = (f"{v:+g}" for v in sc.init_ypr_deg)
    return Path("runs") / f"{sc.name}-{sc.robot}-y{y}_p{p}_r{r}_h{sc.height:g}"


def run_drop_cmd(args: argparse.Namespace) -> int:
    # MuJoCo only when the command runs (module docstring)
    from host_tools.drop import run_drop, target_misses

    try:
        sc = _scenario(args)
        sc.robot_config()
    except (ConfigError, ValueError) as exc:
        print(f"tailright drop: {exc}", file=sys.stderr)
        return 2
    if args.library is not None and not Path(args.library).is_file():
        print(f"tailright drop: --library {args.library}: no such file", file=sys.stderr)
        return 2
    out = _out_dir(args, sc)
    cache = None if args.no_plan_cache else Path(args.plan_cache or default_root())
    upload = "copy" if args.no_upload else "link"
    try:
        if args.realtime:
            # MuJoCo only when the command runs (module docstring)
            from host_tools.drop_realtime import run_drop_realtime
            result = run_drop_realtime(sc, out, library=args.library, plan_cache=cache)
        else:
            result = run_drop(sc, out, library=args.library, plan_cache=cache, upload=upload)
    except Exception as exc:  # noqa: BLE001 - the engineer gets the reason, not a traceback
        if os.environ.get("TAILRIGHT_DEBUG"):
            raise
        print(f"tailright drop: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    s = result.summary
    misses = target_misses(s)
    if args.json:
        d = s.as_dict()
        d["targets_missed"] = misses
        print(json.dumps(d, allow_nan=False))
    else:
        print(s.format())
        print("  targets      " + ("all met" if not misses else "MISSED: " + "; ".join(misses)))
    return 0 if not misses else 1


def _span(text: str | None, flag: str, default: tuple[float, float]) -> tuple[float, float]:
    """A random sweep's range: LOW:HIGH (or one value)."""
    if text is None:
        return default
    values = parse_axis(text.replace(":", ",") if text.count(":") == 1 else text, flag)
    return min(values), max(values)


def run_sweep_cmd(args: argparse.Namespace) -> int:
    # MuJoCo only when the command runs (module docstring)
    from host_tools.sweep import SweepSpec, format_report, run_sweep

    try:
        if args.random is not None:
            spec = SweepSpec(robot=args.robot, seed=args.seed, tail=args.tail, random_drops=args.random,
                             roll_range=_span(args.roll, "roll", (-60.0, 60.0)),
                             pitch_range=_span(args.pitch, "pitch", (-45.0, 45.0)),
                             height_range=_span(args.height, "height", (1.0, 1.85)))
        else:
            spec = SweepSpec(robot=args.robot, rolls=parse_axis(args.roll or "-60:60:30", "roll"),
                             pitches=parse_axis(args.pitch or "-45:45:45", "pitch"),
                             heights=parse_heights(args.height or "1.0,1.85"),
                             seeds=args.seeds, seed=args.seed, tail=args.tail)
    except (argparse.ArgumentTypeError, ValueError, ConfigError) as exc:
        print(f"tailright sweep: {exc}", file=sys.stderr)
        return 2
    if not Path(args.library).is_file():
        print(f"tailright sweep: --library {args.library}: no such file (build one with `tailright library`)",
              file=sys.stderr)
        return 2
    from host_tools.sweep_report import read_table, stats, write_outputs, write_table

    out = Path(args.output or "runs/sweep")
    if args.jobs is not None and args.jobs < 1:
        print(f"tailright sweep: --jobs {args.jobs} must be >= 1", file=sys.stderr)
        return 2
    try:
        report = run_sweep(spec, Path(args.library), out, jobs=args.jobs, cluster=args.cluster,
                           progress=None if args.json else sys.stderr)
    except EngineError as exc:
        print(f"tailright sweep: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ntailright sweep: interrupted; the drops that finished are in {out}/", file=sys.stderr)
        return 130
    result = report.as_dict()
    table = write_table(result["rows"], out)
    lines = read_table(table)
    page = write_outputs(lines, out, f"sweep {out}", [" ".join(["tailright", *sys.argv[1:]])])
    if args.json:
        print(json.dumps({**result, "statistics": stats(lines).as_dict(), "table_file": str(table), "page": str(page)},
                         allow_nan=False))
    else:
        print(format_report(report))
        print("  " + "\n  ".join(stats(lines).lines()))
        print(f"  every drop: {table}; figures and page: {page} (`tailright review {out}` rebuilds them)")
    return 0 if report.success_rate >= args.target else 1


def add_parser(subparsers: Any) -> None:
    """Register `tailright drop` and `tailright sweep`."""
    d = subparsers.add_parser("drop", help="simulated drop of the robot: plan, upload, arm, fall, land, summary",
                              description=__doc__.splitlines()[0])
    d.add_argument("--robot", default="a1_tail", help="robot name or YAML (a1_tail, test_platform)")
    d.add_argument("--scenario", choices=("sim-a", "sim-b", "a1-exp", "roll-50"), default=None,
                   help="one of the paper's cases (robot, attitude, height, 1.4x tail mass)")
    d.add_argument("--init-ypr", type=parse_ypr, default=(0.0, 30.0, 30.0), metavar="Y,P,R",
                   help="attitude in the rig, [yaw, pitch, roll] in degrees (default 0,30,30)")
    d.add_argument("--height", type=height_arg, default=1.0, help="body CoM height at release, m (default 1.0)")
    d.add_argument("--library", default=None, help="fly from this .tlib instead of planning the case")
    d.add_argument("--tail", choices=("2dof", "3dof"), default="3dof", help="plan model (default 3dof)")
    d.add_argument("--tail-mass-scale", type=_positive, default=None, help="simulated tail mass / planned")
    d.add_argument("--inertia-scale", type=_positive, default=None, help="simulated body inertia / planned")
    d.add_argument("--latency-samples", type=int, default=None, help="IMU latency in samples (default 0)")
    d.add_argument("--seed", type=int, default=0, help="noise seed (same seed: byte-identical log)")
    d.add_argument("--realtime", action="store_true",
                   help="daemon as its own process (python -m onboard) on ptys, in real time")
    d.add_argument("--no-upload", action="store_true", help="copy the library instead of the MAVLink upload")
    d.add_argument("--plan-cache", default=None, help=f"plan cache directory (default {default_root()})")
    d.add_argument("--no-plan-cache", action="store_true", help="always solve the plan")
    d.add_argument("--json", action="store_true", help="print one JSON object")
    d.add_argument("-o", "--output", default=None, help="run directory (default runs/<case>)")
    d.set_defaults(func=run_drop_cmd)

    s = subparsers.add_parser("sweep", help="grid of simulated drops with model errors and sensor noise",
                              description="success rate of simulated drops over initial attitudes")
    s.add_argument("--robot", default="a1_tail")
    s.add_argument("--library", required=True, help="the .tlib the robot flies (tailright library)")
    s.add_argument("--roll", default=None, help="roll axis, deg: a:b:step or v1,v2 (default -60:60:30); "
                   "with --random the range LOW:HIGH (default -60:60)")
    s.add_argument("--pitch", default=None, help="pitch axis, deg (default -45:45:45; with --random -45:45)")
    s.add_argument("--height", default=None, help="heights, m (default 1.0,1.85; with --random the range 1.0:1.85)")
    s.add_argument("--random", type=int, default=None, metavar="N",
                   help="a random sweep: N drops, each from a height, pitch and roll drawn uniformly in their ranges")
    s.add_argument("--tail", choices=("2dof", "3dof"), default="3dof")
    s.add_argument("--seeds", type=bounded(int, 1, 1000, "seeds"), default=1, help="random model/sensor errors per grid point (default 1)")
    s.add_argument("--seed", type=int, default=0, help="base seed of the random errors")
    add_engine_args(s, None, "drops flown at once")
    s.add_argument("--target", type=float, default=0.95, help="success rate for exit status 0 (default 0.95)")
    s.add_argument("--json", action="store_true")
    s.add_argument("-o", "--output", default=None, help="run directory (default runs/sweep)")
    s.set_defaults(func=run_sweep_cmd)
