"""`tailright keygen -o FILE [--passphrase PHRASE]`: a 32-byte MAVLink 2 signing key, mode 0600.

Random by default. With --passphrase the key is SHA-256 of the phrase's ASCII bytes, the key
MAVProxy's signing module derives from the same phrase (`signing setup PHRASE`,
MAVProxy/modules/mavproxy_signing.py passphrase_to_key), so a MAVProxy ground station and the
robot can be keyed from one phrase (one ASCII word: MAVProxy splits its command line at
spaces); `--passphrase -` reads it from the first line of stdin (a
phrase on the command line is visible to other users in the process list).

The same file goes to the ground station (`tailright upload --key FILE`) and to the robot
(link.key_file in onboard.yaml, owned by the daemon's user or root); onboard.link.signing
refuses a key that group or others can read. The file is created exclusively with mode 0600
(never world-readable, not even for a moment), so an existing key is not overwritten unless
--force is given.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import secrets
import sys
from pathlib import Path
from typing import Any

from onboard.link.signing import KEY_BYTES


def passphrase_key(phrase: str) -> bytes:
    """MAVProxy's key for `phrase`: SHA-256 of its ASCII bytes (ValueError if not ASCII or empty)."""
    if not phrase:
        raise ValueError("the passphrase is empty")
    if any(c.isspace() for c in phrase):
        raise ValueError("the passphrase has white space (MAVProxy's `signing setup PHRASE` takes one word)")
    try:
        raw = phrase.encode("ascii")
    except UnicodeEncodeError:
        raise ValueError("the passphrase has non-ASCII characters (MAVProxy takes ASCII only)") from None
    return hashlib.sha256(raw).digest()


def write_key(path: str | os.PathLike[str], force: bool = False, key: bytes | None = None) -> Path:
    """Write `key` (default: a fresh random one) to `path`; FileExistsError if it exists and not `force`."""
    p = Path(path)
    flags = os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW | (os.O_TRUNC if force else os.O_EXCL)
    fd = os.open(p, flags, 0o600)
    try:
        os.fchmod(fd, 0o600)  # also when --force reuses a file that had wider permissions
        os.write(fd, key if key is not None else secrets.token_bytes(KEY_BYTES))
        os.fsync(fd)
    finally:
        os.close(fd)
    return p


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("keygen", help="write a random MAVLink 2 signing key (mode 0600)",
                              description=__doc__.splitlines()[0])
    p.add_argument("-o", "--output", type=Path, required=True, help="key file to create")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    p.add_argument("--passphrase", metavar="PHRASE", default=None,
                   help="derive the key as MAVProxy does (SHA-256 of PHRASE); '-' reads PHRASE from stdin")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    key = None
    if args.passphrase is not None:
        phrase = sys.stdin.readline().rstrip("\r\n") if args.passphrase == "-" else args.passphrase
        try:
            key = passphrase_key(phrase)
        except ValueError as exc:
            print(f"tailright keygen: --passphrase: {exc}", file=sys.stderr)
            return 2
    try:
        path = write_key(args.output, force=args.force, key=key)
    except FileExistsError:
        print(f"tailright keygen: {args.output} exists (use --force to replace it)", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"tailright keygen: cannot write {args.output}: {exc.strerror}", file=sys.stderr)
        return 1
    kind = "the MAVProxy key of that passphrase" if key is not None else "a random key"
    print(f"wrote {kind} ({KEY_BYTES} bytes) to {path} (mode 0600); copy it to the robot's link.key_file")
    return 0
