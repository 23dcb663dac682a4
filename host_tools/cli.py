"""`tailright`: the engineer's command on the host (plan, library, upload, review, drop, model check).

Each subcommand lives in its own module exposing `add_parser(subparsers)`; modules are imported
only when listed here, so a missing host package fails with a message naming it.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# Modules that provide subcommands, in the order `tailright --help` lists them.
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "host_tools.plan",
    "host_tools.library_build",
    "host_tools.drop_cmd",
    "host_tools.model_check",
    "host_tools.review",
    "host_tools.upload",
    "host_tools.keygen",
    "host_tools.demo",
)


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
