"""tailrightd: the devices, the three loops, the synchronous control tick and the safety reactions.

Process model: one asyncio loop runs everything the control tick needs. The tick
is paced by the IMU: each LPMS sample schedules one tick (several samples that arrive in one
read make one tick with the newest sample: no burst), and a deadline guard runs the tick on
time with the stale estimate when a sample is missing (counted as a miss; the phase machine's
IMU-silence rule turns a run of misses into a fault). Telemetry (50 Hz) and health (10 Hz) run
on absolute deadlines of the injected clock, skipping and counting missed cycles.

One tick, all synchronous (no await): latest IMU sample -> estimate -> detectors -> phase step
-> tracking law or the phase's action -> limits (safety.TailSafety) -> two MIT frames and the
VESC command on the CAN bus -> fixed-size records into the log ring (never blocks).

Safety reactions are the phase machine's (phases.py): IMU silence, motor or VESC reply
timeout, bus-off, retraction stall and over-temperature latch FAULT while armed, whose action
is zero tail torque with damping in the motors and the VESC stopped (the worm holds the length).
What the daemon adds: a tick that raises, a motor error code, or a plan selection that refuses
the estimate is reported to the phase machine as a fault with its reason. Nothing from a device
or the link is acted on unless it parsed and passed its checks; everything else is counted.

systemd: READY=1 when the devices are up, WATCHDOG=1 only from a tick that ran on a fresh IMU
sample and finished, while the health loop is alive; STATUS= the phase, its fault, what is
missing for arming.
"""
from __future__ import annotations

import asyncio
import logging
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from onboard.records import schema as logrec
from onboard.drivers.ak60.codec import ERROR_NONE, ERROR_OVER_TEMPERATURE
from onboard.drivers.ak60.device import Ak60Device
from onboard.transports.can import CanTransport
from onboard.control.tracker import MitSetpoint, PlanTracker, TailLimits, damp_setpoints, hold_setpoints
from onboard.core.detectors import ReleaseDetector, TouchdownDetector
from onboard.core.estimator import Estimate, Estimator
from onboard.drivers.legs import LegPort, LegPostures
from onboard.plans.index import PlanIndex, Selection
from onboard.app.loop_stats import DeadlineSchedule, LoopStats, LoopSummary
from onboard.drivers.lpms.device import ByteTransport, LpmsDevice, LpmsDeviceError
from onboard.link.mavlink import LinkStatus
from onboard.core.phases import (AIRBORNE_PHASES, ARMED_PHASES, Actions, Command, Event, EventKind,
                            FaultReason, Health, Inputs, LegMode, LengthMode, Phase, PhaseConfig,
                            State, TailMode, actions_for, failing_checks, step)
from onboard.app.rt import FlightGc
from onboard.core.safety import Limited, TailSafety
from onboard.common.so3 import qmul
from onboard.drivers.transmission import Differential
from onboard.plans.tlib import Library, LibraryError, load_library
from onboard.drivers.vesc.device import VescDevice

log = logging.getLogger("tailrightd")

LOOP_NAMES = ("control", "telemetry", "health")
SUMMARY_PERIOD_S = 1.0       # loop percentiles cost ~0.1 ms each: refreshed once a second
JOURNAL_PERIOD_S = 60.0      # and written to the journal once a minute
MOTOR_ENABLE_TIMEOUT_S = 0.1
VESC_FIRST_STATUS_S = 1.0
REENABLE_PERIOD_S = 1.0      # a silent motor (power cycled: rest mode) is re-enabled in IDLE this often
WATCHDOG_DEFAULT_PERIOD_S = 0.1
HEALTH_STALE_S = 1.0         # the watchdog also needs a health loop that ran this recently
DEFAULT_HOLD_GAINS = (150.0, 6.0)  # joint N m/rad, N m s/rad: ~3 deg sag of the full-length tail


class DaemonError(RuntimeError):
    """Start-up failed; the message names the device and what it usually means."""


class LogSink(Protocol):
    """What the daemon needs of onboard.records.logger.Logger (records go in; never blocks). A sink may
    also offer `put_values(spec, values) -> bool` (the record as flat field values, as
    logrec.record_struct packs them): the tick then uses it instead of filling a record. A sink
    whose `ring` is a logrec.LogRing (the Logger's) gets the tick's records written straight
    into that ring (LogRing.put_values, published once at the end of the tick)."""

    def put(self, spec: logrec.ChannelSpec, record: Any) -> bool: ...
    def alive(self, now_ns: int, max_age_s: float = 0.5) -> bool: ...
    def begin_session(self, t_ns: int, name: str, metadata: dict[str, dict[str, str]] | None = None) -> int: ...
    def end_session(self, t_ns: int) -> None: ...


class Notifier(Protocol):
    watchdog_s: float | None

    def ready(self, status: str = "") -> bool: ...
    def status(self, text: str) -> bool: ...
    def watchdog(self) -> bool: ...
    def stopping(self, status: str = "") -> bool: ...


class Link(Protocol):
    """The MAVLink side (onboard.link.mavlink.MavlinkLink): `tick` at the telemetry rate while
    the control loop runs; commands come back as calls of arm / disarm / release / is_armed /
    library_activated / params_changed."""

    def tick(self, now: float, status: LinkStatus) -> None: ...


@dataclass
class Transports:
    """The byte streams and the bus the devices sit on (production or harness backends)."""

    imu: ByteTransport
    can: CanTransport
    vesc_uart: Any = None      # ByteTransport when vesc.transport == uart


@dataclass
class DaemonCounters:
    ticks: int = 0
    sample_ticks: int = 0
    deadline_ticks: int = 0       # guard fired: the IMU sample was missing (a miss)
    coalesced_samples: int = 0    # samples that arrived before their tick ran (one tick for all)
    early_samples: int = 0        # samples faster than the control rate (decimated)
    tick_errors: int = 0
    motor_errors: int = 0         # ticks that saw a motor error code
    limited: dict[str, int] = field(default_factory=lambda: {f.name.lower(): 0 for f in Limited if f})
    command_failures: int = 0     # an MIT/VESC send the transport refused
    bad_commands: int = 0         # link / operator input refused
    library_errors: int = 0
    log_drops: int = 0
    leg_errors: int = 0
    link_errors: int = 0
    loop_errors: int = 0
    watchdog: int = 0
    reenables: int = 0


@dataclass(frozen=True)
class DaemonStatus:
    """One snapshot for telemetry (link.tick) and tests; times on the injected clock."""

    t: float
    phase: Phase
    fault: FaultReason
    fault_detail: str
    plan_name: str
    library_plans: int
    failing_checks: tuple[str, ...]
    control_healthy: bool
    quat: tuple[float, float, float, float]
    omega: tuple[float, float, float]
    tail_pitch: float
    tail_yaw: float
    tail_length: float
    imu_rate_hz: float
    loops: dict[str, LoopSummary]
    counters: dict[str, int]


@dataclass
class _Flight:
    plan: Any
    tracker: PlanTracker
    heading: float
    rz: tuple[float, float, float, float]       # Rz(heading): plan frame -> world
    rz_inv: tuple[float, float, float, float]   # world -> plan frame
    t_release: float
    nq: int


_LIMIT_NAMES = {f: f.name.lower() for f in Limited if f}
_ZEROS = (0.0,) * 32
# Stands in for the health facts where the phase machine does not read them (IDLE, FAULT
# without an ARM command): building them costs more than the rest of an idle tick's decisions.
_IDLE_HEALTH = Health()
# Enum members the tick compares against, read once: through the class (Phase.ARMED) each read
# costs ~0.25 us on CPython 3.11 (EnumType.__getattr__ puts class attribute lookups behind a
# Python-level hook), and a tick makes a dozen of them.
_IDLE, _ARMED = Phase.IDLE, Phase.ARMED
_NO_COMMAND, _ARM, _RELEASE = Command.NONE, Command.ARM, Command.RELEASE
_NO_FAULT = (FaultReason.NONE, "")
_TRACK, _HOLD_START = TailMode.TRACK, TailMode.HOLD_START
_STOP, _RETRACT, _FOLLOW_PLAN = LengthMode.STOP, LengthMode.RETRACT, LengthMode.FOLLOW_PLAN


class _Packer:
    """Fills one preallocated log record with struct.pack_into (flat values, dtype order):
    about twice as fast as assigning a nested tuple to the numpy record."""

    def __init__(self, spec: logrec.ChannelSpec, record: Any) -> None:
        self._struct = logrec.record_struct(spec)
        self.record = record
        self._buf = record.view(np.uint8).data

    def pack(self, *values: Any) -> Any:
        self._struct.pack_into(self._buf, 0, *values)
        return self.record


_NO_SETPOINT = MitSetpoint(0.0, 0.0, 0.0, 0.0, 0.0)
_IMU_ID, _TAIL_STATE_ID, _COMMANDS_ID = logrec.IMU.id, logrec.TAIL_STATE.id, logrec.COMMANDS.id
_CONTROL_ID, _PHASE_ID = logrec.CONTROL.id, logrec.PHASE.id
_TAIL_COMMANDS = (_TAIL_STATE_ID, _COMMANDS_ID)        # the tick's record groups, in ring order
_TAIL_COMMANDS_CONTROL = (_TAIL_STATE_ID, _COMMANDS_ID, _CONTROL_ID)
_IMU_TAIL_COMMANDS = (_IMU_ID, *_TAIL_COMMANDS)
_IMU_TAIL_COMMANDS_CONTROL = (_IMU_ID, *_TAIL_COMMANDS_CONTROL)
_EV_ARMED, _EV_RELEASE, _EV_ARM_REFUSED = EventKind.ARMED, EventKind.RELEASE, EventKind.ARM_REFUSED
_EV_DISARMED, _EV_FAULT = EventKind.DISARMED, EventKind.FAULT
_WARNING_EVENTS = frozenset({EventKind.FAULT, EventKind.ARM_REFUSED})


def _journal_event(ev: Event) -> None:
    """The journal's line for a phase event (formatting and the handler's write: ~15 us and
    more with a journal handler, so never inside the tick)."""
    level = logging.WARNING if ev.kind in _WARNING_EVENTS else logging.INFO
    log.log(level, "%s: %s -> %s %s", ev.kind.name, ev.phase_from.name, ev.phase_to.name, ev.detail)


class Daemon:
    """The onboard daemon. `await start()`, `await run()` (until `stop()`), commands in between."""

    def __init__(self, cfg: Any, *, clock: Callable[[], float], transports: Transports,
                 legs: LegPort | None = None, notifier: Notifier | None = None,
                 log_sink: LogSink | None = None, link: Link | None = None,
                 hold_gains: tuple[float, float] = DEFAULT_HOLD_GAINS,
                 session_prefix: str = "tailright", load_in_thread: bool = True) -> None:
        self.cfg = cfg
        self.clock = clock
        self.transports = transports
        self.legs = legs
        self.notifier = notifier
        self.log_sink = log_sink
        self.link = link
        self.session_prefix = session_prefix
        self.load_in_thread = load_in_thread
        self.counters = DaemonCounters()
        robot, tail = cfg.robot, cfg.robot.tail
        self.differential = Differential.from_config(cfg.differential, cfg.tail_motors)
        self.safety = TailSafety.from_config(robot, cfg.tail_motors, self.differential)
        self.limits = TailLimits.from_config(robot, cfg.tail_motors)
        self.phase_cfg = PhaseConfig.from_onboard(cfg)
        self.estimator = Estimator(robot.imu.mount_rpy_deg, self.differential)
        self.release_detector = ReleaseDetector.from_config(cfg.detector, robot.gravity)
        self.touchdown_detector = TouchdownDetector.from_config(cfg.detector, robot.gravity)
        self.leg_postures = LegPostures.from_config(robot.legs) if (legs is not None and robot.legs) else None
        self._damp = damp_setpoints(self.differential, cfg.phases.idle_damping)
        self._hold_zero = self._hold = hold_setpoints(self.differential, *hold_gains)
        self._hold_pose = (0.0, 0.0)      # rad: the pose self._hold holds
        # the start pose of the plan the attitude selects (pre-arm check; prepare moves there),
        # and the one held since arming (release selects among plans starting from it)
        self._start_target: tuple[float, float] = (0.0, 0.0)
        self._armed_start: tuple[float, float] | None = None
        self._prepare_step = math.radians(cfg.phases.prepare_speed_dps) / cfg.loops.control_hz
        self._prepare_ticks = 0
        self.full_length = tail.length_range[1]

        self.imu = LpmsDevice(cfg.imu, clock, transport=transports.imu, on_sample=self.on_imu_sample)
        self.motors = tuple(Ak60Device(transports.can, m, cfg.tail_motors, clock=clock)
                            for m in cfg.tail_motors.motors)
        uart = cfg.vesc.transport == "uart"
        self.vesc = VescDevice(cfg.vesc, clock=clock, can_transport=None if uart else transports.can,
                               serial=transports.vesc_uart if uart else None,
                               length_range=tail.length_range, status_timeout_s=cfg.timeouts.vesc_reply_s)

        # control pacing
        self.period = 1.0 / cfg.loops.control_hz
        self._slack = cfg.loops.deadline_slack * self.period
        # An IMU streaming n times faster than control_hz ticks on every n-th sample.
        self._decimation = max(1, round(cfg.imu.stream_rate_hz / cfg.loops.control_hz))
        self._samples_since_tick = 0
        self._anchor = -math.inf           # deadline of the last tick (sample arrival or guard)
        self._last_tick_start = -math.inf
        self._guard: asyncio.TimerHandle | None = None
        self._sample: Any = None
        self._new_sample = False
        self._tick_scheduled = False
        self.stats = {name: LoopStats(p) for name, p in zip(
            LOOP_NAMES, (self.period, 1.0 / cfg.loops.telemetry_hz, 1.0 / cfg.loops.health_hz))}
        self.summaries: dict[str, LoopSummary] = {}

        # phase machine and flight
        self.state = State()
        self.actions: Actions = actions_for(self.state)
        self._commands: deque[Command] = deque(maxlen=8)
        self._pending_fault: tuple[FaultReason, str] | None = None
        self._drop_height: float | None = None
        self._prepare = False
        self._flight: _Flight | None = None
        self._gc = FlightGc()
        self._selection: Selection | None = None
        self.events: deque[Event] = deque(maxlen=256)
        self.last_arm_refusal = ""

        # library
        self.library: Library | None = None
        self.library_path: Path | None = None
        self._index: PlanIndex | None = None
        self._trackers: dict[int, PlanTracker] = {}

        # applied outputs
        self._length_applied: object = None
        self._legs_applied: LegMode | None = None
        self._length_rate_cmd = 0.0
        self._setpoints: tuple[MitSetpoint, MitSetpoint] = (_NO_SETPOINT, _NO_SETPOINT)
        self._control_out: Any = None
        self._tau_out = (0.0, 0.0)

        # health facts refreshed by the health loop
        self._imu_rate = 0.0
        self._logger_ok = False
        self._health_last_t = -math.inf
        self._last_watchdog = -math.inf
        self._watchdog_period = WATCHDOG_DEFAULT_PERIOD_S
        if notifier is not None and notifier.watchdog_s:
            self._watchdog_period = min(WATCHDOG_DEFAULT_PERIOD_S, notifier.watchdog_s / 4)
        self._last_reenable = -math.inf
        self._bus_off_events = 0
        self._last_tick_ok = False
        self._status_text = ""
        self._next_summary = -math.inf
        self._next_journal = -math.inf
        self._session_no = 0
        self._session_open = False

        # life cycle
        self._loop: asyncio.AbstractEventLoop | None = None
        self._running = False
        self._stopped: asyncio.Event | None = None
        self._stop_requested = False
        self._tasks: list[asyncio.Task[None]] = []
        self._homing: asyncio.Task[None] | None = None
        self.ready = False
        self.started_at = math.nan
        self.ready_at = math.nan

        self._rec = {spec.id: spec.new_record() for spec in logrec.CHANNELS}
        self._packers = {spec.id: _Packer(spec, self._rec[spec.id]) for spec in (
            logrec.IMU, logrec.TAIL_STATE, logrec.COMMANDS, logrec.CONTROL, logrec.PHASE)}
        # The tick's records go in as flat field values (dtype order): a sink with a LogRing
        # (the Logger's `ring`) gets them packed straight into it, unpublished, and one publish
        # at the tick's end; any other sink through put_values(spec, values), or as filled
        # records through put.
        self._sink_values: Callable[..., bool] | None = getattr(log_sink, "put_values", None)
        ring = getattr(log_sink, "ring", None)
        with_ring = isinstance(ring, logrec.LogRing)
        self._write: Callable[[int, tuple[Any, ...], bool], bool] = (
            ring.put_values if with_ring else self._sink_write)
        self._write_many: Callable[[tuple[int, ...], Sequence[tuple[Any, ...]]], int] = (
            ring.put_many if with_ring else self._sink_write_many)
        self._target_error = math.inf
        self._q_plan: tuple[float, float, float, float] | None = None

    # ================================================================ life cycle ==========
    async def start(self) -> None:
        """Bring the devices up, load the library, start the loops, then READY=1."""
        self._loop = asyncio.get_running_loop()
        self._stopped = asyncio.Event()
        if self._stop_requested:
            self._stopped.set()
        self.started_at = self.clock()
        try:
            await self._start_devices()
        except BaseException:
            await self._shutdown_devices()
            raise
        self._load_configured_library()
        self._running = True
        self._anchor = self.clock()
        self._arm_guard()
        self._tasks = [self._loop.create_task(self._periodic("telemetry", self._telemetry_cycle)),
                       self._loop.create_task(self._periodic("health", self._health_cycle))]
        self._next_journal = self.clock() + 10.0     # the first journal summary after 10 s
        self._health_cycle(self.clock())
        self.ready = True
        self.ready_at = self.clock()
        if self.notifier is not None:
            self.notifier.ready(self._status_line())
        log.info("ready in %.2f s: %s", self.ready_at - self.started_at, self._status_line())

    async def _start_devices(self) -> None:
        can_transport = self.transports.can
        if can_transport.on_event is None:
            can_transport.on_event = lambda text, exc: log.warning("CAN: %s", text)
        await can_transport.start()
        if self.cfg.vesc.transport == "uart":
            if self.transports.vesc_uart is not None:
                await self.transports.vesc_uart.open()
            await self.vesc.start()
        try:
            report = await self.imu.start()
        except (LpmsDeviceError, OSError, ValueError) as exc:
            raise DaemonError(f"IMU start-up failed: {exc}") from exc
        for warning in report.warnings:
            log.warning("IMU: %s", warning)
        log.info("IMU %s (%s) streaming at %.1f Hz", report.model, report.firmware, report.measured_rate_hz)
        for motor in self.motors:
            if await motor.enable(MOTOR_ENABLE_TIMEOUT_S):
                log.info("motor %s (CAN id %d) in motor mode", motor.name, motor.can_id)
            else:
                log.warning("motor %s (CAN id %d) did not answer ENTER_MOTOR_MODE within %.2f s: "
                            "check its power and the CAN wiring; arming stays refused until it answers",
                            motor.name, motor.can_id, MOTOR_ENABLE_TIMEOUT_S)
        await self._start_vesc()

    async def _start_vesc(self) -> None:
        self.vesc.release()   # a defined set point (zero current) that the keep-alive repeats
        loop = asyncio.get_running_loop()
        end = loop.time() + VESC_FIRST_STATUS_S
        while self.vesc.telemetry.t_tacho is None and loop.time() < end:
            self.vesc.tick(self.clock())
            await asyncio.sleep(0.01)
        if self.vesc.telemetry.t_tacho is None:
            log.warning("VESC (%s, id %d) sent no tachometer within %.1f s: enable its CAN status 1, 4 "
                        "and 5 messages (or check the UART); arming stays refused until it answers",
                        self.cfg.vesc.transport, self.cfg.vesc.can_id, VESC_FIRST_STATUS_S)
        elif await self._home_length():
            log.info("VESC answering; tail homed on its retracted stop, length referenced at %.3f m",
                     self.vesc.length)
        else:
            log.warning("tail length not homed: no stall on the retracted stop within %.1f s at %.2f m/s "
                        "(check the drive and vesc.stall_*); arming stays refused (length unknown)",
                        self.cfg.vesc.homing_timeout_s, self.cfg.vesc.homing_speed)

    def _home_late(self) -> None:
        """A VESC that answered only after start-up gets its homing run (IDLE, not preparing)."""
        if (self.vesc.drive.referenced or self.vesc.telemetry.t_tacho is None or self._homing is not None
                or self.state.phase != _IDLE or self._prepare):
            return

        async def run() -> None:
            try:
                if await self._home_length():
                    log.info("tail homed on its retracted stop (VESC answered late)")
            finally:
                self._homing = None

        self._homing = asyncio.get_running_loop().create_task(run())

    async def _home_length(self) -> bool:
        """Retract onto the end stop and reference the length there: the tachometer is relative
        and the self-locking worm keeps whatever length the tail had when power went off (a
        restart mid-drop, a hand-pulled tail), so 'retracted at power-up' cannot be assumed."""
        vesc, cfg = self.vesc, self.cfg.vesc
        vesc.home()
        loop = asyncio.get_running_loop()
        end = loop.time() + cfg.homing_timeout_s
        while loop.time() < end:
            vesc.tick(self.clock())
            if vesc.stalled:
                vesc.release()
                vesc.set_length_reference(self.cfg.robot.tail.length_range[0])
                vesc.stall.reset()
                return True
            await asyncio.sleep(0.005)
        vesc.release()
        return False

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
        if self._guard is not None:
            self._guard.cancel()
            self._guard = None
        if self._homing is not None:
            self._homing.cancel()
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks = []
        self._gc.grounded()
        self._end_session(self.clock())
        await self._shutdown_devices()
        log.info("stopped: tail limp, VESC released")

    async def _shutdown_devices(self) -> None:
        """Tail limp (zero command, then EXIT_MOTOR_MODE), VESC at zero current, ports closed."""
        for motor in self.motors:
            try:
                await motor.disable(MOTOR_ENABLE_TIMEOUT_S)
            except Exception as exc:  # noqa: BLE001 - every device still gets its stop
                log.warning("motor %s: disable failed: %r", motor.name, exc)
        try:
            self.vesc.release()
            self.vesc.close()
        except Exception as exc:  # noqa: BLE001
            log.warning("VESC: release failed: %r", exc)
        try:
            await self.imu.stop()
        except Exception as exc:  # noqa: BLE001
            log.warning("IMU: stop failed: %r", exc)
        if self.transports.vesc_uart is not None:
            self.transports.vesc_uart.close()
        self.transports.can.close()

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
            self._drop_height = float(height)
        if not self._queue(Command.ARM):
            return ("daemon_running",)
        if self.state.phase != Phase.IDLE:
            return ()
        now = self.clock()
        return self._prearm_failing(now, self.estimator.estimate)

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

    def library_activated(self, activated: Any) -> None:
        """The link validated and activated a new library file (mavlink_library.Activated):
        index it and build its trackers off the tick, then install it between two ticks."""
        if self._loop is None:
            self._install_prepared(activated.path, activated.library)
            return
        self._loop.create_task(self._activate(activated.path, activated.library))

    async def _activate(self, path: Path, library: Library) -> None:
        try:
            if self.load_in_thread:
                prepared = await asyncio.get_running_loop().run_in_executor(
                    None, self._index_library, path, library)
            else:
                prepared = self._index_library(path, library)
        except (LibraryError, ValueError) as exc:
            self.counters.library_errors += 1
            log.warning("activated library %s refused: %s", path, exc)
            return
        if self.state.phase in ARMED_PHASES:
            self.counters.bad_commands += 1
            log.warning("library %s not installed: armed while it was indexed", path)
            return
        self._install_library(path, *prepared)

    def _install_prepared(self, path: Path, library: Library) -> None:
        self._install_library(path, *self._index_library(path, library))

    def params_changed(self, cfg: Any) -> None:
        """Tunables set over the link (detector, phase timing, timeouts; validated by the config):
        applied from the next tick. The link refuses sets while armed."""
        self.cfg = cfg
        self.phase_cfg = PhaseConfig.from_onboard(cfg)
        self.release_detector = ReleaseDetector.from_config(cfg.detector, cfg.robot.gravity)
        self.touchdown_detector = TouchdownDetector.from_config(cfg.detector, cfg.robot.gravity)
        self._damp = damp_setpoints(self.differential, cfg.phases.idle_damping)
        log.info("parameters applied: detector %s, phases %s, timeouts %s", cfg.detector, cfg.phases,
                 cfg.timeouts)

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
            self._drop_height = float(height)
        est = self.estimator.estimate
        if not self._prepare:   # move from where the tail is, not from the last hold
            here = (est.pitch, est.yaw)
            self._set_hold(here if all(map(math.isfinite, here)) else (0.0, 0.0))
        self._prepare = True
        self._prepare_ticks = 0
        return ""

    def _set_hold(self, pose: tuple[float, float]) -> None:
        """Hold `pose`: the zero-pose set points' gains with the pose's raw positions (no
        numpy: a prepare moves the pose every tick)."""
        self._hold_pose = pose
        za, zb = self._hold_zero
        pa, pb = self.differential.raw_angles(*pose)
        self._hold = (za._replace(p=pa), zb._replace(p=pb))

    def _refresh_start(self, est: Estimate) -> None:
        """_start_target for the attitude now: the start pose of the plan it selects (NaN, so
        tail_at_start_pose fails, when no plan can be selected)."""
        if self._index is None:
            self._start_target = (0.0, 0.0)
            return
        try:
            self._start_target = self._index.select(est.quat, self._drop_height).start
        except ValueError:
            self._start_target = (math.nan, math.nan)

    def _slew_hold(self, est: Estimate) -> None:
        """A prepare tick: every PREPARE_RESELECT_TICKS re-select the start pose (right after the
        tick: a selection over a few hundred plans costs ~20 us), and move the held pose one step
        of at most prepare_speed towards it."""
        if self._prepare_ticks % PREPARE_RESELECT_TICKS == 0:
            self._after_tick(self._refresh_start, est)
        self._prepare_ticks += 1
        target, (p, y) = self._start_target, self._hold_pose
        if not (math.isfinite(target[0]) and math.isfinite(target[1])) or target == (p, y):
            return
        step = self._prepare_step
        self._set_hold((p + max(-step, min(step, target[0] - p)), y + max(-step, min(step, target[1] - y))))

    def _prearm_failing(self, now: float, est: Estimate, refresh: bool = True) -> tuple[str, ...]:
        """The failing pre-arm checks; refresh=False (status at telemetry rate) keeps the start
        pose last selected while preparing (prepare re-selects it every 50 ms; arm() refreshes
        it just before it queues ARM, so the ARM tick itself does no selection)."""
        if refresh or not self._prepare:
            self._refresh_start(est)
        return failing_checks(self._health_facts(now, est), now, self.phase_cfg)

    def relax(self) -> None:
        """End prepare(): the tail is damped again and the length drive stopped."""
        self._prepare = False

    def _queue(self, command: Command) -> bool:
        """Commands count only while the loops run (not during start-up or after stop)."""
        if not self._running:
            self.counters.bad_commands += 1
            return False
        self._commands.append(command)
        return True

    def load_library(self, path: str | Path) -> Library:
        """Load and index a plan library now (blocking: start-up, tests). Raises LibraryError."""
        if self.state.phase in ARMED_PHASES:
            raise LibraryError(f"{path}: the library cannot change while {self.state.phase.name}")
        library, index, trackers = self._prepare_library(Path(path))
        self._install_library(Path(path), library, index, trackers)
        return library

    async def select_library(self, path: str | Path) -> str:
        """Switch to another library file (from the link); "" on success, else the reason.

        The file is read and checked in a worker thread, then installed between two ticks;
        a bad file is counted and changes nothing.
        """
        if self.state.phase in ARMED_PHASES:
            self.counters.bad_commands += 1
            return f"library cannot change while {self.state.phase.name} (disarm first)"
        try:
            if self.load_in_thread:
                loop = asyncio.get_running_loop()
                prepared = await loop.run_in_executor(None, self._prepare_library, Path(path))
            else:
                prepared = self._prepare_library(Path(path))
        except (LibraryError, ValueError, OSError) as exc:
            self.counters.library_errors += 1
            log.warning("library %s refused: %s", path, exc)
            return str(exc)
        if self.state.phase in ARMED_PHASES:
            self.counters.bad_commands += 1
            return f"library cannot change while {self.state.phase.name} (armed during loading)"
        self._install_library(Path(path), *prepared)
        return ""

    def _prepare_library(self, path: Path) -> tuple[Library, PlanIndex, dict[int, PlanTracker]]:
        return self._index_library(path, load_library(path, robot=self.cfg.robot))

    def _index_library(self, path: Path, library: Library) -> tuple[Library, PlanIndex, dict[int, PlanTracker]]:
        index = PlanIndex.from_library(library)
        # Trackers are built at heading 0 once here: the release applies the heading to the
        # estimate instead (identical error, see _Flight), so release costs no precomputation.
        trackers = {}
        for plan, (pitch, yaw) in zip(library.plans, index.starts):
            problem = self.safety.pose_problem(float(pitch), float(yaw))
            if problem:      # prepare would hold the tail there
                raise LibraryError(f"{path}: plan {plan.name!r}: start pose {problem}")
            try:
                trackers[id(plan)] = PlanTracker(plan, self.limits, self.differential, heading=0.0)
            except ValueError as exc:
                raise LibraryError(f"{path}: plan {plan.name!r}: {exc}") from exc
        # The bytecode is shared by every tracker: one per layout (2-DoF / 3-DoF) warms all.
        for tracker in {tr.nq: tr for tr in trackers.values()}.values():
            _warm_up(tracker)
        return library, index, trackers

    def _install_library(self, path: Path, library: Library, index: PlanIndex,
                         trackers: dict[int, PlanTracker]) -> None:
        self.library, self.library_path, self._index, self._trackers = library, path, index, trackers
        self._gc.settle()
        log.info("library %s: %d plans for robot %s", path, len(library.plans), library.robot_name)

    def _load_configured_library(self) -> None:
        path = Path(self.cfg.paths.library)
        if not path.is_file():
            log.warning("no plan library at paths.library = %s: arming stays refused until one is "
                        "uploaded", path)
            return
        try:
            self.load_library(path)
        except (LibraryError, ValueError, OSError) as exc:
            self.counters.library_errors += 1
            log.error("plan library refused: %s", exc)

    # ================================================================ pacing =============
    def on_imu_sample(self, sample: Any) -> None:
        """LpmsDevice callback (in the loop): keep the newest sample, schedule one tick."""
        if self._new_sample and self._running:
            self.counters.coalesced_samples += 1
        self._sample = sample
        self._new_sample = True
        self._samples_since_tick += 1
        if self._running and not self._tick_scheduled and self._loop is not None:
            self._tick_scheduled = True
            self._loop.call_soon(self._sample_tick)

    def _sample_tick(self) -> None:
        self._tick_scheduled = False
        if not self._new_sample or not self._running:
            return
        if self._samples_since_tick < self._decimation:
            self.counters.early_samples += 1      # IMU faster than control_hz: every n-th sample
            return
        if self._sample.t - self._last_tick_start < self.period - self._slack:
            # Closer to the last tick than the slack allows (a late sample right after the
            # deadline tick that stood in for it, or a bunch): the next cycle takes it.
            self.counters.early_samples += 1
            return
        now = self.clock()
        deadline = self._sample.t
        self._count_skipped(now)
        self._anchor = deadline
        self.run_tick(now, deadline, from_sample=True)
        self._arm_guard()

    def _on_guard(self) -> None:
        self._guard = None
        if not self._running:
            return
        now = self.clock()
        deadline = self._anchor + self.period + self._slack
        self._count_skipped(now)
        self._anchor += self.period     # the grid goes on where the sample should have been
        if now - self._anchor > self.period:   # the loop was blocked: restart the grid at now
            self._anchor = now - self._slack
        # A sample held back (or queued behind this timer) makes this a sample tick, late.
        held = self._new_sample
        if not held:
            self.counters.deadline_ticks += 1
        self.run_tick(now, deadline, from_sample=held)
        self._arm_guard()

    def _count_skipped(self, now: float) -> None:
        """Whole periods that passed since the last tick without one (a blocked loop)."""
        missed = math.floor((now - self._anchor) / self.period + 1e-9) - 1
        if missed > 0:
            self.stats["control"].record_skipped(missed)

    def _arm_guard(self) -> None:
        """Run the tick on the deadline if the next sample is more than the slack late."""
        if self._guard is not None:
            self._guard.cancel()
        if self._loop is None:
            return
        delay = self._anchor + self.period + self._slack - self.clock()
        self._guard = self._loop.call_later(max(0.0, delay), self._on_guard)

    # ================================================================ the tick ============
    def run_tick(self, now: float, deadline: float, from_sample: bool) -> None:
        """One control tick; never raises (a failure is a fault with its reason, and safe outputs)."""
        c = self.counters
        c.ticks += 1
        self._last_tick_start = now
        self._samples_since_tick = 0
        ok = False
        try:
            self._tick(now, from_sample)
            ok = True
        except Exception as exc:  # noqa: BLE001 - the daemon never dies in a tick
            c.tick_errors += 1
            self._pending_fault = (FaultReason.DEVICE_ERROR, f"control tick raised {exc!r}")
            if c.tick_errors <= 10 or c.tick_errors % 1000 == 0:
                log.exception("control tick %d failed (%d so far)", c.ticks, c.tick_errors)
            self._safe_outputs()
        finished = self.clock()
        self.stats["control"].record(deadline, now, finished)
        self._last_tick_ok = ok
        if ok and from_sample:
            c.sample_ticks += 1
            self._feed_watchdog(finished)

    def _tick(self, now: float, from_sample: bool) -> None:
        est = self.estimator.estimate
        fresh = False
        if from_sample:
            self._new_sample = False
            fresh = self.estimator.update_imu(self._sample)
        ma, mb = self.motors[0].state, self.motors[1].state
        self.estimator.update_tail(ma, mb, self.vesc.length, self.vesc.length_speed)
        state = self.state
        phase = state.phase
        command = self._commands.popleft() if self._commands else _NO_COMMAND
        bus_off = self._bus_off()
        # Outside the armed phases the phase machine reads the health facts only for ARM.
        if phase in ARMED_PHASES or command == _ARM:
            health = self._health_facts(now, est, bus_off)
        else:
            health = _IDLE_HEALTH
        self._check_motor_errors()
        free_fall, release_t, touchdown = False, None, False
        if fresh:
            if phase == _ARMED:
                ev = self.release_detector.update(est.t, est.acc)
                if ev is not None:
                    free_fall, release_t = True, ev.t_release
            elif phase in AIRBORNE_PHASES:
                touchdown = self.touchdown_detector.update(est.t, est.quat, est.acc) is not None
        plan = None
        if phase == _ARMED and (free_fall or command == _RELEASE):
            plan = self._select_plan(est)
        attitude_error = math.inf
        flight = self._flight
        if flight is not None and phase in AIRBORNE_PHASES:
            # the attitude in the plan's frame, also what _track hands the tracker this tick
            self._q_plan, attitude_error = flight.tracker.plan_frame_error(flight.rz_inv, est.quat)
        else:
            self._q_plan = None
        self._target_error = attitude_error
        fault, detail = self._pending_fault or _NO_FAULT
        self._pending_fault = None
        inputs = Inputs(now, health, command, free_fall, release_t, touchdown, attitude_error, plan,
                        fault, detail)
        self.state, events, self.actions = step(state, inputs, self.phase_cfg)
        if events:
            self._on_events(events, now)
        self._apply(now, est)
        self._log_tick(now, est, fresh)

    def _health_facts(self, now: float, est: Estimate, bus_off: bool | None = None) -> Health:
        tele = self.vesc.telemetry
        sa, sb = self.motors[0].state, self.motors[1].state
        vesc_t = -math.inf            # the newest VESC reply (_latest, inline: once a tick)
        for x in (tele.t_motion, tele.t_tacho, tele.t_temps):
            if x is not None and x > vesc_t:
                vesc_t = x
        return Health(
            est.t,
            self._imu_rate,
            (-math.inf if sa is None else sa.t, -math.inf if sb is None else sb.t),
            (_motor_temp(sa), _motor_temp(sb)),
            vesc_t,
            self.transports.can.bus_off if bus_off is None else bus_off,
            self.vesc.stalled,
            self._index is not None,
            self._logger_ok,
            est.pitch, est.yaw, est.length,
            self._start_target[0], self._start_target[1],
        )

    def _reply_times(self) -> tuple[float, float]:
        sa, sb = self.motors[0].state, self.motors[1].state
        return (-math.inf if sa is None else sa.t, -math.inf if sb is None else sb.t)

    def _bus_off(self) -> bool:
        """Bus-off now, or an episode since the last tick (the transport clears its flag as soon
        as a frame gets through again, which can be before the tick looks)."""
        can_transport = self.transports.can
        events = can_transport.counters.bus_off_events
        if events != self._bus_off_events:
            self._bus_off_events = events
            return True
        return can_transport.bus_off

    def _check_motor_errors(self) -> None:
        for m in self.motors:
            s = m.state
            if s is not None and s.error not in (ERROR_NONE, ERROR_OVER_TEMPERATURE):
                self.counters.motor_errors += 1
                if self.state.phase != Phase.FAULT and self._pending_fault is None:
                    self._pending_fault = (FaultReason.DEVICE_ERROR,
                                           f"motor {m.name} reports error {s.error} ({m.fault_name})")

    def _select_plan(self, est: Estimate) -> Any:
        if self._index is None:
            return None
        try:
            sel = self._index.select(est.quat, self._drop_height, self._armed_start)
        except ValueError as exc:
            self._pending_fault = (FaultReason.BAD_LIBRARY, f"plan selection refused: {exc}")
            return None
        self._selection = sel
        return sel.plan

    # ---------------------------------------------------------------- events -------------
    def _on_events(self, events: Sequence[Event], now: float) -> None:
        """What an event changes now (flight, detectors, session, its log record, in order);
        the journal line and the garbage-collector work wait until the tick is over."""
        for ev in events:
            kind = ev.kind
            if kind == _EV_ARMED:
                p, y = self._start_target
                ev = ev._replace(detail=f"tail held at its start pose: pitch {math.degrees(p):+.1f}, "
                                        f"yaw {math.degrees(y):+.1f} deg")
            self.events.append(ev)
            if kind == _EV_ARMED:
                self._begin_session(now)     # the ARMED event is the first record of the session
            self._log_event(ev)
            if kind == _EV_RELEASE:
                self._gc.airborne()
                self._begin_flight()
            elif kind == _EV_ARMED:
                self._after_tick(self._gc.armed)     # a full collection: milliseconds
                self._prepare = False
                self._armed_start = self._start_target
                self._set_hold(self._start_target)
                self.release_detector.reset()
            elif kind == _EV_ARM_REFUSED:
                self.last_arm_refusal = ev.detail
            elif kind == _EV_DISARMED:
                self._after_tick(self._gc.grounded)  # the first allocations after it collect
                self._flight = None
                self._drop_height = None
                self._selection = None
                self._armed_start = None
                self._prepare = False
                self.release_detector.reset()
                self.touchdown_detector.reset()
                self._end_session(now)
            elif kind == _EV_FAULT:
                self._after_tick(self._gc.grounded)
                self._prepare = False
                self.touchdown_detector.reset()
            self._after_tick(_journal_event, ev)

    def _after_tick(self, fn: Callable[..., None], *args: Any) -> None:
        """Run fn(*args) right after the tick (its outputs are out by then), in call order."""
        if self._loop is not None:
            self._loop.call_soon(fn, *args)
        else:
            fn(*args)

    def _begin_flight(self) -> None:
        sel = self._selection
        assert sel is not None
        tracker = self._trackers[id(sel.plan)]
        h = sel.heading_rad
        rz = (0.0, 0.0, math.sin(0.5 * h), math.cos(0.5 * h))
        self._flight = _Flight(sel.plan, tracker, h, rz, (0.0, 0.0, -rz[2], rz[3]),
                               self.state.t_release, tracker.nq)
        self.touchdown_detector.arm(self.state.t_release)
        self.release_detector.reset()

    # ---------------------------------------------------------------- outputs ------------
    def _apply(self, now: float, est: Estimate) -> None:
        actions = self.actions
        tail_mode, length_mode = actions.tail, actions.length
        if self._prepare and self.state.phase == _IDLE:
            tail_mode, length_mode = _HOLD_START, _EXTEND
            self._slew_hold(est)
        out = None
        if tail_mode == _TRACK and self._flight is not None:
            out = self._track(now, est)
            pa, pb = self._track_setpoints(est, out.tau_pitch, out.tau_yaw)
            self._send_torques(pa, pb)
        else:
            pa, pb = self._mit_limited(self._hold if tail_mode == _HOLD_START else self._damp)
            self._send_motors(pa, pb)
        self._apply_length(length_mode, out)
        self.vesc.tick(now)
        self._apply_legs(actions.legs)

    def _track(self, now: float, est: Estimate) -> Any:
        f = self._flight
        assert f is not None
        q = self._q_plan
        if q is None:       # tracking outside the airborne phases (no target error this tick)
            q = qmul(f.rz_inv, est.quat)
        if f.nq == 3:
            q_t = (est.pitch, est.yaw, est.length)
            dq_t = (est.dpitch, est.dyaw, est.dlength)
        else:
            q_t = (est.pitch, est.yaw)
            dq_t = (est.dpitch, est.dyaw)
        out = f.tracker.update(now - f.t_release, q, est.omega, q_t, dq_t)
        self._control_out = out
        return out

    def _track_setpoints(self, est: Estimate, tau_p: float, tau_y: float) -> tuple[MitSetpoint, MitSetpoint]:
        tp, ty, f1 = self.safety.joint_torques(est.pitch, est.yaw, tau_p, tau_y)
        ma, mb, f2 = self.safety.motor_torques(tp, ty)
        self._tau_out = (tp, ty)
        if f1 or f2:        # IntFlag | costs ~1.5 us: only when something was limited
            self._count_limits(f1 | f2)
        # control.torque_setpoints, without the pair it takes: pure torque mode
        return MitSetpoint(0.0, 0.0, 0.0, 0.0, ma), MitSetpoint(0.0, 0.0, 0.0, 0.0, mb)

    def _mit_limited(self, sps: tuple[MitSetpoint, MitSetpoint]) -> tuple[MitSetpoint, MitSetpoint]:
        sa, sb = self.motors[0].state, self.motors[1].state
        mit = self.safety.mit
        pa, fa = mit(sps[0], math.nan, math.nan) if sa is None else mit(sps[0], sa.position, sa.velocity)
        pb, fb = mit(sps[1], math.nan, math.nan) if sb is None else mit(sps[1], sb.position, sb.velocity)
        if fa or fb:
            self._count_limits((fa | fb) & ~Limited.UNKNOWN_STATE)
        return pa, pb

    def _count_limits(self, flags: Limited) -> None:
        if flags:
            for f, name in _LIMIT_NAMES.items():
                if flags & f:
                    self.counters.limited[name] += 1

    def _send_motors(self, pa: MitSetpoint, pb: MitSetpoint) -> None:
        self._setpoints = (pa, pb)
        ma, mb = self.motors
        ok_a = ma.command(*pa)      # MitSetpoint is (p, v, kp, kd, t_ff), the argument order
        ok_b = mb.command(*pb)
        if not (ok_a and ok_b):
            self.counters.command_failures += 1

    def _send_torques(self, pa: MitSetpoint, pb: MitSetpoint) -> None:
        """_send_motors for pure torque set points (the tracking law's), on the faster encoder."""
        self._setpoints = (pa, pb)
        ma, mb = self.motors
        ok_a = ma.command_torque(pa.t_ff)
        ok_b = mb.command_torque(pb.t_ff)
        if not (ok_a and ok_b):
            self.counters.command_failures += 1

    def _apply_length(self, mode: object, out: Any) -> None:
        vesc = self.vesc
        if mode != self._length_applied:
            self._length_applied = mode
            if mode == _STOP:
                vesc.release()
            elif mode == _RETRACT:
                vesc.retract(self.cfg.robot.tail.retract_speed)
            elif mode == _EXTEND:
                vesc.set_length_target(self.full_length)
        if mode == _FOLLOW_PLAN:
            rate = out.length_rate if out is not None else 0.0
            if math.isfinite(rate) and vesc.length is not None:
                self._length_rate_cmd = rate
                if not vesc.set_length_rate(rate):
                    self.counters.command_failures += 1
            else:
                self._length_rate_cmd = 0.0
                vesc.release()
        elif mode == _STOP:
            self._length_rate_cmd = 0.0
        else:
            self._length_rate_cmd = vesc.length_speed

    def _apply_legs(self, mode: LegMode) -> None:
        if mode == self._legs_applied or self.legs is None or self.leg_postures is None:
            return
        self._legs_applied = mode
        cmd = self.leg_postures.for_mode(mode)
        if cmd is None:
            return
        try:
            self.legs.apply(cmd)
        except Exception as exc:  # noqa: BLE001 - a leg backend failure must not stop the tail
            self.counters.leg_errors += 1
            log.warning("legs: %s failed: %r", mode.name, exc)

    def _safe_outputs(self) -> None:
        """After a failed tick: damping in the motors, VESC stopped, whatever else broke."""
        try:
            self._send_motors(*self._damp)
        except Exception:  # noqa: BLE001
            self.counters.command_failures += 1
        try:
            self.vesc.release()
            self._length_applied = LengthMode.STOP
        except Exception:  # noqa: BLE001
            self.counters.command_failures += 1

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

    # ================================================================ logging =============
    def _put(self, spec: logrec.ChannelSpec, rec: Any) -> None:
        if self.log_sink is not None and not self.log_sink.put(spec, rec):
            self.counters.log_drops += 1

    def _sink_write(self, channel: int, values: tuple[Any, ...], publish: bool = True) -> bool:
        """`_write` for a sink without a ring (a record is visible as soon as it is put)."""
        spec = logrec.CHANNEL_BY_ID[channel]
        if self._sink_values is not None:
            return self._sink_values(spec, values)
        return self.log_sink.put(spec, self._packers[channel].pack(*values))  # type: ignore[union-attr]

    def _sink_write_many(self, channels: tuple[int, ...], records: Sequence[tuple[Any, ...]]) -> int:
        """`_write_many` for a sink without a ring: the records one by one; how many failed."""
        return sum(not self._sink_write(c, r) for c, r in zip(channels, records))

    def _log_tick(self, now: float, est: Estimate, fresh: bool) -> None:
        """The tick's records (IMU if fresh, tail state, commands, control while tracking) in
        consecutive ring slots, published together with the tick's event records."""
        if self.log_sink is None:
            return
        t_ns = int(now * 1e9)
        mt, temp = est.motor_torque, est.motor_temp
        tail = (t_ns, est.pitch, est.yaw, est.length, est.dpitch, est.dyaw, est.dlength,
                mt[0], mt[1], temp[0], temp[1], self.vesc.telemetry.current)
        pa, pb = self._setpoints
        actions = self.actions
        commands = (t_ns, int(actions.tail), int(actions.length), pa.p, pb.p, pa.v, pb.v,
                    pa.kp, pb.kp, pa.kd, pb.kd, pa.t_ff, pb.t_ff, self._length_rate_cmd)
        f = self._flight
        control = self._control_values(t_ns, now, f) if f is not None and actions.tail == _TRACK else None
        if fresh:
            imu = (int(est.t * 1e9), est.sensor_timestamp & 0xFFFFFFFF, *est.quat, *est.omega, *est.acc)
            if control is None:
                failed = self._write_many(_IMU_TAIL_COMMANDS, (imu, tail, commands))
            else:
                failed = self._write_many(_IMU_TAIL_COMMANDS_CONTROL, (imu, tail, commands, control))
        elif control is None:
            failed = self._write_many(_TAIL_COMMANDS, (tail, commands))
        else:
            failed = self._write_many(_TAIL_COMMANDS_CONTROL, (tail, commands, control))
        if failed:
            self.counters.log_drops += failed

    def _control_values(self, t_ns: int, now: float, f: _Flight) -> tuple[Any, ...]:
        """The CONTROL record's flat values: the tracker's internals, padded to the record."""
        tr = f.tracker
        out = self._control_out
        n, nu = tr.ndx, tr.nu
        pad_x, pad_u = _ZEROS[:logrec.MAX_NDX - n], _ZEROS[:logrec.MAX_NU - nu]
        dx, u_ref, u = tr.internals()
        return (t_ns, now - f.t_release, *qmul(f.rz, tr.q_ref), *dx, *pad_x, n,
                *u_ref, *pad_u, *u, *pad_u,
                self._tau_out[0], self._tau_out[1], out.length_rate,
                out.attitude_error, self._target_error, int(out.saturated))

    def _log_event(self, ev: Event) -> None:
        if self.log_sink is None:
            return
        fault = int(self.state.fault) if ev.kind == _EV_FAULT else 0
        # unpublished: events come from the tick, whose end (_log_tick) publishes
        if not self._write(_PHASE_ID, (int(ev.t * 1e9), int(ev.phase_to), int(ev.kind), int(ev.phase_from),
                                       fault, logrec.detail_bytes(ev.detail)), False):
            self.counters.log_drops += 1

    def _begin_session(self, now: float) -> None:
        if self.log_sink is None:
            return
        self._end_session(now)
        self._session_no += 1
        lib = self.library
        meta = {"config": {"source": str(self.cfg.source), "robot": self.cfg.robot.name,
                           "robot_hash": self.cfg.robot.hash()},
                "library": {"path": str(self.library_path), "plans": str(len(lib.plans) if lib else 0),
                            "robot_hash": lib.robot_hash if lib else "", "created_utc": lib.created_utc if lib else ""}}
        try:
            self.log_sink.begin_session(int(now * 1e9), f"{self.session_prefix}-{self._session_no:03d}", meta)
            self._session_open = True
        except Exception as exc:  # noqa: BLE001
            self.counters.log_drops += 1
            log.warning("log session start failed: %r", exc)

    def _end_session(self, now: float) -> None:
        if self.log_sink is None or not self._session_open:
            return
        self._session_open = False
        try:
            self.log_sink.end_session(int(now * 1e9))
        except Exception as exc:  # noqa: BLE001
            log.warning("log session end failed: %r", exc)

    # ================================================================ slow loops ==========
    async def _periodic(self, name: str, body: Callable[[float], None]) -> None:
        stats = self.stats[name]
        sched = DeadlineSchedule(self.clock(), stats.period)
        while self._running:
            await asyncio.sleep(sched.wait_time(self.clock()))
            started = self.clock()
            try:
                body(started)
            except Exception as exc:  # noqa: BLE001 - a slow-loop bug must not end the loop
                self.counters.loop_errors += 1
                if self.counters.loop_errors <= 10:
                    log.exception("%s loop failed: %r", name, exc)
            finished = self.clock()
            stats.record(sched.deadline, started, finished)
            stats.record_skipped(sched.advance(finished))

    def _telemetry_cycle(self, now: float) -> None:
        if self.link is None:
            return
        # The HEARTBEAT comes from link.tick: only while the control loop is ticking.
        if now - self._last_tick_start > 3 * self.period + self._slack:
            return
        try:
            self.link.tick(now, self.link_status(now))
        except Exception as exc:  # noqa: BLE001 - a link bug must not reach the tail
            self.counters.link_errors += 1
            if self.counters.link_errors <= 10:
                log.warning("link tick failed: %r", exc)

    def _health_cycle(self, now: float) -> None:
        self._health_last_t = now
        self._imu_rate = self.imu.health().rate_hz
        sink = self.log_sink
        self._logger_ok = sink is not None and bool(sink.alive(int(now * 1e9)))
        self._home_late()
        self._reenable_motors(now)
        text = self._status_line()
        if text != self._status_text:
            self._status_text = text
            if self.notifier is not None:
                self.notifier.status(text)
        self._log_health(now)
        if now >= self._next_summary:
            self._next_summary = now + SUMMARY_PERIOD_S
            self._refresh_summaries(now)

    def _reenable_motors(self, now: float) -> None:
        if self.state.phase != Phase.IDLE or now - self._last_reenable < REENABLE_PERIOD_S:
            return
        silent = [m for m in self.motors if now - (m.state.t if m.state else -math.inf)
                  > self.phase_cfg.motor_reply_s * 10]
        if not silent or self._loop is None:
            return
        self._last_reenable = now
        for m in silent:
            self.counters.reenables += 1
            self._loop.create_task(m.enable(MOTOR_ENABLE_TIMEOUT_S))

    def _status_line(self) -> str:
        st = self.state
        text = st.phase.name
        if st.phase == Phase.FAULT:
            text += f" {st.fault.name}: {st.fault_detail}"
        elif st.phase == Phase.IDLE:
            now = self.clock()
            failing = self._prearm_failing(now, self.estimator.estimate, refresh=False)
            text += "; not ready: " + ", ".join(failing) if failing else "; ready to arm"
            if self._prepare:
                text += " (preparing)"
        elif st.plan_name:
            text += f" plan {st.plan_name}"
        return text

    def _log_health(self, now: float) -> None:
        if self.log_sink is None:
            return
        rec = self._rec[logrec.HEALTH.id]
        tele = self.vesc.telemetry
        last = [x for x in (tele.t_motion, tele.t_tacho, tele.t_temps) if x is not None]
        imu = self.imu.parser.counters
        can_c = self.transports.can.counters
        rec[0] = (int(now * 1e9), self._imu_rate, now - self.estimator.estimate.t,
                  tuple(m.age() for m in self.motors), now - max(last) if last else math.inf,
                  int(self.transports.can.bus_off), tuple(_motor_temp(m.state) for m in self.motors),
                  imu.bad_checksum + imu.resyncs, can_c.error_frames + can_c.rx_errors + can_c.tx_failures,
                  self.counters.log_drops)
        self._put(logrec.HEALTH, rec)

    def _refresh_summaries(self, now: float) -> None:
        self.summaries = {name: s.summary() for name, s in self.stats.items()}
        if now >= self._next_journal:
            self._next_journal = now + JOURNAL_PERIOD_S
            log.info("loops: %s", "; ".join(_summary_text(n, s) for n, s in self.summaries.items()))
        if self.log_sink is None:
            return
        rec = self._rec[logrec.LOOP_STATS.id]
        for name, summary in self.summaries.items():
            logrec.fill_loop_stats(rec, int(now * 1e9), name, summary)
            self._put(logrec.LOOP_STATS, rec)

    # ================================================================ status ==============
    def link_status(self, now: float) -> LinkStatus:
        """The MAVLink link's view of this tick (onboard.link.mavlink.LinkStatus)."""
        est = self.estimator.estimate
        st = self.state
        failing = self._prearm_failing(now, est, refresh=False) if st.phase == Phase.IDLE else ()
        ages = self._reply_times()
        return LinkStatus(
            phase=st.phase.name, phase_number=int(st.phase), armed=st.phase in ARMED_PHASES,
            fault=st.phase == Phase.FAULT, fault_detail=f"{st.fault.name}: {st.fault_detail}"
            if st.phase == Phase.FAULT else "", prearm_failures=failing, quat=est.quat, omega=est.omega,
            tail=(est.pitch, est.yaw, est.length), imu_ok=self.control_healthy,
            motors_ok=all(now - a <= self.phase_cfg.motor_reply_s for a in ages),
            logger_ok=self._logger_ok)

    def status(self, now: float | None = None) -> DaemonStatus:
        now = self.clock() if now is None else now
        est = self.estimator.estimate
        st = self.state
        failing = self._prearm_failing(now, est, refresh=False) if st.phase == Phase.IDLE else ()
        c = self.counters
        counters = {k: v for k, v in vars(c).items() if isinstance(v, int)}
        return DaemonStatus(
            t=now, phase=st.phase, fault=st.fault, fault_detail=st.fault_detail, plan_name=st.plan_name,
            library_plans=len(self.library.plans) if self.library else 0, failing_checks=failing,
            control_healthy=self.control_healthy, quat=est.quat, omega=est.omega,
            tail_pitch=est.pitch, tail_yaw=est.yaw, tail_length=est.length, imu_rate_hz=self._imu_rate,
            loops=dict(self.summaries), counters=counters)


_EXTEND = "extend"   # prepare(): the IDLE length target is the full length
PREPARE_RESELECT_TICKS = 25   # prepare re-selects the start pose every 50 ms at 500 Hz


def _valid_height(height: Any) -> bool:
    return (not isinstance(height, bool) and isinstance(height, (int, float))
            and math.isfinite(height) and 0.0 <= height <= 100.0)


_WARM_UP_CALLS = 16


def _warm_up(tracker: PlanTracker) -> None:
    """Run the law a few times at load: CPython 3.11 specialises a function's bytecode only
    after its first calls, which would otherwise be the first ticks after release (the first
    run's first tracking ticks measured ~5-15 us cheaper with this). The internals it leaves
    are never read before a flight's first update (a later flight finds the last one's too)."""
    q, z = tuple(tracker.q_ref), (0.0,) * tracker.nq
    for k in range(_WARM_UP_CALLS):
        tracker.update(k * tracker.t_end / _WARM_UP_CALLS, q, (0.0, 0.0, 0.0), z, z)
        tracker.target_error(q)


def _motor_temp(s: Any) -> float:
    """Health's temperature of one motor state (ak60_device.MotorState or None)."""
    if s is None:
        return math.nan
    if s.error == ERROR_OVER_TEMPERATURE:
        return math.inf   # the motor's own over-temperature flag: above any limit
    return math.nan if s.temperature_c is None else s.temperature_c


def _summary_text(name: str, s: LoopSummary) -> str:
    ms = 1e3
    return (f"{name} {s.cycles} cycles, period p50 {s.period_p50 * ms:.2f} p99 {s.period_p99 * ms:.2f} "
            f"max {s.period_max * ms:.2f} ms, late p50 {s.lateness_p50 * ms:.2f} p99 {s.lateness_p99 * ms:.2f} "
            f"max {s.lateness_max * ms:.2f} ms, work p99 {s.work_p99 * ms:.3f} ms, "
            f"{s.overruns} overruns, {s.skipped} skipped")
