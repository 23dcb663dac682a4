"""The daemon's journal lines reach its log as foxglove.Log on /log (app.journal -> TickLog ->
the ring -> the logger), phase-event lines once (from the PHASE record), the rest as logged."""
from __future__ import annotations

import logging
import threading
from pathlib import Path

from onboard.app.counters import DaemonCounters
from onboard.app.journal import PHASE_EVENT_EXTRA, attach, detach
from onboard.app.tick_log import TickLog
from onboard.core.phases import Event, EventKind, Phase, State
from onboard.records.logger import read_log
from sim_harness.drop_rig import LockstepLogger


def test_journal_lines_are_logged_as_foxglove_log_lines(tmp_path: Path) -> None:
    now = [1.0]
    clock = lambda: now[0]  # noqa: E731
    sink = LockstepLogger(tmp_path, clock)
    tick_log = TickLog(sink, "j", DaemonCounters())
    logger = logging.getLogger("tailrightd.test_journal")
    logger.setLevel(logging.DEBUG)
    capture = attach(logger, clock)
    try:
        tick_log.begin_session(1.0, {})
        logger.info("ready in %.2f s", 1.25)
        now[0] = 1.5
        tick_log.event(Event(1.5, EventKind.ARMED, Phase.IDLE, Phase.ARMED, "armed at 1 m"), State())
        logger.info("ARMED: IDLE -> ARMED armed at 1 m", extra=PHASE_EVENT_EXTRA)   # the journal_event line
        worker = threading.Thread(target=logger.warning, args=("library %s refused: %s", "x.tlib", "bad crc"))
        worker.start()
        worker.join()
        logger.error("VESC: %d bad frames", 3)
        tick_log.journal(capture.take())
        assert not capture.lines
        tick_log.end_session(2.0)
        sink.step()
    finally:
        detach(logger, capture)
        sink.close()
    log = read_log(sink.paths[0])
    assert "/journal" not in log.messages
    # in log-time order, as Foxglove shows them (a drained line is written after a later event)
    msgs = sorted(log.messages["/log"], key=lambda m: (m["timestamp"]["sec"], m["timestamp"]["nsec"]))
    lines = [(m["level"], m["name"], m["message"]) for m in msgs]
    offset = int(log.metadata["clock"]["epoch_offset_ns"])
    assert lines == [
        (2, "tailrightd.test_journal", "ready in 1.25 s"),
        (2, "tailrightd.phase", "ARMED: IDLE -> ARMED armed at 1 m"),
        (3, "tailrightd.test_journal", "library x.tlib refused: bad crc"),
        (4, "tailrightd.test_journal", "VESC: 3 bad frames"),
    ]
    first = msgs[0]["timestamp"]
    assert first["sec"] * 10**9 + first["nsec"] == offset + 1_000_000_000     # the line's daemon time, in UTC
