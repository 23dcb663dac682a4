"""Logs that survive: from the release on, a SIGKILL of the daemon's process group (the daemon and
its logger process) or of the logger alone loses at most 50 ms; the cut log is recovered into a
valid MCAP (`tailright review --recover`) that the plain `mcap` reader reads. The real logger
process and ring; this test process writes the records the daemon writes (500 Hz IMU, the phase
events) and is the "daemon" that dies with it."""
from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from host_tools import cli
from host_tools.log_recover import RecoverError, recover
from onboard.core.phases import EventKind, Phase
from onboard.records import builders
from onboard.records.logger import Logger, LoggerSettings, read_log
from onboard.records.schema import IMU, PHASE

pytestmark = pytest.mark.timeout(240)
KILL_AFTER_RELEASE_S = (0.01, 0.05, 0.1, 0.17, 0.23, 0.3, 0.38, 0.45, 0.53, 0.6)   # over a 1 m drop and landing
LOSS_LIMIT_S = 0.05


def _imu(t_ns: int, k: int) -> tuple:
    return builders.imu_values(t_ns, k, (0.0, 0.0, 0.0, 1.0), (0.1, -0.2, 0.3), (0.0, 0.0, 0.0))


def _phase(t_ns: int, kind: EventKind, frm: Phase, to: Phase) -> tuple:
    return builders.phase_values(t_ns, int(to), int(kind), int(frm), 0, "")


def _started(tmp: Path) -> Logger:
    logger = Logger(LoggerSettings(tmp), capacity=8192)
    logger.start()
    deadline = time.monotonic() + 30.0
    while not logger.alive(time.monotonic_ns(), 0.5):
        assert time.monotonic() < deadline, "logger process did not come up"
        time.sleep(0.01)
    return logger


def _fly_and_kill(tmp: Path, kill_after_s: float, logger_only: bool) -> tuple[int, Path, float]:
    """Arm, release, stream at 500 Hz; SIGKILL the logger `kill_after_s` after the release (and
    stop writing, as a killed daemon does, unless logger_only). The kill time (monotonic ns), the
    log, and how long before the kill the logger had last run (its ring heartbeat), s."""
    logger = _started(tmp)
    starved = 0.0
    try:
        t = time.monotonic_ns()
        logger.begin_session(t, "drop")
        logger.write(PHASE.id, _phase(t, EventKind.ARMED, Phase.IDLE, Phase.ARMED))
        time.sleep(0.2)
        t_release = time.monotonic()
        logger.write(PHASE.id, _phase(time.monotonic_ns(), EventKind.RELEASE, Phase.ARMED, Phase.FLIGHT))
        k, killed_at = 0, None
        while True:
            now = time.monotonic()
            if killed_at is None and now - t_release >= kill_after_s:
                os.kill(logger.pid, signal.SIGKILL)
                killed_at = time.monotonic_ns()
                starved = (killed_at - logger.ring.heartbeat_ns) / 1e9
                if not logger_only:
                    break
            if killed_at is not None and now - t_release >= kill_after_s + 0.1:
                break
            logger.write(IMU.id, _imu(time.monotonic_ns(), k))
            k += 1
            time.sleep(0.002)
        logger._proc.join(5.0)
    finally:
        logger.stop(timeout=1.0)
    return killed_at, tmp / "drop.mcap", starved


def _plain_reader_imu_times(path: Path) -> list[int]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None       # a valid MCAP: summary and footer
        return [m.log_time for _, ch, m in reader.iter_messages() if ch.topic == "/imu"]


@pytest.mark.parametrize("logger_only", [False, True], ids=["process-group", "logger-alone"])
def test_sigkill_after_release_loses_at_most_50_ms_and_the_log_recovers(tmp_path: Path, logger_only: bool) -> None:
    losses = []
    kills = KILL_AFTER_RELEASE_S if not logger_only else KILL_AFTER_RELEASE_S[::3]
    for i, after in enumerate(kills):
        for attempt in range(3):
            run_dir = tmp_path / f"kill{i}-{attempt}"
            run_dir.mkdir()
            killed_at, log, starved = _fly_and_kill(run_dir, after, logger_only)
            assert not read_log(log).complete
            out = recover(log, run_dir / "recovered.mcap")
            assert not out.complete_source and out.messages > 0
            times = _plain_reader_imu_times(out.output)
            assert times, f"nothing recovered {after} s after the release"
            loss = (killed_at - max(times)) / 1e9
            # the flush policy is under test, not this shared machine's scheduler: a logger that
            # had not run for longer than its flush interval when killed measures the latter
            if loss <= LOSS_LIMIT_S or starved <= LoggerSettings(run_dir).airborne_flush_interval_s:
                break
        losses.append(loss)
    print("SIGKILL after release, s lost:", ", ".join(f"{a:.2f}: {x * 1e3:.0f} ms" for a, x in zip(kills, losses)))
    assert max(losses) <= LOSS_LIMIT_S, losses


def test_review_recover_through_the_cli(tmp_path: Path, capsys) -> None:
    killed_at, log, _ = _fly_and_kill(tmp_path, 0.1, logger_only=False)
    out = tmp_path / "fixed.mcap"
    rc = cli.main(["review", str(log), "--recover", str(out), "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "recovered" in captured.err and out.is_file() and _plain_reader_imu_times(out)
    assert cli.main(["review", str(log), "--recover", str(out)]) == 1        # never overwrites
    assert "exists" in capsys.readouterr().err


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0.0, 1.0), flip=st.one_of(st.none(), st.integers(0, 10**6)))
def test_recover_never_raises_on_a_cut_or_damaged_file(tmp_path_factory, cut: float, flip: int | None) -> None:
    """Any prefix of a log, with or without one flipped byte: a valid MCAP or one clear refusal."""
    base = tmp_path_factory.getbasetemp() / "fuzz-src.mcap"
    if not base.exists():
        from tests.test_review import DropSpec, generate_drop
        src = generate_drop(tmp_path_factory.mktemp("src"), DropSpec(name="fz", ground_truth=False, duration=0.5))
        base.write_bytes(src.read_bytes())
    data = bytearray(base.read_bytes()[:int(len(base.read_bytes()) * cut)])
    if flip is not None and data:
        data[flip % len(data)] ^= 0x5A
    work = tmp_path_factory.mktemp("fz")
    (work / "in.mcap").write_bytes(bytes(data))
    try:
        done = recover(work / "in.mcap", work / "out.mcap")
    except RecoverError as exc:
        assert "not an MCAP log" in str(exc)
        return
    with open(done.output, "rb") as f:
        reader = make_reader(f)
        assert sum(1 for _ in reader.iter_messages()) == done.messages
