"""Library activation: only completely valid uploads replace the active library, atomically."""
from __future__ import annotations

from pathlib import Path

import pytest

from onboard.config import load_robot
from onboard.link.ftp import mavlink_crc32
from onboard.link.library_slots import ActivationError, LibraryActivator, slot_name
from tests.mavlink_harness import library_bytes


@pytest.fixture
def activator(tmp_path: Path) -> LibraryActivator:
    return LibraryActivator(tmp_path, tmp_path / "active.tlib", load_robot("a1_tail"), max_bytes=200_000)


def test_valid_upload_becomes_active_and_is_decoded(activator: LibraryActivator):
    data = library_bytes(2, 20)
    activator.slot_path(4).write_bytes(data)
    done = activator.activate(4, mavlink_crc32(data))
    assert activator.active_path.read_bytes() == data and done.crc32 == mavlink_crc32(data)
    assert [p.name for p in done.library.plans] == ["a0", "a1"]
    assert not list(activator.library_dir.glob(".active.tlib.*"))  # no temp file left behind


@pytest.mark.parametrize("mangle, why", [
    (lambda d: d[:-1], "truncated"),
    (lambda d: d[:100] + bytes([d[100] ^ 1]) + d[101:], "corrupted"),  # one flipped bit
    (lambda d: b"", "bytes"),
    (lambda d: d + bytes(200_000), "larger than"),    # beyond max_bytes
])
def test_bad_uploads_refused_and_the_old_library_stays(activator: LibraryActivator, mangle, why):
    old = library_bytes(1, 10)
    activator.active_path.write_bytes(old)
    activator.slot_path(0).write_bytes(mangle(library_bytes(2, 20)))
    with pytest.raises(ActivationError, match=why) as info:
        activator.activate(0)
    assert str(info.value).startswith(slot_name(0)) and activator.active_path.read_bytes() == old


def test_crc_mismatch_missing_slot_and_range(activator: LibraryActivator):
    data = library_bytes(1, 10)
    activator.slot_path(1).write_bytes(data)
    with pytest.raises(ActivationError, match="CRC32"):
        activator.activate(1, mavlink_crc32(data) ^ 0x100)
    with pytest.raises(ActivationError, match="no such upload"):
        activator.activate(2)
    with pytest.raises(ActivationError, match="0..99"):
        activator.activate(100)
    assert not activator.active_path.exists()


def test_symlinked_slot_refused(activator: LibraryActivator, tmp_path: Path):
    elsewhere = tmp_path / "elsewhere.tlib"
    elsewhere.write_bytes(library_bytes(1, 10))
    activator.slot_path(5).symlink_to(elsewhere)
    with pytest.raises(ActivationError, match="cannot open"):
        activator.activate(5)
