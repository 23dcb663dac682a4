"""tailrightd's life cycle: devices up, the three loops, commands in, the tick wired together.

One asyncio loop runs everything the control tick needs. The tick is paced by the IMU
(app.pacing) and runs in three synchronous steps (app.tick): read the devices into one
`TickInputs`, decide one `TickResult`, write it to the devices (app.outputs) and the log
(app.tick_log). Telemetry (50 Hz) and health (10 Hz) run on absolute deadlines of the injected
clock, skipping and counting missed cycles.

Safety reactions are the phase machine's (core.phases): IMU silence, motor or VESC reply
timeout, bus-off, retraction stall, over-temperature and a motor's own error code latch FAULT,
whose action is zero tail torque with damping in the motors and the VESC stopped. A tick that
raises is reported to the next tick as a fault with its reason, after safe outputs.

systemd: READY=1 when the devices are up, WATCHDOG=1 only from a tick that ran on a fresh IMU
sample and finished, while the health loop is alive; STATUS= the phase, its fault, what is
missing for arming.
"""
from __future__ import annotations

import asyncio
import logging
import math
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from onboard.app.devices import DaemonError, Devices, Transports
from onboard.app.library_manager import LibraryManager
from onboard.app.counters import DaemonCounters
from onboard.app.loop_stats import LoopStats, LoopSummary
from onboard.app.journal import JournalCapture
from onboard.app.journal import attach as attach_journal
from onboard.app.journal import detach as detach_journal
from onboard.app.loops import run_periodic
from onboard.app.outputs import Outputs
from onboard.app.pacing import ImuPacer
from onboard.app.rt import FlightGc
from onboard.app.ports import Link, LogSink, Notifier
from onboard.app.status import DaemonStatus, daemon_status, journal_event, link_status, status_line, summary_text
from onboard.app.tick import Decider, TickInputs, TickResult
from onboard.app.tick_log import TickLog
from onboard.app.watches import ArmOutcome, LoggerWatch
from onboard.core.estimator import Estimator
from onboard.core.phases import (ARMED_PHASES, Command, Event, EventKind, FaultReason, Phase, PhaseConfig,
                                 State, failing_checks, is_motor_error, motor_fault, motor_temperature)
from onboard.core.safety import TailSafety
from onboard.control.leg_postures import LegPostures
from onboard.drivers.legs import LegPort
from onboard.drivers.transmission import Differential
from onboard.link.mavlink import LinkStatus
from onboard.plans.tlib import Library
from onboard.records import builders
from onboard.records.metadata import limits_metadata

if TYPE_CHECKING:
    from onboard.config import OnboardConfig

__all__ = ["Daemon", "DaemonError", "DaemonStatus", "Transports", "LogSink"]

log = logging.getLogger("tailrightd")

LOOP_NAMES = ("control", "telemetry", "health")
SUMMARY_PERIOD_S = 1.0       # loop percentiles cost ~0.1 ms each: refreshed once a second
JOURNAL_PERIOD_S = 60.0      # and written to the journal once a minute
WATCHDOG_DEFAULT_PERIOD_S = 0.1
VESC_TIMEOUT_RETRY_S = 2.0   # a VESC whose command timeout is not verified: read it again this often
HEALTH_STALE_S = 1.0         # the watchdog also needs a health loop that ran this recently

_EV_ARMED, _EV_RELEASE, _EV_DISARMED, _EV_FAULT = (EventKind.ARMED, EventKind.RELEASE, EventKind.DISARMED,
                                                   EventKind.FAULT)
_EV_ARM_REFUSED = EventKind.ARM_REFUSED
_NO_COMMAND, _NO_FAULT = Command.NONE, (FaultReason.NONE, "")


def _valid_height(height: Any) -> bool:
    return (not isinstance(height, bool) and isinstance(height, (int, float))
            and math.isfinite(height) and 0.0 <= height <= 100.0)


class Daemon:
    """The onboard daemon. `await start()`, `await run()` (until `stop()`), commands in between."""

    def __init__(self, cfg: OnboardConfig, *, clock: Callable[[], float], transports: Transports,
                 legs: LegPort | None = None, notifier: Notifier | None = None,
                 log_sink: LogSink | None = None, link: Link | None = None,
                 session_prefix: str = "tailright", load_in_thread: bool = True, journal: bool = False) -> None:
        """journal: also log the daemon's journal lines (app.journal; tailrightd does, a lockstep
        harness does not: its lines may carry wall-clock figures, and its logs must repeat)."""
        self.cfg = cfg
        self._limits_metadata = limits_metadata(cfg)   # each session's metadata "limits"
        self.clock = clock
        self.transports = transports
        self.legs = legs
        self.notifier = notifier
        self.link = link
        self.counters = DaemonCounters()
        robot = cfg.robot
        self.differential = Differential.from_config(cfg.differential, cfg.tail_motors)
        self.safety = TailSafety.from_config(robot, cfg.tail_motors, self.differential)
        self.estimator = Estimator(robot.imu.mount_rpy_deg, self.differential)
        self.period = 1.0 / cfg.loops.control_hz
        self.stats = {name: LoopStats(p) for name, p in zip(
            LOOP_NAMES, (self.period, 1.0 / cfg.loops.telemetry_hz, 1.0 / cfg.loops.health_hz))}
        self.summaries: dict[str, LoopSummary] = {}
        self.pacer = ImuPacer(clock, self.period, cfg.loops.deadline_slack * self.period,
                              max(1, round(cfg.imu.stream_rate_hz / cfg.loops.control_hz)),
                              self.stats["control"], self.counters,
                              lambda now, deadline, from_sample: self.run_tick(now, deadline, from_sample))
        self.devices = Devices(cfg, clock, transports, self.pacer.on_sample)
        self.imu, self.motors, self.vesc = self.devices.imu, self.devices.motors, self.devices.vesc
        self.length_control = self.devices.length_control
        self.decider = Decider.from_config(cfg, self.safety, self.length_control)
        postures = LegPostures.from_config(robot.legs) if (legs is not None and robot.legs) else None
        self.outputs = Outputs(self.motors, self.vesc, legs, postures, self.counters)
        self.tick_log = TickLog(log_sink, session_prefix, self.counters) if log_sink is not None else None
        self._journal_wanted = journal and self.tick_log is not None
        self._journal: JournalCapture | None = None
        self._gc = FlightGc()
        self.libraries = LibraryManager(robot, self.safety, self.decider, self._gc, self.counters,
                                        load_in_thread, lambda: self._loop)
        self._commands: deque[Command] = deque(maxlen=8)
        self._arm_outcome = ArmOutcome(lambda: self._loop)     # the queued arm's outcome (link acks)
        self.events: deque[Event] = deque(maxlen=256)
        self._tick_fault = _NO_FAULT
        # health facts refreshed by the health loop
        self.imu_rate = 0.0
        self.logger_ok = False
        self._logger_watch = LoggerWatch(self.counters, lambda: self.link)
        self._health_last_t = -math.inf
        self._last_watchdog = -math.inf
        self._watchdog_period = WATCHDOG_DEFAULT_PERIOD_S
        if notifier is not None and notifier.watchdog_s:
            self._watchdog_period = min(WATCHDOG_DEFAULT_PERIOD_S, notifier.watchdog_s / 4)
        self._last_tick_ok = False
        self._status_text = ""
        self._next_summary = -math.inf
        self._next_journal = -math.inf
        # life cycle
        self._loop: asyncio.AbstractEventLoop | None = None
        self._running = False
        self._stopped: asyncio.Event | None = None
        self._stop_requested = False
        self._tasks: list[asyncio.Task[None]] = []
        self._homing_late = False
        self._next_timeout_read = -math.inf
        self.ready = False
        self.started_at = math.nan
        self.ready_at = math.nan

    # ================================================================ views ===============
    @property
    def state(self) -> State:
        return self.decider.state

    @property
    def actions(self) -> Any:
        return self.decider.actions

    @property
    def phase_cfg(self) -> PhaseConfig:
        return self.decider.phase_cfg

    @property
    def library(self) -> Library | None:
        return self.libraries.library

    @property
    def library_path(self) -> Path | None:
        return self.libraries.path

    @property
    def last_arm_refusal(self) -> str:
        return self.decider.last_arm_refusal

    # ================================================================ life cycle ==========
    async def start(self) -> None:
        """Bring the devices up, load the library, start the loops, then READY=1."""
        self._loop = asyncio.get_running_loop()
        self._stopped = asyncio.Event()
        if self._stop_requested:
            self._stopped.set()
        self.started_at = self.clock()
        if self._journal_wanted and self._journal is None:
            self._journal = attach_journal(log, self.clock)
        try:
            await self.devices.start()
        except BaseException:
            detach_journal(log, self._journal)
            self._journal = None
            await self.devices.shutdown()
            raise
        self.libraries.load_configured(Path(self.cfg.paths.library))
        self._running = True
        self.pacer.start(self._loop)
        self._tasks = [self._loop.create_task(run_periodic(name, body, self.clock, self.stats[name],
                                                           lambda: self._running, self.counters))
                       for name, body in (("telemetry", self._telemetry_cycle), ("health", self._health_cycle))]
        self._next_journal = self.clock() + 10.0     # the first journal summary after 10 s
        self._health_cycle(self.clock())
        self.ready = True
        self.ready_at = self.clock()
        if self.notifier is not None:
            self.notifier.ready(self._status_line())
        log.info("ready in %.2f s: %s", self.ready_at - self.started_at, self._status_line())

    async def run(self) -> None:
        """Run until stop(); then the tail goes limp and the VESC is released."""
        if not self._running:
            await self.start()
        assert self._stopped is not None
        await self._stopped.wait()
        await self._shutdown()

    def stop(self) -> None:
        """Ask run() to finish (safe from a signal handler, also during start())."""
        self._stop_requested = True
        if self._stopped is not None:
            self._stopped.set()

    async def _shutdown(self) -> None:
        if self.notifier is not None:
            self.notifier.stopping(f"stopping in {self.state.phase.name}")
        self._running = False
        self.pacer.stop()
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks = []
        self._gc.grounded()
        if self.tick_log is not None:
            if self._journal is not None:
                self.tick_log.journal(self._journal.take())
            self.tick_log.end_session(self.clock())
        detach_journal(log, self._journal)
        self._journal = None
        await self.devices.shutdown()
        log.info("stopped: tail limp, VESC released")

    def _home_late(self) -> None:
        """A VESC that answered only after start-up (or a homing that gave up) gets its homing
        (IDLE, not preparing): a request to the length controller, which the tick steps; this
        health-rate check also reports how it ended."""
        ctl = self.length_control
        if ctl.homing_running:
            return
        if self._homing_late:
            self._homing_late = False
            if ctl.homed:
                log.info("tail homed on its retracted stop (VESC answered late)")
        if (self.devices.vesc_timeout is None and self.vesc.telemetry.t_tacho is not None
                and self.state.phase == Phase.IDLE and self.clock() >= self._next_timeout_read):
            self._next_timeout_read = self.clock() + VESC_TIMEOUT_RETRY_S   # answered late: read it now
            if self._loop is not None:
                self._loop.create_task(self.devices.check_vesc_timeout())
        if (self.vesc.telemetry.referenced or self.vesc.telemetry.t_tacho is None
                or self.state.phase != Phase.IDLE or self.state.preparing):
            return
        self._homing_late = True
        ctl.home()

    # ================================================================ commands ============
    def arm(self, height: float | None = None) -> tuple[str, ...]:
        """Queue ARM (the next tick decides); returns the pre-arm checks failing now.

        `height` (m, optional) is the expected drop height: plan selection prefers plans made
        for it among equally near ones.
        """
        if height is not None:
            if not _valid_height(height):
                self.counters.bad_commands += 1
                log.warning("arm refused: drop height %r is not a number of metres in 0..100", height)
                return ("drop_height",)
            self.decider.drop_height = float(height)
        if self.state.phase == Phase.FAULT:
            self.counters.bad_commands += 1
            return (f"fault_latched ({self.state.fault.name}: disarm first)",)
        if not self._queue(Command.ARM):
            return ("daemon_running",)
        self._arm_outcome.queued(self.is_armed())
        if self.state.phase != Phase.IDLE:
            return ()
        return self.prearm_failing(self.clock(), refresh=True)

    def arm_confirmation(self) -> "asyncio.Future[str]":
        """The last queued arm's outcome: "" once the daemon is armed, else why the tick refused it."""
        return self._arm_outcome.future()

    def disarm(self) -> None:
        self._queue(Command.DISARM)

    def release(self) -> str:
        """Manual release (a drop rig's trigger): FLIGHT from ARMED without the free-fall
        detector. "" if queued, else why not."""
        if self.state.phase != Phase.ARMED:
            self.counters.bad_commands += 1
            return f"release refused in {self.state.phase.name} (allowed in ARMED only)"
        self._queue(Command.RELEASE)
        return ""

    def is_armed(self) -> bool:
        return self.state.phase in ARMED_PHASES

    def prepare(self, height: float | None = None) -> str:
        """IDLE only: move the tail to the start pose of the plan the current attitude selects
        (the zero pose unless the library says otherwise) at phases.prepare_speed_dps, hold it
        there and extend the tail to full length, so that the pre-arm checks tail_at_start_pose
        and tail_at_full_length can pass. `height` (m): the drop height arm() would get (plan
        selection prefers its plans). "" if accepted."""
        if self.state.phase != Phase.IDLE:
            self.counters.bad_commands += 1
            return f"prepare refused in {self.state.phase.name} (allowed in IDLE only)"
        if height is not None:
            if not _valid_height(height):
                self.counters.bad_commands += 1
                return f"prepare refused: drop height {height!r} is not a number of metres in 0..100"
            self.decider.drop_height = float(height)
        moving = self.state.preparing or Command.PREPARE in self._commands
        self.decider.begin_prepare(self.estimator.estimate, moving)
        self._queue(Command.PREPARE)
        return ""

    def relax(self) -> None:
        """End prepare(): the tail is damped again and the length drive stopped."""
        self._queue(Command.RELAX)

    def _queue(self, command: Command) -> bool:
        """Commands count only while the loops run (not during start-up or after stop)."""
        if not self._running:
            self.counters.bad_commands += 1
            return False
        self._commands.append(command)
        return True

    def params_changed(self, cfg: OnboardConfig) -> None:
        """Tunables set over the link (detector, phase timing, timeouts; validated by the config):
        applied from the next tick. The link refuses sets while armed."""
        self.cfg = cfg
        self._limits_metadata = limits_metadata(cfg)
        self.decider.apply_params(cfg)
        log.info("parameters applied: detector %s, phases %s, timeouts %s", cfg.detector, cfg.phases,
                 cfg.timeouts)

    # library commands (app.library_manager)
    def load_library(self, path: str | Path) -> Library:
        return self.libraries.load(path)

    async def select_library(self, path: str | Path) -> str:
        return await self.libraries.select(path)

    def check_library(self, library: Library) -> Any:
        """The checks this daemon installs with, for a library the link is about to activate."""
        return self.libraries.check(library)

    def library_activated(self, activated: Any) -> str:
        """The link wrote a checked library to the active path: install it now ("" or why not)."""
        return self.libraries.install_checked(activated.path, activated.prepared, activated.library)

    # ================================================================ the tick ============
    def run_tick(self, now: float, deadline: float, from_sample: bool) -> None:
        """One control tick; never raises (a failure is a fault with its reason, and safe outputs)."""
        c = self.counters
        c.ticks += 1
        pacer = self.pacer
        pacer.last_tick_start, pacer.samples_since_tick = now, 0
        ok = False
        try:
            inputs = self._read(now, from_sample)
            result = self.decider.decide(inputs)
            self._write(inputs, result)
            ok = True
        except Exception as exc:  # noqa: BLE001 - the daemon never dies in a tick
            c.tick_errors += 1
            self._tick_fault = (FaultReason.DEVICE_ERROR, f"control tick raised {exc!r}")
            if c.tick_errors <= 10 or c.tick_errors % 1000 == 0:
                log.exception("control tick %d failed (%d so far)", c.ticks, c.tick_errors)
            self.outputs.safe(self.decider.damp)
            self.decider.length.stopped()
        finished = self.clock()
        self.stats["control"].record(deadline, now, finished)
        self._last_tick_ok = ok
        if ok and from_sample:
            c.sample_ticks += 1
            self._feed_watchdog(finished)

    def _read(self, now: float, from_sample: bool) -> TickInputs:
        """Read: the sample, the motor and VESC states, the command, the health facts."""
        est = self.estimator.estimate
        fresh = False
        if from_sample:
            pacer = self.pacer
            pacer.new_sample = False
            fresh = self.estimator.update_imu(pacer.sample)
        ma, mb = self.motors[0].state, self.motors[1].state
        tele = self.vesc.telemetry
        self.estimator.update_tail(ma, mb, tele.length, tele.speed)
        command = self._commands.popleft() if self._commands else _NO_COMMAND
        tick_fault, self._tick_fault = self._tick_fault, _NO_FAULT
        return TickInputs(now, est, fresh, command, (ma, mb), self._motor_fault(ma, mb),
                          tele, self.length_control.stall.stalled, self.devices.bus_off(),
                          self.imu_rate, self.logger_ok, tick_fault, not self.devices.vesc_timeout_problem)

    def _motor_fault(self, ma: Any, mb: Any) -> tuple[FaultReason, str]:
        if (ma is None or not ma.error) and (mb is None or not mb.error):
            return _NO_FAULT        # no error code at all: the rule's calls are not needed
        errors = (ma is not None and is_motor_error(ma.error)) + (mb is not None and is_motor_error(mb.error))
        if not errors:
            return _NO_FAULT
        self.counters.motor_errors += errors
        return motor_fault([m.name for m in self.motors], (ma, mb))

    def _snapshot(self, now: float) -> TickInputs:
        """The inputs as they stand between ticks (commands and status), with nothing consumed."""
        est = self.estimator.estimate
        ma, mb = self.motors[0].state, self.motors[1].state
        return TickInputs(now, est, False, _NO_COMMAND, (ma, mb), _NO_FAULT, self.vesc.telemetry,
                          self.length_control.stalled, self.transports.can.bus_off, self.imu_rate, self.logger_ok,
                          _NO_FAULT, not self.devices.vesc_timeout_problem)

    def _write(self, inputs: TickInputs, result: TickResult) -> None:
        """Write: the events' effects outside the decision, the commands, the log records."""
        now = inputs.now
        for ev in result.events:
            self._on_event(ev, result.state, now)
        self.outputs.write(now, result)
        if result.limited:
            self.counters.count_limits(result.limited)
        if result.reselect:
            self._after_tick(self.decider.refresh_start, inputs.est)
        if self.tick_log is not None:
            actions = result.actions
            outputs = self.outputs
            self.tick_log.tick(now, inputs.est, inputs.fresh, int(actions.tail), int(actions.length),
                               outputs.setpoints, result.length_rate_cmd,
                               self.vesc.telemetry.current, result.control, outputs.sent, outputs.failed)

    def _on_event(self, ev: Event, state: State, now: float) -> None:
        """An event's session boundary, log record and collector work (in that order); the
        journal line waits until the tick is over."""
        kind = ev.kind
        self.events.append(ev)
        if kind == _EV_ARMED:
            self._begin_session(now)     # the ARMED event is the first record of the session
            self._after_tick(self._arm_outcome.decided, "")
        elif kind == _EV_ARM_REFUSED or kind == _EV_FAULT:
            self._after_tick(self._arm_outcome.decided, ev.detail)
        if self.tick_log is not None:
            self.tick_log.event(ev, state)
        if kind == _EV_RELEASE:
            self._gc.airborne()
            self._after_tick(self._plan_metadata)
        elif kind == _EV_ARMED:
            self._after_tick(self._gc.armed)     # a full collection: milliseconds
        elif kind == _EV_DISARMED:
            self._after_tick(self._gc.grounded)  # the first allocations after it collect
            if self.tick_log is not None:
                self.tick_log.end_session(now)
        elif kind == _EV_FAULT:
            self._after_tick(self._gc.grounded)
        self._after_tick(journal_event, ev)

    def _begin_session(self, now: float) -> None:
        if self.tick_log is None:
            return
        lib = self.library
        self.tick_log.begin_session(now, {
            "config": {"source": str(self.cfg.source), "robot": self.cfg.robot.name,
                       "robot_hash": self.cfg.robot.hash()},
            "library": {"path": str(self.library_path), "plans": str(len(lib.plans) if lib else 0),
                        "robot_hash": lib.robot_hash if lib else "", "created_utc": lib.created_utc if lib else ""},
            "limits": self._limits_metadata})

    def _plan_metadata(self) -> None:
        """The selection made at release as metadata "plan" (host_tools.review reads it)."""
        sel = self.decider.selection
        if self.tick_log is None or sel is None:
            return
        self.tick_log.metadata({"plan": {
            "name": sel.plan.name, "tail": sel.plan.tail, "distance_rad": repr(float(sel.distance_rad)),
            "heading_rad": repr(float(sel.heading_rad)), "touchdown_time_s": repr(float(sel.plan.touchdown_time))}})

    def _after_tick(self, fn: Callable[..., None], *args: Any) -> None:
        """Run fn(*args) right after the tick (its outputs are out by then), in call order."""
        if self._loop is not None:
            self._loop.call_soon(fn, *args)
        else:
            fn(*args)

    def prearm_failing(self, now: float, refresh: bool = False) -> tuple[str, ...]:
        """The failing pre-arm checks now. refresh=False (status at telemetry rate) keeps the
        start pose last selected while preparing (prepare re-selects it periodically); arm()
        refreshes it just before it queues ARM, so the ARM tick itself does no selection."""
        if refresh or not self.state.preparing:
            self.decider.refresh_start(self.estimator.estimate)
        return failing_checks(self.decider.health(self._snapshot(now)), now, self.phase_cfg)

    # ---------------------------------------------------------------- watchdog -----------
    def _feed_watchdog(self, now: float) -> None:
        if self.notifier is None or now - self._last_watchdog < self._watchdog_period:
            return
        if now - self.estimator.estimate.t > self.phase_cfg.imu_silence_s:
            return      # the sample was rejected or late: not a healthy loop
        if now - self._health_last_t > HEALTH_STALE_S:
            return
        if self.notifier.watchdog():
            self._last_watchdog = now
            self.counters.watchdog += 1

    @property
    def control_healthy(self) -> bool:
        """The tick runs on fresh IMU samples and finishes (what the watchdog certifies)."""
        now = self.clock()
        return (self._running and self._last_tick_ok
                and now - self.estimator.estimate.t <= self.phase_cfg.imu_silence_s)

    # ================================================================ slow loops ==========
    def _telemetry_cycle(self, now: float) -> None:
        if self.link is None:
            return
        # The HEARTBEAT comes from link.tick: only while the control loop is ticking.
        if now - self.pacer.last_tick_start > 3 * self.period + self.pacer.slack:
            return
        try:
            self.link.tick(now, self.link_status(now))
        except Exception as exc:  # noqa: BLE001 - a link bug must not reach the tail
            self.counters.link_errors += 1
            if self.counters.link_errors <= 10:
                log.warning("link tick failed: %r", exc)

    def _health_cycle(self, now: float) -> None:
        self._health_last_t = now
        self.imu_rate = self.imu.health().rate_hz
        tick_log = self.tick_log
        self.logger_ok = self._logger_watch.update(None if tick_log is None else tick_log.failure(now))
        self._home_late()
        if self.state.phase == Phase.IDLE:
            self.devices.reenable_silent_motors(now, self.phase_cfg.motor_reply_s * 10, self.counters)
        text = self._status_line()
        if text != self._status_text:
            self._status_text = text
            if self.notifier is not None:
                self.notifier.status(text)
        self._log_health(now)
        if self._journal is not None and self._journal.lines:
            self.tick_log.journal(self._journal.take())
        if now >= self._next_summary:
            self._next_summary = now + SUMMARY_PERIOD_S
            self._refresh_summaries(now)

    def _log_health(self, now: float) -> None:
        if self.tick_log is None:
            return
        imu = self.imu.parser.counters
        can_c = self.transports.can.counters
        self.tick_log.health(builders.health_values(
            int(now * 1e9), self.imu_rate, now - self.estimator.estimate.t, tuple(m.age() for m in self.motors),
            now - self.vesc.telemetry.last_reply, self.transports.can.bus_off,
            tuple(motor_temperature(m.state) for m in self.motors), imu.bad_checksum + imu.resyncs,
            can_c.error_frames + can_c.rx_errors + can_c.tx_failures, self.counters.log_drops))

    def _refresh_summaries(self, now: float) -> None:
        self.summaries = {name: s.summary() for name, s in self.stats.items()}
        if now >= self._next_journal:
            self._next_journal = now + JOURNAL_PERIOD_S
            log.info("loops: %s", "; ".join(summary_text(n, s) for n, s in self.summaries.items()))
        if self.tick_log is not None:
            self.tick_log.loop_stats(int(now * 1e9), self.summaries)

    # ================================================================ status ==============
    def _status_line(self) -> str:
        st = self.state
        return status_line(st, self.prearm_failing(self.clock()) if st.phase == Phase.IDLE else ())

    def link_status(self, now: float) -> LinkStatus:
        """The MAVLink link's view of this tick (onboard.link.mavlink.LinkStatus)."""
        return link_status(self, now)

    def status(self, now: float | None = None) -> DaemonStatus:
        return daemon_status(self, self.clock() if now is None else now)
