"""Two small facts the daemon keeps for the link: the outcome of a queued arm (the link
acknowledges an arm once the tick has decided it) and whether the logger process runs (its loss
is said by name once: journal, STATUSTEXT, and arming is refused by the logger_running check)."""
from __future__ import annotations

import asyncio
import logging
from typing import Any, Callable

from pymavlink.dialects.v20.common import MAV_SEVERITY_CRITICAL, MAV_SEVERITY_INFO

from onboard.app.counters import DaemonCounters

log = logging.getLogger("tailrightd")


class ArmOutcome:
    """The future a queued ARM resolves: "" once armed, else why the tick refused it."""

    def __init__(self, loop: Callable[[], asyncio.AbstractEventLoop | None]) -> None:
        self._loop = loop
        self._waiter: asyncio.Future[str] | None = None

    def queued(self, armed: bool) -> None:
        """An ARM was queued (one already pending answers both); `armed`: nothing to decide."""
        if self._waiter is not None and not self._waiter.done():
            return
        loop = self._loop()
        assert loop is not None, "an arm is queued only while the loops run"
        self._waiter = loop.create_future()
        if armed:
            self._waiter.set_result("")

    def future(self) -> "asyncio.Future[str]":
        assert self._waiter is not None, "arm() first"
        return self._waiter

    def decided(self, reason: str) -> None:
        """The tick armed ("") or refused (the reason); called right after that tick."""
        waiter, self._waiter = self._waiter, None
        if waiter is not None and not waiter.done():
            waiter.set_result(reason)


class LoggerWatch:
    """logger_ok for the pre-arm check, from the log sink's own account of why it is not alive."""

    def __init__(self, counters: DaemonCounters, link: Callable[[], Any]) -> None:
        self.counters = counters
        self._link = link
        self.ok = False
        self._seen = False       # the logger ran once: a later loss is a failure to report

    def update(self, failure: str | None) -> bool:
        """`failure`: "" running, else why not; None: no logger configured (never ok, not reported)."""
        ok = failure == ""
        if failure is not None and ok != self.ok and (self._seen or not ok):
            if ok:
                text, level, severity = "logger running again: arming allowed", logging.INFO, MAV_SEVERITY_INFO
            else:
                self.counters.logger_failures += 1
                text, level, severity = (f"LOGGER FAILED: {failure}; arming refused (logger_running)",
                                         logging.ERROR, MAV_SEVERITY_CRITICAL)
            log.log(level, "%s", text)
            self._tell_ground(text, severity)
        self._seen = self._seen or ok
        self.ok = ok
        return ok

    def _tell_ground(self, text: str, severity: int) -> None:
        link = self._link()
        if link is None:
            return
        try:
            link.statustext(text, severity)
        except Exception as exc:  # noqa: BLE001 - a link bug must not reach the tail
            self.counters.link_errors += 1
            log.warning("statustext failed: %r", exc)
