"""The daemon's journal lines into its log (foxglove.Log on /log, records.schema.JOURNAL).

A logging handler on the "tailrightd" logger keeps each line (daemon clock, level, logger name,
text) in a bounded deque; the health loop moves them into the log ring. Appending is all the
handler does, so it is safe from any thread (a library load runs in one), and the ring keeps its
single producer, the event loop's thread. Phase-event lines are skipped: each event is on /log
already, from its PHASE record (records.foxglove.event_line).
"""
from __future__ import annotations

import logging
from collections import deque
from typing import Any, Callable

#: `extra` of a journal line that a PHASE record already carries.
PHASE_EVENT_EXTRA = {"tailright_phase_event": True}
JOURNAL_LINES = 256


class JournalCapture(logging.Handler):
    """Journal lines waiting for the log; `dropped` counts what a full deque lost."""

    def __init__(self, clock: Callable[[], float], maxlen: int = JOURNAL_LINES) -> None:
        super().__init__(logging.DEBUG)
        self.clock = clock
        self.lines: deque[tuple[float, int, str, str]] = deque(maxlen=maxlen)
        self.dropped = 0

    def emit(self, record: logging.LogRecord) -> None:
        if getattr(record, "tailright_phase_event", False):
            return
        try:
            text = record.getMessage()
        except Exception:  # noqa: BLE001 - a bad format string must not reach the daemon
            text = str(record.msg)
        if len(self.lines) == self.lines.maxlen:
            self.dropped += 1
        self.lines.append((self.clock(), record.levelno, record.name, text))

    def take(self) -> list[tuple[float, int, str, str]]:
        """The lines so far, oldest first (the deque is emptied)."""
        out = []
        while self.lines:
            out.append(self.lines.popleft())
        return out


def attach(logger: logging.Logger, clock: Callable[[], float]) -> JournalCapture:
    capture = JournalCapture(clock)
    logger.addHandler(capture)
    return capture


def detach(logger: logging.Logger, capture: Any) -> None:
    if capture is not None:
        logger.removeHandler(capture)
