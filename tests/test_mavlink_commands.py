"""COMMAND_LONG decisions without a socket: each command answers precisely."""
from __future__ import annotations

from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from onboard.link.commands import ARM_DISARM, PREPARE, CommandHandler
from onboard.link.library_slots import LibraryActivator
from tests.mavlink_harness import Daemon, make_cfg


def _handler(tmp_path: Path) -> tuple[CommandHandler, Daemon]:
    cfg = make_cfg(tmp_path)
    daemon = Daemon()
    return CommandHandler(daemon, LibraryActivator(cfg, cfg.robot)), daemon


def test_prepare_in_idle_then_relax(tmp_path: Path) -> None:
    handler, daemon = _handler(tmp_path)
    assert handler.handle(PREPARE, (1.0,)).result == mavlink.MAV_RESULT_ACCEPTED and daemon.prepared
    assert handler.handle(PREPARE, (0.0,)).result == mavlink.MAV_RESULT_ACCEPTED and not daemon.prepared


def test_prepare_passes_the_drop_height_in_param2(tmp_path: Path) -> None:
    handler, daemon = _handler(tmp_path)
    assert handler.handle(PREPARE, (1.0, 1.85)).result == mavlink.MAV_RESULT_ACCEPTED
    assert daemon.prepare_height == 1.85
    for none in (0.0, float("nan")):
        assert handler.handle(PREPARE, (1.0, none)).result == mavlink.MAV_RESULT_ACCEPTED
        assert daemon.prepare_height is None


def test_prepare_refused_outside_idle_and_with_a_bad_param(tmp_path: Path) -> None:
    handler, daemon = _handler(tmp_path)
    assert handler.handle(ARM_DISARM, (1.0,)).result == mavlink.MAV_RESULT_ACCEPTED
    refused = handler.handle(PREPARE, (1.0,))
    assert refused.result == mavlink.MAV_RESULT_DENIED and "IDLE only" in refused.text
    bad = handler.handle(PREPARE, (2.0,))
    assert bad.result == mavlink.MAV_RESULT_DENIED and "allowed: 1 prepare, 0 relax" in bad.text
    assert not daemon.prepared


def test_prepare_is_busy_during_a_library_activation(tmp_path: Path) -> None:
    handler, _ = _handler(tmp_path)
    handler.busy = True
    assert handler.handle(PREPARE, (1.0,)).result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
