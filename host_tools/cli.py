"""`tailright`: the engineer's command on the host (plan, library, upload, review, drop, model check).

Each subcommand lives in its own module exposing `add_parser(subparsers)`; modules are imported
only when listed here, so a missing host package fails with a message naming it.

Errors: one line on stderr naming what was wrong and what is allowed; exit status 2 for a bad
argument (argparse's and the range checks here), 1 for a failure (a refused file, a robot that
does not answer). An option value may start with a minus as users type it (`--init-ypr -25,-35,55`,
`--roll -60:60:10`): argparse would take it for an option, so `main` joins it to its option.
"""
from __future__ import annotations

import argparse
import importlib
import math
import re
import sys
from typing import Any, Callable, Sequence

from onboard.config import ConfigError, load_robot

# Modules that provide subcommands, in the order `tailright --help` lists them.
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "host_tools.plan",
    "host_tools.library_build",
    "host_tools.drop_cmd",
    "host_tools.model_check",
    "host_tools.review",
    "host_tools.upload",
    "host_tools.sitl",
    "host_tools.keygen",
    "host_tools.demo",
)


def load_robot_or_say(name: str, prog: str) -> Any:
    """The robot's configuration, or None after printing `tailright <prog>: <what is wrong>` on
    stderr (the subcommand then exits 2: a bad robot name or YAML is the user's to fix)."""
    try:
        return load_robot(name)
    except ConfigError as exc:
        print(f"tailright {prog}: {exc}", file=sys.stderr)
        return None


#: Drop heights the planner and the simulation take, m: the horizon grows with the fall time
#: (N ~ sqrt(height)); the tail rights the body in ~0.4 s, and 10 m is a 1.4 s fall.
HEIGHT_RANGE_M = (0.2, 10.0)
#: Solver iteration caps.
MAX_ITER_RANGE = (1, 10_000)


def bounded(kind: Callable[[str], Any], low: float, high: float, what: str, unit: str = "") -> Callable[[str], Any]:
    """An argparse type: `kind(text)` within [low, high], else one line naming the range."""
    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            value = None
        if value is None or not (math.isfinite(value) and low <= value <= high):
            raise argparse.ArgumentTypeError(f"{what} {text!r}: allowed {kind.__name__} {low:g}..{high:g}{unit}")
        return value
    parse.__name__ = what
    return parse


height_arg = bounded(float, *HEIGHT_RANGE_M, "height", " m")
max_iter_arg = bounded(int, *MAX_ITER_RANGE, "max-iter")

def writable_output(text: str) -> str:
    """An argparse type for an output file: its directory exists and is writable (checked before
    any work), and it is not a directory itself."""
    import os
    from pathlib import Path
    path = Path(text)
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"output {text!r} is a directory (allowed: a file path)")
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"output {text!r}: directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise argparse.ArgumentTypeError(f"output {text!r}: directory {str(parent)!r} is not writable")
    return text


_NEGATIVE_VALUE = re.compile(r"-\.?\d[\d.,:eE+-]*")


def join_negative_values(parser: argparse.ArgumentParser, argv: Sequence[str]) -> list[str]:
    """`--opt -25,-35,55` -> `--opt=-25,-35,55` for options that take a value, so argparse does
    not read the value as an option."""
    takes_value: set[str] = set()
    stack = [parser]
    while stack:
        p = stack.pop()
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                stack.extend(action.choices.values())
            elif action.option_strings and action.nargs != 0:
                takes_value.update(action.option_strings)
    out, args = [], list(argv)
    i = 0
    while i < len(args):
        if args[i] in takes_value and i + 1 < len(args) and _NEGATIVE_VALUE.fullmatch(args[i + 1]):
            out.append(f"{args[i]}={args[i + 1]}")
            i += 2
            continue
        out.append(args[i])
        i += 1
    return out


class OneLineErrors(argparse.ArgumentParser):
    """argparse, with a bad argument reported on one line (no usage block), exit status 2."""

    def error(self, message: str) -> Any:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrors(prog="tailright", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(join_negative_values(parser, sys.argv[1:] if argv is None else argv))
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
