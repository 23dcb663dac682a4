"""Control-loop pacing by the IMU: each sample schedules one tick, a deadline guard covers a miss.

asyncio's timers round waits up to whole milliseconds, so a 2 ms loop on `asyncio.sleep` would be
late by up to a period; the LPMS streams at the control rate, so its samples pace the loop.
Several samples that arrive in one read make one tick with the newest (no burst); a sample more
than the slack late lets the guard run the tick on time with the stale estimate (a miss, which
the phase machine's IMU-silence rule turns into a fault when it lasts).
"""
from __future__ import annotations

import asyncio
import math
from typing import Any, Callable

from onboard.app.counters import DaemonCounters
from onboard.app.loop_stats import LoopStats


class ImuPacer:
    """Calls `run_tick(now, deadline, from_sample)` once per control period. The tick takes
    `sample` (clearing `new_sample`) and sets `last_tick_start` and `samples_since_tick`."""

    def __init__(self, clock: Callable[[], float], period: float, slack: float, decimation: int,
                 stats: LoopStats, counters: DaemonCounters, run_tick: Callable[[float, float, bool], None]) -> None:
        self.clock = clock
        self.period = period
        self.slack = slack
        self.decimation = decimation     # an IMU n times faster than control_hz: every n-th sample
        self.stats = stats
        self.counters = counters
        self.run_tick = run_tick
        self.loop: asyncio.AbstractEventLoop | None = None
        self.running = False
        self.sample: Any = None
        self.new_sample = False
        self.samples_since_tick = 0
        self.anchor = -math.inf            # deadline of the last tick (sample arrival or guard)
        self.last_tick_start = -math.inf
        self._guard: asyncio.TimerHandle | None = None
        self._tick_scheduled = False

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.running = True
        self.anchor = self.clock()
        self._arm_guard()

    def stop(self) -> None:
        self.running = False
        if self._guard is not None:
            self._guard.cancel()
            self._guard = None

    def on_sample(self, sample: Any) -> None:
        """LpmsDevice callback (in the loop): keep the newest sample, schedule one tick."""
        if self.new_sample and self.running:
            self.counters.coalesced_samples += 1
        self.sample = sample
        self.new_sample = True
        self.samples_since_tick += 1
        if self.running and not self._tick_scheduled and self.loop is not None:
            self._tick_scheduled = True
            self.loop.call_soon(self._sample_tick)

    def _sample_tick(self) -> None:
        self._tick_scheduled = False
        if not self.new_sample or not self.running:
            return
        if self.samples_since_tick < self.decimation:
            self.counters.early_samples += 1
            return
        if self.sample.t - self.last_tick_start < self.period - self.slack:
            # Closer to the last tick than the slack allows (a late sample right after the
            # deadline tick that stood in for it, or a bunch): the next cycle takes it.
            self.counters.early_samples += 1
            return
        now = self.clock()
        deadline = self.sample.t
        self._count_skipped(now)
        self.anchor = deadline
        self.run_tick(now, deadline, True)
        self._arm_guard()

    def _on_guard(self) -> None:
        self._guard = None
        if not self.running:
            return
        now = self.clock()
        deadline = self.anchor + self.period + self.slack
        self._count_skipped(now)
        self.anchor += self.period     # the grid goes on where the sample should have been
        if now - self.anchor > self.period:   # the loop was blocked: restart the grid at now
            self.anchor = now - self.slack
        # A sample held back (or queued behind this timer) makes this a sample tick, late.
        held = self.new_sample
        if not held:
            self.counters.deadline_ticks += 1
        self.run_tick(now, deadline, held)
        self._arm_guard()

    def _count_skipped(self, now: float) -> None:
        """Whole periods that passed since the last tick without one (a blocked loop)."""
        missed = math.floor((now - self.anchor) / self.period + 1e-9) - 1
        if missed > 0:
            self.stats.record_skipped(missed)

    def _arm_guard(self) -> None:
        """Run the tick on the deadline if the next sample is more than the slack late."""
        if self._guard is not None:
            self._guard.cancel()
        if self.loop is None:
            return
        delay = self.anchor + self.period + self.slack - self.clock()
        self._guard = self.loop.call_later(max(0.0, delay), self._on_guard)
