"""The daemon's slow loops: fixed-rate bodies on absolute deadlines of the injected clock."""
from __future__ import annotations

import asyncio
import logging
from typing import Callable

from onboard.app.counters import DaemonCounters
from onboard.app.loop_stats import DeadlineSchedule, LoopStats

log = logging.getLogger("tailrightd")


async def run_periodic(name: str, body: Callable[[float], None], clock: Callable[[], float], stats: LoopStats,
                       running: Callable[[], bool], counters: DaemonCounters) -> None:
    """Run body(now) every stats.period until running() is False; missed cycles are skipped
    and counted, a body that raises is logged (ten times) and counted, never ends the loop."""
    sched = DeadlineSchedule(clock(), stats.period)
    while running():
        await asyncio.sleep(sched.wait_time(clock()))
        started = clock()
        try:
            body(started)
        except Exception as exc:  # noqa: BLE001 - a slow-loop bug must not end the loop
            counters.loop_errors += 1
            if counters.loop_errors <= 10:
                log.exception("%s loop failed: %r", name, exc)
        finished = clock()
        stats.record(sched.deadline, started, finished)
        stats.record_skipped(sched.advance(finished))
