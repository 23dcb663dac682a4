"""Loop pacing and timing statistics (virtual time only: tests never measure the wall clock)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.app.loop_stats import DeadlineSchedule, LoopStats, RingBuffer

PERIOD = 0.002


def test_ring_buffer_keeps_only_the_latest_in_order() -> None:
    ring = RingBuffer(4)
    assert math.isnan(ring.percentile(50))
    for v in range(1, 7):
        ring.push(float(v))
    assert len(ring) == 4
    np.testing.assert_array_equal(ring.values(), [3.0, 4.0, 5.0, 6.0])
    assert ring.percentile(100) == 6.0
    assert ring.percentile(0) == 3.0
    ring.clear()
    assert len(ring) == 0


def test_ring_buffer_rejects_zero_capacity() -> None:
    with pytest.raises(ValueError, match="capacity"):
        RingBuffer(0)


def test_schedule_has_no_drift_when_on_time() -> None:
    sched = DeadlineSchedule(start=10.0, period=PERIOD)
    for k in range(1, 1001):
        # Work of 0.7 ms per cycle: a sleep-after-work loop would drift by 0.7 s over 1000 cycles.
        assert sched.advance(sched.deadline + 0.0007) == 0
        assert sched.k == k
    assert sched.deadline == pytest.approx(10.0 + 1000 * PERIOD, abs=1e-12)
    assert sched.skipped == 0


def test_schedule_runs_slightly_late_cycle_without_skipping() -> None:
    sched = DeadlineSchedule(start=0.0, period=PERIOD)
    # Work ended 0.5 period after the next deadline: that cycle runs late, none is skipped.
    assert sched.advance(1.5 * PERIOD) == 0
    assert sched.k == 1
    assert sched.wait_time(1.5 * PERIOD) == 0.0


def test_schedule_skips_whole_missed_periods_and_never_bursts() -> None:
    sched = DeadlineSchedule(start=0.0, period=PERIOD)
    # A 10.3-period stall: deadlines 1..9 are over a period old and are skipped; 10 runs late.
    now = 10.3 * PERIOD
    assert sched.advance(now) == 9
    assert sched.k == 10
    assert sched.skipped == 9
    # The next cycle is back on the grid: it waits for deadline 11 instead of running at once.
    assert sched.advance(now + 0.0001) == 0
    assert sched.k == 11
    assert sched.wait_time(now + 0.0001) == pytest.approx(11 * PERIOD - now - 0.0001)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(min_value=0.0, max_value=20 * PERIOD), min_size=1, max_size=50))
def test_schedule_invariants(works: list[float]) -> None:
    """Deadlines stay on the grid, never run more than one period late, every cycle is accounted."""
    sched = DeadlineSchedule(start=1.0, period=PERIOD)
    now = 1.0
    ran = 1
    for work in works:
        now = max(now, sched.deadline) + work
        sched.advance(now)
        ran += 1
        assert sched.deadline > now - PERIOD - 1e-12
        assert (sched.deadline - 1.0) / PERIOD == pytest.approx(sched.k)
    assert ran + sched.skipped == sched.k + 1


def test_schedule_rejects_bad_period() -> None:
    with pytest.raises(ValueError, match="period"):
        DeadlineSchedule(start=0.0, period=0.0)


def test_loop_stats_counts_lateness_overruns_and_skips() -> None:
    stats = LoopStats(PERIOD, window=16)
    lateness = [0.0001, 0.0002, 0.0001, 0.0030]
    for k, late in enumerate(lateness):
        deadline = k * PERIOD
        start = deadline + late
        # Cycle 3 is 3 ms late and works 0.5 ms: it ends after deadline + period: an overrun.
        stats.record(deadline, start, start + 0.0005)
    stats.record_skipped(2)
    s = stats.summary()
    assert s.cycles == 4
    assert s.overruns == 1
    assert s.skipped == 2
    assert s.lateness_max == pytest.approx(0.003)
    assert s.lateness_p50 == pytest.approx(0.00015)
    assert s.work_p50 == pytest.approx(0.0005)
    assert s.period_max == pytest.approx(PERIOD + 0.0029)
    # Periods between starts: 2.1 ms, 1.9 ms, 4.9 ms.
    assert s.period_p50 == pytest.approx(0.0021)


def test_loop_stats_memory_is_bounded_and_max_is_lifetime() -> None:
    stats = LoopStats(PERIOD, window=8)
    stats.record(0.0, 0.01, 0.011)  # an early large lateness falls out of the window...
    for k in range(1, 100):
        stats.record(k * PERIOD, k * PERIOD, k * PERIOD + 0.0001)
    s = stats.summary()
    assert s.lateness_p99 == pytest.approx(0.0)
    assert s.lateness_max == pytest.approx(0.01)  # ...but the lifetime maximum keeps it
    assert len(stats._cycles) == 8


def test_loop_stats_rejects_negative_skips() -> None:
    with pytest.raises(ValueError, match="skipped"):
        LoopStats(PERIOD).record_skipped(-1)


def test_summary_fills_a_loop_stats_log_record() -> None:
    from onboard.records.schema import LOOP_STATS, fill_loop_stats, to_message
    stats = LoopStats(PERIOD)
    for k in range(5):
        stats.record(k * PERIOD, k * PERIOD + 0.0001, k * PERIOD + 0.0003)
    stats.record_skipped(3)
    rec = LOOP_STATS.new_record()
    fill_loop_stats(rec, 42, "control", stats.summary())
    msg = to_message(LOOP_STATS, rec.tobytes())
    assert msg["loop"] == "control" and msg["cycles"] == 5 and msg["skipped"] == 3
    assert msg["lateness_p50_s"] == pytest.approx(0.0001)
    assert msg["period_max_s"] == pytest.approx(PERIOD)


def test_ring_buffer_rows_keep_columns_apart_and_skip_missing_values() -> None:
    ring = RingBuffer(3, width=3)
    for k in range(5):
        ring.push3(float(k), 10.0 + k, math.nan if k == 0 else 100.0 + k)
    assert len(ring) == 3
    np.testing.assert_array_equal(ring.values(1), [12.0, 13.0, 14.0])
    assert ring.percentile(0, 2) == 102.0
    first = RingBuffer(2, width=3)
    first.push(1.0, 2.0, math.nan)          # only a first cycle: no period yet
    assert math.isnan(first.percentile(50, 2)) and first.percentile(50, 0) == 1.0
