"""`tailright keygen -o FILE`: a random 32-byte MAVLink 2 signing key, mode 0600.

The same file goes to the ground station (`tailright upload --key FILE`) and to the robot
(link.key_file in onboard.yaml, owned by the daemon's user or root); onboard.link.signing
refuses a key that group or others can read. The file is created exclusively with mode 0600
(never world-readable, not even for a moment), so an existing key is not overwritten unless
--force is given.
"""
from __future__ import annotations

import argparse
import os
import secrets
import sys
from pathlib import Path
from typing import Any

from onboard.link.signing import KEY_BYTES


def write_key(path: str | os.PathLike[str], force: bool = False) -> Path:
    """Write a fresh key to `path`; FileExistsError if it exists and not `force`."""
    p = Path(path)
    flags = os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW | (os.O_TRUNC if force else os.O_EXCL)
    fd = os.open(p, flags, 0o600)
    try:
        os.fchmod(fd, 0o600)  # also when --force reuses a file that had wider permissions
        os.write(fd, secrets.token_bytes(KEY_BYTES))
        os.fsync(fd)
    finally:
        os.close(fd)
    return p


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("keygen", help="write a random MAVLink 2 signing key (mode 0600)",
                              description=__doc__.splitlines()[0])
    p.add_argument("-o", "--output", type=Path, required=True, help="key file to create")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    try:
        path = write_key(args.output, force=args.force)
    except FileExistsError:
        print(f"tailright keygen: {args.output} exists (use --force to replace it)", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"tailright keygen: cannot write {args.output}: {exc.strerror}", file=sys.stderr)
        return 1
    print(f"wrote a {KEY_BYTES}-byte signing key to {path} (mode 0600); copy it to the robot's link.key_file")
    return 0
