"""Activation of a plan library that arrived over the link: validate completely, then swap atomically.

Why: an upload is written block by block by FTP and may be partial, corrupt, for another robot or
outside this robot's limits. Nothing the daemon flies may come from it until `tlib.decode_library`
has accepted every byte. The file bytes are read ONCE into memory, checked (size, the uploader's
CRC32 if given, the full library validation against the robot, then the daemon's own checks, the
function it installs with, so nothing it would refuse becomes the file it boots with), and those same bytes are written
to a temp file beside the active library, fsynced and renamed onto it (then the directory is
fsynced). So a later FTP write to the upload cannot change what was validated, and a power cut
leaves the old library or the new one, never a mix. A refused upload leaves the active library
untouched; the error says why.

Uploads live in the library directory under slot names `slot<N>.tlib`, N = 0..MAX_SLOT; the
"select library" command (MAV_CMD_USER_2, see onboard.link.commands) names the slot.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from onboard.common.atomic_file import write_atomic
from onboard.common.regular_file import open_regular
from onboard.link.ftp import mavlink_crc32
from onboard.plans.records import Library, LibraryError
from onboard.plans.tlib import decode_library

if TYPE_CHECKING:
    from onboard.config import RobotConfig

MAX_SLOT = 99
DEFAULT_MAX_BYTES = 64 * 1024 * 1024


def slot_name(slot: int) -> str:
    return f"slot{slot}.tlib"


class ActivationError(Exception):
    """An upload that was not activated; the message names the file and the reason."""


@dataclass(frozen=True)
class Activated:
    library: Library
    path: Path
    size: int
    crc32: int
    prepared: Any = None    # what the daemon's check returned: installed as is


@dataclass(frozen=True)
class LibraryActivator:
    library_dir: Path
    active_path: Path
    robot: RobotConfig | None = None  # hash and limits are checked when given
    max_bytes: int = DEFAULT_MAX_BYTES

    def slot_path(self, slot: int) -> Path:
        if not 0 <= slot <= MAX_SLOT:
            raise ActivationError(f"library slot {slot} out of range (allowed: 0..{MAX_SLOT})")
        return self.library_dir / slot_name(slot)

    def activate(self, slot: int, expected_crc: int | None = None,
                 check: Callable[[Library], Any] | None = None) -> Activated:
        """Validate slot `slot` (with `check`, the daemon's own checks, if given: it raises
        LibraryError or ValueError) and make it the active library (blocking: off the event loop)."""
        path = self.slot_path(slot)
        data = self._read(path)
        crc = mavlink_crc32(data)
        if expected_crc is not None and crc != expected_crc:
            raise ActivationError(f"{path.name}: CRC32 0x{crc:08x} differs from the uploader's 0x{expected_crc:08x} "
                                  "(upload incomplete or changed; upload again)")
        try:
            library = decode_library(data, robot=self.robot)
            prepared = None if check is None else check(library)
        except (LibraryError, ValueError) as exc:
            raise ActivationError(f"{path.name}: {exc}") from None
        self._install(data)
        return Activated(library, self.active_path, len(data), crc, prepared)

    def _read(self, path: Path) -> bytes:
        try:
            fd = open_regular(path, os.O_RDONLY | os.O_NOFOLLOW)
        except FileNotFoundError:
            raise ActivationError(f"{path.name}: no such upload in {self.library_dir}") from None
        except OSError as exc:
            raise ActivationError(f"{path.name}: cannot open: {exc.strerror}") from None
        with os.fdopen(fd, "rb") as f:
            data = f.read(self.max_bytes + 1)
        if len(data) > self.max_bytes:
            raise ActivationError(f"{path.name}: larger than {self.max_bytes} bytes")
        return data

    def _install(self, data: bytes) -> None:
        write_atomic(self.active_path, data)
