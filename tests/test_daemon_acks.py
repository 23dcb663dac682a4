"""What the link acknowledges is true, on the real daemon with its real link and a real pymavlink
ground station over UDP: a library is ACCEPTED only once the daemon has installed it (and refused,
leaving the file it boots with untouched, if the daemon's own checks refuse it); an ARM is ACCEPTED
only once the daemon is armed; while a library is being installed ARM is TEMPORARILY_REJECTED
with the reason; both orders."""
from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from onboard.core.phases import Phase
from onboard.link.commands import SELECT_LIBRARY
from onboard.plans.records import Library
from onboard.plans.tlib import encode_library
from onboard.records.logger import Logger, LoggerSettings
from tests.daemon_rig import open_link, run, until, with_rig
from tests.mavlink_harness import RawGcs
from tests.plan_builders import make_plan

pytestmark = pytest.mark.timeout(90)
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
ACK, IN_PROGRESS = "COMMAND_ACK", mavlink.MAV_RESULT_IN_PROGRESS


def _library_bytes(cfg: Any, n_plans: int, start_pitch_deg: float = 0.0) -> bytes:
    plans = tuple(make_plan(f"new{i}", "2dof", (0.05 * i, 0.3, -0.2), n=100,
                            start=(math.radians(start_pitch_deg), 0.0)) for i in range(n_plans))
    lib = Library(plans=plans, robot_name=cfg.robot.name, robot_hash=cfg.robot.hash(),
                  created_utc="2026-01-01T00:00:00Z", tool_version="test")
    return encode_library(lib, robot=cfg.robot)


def _cmd(gcs: RawGcs, cfg: Any, command: int, *params: float) -> bytes:
    p = list(params) + [0.0] * (7 - len(params))
    return gcs.frame(gcs.mav.command_long_encode(cfg.link.system_id, cfg.link.component_id, command, 0, *p))


def _final(command: int):
    return lambda m: m.get_type() == ACK and m.command == command and m.result != IN_PROGRESS


def _acks(msgs: list[Any]) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in msgs if m.get_type() == ACK]


def _texts(msgs: list[Any]) -> str:
    """The STATUSTEXTs, chunks joined (MAVLink 2 splits long texts into 50-character chunks)."""
    return "".join(m.text + ("" if m.id and len(m.text) == 50 else " | ") for m in msgs
                   if m.get_type() == "STATUSTEXT")


def _with_link(tmp_path: Path, gcs_body, rig_check=None) -> Any:
    """The daemon rig with its MAVLink link; `gcs_body(gcs, rig)` runs in a worker thread once
    the tail is prepared (the pre-arm checks pass)."""
    logger = Logger(LoggerSettings(log_dir=tmp_path / "logs"))
    logger.start()

    async def body(rig):
        d = rig.daemon
        link = await open_link(rig)
        try:
            await rig.prepared()
            gcs = RawGcs(link.local_address)
            try:
                return await asyncio.get_running_loop().run_in_executor(None, gcs_body, gcs, rig)
            finally:
                gcs.close()
        finally:
            link.close()

    try:
        return run(with_rig(tmp_path, body, log_sink=logger, cfg_extra={"link.url": "udpin:127.0.0.1:0"}), 80)
    finally:
        logger.stop()


def test_select_then_arm_arms_on_the_acknowledged_library(tmp_path: Path) -> None:
    def gcs_body(gcs: RawGcs, rig) -> dict:
        d, cfg = rig.daemon, rig.cfg
        new = _library_bytes(cfg, 60)
        (Path(cfg.paths.library_dir) / "slot1.tlib").write_bytes(new)
        out: dict = {"old": d.library}
        # select, and an arm right behind it in the same datagram: the arm finds the daemon busy
        gcs.send_raw(_cmd(gcs, cfg, SELECT_LIBRARY, 1) + _cmd(gcs, cfg, ARM, 1))
        msgs = gcs.collect(30, _final(SELECT_LIBRARY))
        out["select"], out["select_texts"] = _acks(msgs), _texts(msgs)
        out["library_at_ack"] = d.library
        # an arm right after the final ACK: it must arm on the library just acknowledged
        gcs.send(gcs.mav.command_long_encode(cfg.link.system_id, cfg.link.component_id, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
        msgs = gcs.collect(10, _final(ARM))
        out["arm"] = _acks(msgs)
        out["phase_at_ack"], out["library_at_arm"] = d.state.phase, d.library
        out["active"] = Path(cfg.paths.library).read_bytes() == new
        return out

    out = _with_link(tmp_path, gcs_body)
    assert out["select"] == [(SELECT_LIBRARY, IN_PROGRESS), (ARM, mavlink.MAV_RESULT_TEMPORARILY_REJECTED),
                             (SELECT_LIBRARY, mavlink.MAV_RESULT_ACCEPTED)], out
    assert "arm refused: busy installing library slot1.tlib" in out["select_texts"]
    assert out["library_at_ack"] is not out["old"] and len(out["library_at_ack"].plans) == 60
    assert out["arm"] == [(ARM, IN_PROGRESS), (ARM, mavlink.MAV_RESULT_ACCEPTED)], out
    assert out["phase_at_ack"] == Phase.ARMED and out["library_at_arm"] is out["library_at_ack"]
    assert out["active"]


def test_arm_then_select_is_refused_until_the_arm_is_decided(tmp_path: Path) -> None:
    def gcs_body(gcs: RawGcs, rig) -> dict:
        d, cfg = rig.daemon, rig.cfg
        (Path(cfg.paths.library_dir) / "slot2.tlib").write_bytes(_library_bytes(cfg, 2))
        lib = d.library
        gcs.send_raw(_cmd(gcs, cfg, ARM, 1) + _cmd(gcs, cfg, SELECT_LIBRARY, 2))
        msgs = gcs.collect(10, _final(ARM))
        out = {"acks": _acks(msgs), "texts": _texts(msgs), "phase_at_ack": d.state.phase}
        gcs.send_raw(_cmd(gcs, cfg, SELECT_LIBRARY, 2))
        msgs = gcs.collect(10, _final(SELECT_LIBRARY))
        out["armed_select"], out["armed_texts"] = _acks(msgs), _texts(msgs)
        out["same_library"] = d.library is lib
        return out

    out = _with_link(tmp_path, gcs_body)
    assert out["acks"] == [(ARM, IN_PROGRESS), (SELECT_LIBRARY, mavlink.MAV_RESULT_DENIED),
                           (ARM, mavlink.MAV_RESULT_ACCEPTED)], out
    assert "select library refused while arming" in out["texts"]
    assert out["phase_at_ack"] == Phase.ARMED
    assert out["armed_select"] == [(SELECT_LIBRARY, mavlink.MAV_RESULT_DENIED)]
    assert "refused while armed" in out["armed_texts"] and out["same_library"]


def test_a_library_the_daemon_refuses_is_denied_and_never_becomes_the_boot_file(tmp_path: Path) -> None:
    def gcs_body(gcs: RawGcs, rig) -> dict:
        d, cfg = rig.daemon, rig.cfg
        active = Path(cfg.paths.library)
        before, lib = active.read_bytes(), d.library
        # starts at pitch 150 deg: every state within the joint ranges (the file decodes), but
        # inside the forward cone, which the daemon refuses to hold
        (Path(cfg.paths.library_dir) / "slot14.tlib").write_bytes(_library_bytes(cfg, 2, start_pitch_deg=150.0))
        gcs.send_raw(_cmd(gcs, cfg, SELECT_LIBRARY, 14))
        msgs = gcs.collect(20, _final(SELECT_LIBRARY))
        return {"acks": _acks(msgs), "texts": _texts(msgs), "kept": active.read_bytes() == before,
                "same": d.library is lib}

    out = _with_link(tmp_path, gcs_body)
    assert out["acks"] == [(SELECT_LIBRARY, IN_PROGRESS), (SELECT_LIBRARY, mavlink.MAV_RESULT_DENIED)], out
    assert "library refused: slot14.tlib: plan 'new0': start pose pitch 150.0" in out["texts"]
    assert "forward cone" in out["texts"]
    assert out["kept"] and out["same"]
