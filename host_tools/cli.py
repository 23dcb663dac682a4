"""`tailright`: the engineer's command on the host (plan, library, upload, review, drop, model check).

Each subcommand lives in its own module exposing `add_parser(subparsers)`; modules are imported
only when listed here, so a missing host package fails with a message naming it.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Any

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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tailright", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
