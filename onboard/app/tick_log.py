"""The daemon's side of the log: sessions, the tick's records, events, health and loop timing.

Every record is built by records.builders and goes to the sink through one interface
(`LogSink.write` / `write_many`); the tick's records and its event records are published
together at the end of the tick. A full ring or a failing sink is counted, never raised.
"""
from __future__ import annotations

import logging
from typing import Any

from onboard.app.counters import DaemonCounters
from onboard.app.loop_stats import LoopSummary
from onboard.app.ports import LogSink
from onboard.core.estimator import Estimate
from onboard.core.phases import Event, EventKind, State
from onboard.records import builders
from onboard.records.schema import COMMANDS, CONTROL, HEALTH, IMU, JOURNAL, LOOP_STATS, PHASE, TAIL_STATE

log = logging.getLogger("tailrightd")

_TAIL_COMMANDS = (TAIL_STATE.id, COMMANDS.id)        # the tick's record groups, in ring order
_TAIL_COMMANDS_CONTROL = (TAIL_STATE.id, COMMANDS.id, CONTROL.id)
_IMU_TAIL_COMMANDS = (IMU.id, *_TAIL_COMMANDS)
_IMU_TAIL_COMMANDS_CONTROL = (IMU.id, *_TAIL_COMMANDS_CONTROL)
_PHASE_ID, _HEALTH_ID, _LOOP_STATS_ID, _JOURNAL_ID = PHASE.id, HEALTH.id, LOOP_STATS.id, JOURNAL.id
_EV_FAULT = EventKind.FAULT


class TickLog:
    """Records into the sink; counters.log_drops counts what the sink refused."""

    def __init__(self, sink: LogSink, session_prefix: str, counters: DaemonCounters) -> None:
        self.sink = sink
        self.session_prefix = session_prefix
        self.counters = counters
        self._session_no = 0
        self._session_open = False

    def tick(self, now: float, est: Estimate, fresh: bool, tail_mode: int, length_mode: int,
             setpoints: Any, length_rate: float, vesc_current: float, control: tuple[Any, ...] | None,
             sent: int = 0, send_failed: int = 0) -> None:
        """The tick's records (IMU if fresh, tail state, commands, control while tracking) in
        consecutive ring slots, published together with the tick's event records."""
        t_ns = int(now * 1e9)
        tail = builders.tail_state_values(t_ns, est, vesc_current)
        pa, pb = setpoints
        commands = builders.commands_values(t_ns, tail_mode, length_mode, pa, pb, length_rate, sent, send_failed)
        if fresh:
            imu = builders.imu_values(int(est.t * 1e9), est.sensor_timestamp, est.quat, est.omega, est.acc)
            if control is None:
                failed = self.sink.write_many(_IMU_TAIL_COMMANDS, (imu, tail, commands))
            else:
                failed = self.sink.write_many(_IMU_TAIL_COMMANDS_CONTROL, (imu, tail, commands, control))
        elif control is None:
            failed = self.sink.write_many(_TAIL_COMMANDS, (tail, commands))
        else:
            failed = self.sink.write_many(_TAIL_COMMANDS_CONTROL, (tail, commands, control))
        self.counters.log_drops += failed

    def event(self, ev: Event, state: State) -> None:
        """An event's record, unpublished: the tick's records publish it."""
        fault = int(state.fault) if ev.kind == _EV_FAULT else 0
        values = builders.phase_values(int(ev.t * 1e9), int(ev.phase_to), int(ev.kind), int(ev.phase_from),
                                       fault, ev.detail)
        if not self.sink.write(_PHASE_ID, values, False):
            self.counters.log_drops += 1

    def health(self, values: tuple[Any, ...]) -> None:
        if not self.sink.write(_HEALTH_ID, values):
            self.counters.log_drops += 1

    def loop_stats(self, t_ns: int, summaries: dict[str, LoopSummary]) -> None:
        for name, summary in summaries.items():
            if not self.sink.write(_LOOP_STATS_ID, builders.loop_stats_values(t_ns, name, summary)):
                self.counters.log_drops += 1

    def journal(self, lines: list[tuple[float, int, str, str]]) -> None:
        """Journal lines (app.journal) as JOURNAL records; only an open session keeps them."""
        for t, level, name, text in lines:
            if not self.sink.write(_JOURNAL_ID, builders.journal_values(int(t * 1e9), level, name, text)):
                self.counters.log_drops += 1

    def alive(self, now: float) -> bool:
        return bool(self.sink.alive(int(now * 1e9)))

    def failure(self, now: float) -> str:
        """Why the sink is not alive ("" if it is), in the sink's words where it has them."""
        failure = getattr(self.sink, "failure", None)
        if failure is not None:
            return str(failure(int(now * 1e9)))
        return "" if self.alive(now) else "log sink not alive"

    def begin_session(self, now: float, metadata: dict[str, dict[str, str]]) -> None:
        """A new log file (at arming); the ARMED event is its first record."""
        self.end_session(now)
        self._session_no += 1
        try:
            self.sink.begin_session(int(now * 1e9), f"{self.session_prefix}-{self._session_no:03d}", metadata)
            self._session_open = True
        except Exception as exc:  # noqa: BLE001
            self.counters.log_drops += 1
            log.warning("log session start failed: %r", exc)

    def metadata(self, metadata: dict[str, dict[str, str]]) -> None:
        """Metadata records for the open session (outside the tick: a queue put)."""
        if not self._session_open:
            return
        try:
            self.sink.add_session_metadata(metadata)
        except Exception as exc:  # noqa: BLE001
            log.warning("log metadata failed: %r", exc)

    def end_session(self, now: float) -> None:
        if not self._session_open:
            return
        self._session_open = False
        try:
            self.sink.end_session(int(now * 1e9))
        except Exception as exc:  # noqa: BLE001
            log.warning("log session end failed: %r", exc)
