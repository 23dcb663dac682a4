"""tailrightd with its real MAVLink link: a pymavlink ground station arms (refused by name, then
accepted), releases and disarms the real daemon over UDP; HEARTBEAT carries the phase."""
from __future__ import annotations

import asyncio

import pytest

from onboard.records.logger import Logger, LoggerSettings
from onboard.core.phases import Phase
from tests.daemon_rig import open_link, run, until, with_rig
from tests.mavlink_harness import connect, mavutil

pytestmark = pytest.mark.timeout(60)
M = mavutil.mavlink


def _command(conn, cfg, command: int, *params: float):
    """COMMAND_LONG -> its COMMAND_ACK; STATUSTEXTs seen on the way are kept in conn.texts."""
    import time
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(cfg.link.system_id, cfg.link.component_id, command, 0, *p)
    end = time.monotonic() + 5
    while time.monotonic() < end:
        m = conn.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.5)
        if m is None:
            continue
        if m.get_type() == "STATUSTEXT":
            conn.texts.append(m.text)
        elif m.command == command and m.result != M.MAV_RESULT_IN_PROGRESS:
            return m
    raise AssertionError(f"no COMMAND_ACK for {command}")


def _text(conn, needle: str, timeout: float = 5.0) -> str:
    import time
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for text in conn.texts:
            if needle in text:
                conn.texts.remove(text)
                return text
        m = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)
        if m is not None:
            conn.texts.append(m.text)
    raise AssertionError(f"no STATUSTEXT with {needle!r} (seen {conn.texts})")


def test_ground_station_arms_releases_disarms_the_daemon(tmp_path):
    logger = Logger(LoggerSettings(log_dir=tmp_path / "logs"))
    logger.start()

    def gcs(addr, cfg):
        conn = connect(addr)
        conn.texts = []
        ack = _command(conn, cfg, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == M.MAV_RESULT_DENIED
        refused = _text(conn, "arm refused")
        return conn, refused

    async def body(rig):
        d = rig.daemon
        link = await open_link(rig)
        loop = asyncio.get_running_loop()
        try:
            conn, refused = await loop.run_in_executor(None, gcs, link.local_address, rig.cfg)
            assert "tail_at_full_length" in refused
            await rig.prepared()

            def arm_release_disarm():
                ack = _command(conn, rig.cfg, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                assert ack.result == M.MAV_RESULT_ACCEPTED, ack
                hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3,
                                     condition=f"HEARTBEAT.custom_mode == {int(Phase.ARMED)}")
                assert hb is not None and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
                ack = _command(conn, rig.cfg, M.MAV_CMD_USER_1)
                assert ack.result == M.MAV_RESULT_ACCEPTED, ack
                # level on the bench: the level plan is chosen and, already on target, the
                # daemon retracts at once (FLIGHT may last less than a telemetry period, so the
                # text may say ARMED -> RETRACT); disarm only once it has
                _text(conn, "-> RETRACT")
                ack = _command(conn, rig.cfg, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
                assert ack.result == M.MAV_RESULT_ACCEPTED
                _text(conn, "-> IDLE")
                ack = _command(conn, rig.cfg, M.MAV_CMD_USER_1)     # release in IDLE: refused
                assert ack.result == M.MAV_RESULT_DENIED
                conn.close()

            await loop.run_in_executor(None, arm_release_disarm)
            await until(lambda: d.state.phase == Phase.IDLE)
            kinds = [e.kind.name for e in d.events]
            assert kinds[-4:] == ["ARMED", "RELEASE", "RETRACT", "DISARMED"], kinds
        finally:
            link.close()

    try:
        run(with_rig(tmp_path, body, log_sink=logger, cfg_extra={"link.url": "udpin:127.0.0.1:0"}))
    finally:
        logger.stop()
