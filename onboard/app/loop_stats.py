"""Timing statistics and absolute-deadline pacing for the daemon's fixed-rate loops.

A loop that sleeps "one period" after its work drifts by the work's duration every cycle; a loop
that runs every missed cycle after a stall bursts commands at the motors. `DeadlineSchedule`
does neither: deadlines are start + k * period, and cycles whose whole period has gone by are
skipped and counted. `LoopStats` keeps fixed memory (ring buffers of the most recent cycles plus
lifetime maxima and counters), so a daemon that runs for days never grows.
"""
from __future__ import annotations

import array
import math
from dataclasses import dataclass

import numpy as np


class RingBuffer:
    """The last `capacity` float samples, overwriting the oldest; percentiles over what it holds.

    The samples live in an array.array: the control loop pushes three per tick, and storing a
    float into it is a C-level item assignment (numpy's scalar assignment costs ~10x more);
    numpy reads the same memory without a copy for the percentiles.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"ring buffer capacity must be >= 1, got {capacity}")
        self._data = array.array("d", bytes(8 * capacity))
        self._capacity = capacity
        self._next = 0
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def push(self, value: float) -> None:
        self._data[self._next] = value
        self._next = (self._next + 1) % self._capacity
        if self._count < self._capacity:
            self._count += 1

    def _view(self) -> np.ndarray:
        return np.frombuffer(self._data, dtype=np.float64)

    def values(self) -> np.ndarray:
        """A copy of the held samples, oldest first."""
        data = self._view()
        if self._count < self._capacity:
            return data[: self._count].copy()
        return np.concatenate([data[self._next:], data[: self._next]])

    def percentile(self, pct: float) -> float:
        """Percentile of the held samples; NaN when empty (a summary must not invent a number)."""
        if self._count == 0:
            return math.nan
        return float(np.percentile(self._view()[: self._count], pct))

    def clear(self) -> None:
        self._next = 0
        self._count = 0


@dataclass
class DeadlineSchedule:
    """Deadlines at start + k * period; a late caller skips whole missed periods, never bursts.

    `advance(now)` is called after a cycle's work: it moves to the next deadline that is still
    worth running. A cycle is run late (at once) if its deadline passed less than a period ago;
    every cycle whose deadline is a full period or more in the past is skipped and counted.
    """

    start: float
    period: float
    k: int = 0
    skipped: int = 0

    def __post_init__(self) -> None:
        if not self.period > 0.0:
            raise ValueError(f"loop period must be > 0 s, got {self.period}")

    @property
    def deadline(self) -> float:
        return self.start + self.k * self.period

    def advance(self, now: float) -> int:
        """Step to the next deadline to run; returns how many cycles were skipped on the way."""
        latest_due = math.floor((now - self.start) / self.period)
        k_next = max(self.k + 1, latest_due)
        skipped = k_next - (self.k + 1)
        self.k = k_next
        self.skipped += skipped
        return skipped

    def wait_time(self, now: float) -> float:
        """Seconds until the current deadline (0 if it is already due)."""
        return max(0.0, self.deadline - now)


@dataclass(frozen=True)
class LoopSummary:
    """What a loop reports: periods and lateness (seconds) of recent cycles, lifetime counters."""

    cycles: int
    period_p50: float
    period_p99: float
    period_max: float
    lateness_p50: float
    lateness_p99: float
    lateness_max: float
    work_p50: float
    work_p99: float
    work_max: float
    overruns: int
    skipped: int


class LoopStats:
    """Per-cycle timing of one loop in fixed memory.

    record() takes the cycle's deadline, the time its work started and the time it ended.
    Lateness is start - deadline; the period is the time between consecutive starts; an overrun
    is a cycle whose work ended after the next deadline (it ate into the next cycle).
    """

    def __init__(self, period: float, window: int = 4096) -> None:
        if not period > 0.0:
            raise ValueError(f"loop period must be > 0 s, got {period}")
        self.period = period
        self._periods = RingBuffer(window)
        self._lateness = RingBuffer(window)
        self._work = RingBuffer(window)
        self._last_start: float | None = None
        self.cycles = 0
        self.overruns = 0
        self.skipped = 0
        self.period_max = 0.0
        self.lateness_max = 0.0
        self.work_max = 0.0

    def record(self, deadline: float, started: float, finished: float) -> None:
        lateness = started - deadline
        work = finished - started
        self._lateness.push(lateness)
        self._work.push(work)
        if lateness > self.lateness_max:      # comparisons: max() is a call, once per tick
            self.lateness_max = lateness
        if work > self.work_max:
            self.work_max = work
        if self._last_start is not None:
            period = started - self._last_start
            self._periods.push(period)
            if period > self.period_max:
                self.period_max = period
        self._last_start = started
        if finished > deadline + self.period:
            self.overruns += 1
        self.cycles += 1

    def record_skipped(self, n: int) -> None:
        if n < 0:
            raise ValueError(f"skipped cycle count must be >= 0, got {n}")
        self.skipped += n

    def summary(self) -> LoopSummary:
        return LoopSummary(
            cycles=self.cycles,
            period_p50=self._periods.percentile(50), period_p99=self._periods.percentile(99),
            period_max=self.period_max,
            lateness_p50=self._lateness.percentile(50), lateness_p99=self._lateness.percentile(99),
            lateness_max=self.lateness_max,
            work_p50=self._work.percentile(50), work_p99=self._work.percentile(99),
            work_max=self.work_max,
            overruns=self.overruns, skipped=self.skipped,
        )
