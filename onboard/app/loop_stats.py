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
    """The last `capacity` rows of `width` floats, overwriting the oldest; percentiles per column.

    The samples live in an array.array: the control loop pushes one row per tick, and storing a
    float into it is a C-level item assignment (numpy's scalar assignment costs ~10x more);
    numpy reads the same memory without a copy for the percentiles. NaN marks a missing value
    (a loop's first cycle has no period); percentiles skip it.
    """

    def __init__(self, capacity: int, width: int = 1) -> None:
        if capacity < 1:
            raise ValueError(f"ring buffer capacity must be >= 1, got {capacity}")
        if width < 1:
            raise ValueError(f"ring buffer width must be >= 1, got {width}")
        self._data = array.array("d", bytes(8 * capacity * width))
        self._capacity = capacity
        self._width = width
        self._next = 0
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def push(self, *row: float) -> None:
        i, w, d = self._next, self._width, self._data
        for j in range(w):
            d[i * w + j] = row[j]
        self._advance()

    def push3(self, a: float, b: float, c: float) -> None:
        """push(a, b, c) of a width-3 buffer without the loop (once per control tick)."""
        i = self._next * 3
        d = self._data
        d[i] = a
        d[i + 1] = b
        d[i + 2] = c
        self._advance()

    def _advance(self) -> None:
        self._next = (self._next + 1) % self._capacity
        if self._count < self._capacity:
            self._count += 1

    def _view(self) -> np.ndarray:
        return np.frombuffer(self._data, dtype=np.float64).reshape(self._capacity, self._width)

    def values(self, column: int = 0) -> np.ndarray:
        """A copy of one column of the held rows, oldest first."""
        data = self._view()[:, column]
        if self._count < self._capacity:
            return data[: self._count].copy()
        return np.concatenate([data[self._next:], data[: self._next]])

    def percentile(self, pct: float, column: int = 0) -> float:
        """Percentile of a column's held values; NaN when none (a summary must not invent a number)."""
        held = self._view()[: self._count, column]
        held = held[~np.isnan(held)]
        if held.size == 0:
            return math.nan
        return float(np.percentile(held, pct))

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
        self._cycles = RingBuffer(window, 3)      # per cycle: lateness, work, period
        self._last_start = math.nan
        self.cycles = 0
        self.overruns = 0
        self.skipped = 0
        self.period_max = 0.0
        self.lateness_max = 0.0
        self.work_max = 0.0

    def record(self, deadline: float, started: float, finished: float) -> None:
        lateness = started - deadline
        work = finished - started
        period = started - self._last_start           # NaN on the first cycle
        self._cycles.push3(lateness, work, period)
        if lateness > self.lateness_max:      # comparisons: max() is a call, once per tick
            self.lateness_max = lateness
        if work > self.work_max:
            self.work_max = work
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
        c = self._cycles
        return LoopSummary(
            cycles=self.cycles,
            period_p50=c.percentile(50, 2), period_p99=c.percentile(99, 2),
            period_max=self.period_max,
            lateness_p50=c.percentile(50, 0), lateness_p99=c.percentile(99, 0),
            lateness_max=self.lateness_max,
            work_p50=c.percentile(50, 1), work_p99=c.percentile(99, 1),
            work_max=self.work_max,
            overruns=self.overruns, skipped=self.skipped,
        )
