"""The logger process's death is a named health failure: a journal line, a STATUSTEXT to the
ground station (real link, real pymavlink client), arming refused with logger_running."""
from __future__ import annotations

import asyncio
import logging
import os
import signal

import pytest
from pymavlink.dialects.v20 import common as mavlink

from onboard.records.logger import Logger, LoggerSettings
from tests.daemon_rig import open_link, run, until, with_rig
from tests.mavlink_harness import RawGcs

pytestmark = pytest.mark.timeout(60)


def test_logger_killed_is_reported_by_name_and_arming_refused(tmp_path, caplog) -> None:
    logger = Logger(LoggerSettings(log_dir=tmp_path / "logs"))
    logger.start()
    caplog.set_level(logging.INFO, logger="tailrightd")

    async def body(rig):
        d = rig.daemon
        link = await open_link(rig)
        gcs = RawGcs(link.local_address)
        loop = asyncio.get_running_loop()
        try:
            await rig.prepared()
            gcs.send(gcs.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            await asyncio.sleep(0.3)
            os.kill(logger._proc.pid, signal.SIGKILL)
            msgs = await loop.run_in_executor(None, gcs.collect, 5.0,
                                              lambda m: m.get_type() == "STATUSTEXT" and "LOGGER" in m.text)
            texts = [m for m in msgs if m.get_type() == "STATUSTEXT" and "LOGGER" in m.text]
            await until(lambda: not d.logger_ok)
            failing = d.arm()
            await asyncio.sleep(0.2)
            return texts, failing, d.counters.logger_failures, d.status().failing_checks
        finally:
            gcs.close()
            link.close()

    try:
        texts, failing, failures, status_failing = run(with_rig(tmp_path, body, log_sink=logger,
                                                                cfg_extra={"link.url": "udpin:127.0.0.1:0"}))
    finally:
        logger.stop()
    assert texts and texts[0].severity == mavlink.MAV_SEVERITY_CRITICAL
    assert texts[0].text.startswith("LOGGER FAILED: logger process")
    journal = [r.getMessage() for r in caplog.records if "LOGGER FAILED" in r.getMessage()]
    assert len(journal) == 1 and "killed by signal 9" in journal[0] and "arming refused" in journal[0]
    assert "logger_running" in failing and "logger_running" in status_failing and failures == 1
