"""Log records, the non-blocking ring, MCAP round trip and recovery after SIGKILL."""
from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import NonSeekingReader, make_reader

from onboard.records.logger import Logger, LoggerCore, LoggerSettings, read_log, session_path
from onboard.records import builders
from onboard.records.schema import (
    CHANNELS,
    COMMANDS,
    CONTROL,
    IMU,
    PHASE,
    SESSION,
    SESSION_END,
    SESSION_START,
    TAIL_STATE,
    LogRing,
    detail_bytes,
    json_schema,
    record_struct,
    set_detail,
    to_message,
)
from onboard.core.phases import EventKind, FaultReason, Phase


class FakeQueue:
    """The metadata queue's get_nowait side, for the in-process logger core."""

    def __init__(self, items=()) -> None:
        self.items = list(items)

    def get_nowait(self):
        import queue
        if not self.items:
            raise queue.Empty
        return self.items.pop(0)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def imu_values(t_ns: int, k: int) -> tuple:
    return builders.imu_values(t_ns, k, (0.0, 0.0, math.sin(k * 1e-3), math.cos(k * 1e-3)), (0.1 * k, -0.2, 0.3),
                               (0.0, 0.0, 9.81))


def imu_record(t_ns: int, k: int) -> np.ndarray:
    rec = IMU.new_record()
    rec["t_ns"] = t_ns
    rec["sensor_timestamp"] = k
    rec["quat_xyzw"] = (0.0, 0.0, math.sin(k * 1e-3), math.cos(k * 1e-3))
    rec["gyro_rad_s"] = (0.1 * k, -0.2, 0.3)
    rec["acc_m_s2"] = (0.0, 0.0, 9.81)
    return rec


def session_record(t_ns: int, action: int, no: int, name: str = "") -> np.ndarray:
    rec = SESSION.new_record()
    rec["t_ns"], rec["action"], rec["session"], rec["name"] = t_ns, action, no, name.encode()
    return rec


def phase_record(t_ns: int, phase: Phase, event: EventKind, detail: str) -> np.ndarray:
    rec = PHASE.new_record()
    rec["t_ns"], rec["phase"], rec["event"], rec["phase_from"] = t_ns, phase, event, Phase.ARMED
    rec["fault"] = FaultReason.NONE
    set_detail(rec, detail)
    return rec


@pytest.fixture
def ring():
    r = LogRing.create(capacity=64)
    yield r
    r.close()


def test_every_channel_has_a_valid_json_schema() -> None:
    ids = [c.id for c in CHANNELS]
    assert len(set(ids)) == len(ids)
    for spec in CHANNELS:
        schema = json_schema(spec)
        assert schema["type"] == "object" and set(schema["required"]) == set(spec.dtype.names)
        assert schema["properties"]["t_ns"]["type"] == "integer"
        msg = to_message(spec, spec.new_record().tobytes())
        assert set(msg) == set(spec.dtype.names)
        json.dumps(msg, allow_nan=False)


def test_to_message_names_enums_and_nulls_nan() -> None:
    rec = phase_record(5, Phase.FLIGHT, EventKind.RELEASE, "free fall, plan p0 \u00b0")
    msg = to_message(PHASE, rec.tobytes())
    assert msg == {"t_ns": 5, "phase": "flight", "event": "release", "phase_from": "armed",
                   "fault": "none", "detail": "free fall, plan p0 \u00b0"}
    c = CONTROL.new_record()
    c["attitude_error_rad"] = math.nan
    c["tau_out"] = (1.0, math.inf, 0.0)
    msg = to_message(CONTROL, c.tobytes())
    assert msg["attitude_error_rad"] is None and msg["tau_out"] == [1.0, None, 0.0]
    assert len(msg["tangent_error"]) == 18


def test_detail_truncates_on_a_character_boundary() -> None:
    rec = PHASE.new_record()
    set_detail(rec, "\u00e9" * 100)  # 200 bytes of UTF-8 into a 120-byte field
    assert to_message(PHASE, rec.tobytes())["detail"] == "\u00e9" * 60


def test_ring_round_trip_in_order(ring: LogRing) -> None:
    for k in range(10):
        assert ring.put(IMU.id, imu_record(k, k))
    got = list(ring.drain())
    assert [ch for ch, _ in got] == [IMU.id] * 10
    assert [to_message(IMU, p)["sensor_timestamp"] for _, p in got] == list(range(10))
    assert list(ring.drain()) == []


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**63 - 1), st.lists(st.floats(allow_nan=False), min_size=34, max_size=34),
       st.integers(0, 18), st.booleans())
def test_put_values_writes_the_same_bytes_as_put(t_ns: int, xs: list[float], n: int, sat: bool) -> None:
    ring = LogRing.create(4)
    try:
        values = (t_ns, *xs[:23], n, *xs[23:], sat)
        rec = CONTROL.new_record()
        record_struct(CONTROL).pack_into(rec.view(np.uint8).data, 0, *values)
        assert ring.put_values(CONTROL.id, values) and ring.put(CONTROL.id, rec)
        (c1, p1), (c2, p2) = ring.drain()
        assert c1 == c2 == CONTROL.id and p1 == p2 == rec.tobytes()
        assert to_message(CONTROL, p1)["n_tangent"] == n
        with pytest.raises(ValueError, match="log channel 99"):
            ring.put_values(99, values)
    finally:
        ring.close()


def test_put_values_drops_when_full(ring: LogRing) -> None:
    values = tuple(imu_record(0, 0)[0].tolist())
    flat = (values[0], values[1], *values[2], *values[3], *values[4])
    results = [ring.put_values(IMU.id, flat) for _ in range(70)]
    assert results == [True] * 64 + [False] * 6 and ring.dropped == 6
    assert {p for _, p in ring.drain()} == {imu_record(0, 0).tobytes()}


def test_unpublished_records_appear_at_the_next_publish_in_order(ring: LogRing) -> None:
    """A tick writes its records with publish=False and publishes once: the consumer sees none
    of them before, all of them after, in write order; a full ring still drops and counts."""
    flat = lambda k: (k, k, *(0.5 * k,) * 10)  # noqa: E731 - IMU values: t_ns, timestamp, 10 floats
    assert all(ring.put_values(IMU.id, flat(k), False) for k in range(3))
    assert list(ring.drain()) == []
    assert ring.publish()
    got = [np.frombuffer(p, IMU.dtype)[0]["t_ns"] for _, p in ring.drain()]
    assert got == [0, 1, 2]
    ring.put_values(IMU.id, flat(3), False)
    ring.put_values(IMU.id, flat(4))               # a publishing put takes the earlier one along
    assert [np.frombuffer(p, IMU.dtype)[0]["t_ns"] for _, p in ring.drain()] == [3, 4]
    results = [ring.put_values(IMU.id, flat(k), False) for k in range(70)]
    assert results == [True] * 64 + [False] * 6 and ring.dropped == 6
    assert ring.publish() and len(list(ring.drain())) == 64


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**63 - 1), st.sampled_from(list(EventKind)), st.sampled_from(list(Phase)),
       st.text(max_size=140))
def test_phase_record_from_values_matches_the_filled_record(t_ns: int, kind: EventKind, phase: Phase,
                                                             detail: str) -> None:
    """The daemon's fast path for event records (put_values with detail_bytes) writes the bytes
    the numpy record with set_detail holds."""
    ring = LogRing.create(4)
    try:
        rec = PHASE.new_record()
        rec["t_ns"], rec["phase"], rec["event"], rec["phase_from"], rec["fault"] = t_ns, phase, kind, 0, 3
        set_detail(rec, detail)
        assert ring.put(PHASE.id, rec)
        assert ring.put_values(PHASE.id, (t_ns, int(phase), int(kind), 0, 3, detail_bytes(detail)))
        (_, p1), (_, p2) = ring.drain()
        assert p1 == p2 == rec.tobytes()
    finally:
        ring.close()


def _tick_records(k: int) -> tuple[tuple[int, ...], tuple[tuple, ...]]:
    """A control tick's records as the daemon writes them (IMU, tail state, commands, control)."""
    imu = (k, k, *(0.5 * k,) * 10)
    tail = (k, *(0.25 * k,) * 11)
    commands = (k, 1, 2, *(-0.5 * k,) * 11, 3, 0)        # ..., sent, send_failed
    control = (k, 0.1 * k, *(0.1,) * 4, *(0.2 * k,) * 18, 16, *(0.3,) * 9, 0.4, math.nan, 1)
    return (IMU.id, TAIL_STATE.id, COMMANDS.id, CONTROL.id), (imu, tail, commands, control)


@pytest.mark.parametrize("capacity", [64, 6, 7])
def test_put_many_writes_what_put_values_writes(capacity: int) -> None:
    """The tick's group write gives the consumer the same bytes, in the same order, as one
    put_values per record: in the middle of the ring and across its end (capacity 6 and 7 put
    groups astride the wrap); unpublished until the publish."""
    one, many = LogRing.create(capacity), LogRing.create(capacity)
    try:
        for k in range(9):
            channels, records = _tick_records(k)
            cut = 1 + k % 3                      # groups of 1..4 records, as the daemon's ticks vary
            channels, records = channels[-cut - 1:], records[-cut - 1:]
            for c, r in zip(channels, records):
                assert one.put_values(c, r, False)
            one.publish()
            assert many.put_many(channels, records, publish=False) == 0
            if capacity == 64:                   # (a small ring publishes to see its free slots)
                assert list(many.drain()) == []  # not published yet
            assert many.publish()
            assert list(many.drain()) == list(one.drain())
    finally:
        one.close()
        many.close()


def test_put_many_drops_what_does_not_fit_and_counts_it(ring: LogRing) -> None:
    channels, records = _tick_records(1)
    results = [ring.put_many(channels, records) for _ in range(17)]   # 68 records, 64 slots
    assert results == [0] * 16 + [4] and ring.dropped == 4
    assert len(list(ring.drain())) == 64
    with pytest.raises(ValueError, match="log channel 99"):
        ring.put_many((99,), ((0,),))


def test_ring_full_drops_and_counts_without_blocking(ring: LogRing) -> None:
    results = [ring.put(IMU.id, imu_record(k, k)) for k in range(100)]
    assert results == [True] * 64 + [False] * 36
    assert ring.dropped == 36 and ring.dropped_total == 36
    assert len(list(ring.drain())) == 64
    assert ring.put(IMU.id, imu_record(0, 0))  # space again once the consumer freed it


def test_put_never_waits_for_the_consumer_lock(ring: LogRing) -> None:
    """With the index lock held by the consumer, put() returns at once and publishes later."""
    ring.handle.lock.acquire()
    done = threading.Event()
    results = []

    def producer() -> None:
        results.extend(ring.put(IMU.id, imu_record(k, k)) for k in range(5))
        done.set()

    th = threading.Thread(target=producer)
    th.start()
    assert done.wait(5.0), "put() blocked on the lock"
    th.join()
    assert results == [True] * 5 and ring.deferred >= 5
    ring.handle.lock.release()
    assert list(ring.drain()) == []  # written but not yet published
    assert ring.publish()
    assert len(list(ring.drain())) == 5


def test_ring_rejects_bad_sizes() -> None:
    with pytest.raises(ValueError, match="slot_size"):
        LogRing.create(capacity=4, slot_size=16)
    with pytest.raises(ValueError, match="capacity"):
        LogRing.create(capacity=0)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=12), max_size=30))
def test_ring_never_loses_or_reorders_accepted_records(batches: list[int]) -> None:
    r = LogRing.create(capacity=8)
    try:
        sent, got, k = [], [], 0
        for b in batches:
            for _ in range(b):
                if r.put(IMU.id, imu_record(k, k)):
                    sent.append(k)
                k += 1
            got += [to_message(IMU, p)["sensor_timestamp"] for _, p in r.drain(max_records=5)]
        got += [to_message(IMU, p)["sensor_timestamp"] for _, p in r.drain()]
        assert got == sent
        assert r.dropped == k - len(sent)
    finally:
        r.close()


def test_session_path_is_safe_and_never_overwrites(tmp_path: Path) -> None:
    p = session_path(tmp_path, "../2026-12-14 drop #1")
    assert p.parent == tmp_path and p.name == "2026-12-14_drop_1.mcap"
    p.touch()
    assert session_path(tmp_path, "../2026-12-14 drop #1").name == "2026-12-14_drop_1-1.mcap"


def test_logger_settings_reject_slow_flush(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="flush_interval_s"):
        LoggerSettings(tmp_path, flush_interval_s=1.0)


def test_mcap_round_trip_with_metadata_and_sessions(tmp_path: Path, ring: LogRing) -> None:
    meta = {"config": {"robot_hash": "ab" * 32, "yaml": "robot: a1_tail\n"},
            "library": {"name": "active.tlib", "digest": "cd" * 32}}
    core = LoggerCore(ring, LoggerSettings(tmp_path), FakeQueue([(1, meta)]), clock=Clock())
    ring.put(IMU.id, imu_record(1, 0))  # before any session: not logged, counted
    ring.put(SESSION.id, session_record(10, SESSION_START, 1, "drop-001"))
    for k in range(20):
        ring.put(IMU.id, imu_record(100 + k, k))
    ring.put(PHASE.id, phase_record(200, Phase.FLIGHT, EventKind.RELEASE, "free fall, plan p0"))
    ring.put(SESSION.id, session_record(300, SESSION_END, 1))
    ring.put(SESSION.id, session_record(400, SESSION_START, 2, "drop-002"))
    ring.put(IMU.id, imu_record(500, 99))
    ring.put(SESSION.id, session_record(600, SESSION_END, 2))
    core.step()
    core.close()
    assert core.counters.outside_session == 1 and core.counters.sessions == 2
    assert [p.name for p in core.paths] == ["drop-001.mcap", "drop-002.mcap"]

    log = read_log(core.paths[0])
    assert log.complete and log.error == ""
    clock = log.metadata.pop("clock")      # the logger's own: the system clock on the robot
    assert log.metadata == meta
    offset = int(clock["epoch_offset_ns"])
    assert clock["time_base"] == "system" and clock["synchronized"] in ("yes", "no", "unknown")
    assert abs(offset - (time.time_ns() - time.monotonic_ns())) < 5e9   # UTC = monotonic + offset
    imu = log.messages["/imu"]
    assert [m["sensor_timestamp"] for m in imu] == list(range(20))
    assert imu[3]["gyro_rad_s"] == [pytest.approx(0.3), -0.2, 0.3]
    assert log.messages["/phase"][0]["event"] == "release"
    assert [m["action"] for m in log.messages["/session"]] == ["start", "end"]
    assert read_log(core.paths[1]).messages["/imu"][0]["sensor_timestamp"] == 99

    # The standard reader: summary present, JSON-schema channels, times in ns.
    with open(core.paths[0], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 24   # + the event on /log
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas["imu"].encoding == "jsonschema"
        assert all(c.message_encoding == "json" for c in summary.channels.values())
        times = [m.log_time for _, c, m in reader.iter_messages(topics=["/imu"])]
        assert times == [offset + t for t in range(100, 120)]   # epoch ns, the intervals exact


def test_flush_timer_makes_data_readable_while_open(tmp_path: Path, ring: LogRing) -> None:
    clock = Clock()
    core = LoggerCore(ring, LoggerSettings(tmp_path, flush_interval_s=0.25), FakeQueue(), clock=clock)
    ring.put(SESSION.id, session_record(0, SESSION_START, 1, "open"))
    core.step()
    ring.put(IMU.id, imu_record(1, 1))
    clock.t = 0.1
    core.step()
    assert read_log(core.paths[0]).messages["/imu"] == []  # still in the open chunk
    clock.t = 0.3
    core.step()  # timer: chunk closed and flushed
    log = read_log(core.paths[0])
    assert not log.complete and "incomplete" in log.error
    assert [m["sensor_timestamp"] for m in log.messages["/imu"]] == [1]
    ring.put(PHASE.id, phase_record(2, Phase.RETRACT, EventKind.RETRACT, "attitude"))
    fsyncs = core.counters.fsyncs
    clock.t = 0.31
    core.step()  # a phase record flushes and fsyncs at once
    assert core.counters.fsyncs == fsyncs + 1
    assert read_log(core.paths[0]).messages["/phase"][0]["phase"] == "retract"
    core.close()


def test_bad_records_are_counted_not_written(tmp_path: Path, ring: LogRing) -> None:
    core = LoggerCore(ring, LoggerSettings(tmp_path), FakeQueue(), clock=Clock())
    ring.put(SESSION.id, session_record(0, SESSION_START, 1, "bad"))
    ring.put(99, imu_record(1, 1))                # unknown channel id
    ring.put(PHASE.id, imu_record(2, 2))          # wrong size for the channel
    rec = phase_record(3, Phase.FLIGHT, EventKind.RELEASE, "x")
    rec["phase"] = 200                            # unknown enum code: logged, named as unknown
    ring.put(PHASE.id, rec)
    core.step()
    core.close()
    assert core.counters.unknown_channel == 1 and core.counters.bad_records == 1
    assert read_log(core.paths[0]).messages["/phase"][0]["phase"] == "unknown_200"


def _read_with_nonseeking_reader(path: Path) -> list[int]:
    """What any MCAP tool can get out of a cut-off file: messages in file order until the cut."""
    stamps = []
    with open(path, "rb") as f:
        try:
            for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                if channel.topic == "/imu":
                    stamps.append(json.loads(message.data)["sensor_timestamp"])
        except Exception:  # the truncated tail: everything before it has been yielded
            pass
    return stamps


@pytest.mark.timeout(60)
def test_sigkill_keeps_everything_older_than_half_a_second(tmp_path: Path) -> None:
    logger = Logger(LoggerSettings(tmp_path, flush_interval_s=0.25), capacity=4096)
    logger.start()
    try:
        deadline = time.monotonic() + 30.0
        while not logger.alive(time.monotonic_ns(), 0.5):  # spawn + imports take a while
            assert time.monotonic() < deadline, "logger process did not come up"
            time.sleep(0.01)
        logger.begin_session(time.monotonic_ns(), "killed", {"config": {"robot": "a1_tail"}})
        put_times = []
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 1.5:  # 500 Hz for 1.5 s
            assert logger.write(IMU.id, imu_values(time.monotonic_ns(), k))
            put_times.append(time.monotonic())
            k += 1
            time.sleep(0.002)
        t_kill = time.monotonic()
        os.kill(logger.pid, signal.SIGKILL)
        logger._proc.join(5.0)
    finally:
        logger.stop(timeout=1.0)
    path = tmp_path / "killed.mcap"
    log = read_log(path)
    assert not log.complete and "incomplete" in log.error
    assert log.metadata["config"] == {"robot": "a1_tail"} and set(log.metadata) == {"config", "clock"}
    stamps = [m["sensor_timestamp"] for m in log.messages["/imu"]]
    must_have = [i for i, t in enumerate(put_times) if t <= t_kill - 0.5]
    # ~500 on a quiet machine; a loaded one oversleeps the 2 ms (what is checked is the order and
    # completeness below, not the producer's rate)
    assert len(must_have) > 50
    print(f"SIGKILL: {len(put_times)} put, {len(stamps)} recovered, {len(must_have)} required")
    assert stamps[:len(must_have)] == must_have  # in order, nothing missing up to 0.5 s before
    assert stamps == list(range(len(stamps)))
    assert _read_with_nonseeking_reader(path) == stamps
    with open(path, "rb") as f, pytest.raises(Exception):
        make_reader(f).get_summary()  # why our reader does not use the summary
