"""The flight phase machine of tailrightd: IDLE, ARMED, FLIGHT, RETRACT, STANCE, FAULT.

Pure decision core, no I/O and no clock: `step(state, inputs, cfg) -> (state, events, actions)`.
The daemon gathers one tick's facts (time, device health, detector outputs, the plan it selected,
operator commands) into `Inputs`, calls `step`, logs the events and applies the actions. Being a
pure function, every transition and every fault is testable with plain values, and the harness
runs exactly the code the robot runs.

Rules (in the order `step` applies them within one tick):
  1. DISARM from any phase -> IDLE (the operator always wins; it is also what clears FAULT).
  2. A fault reported by the daemon (`Inputs.fault`: bad library, a driver error) latches FAULT
     from any phase, IDLE included.
  3. While armed (ARMED, FLIGHT, RETRACT, STANCE) the device health is watched: IMU silence,
     motor or VESC reply timeout, CAN bus-off, retraction stall, over-temperature latch FAULT.
     In IDLE the same conditions show as failing pre-arm checks instead: latching a fault in a
     phase whose actions are already the safe ones would only make the operator disarm twice.
  4. The phase's own transitions: ARM (pre-arm checks by name) -> ARMED; release (free-fall
     detector or RELEASE command) -> FLIGHT with the plan the daemon selected; attitude within
     tolerance or too little time left to retract -> RETRACT; touch-down (only after the
     minimum flight time) -> STANCE; stance_time_s later -> IDLE (disarmed).
FAULT holds until DISARM; its actions are the safe ones: tail torques zero with damping, VESC
stopped (the worm gear holds the length).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import IntEnum
from typing import TYPE_CHECKING, Any, Callable, NamedTuple, Sequence

from onboard.drivers.ak60.codec import ERROR_NONE, ERROR_OVER_TEMPERATURE, error_name

if TYPE_CHECKING:
    from onboard.config import OnboardConfig

from onboard.common.ballistics import fall_time


class Phase(IntEnum):
    IDLE = 0
    ARMED = 1
    FLIGHT = 2
    RETRACT = 3
    STANCE = 4
    FAULT = 5


ARMED_PHASES = frozenset({Phase.ARMED, Phase.FLIGHT, Phase.RETRACT, Phase.STANCE})
AIRBORNE_PHASES = frozenset({Phase.FLIGHT, Phase.RETRACT})


class Command(IntEnum):
    NONE = 0
    ARM = 1
    DISARM = 2
    RELEASE = 3  # manual release (a drop rig's trigger): skips the free-fall detector
    PREPARE = 4  # IDLE: hold the tail at the plan's start pose and extend it to full length
    RELAX = 5    # end PREPARE: damped tail, drive stopped


class FaultReason(IntEnum):
    NONE = 0
    IMU_SILENCE = 1
    MOTOR_TIMEOUT = 2
    VESC_TIMEOUT = 3
    BUS_OFF = 4
    RETRACT_STALL = 5
    OVER_TEMPERATURE = 6
    BAD_LIBRARY = 7
    NO_PLAN = 8
    NO_TOUCHDOWN = 9
    DEVICE_ERROR = 10  # a driver reported an error of its own (the detail names it)


class EventKind(IntEnum):
    ARMED = 0
    ARM_REFUSED = 1
    DISARMED = 2
    RELEASE = 3
    RETRACT = 4
    TOUCHDOWN = 5
    FAULT = 6


# Aliases for the per-tick comparisons of `step`. On CPython 3.11 (Raspberry Pi OS bookworm)
# reading a member through its class (Phase.FLIGHT) costs ~0.25 us: EnumType defines
# __getattr__, which routes every class attribute lookup through a Python-level hook, and a
# tick makes dozens of them. Transitions (rare) keep the spelled-out names.
_IDLE, _ARMED, _FLIGHT, _FAULT = Phase.IDLE, Phase.ARMED, Phase.FLIGHT, Phase.FAULT
_ARM, _DISARM, _RELEASE = Command.ARM, Command.DISARM, Command.RELEASE
_PREPARE, _RELAX = Command.PREPARE, Command.RELAX
_NONE = FaultReason.NONE
_NO_FAULT = (FaultReason.NONE, "")


class TailMode(IntEnum):
    DAMP = 0       # zero torque plus joint damping: safe, lets the tail hang
    HOLD_START = 1  # hold the armed plan's start pose (mostly the zero pose): a release starts
                    # from the plan's initial state
    TRACK = 2      # the tracking law on the selected plan


class LengthMode(IntEnum):
    STOP = 0         # VESC stopped: the non-backdrivable worm gear holds the length
    FOLLOW_PLAN = 1  # 3-DoF plan: length follows the plan's reference
    RETRACT = 2      # drive to the landing length at the retract speed
    EXTEND = 3       # prepare: drive to the full length and hold it there


class LegMode(IntEnum):
    PASSIVE = 0
    FLIGHT = 1   # flight posture, flight gains
    LANDING = 2  # landing posture, compliant stance gains


@dataclass(frozen=True)
class Actions:
    """What the daemon applies this tick; one constant object per phase (no per-tick allocation)."""

    tail: TailMode
    length: LengthMode
    legs: LegMode


_ACTIONS = {
    Phase.IDLE: Actions(TailMode.DAMP, LengthMode.STOP, LegMode.PASSIVE),
    Phase.ARMED: Actions(TailMode.HOLD_START, LengthMode.STOP, LegMode.FLIGHT),
    Phase.FLIGHT: Actions(TailMode.TRACK, LengthMode.STOP, LegMode.FLIGHT),
    Phase.RETRACT: Actions(TailMode.TRACK, LengthMode.RETRACT, LegMode.LANDING),
    Phase.STANCE: Actions(TailMode.DAMP, LengthMode.STOP, LegMode.LANDING),
    Phase.FAULT: Actions(TailMode.DAMP, LengthMode.STOP, LegMode.PASSIVE),
}
_FLIGHT_3DOF = Actions(TailMode.TRACK, LengthMode.FOLLOW_PLAN, LegMode.FLIGHT)
_PREPARING = Actions(TailMode.HOLD_START, LengthMode.EXTEND, LegMode.PASSIVE)
# A fault in the air still ends on the ground: get the legs compliant for it.
_FAULT_AIRBORNE = Actions(TailMode.DAMP, LengthMode.STOP, LegMode.LANDING)


class Event(NamedTuple):
    t: float
    kind: EventKind
    phase_from: Phase
    phase_to: Phase
    detail: str = ""


# Health and Inputs are built once per control tick: NamedTuples (immutable like the frozen
# dataclasses they replace) construct in ~0.5 us instead of ~4 us each.
class Health(NamedTuple):
    """Device facts the daemon tracks; times are on the injected clock (seconds)."""

    imu_last_t: float = -math.inf
    imu_rate_hz: float = 0.0
    motor_last_reply_t: tuple[float, ...] = ()
    motor_temp_c: tuple[float, ...] = ()
    vesc_last_reply_t: float = -math.inf
    bus_off: bool = False
    retract_stalled: bool = False
    library_valid: bool = False
    logger_running: bool = False
    vesc_timeout_ok: bool = False   # the VESC's own command timeout read and within bounds
    tail_pitch: float = math.nan
    tail_yaw: float = math.nan
    tail_length: float = math.nan
    start_pitch: float = 0.0   # rad: the start pose of the plan the attitude selects now
    start_yaw: float = 0.0


@dataclass(frozen=True)
class PlanInfo:
    """What the phases need of a plan (a records.Plan has these attributes too)."""

    name: str
    tail: str
    touchdown_time: float
    height: float = math.nan


class Inputs(NamedTuple):
    """One tick's facts for `step`."""

    t: float
    health: Health
    command: Command = Command.NONE
    free_fall: bool = False          # the release detector fired this tick
    release_t: float | None = None   # its release time (first free-fall sample); None: t
    touchdown: bool = False          # the touch-down detector fired this tick
    attitude_error: float = math.inf  # rad, body to the plan's (heading-rotated) target
    plan: Any = None                 # the plan the daemon selected (records.Plan or PlanInfo)
    fault: FaultReason = FaultReason.NONE
    fault_detail: str = ""


@dataclass(frozen=True)
class State:
    phase: Phase = Phase.IDLE
    since: float = 0.0                # when the current phase was entered
    t_release: float = math.nan
    touchdown_time: float = math.nan  # predicted, from release
    plan_name: str = ""
    plan_tail: str = ""
    fault: FaultReason = FaultReason.NONE
    fault_detail: str = ""
    fault_phase: Phase = Phase.IDLE   # the phase the fault interrupted
    preparing: bool = False           # IDLE sub-state: PREPARE received, no RELAX/ARM/fault since


@dataclass(frozen=True)
class PhaseConfig:
    """Thresholds, in SI units and radians; build with from_onboard(OnboardConfig)."""

    retract_tolerance: float = math.radians(4.0)
    retract_lead_s: float = 0.05
    stance_time_s: float = 1.5
    touchdown_min_flight_s: float = 0.15
    imu_silence_s: float = 0.02
    motor_reply_s: float = 0.01
    vesc_reply_s: float = 0.2
    imu_min_rate_hz: float = 450.0
    temperature_limit_c: float = 80.0
    full_length: float = 0.49
    landing_length: float = 0.1225
    retract_speed: float = 2.0
    full_length_tolerance: float = 0.005
    start_pose_tolerance: float = math.radians(3.0)
    # No contact this long after the predicted touch-down: the detector missed it or the robot
    # was caught; either way the tail must stop swinging.
    touchdown_timeout_s: float = 0.5
    gravity: float = 9.81

    @classmethod
    def from_onboard(cls, cfg: OnboardConfig, **overrides: Any) -> "PhaseConfig":
        tail = cfg.robot.tail
        hi = tail.length_range[1]
        values = dict(
            retract_tolerance=math.radians(cfg.phases.retract_tolerance_deg),
            retract_lead_s=cfg.phases.retract_lead_s,
            stance_time_s=cfg.phases.stance_time_s,
            touchdown_min_flight_s=cfg.detector.touchdown_min_flight_s,
            imu_silence_s=cfg.timeouts.imu_silence_s,
            motor_reply_s=cfg.timeouts.motor_reply_s,
            vesc_reply_s=cfg.timeouts.vesc_reply_s,
            imu_min_rate_hz=cfg.imu.stream_rate_hz * (1.0 - cfg.imu.rate_tolerance),
            temperature_limit_c=cfg.tail_motors.temperature_limit_c,
            full_length=hi,
            landing_length=tail.landing_length,
            retract_speed=tail.retract_speed,
            full_length_tolerance=cfg.vesc.length_tolerance,
            gravity=cfg.robot.gravity,
        )
        values.update(overrides)
        return cls(**values)

    def retract_time(self, length: float) -> float:
        """Seconds the drive needs from `length` to the landing length (0 if already there).

        An unknown length (NaN: no VESC reading) counts as the full stroke: retract early.
        """
        if math.isnan(length):
            length = self.full_length
        return max(0.0, length - self.landing_length) / self.retract_speed


# -- pre-arm checks: each a named predicate (health, now, cfg) -> ok ---------------------------

def imu_fresh_at_rate(h: Health, t: float, cfg: PhaseConfig) -> bool:
    return t - h.imu_last_t <= cfg.imu_silence_s and h.imu_rate_hz >= cfg.imu_min_rate_hz


def motors_answering(h: Health, t: float, cfg: PhaseConfig) -> bool:
    return len(h.motor_last_reply_t) > 0 and all(t - r <= cfg.motor_reply_s for r in h.motor_last_reply_t)


def vesc_answering(h: Health, t: float, cfg: PhaseConfig) -> bool:
    return t - h.vesc_last_reply_t <= cfg.vesc_reply_s


def library_valid(h: Health, t: float, cfg: PhaseConfig) -> bool:
    return h.library_valid


def logger_running(h: Health, t: float, cfg: PhaseConfig) -> bool:
    return h.logger_running


def vesc_timeout_set(h: Health, t: float, cfg: PhaseConfig) -> bool:
    """The VESC stops the length drive by itself if the Pi stops commanding it (app.devices)."""
    return h.vesc_timeout_ok


def tail_at_start_pose(h: Health, t: float, cfg: PhaseConfig) -> bool:
    """The tail at the start pose of the plan the current attitude selects (Health.start_*).
    NaN (no reading, or no start pose) compares False: an unknown pose is not the start pose."""
    tol = cfg.start_pose_tolerance
    return abs(h.tail_pitch - h.start_pitch) <= tol and abs(h.tail_yaw - h.start_yaw) <= tol


def tail_at_full_length(h: Health, t: float, cfg: PhaseConfig) -> bool:
    return abs(h.tail_length - cfg.full_length) <= cfg.full_length_tolerance


PREARM_CHECKS: tuple[Callable[[Health, float, PhaseConfig], bool], ...] = (
    imu_fresh_at_rate, motors_answering, vesc_answering, vesc_timeout_set, library_valid, logger_running,
    tail_at_start_pose, tail_at_full_length,
)


def failing_checks(h: Health, t: float, cfg: PhaseConfig) -> tuple[str, ...]:
    """Names of the pre-arm checks that fail now (empty: ready to arm)."""
    return tuple(check.__name__ for check in PREARM_CHECKS if not check(h, t, cfg))


def health_fault(h: Health, t: float, cfg: PhaseConfig) -> tuple[FaultReason, str]:
    """The first device fault in the health facts, with a detail naming value and limit."""
    if not t - h.imu_last_t <= cfg.imu_silence_s:
        return FaultReason.IMU_SILENCE, f"no IMU sample for {t - h.imu_last_t:.4f} s (limit {cfg.imu_silence_s} s)"
    if h.bus_off:
        return FaultReason.BUS_OFF, "CAN bus-off"
    for i, r in enumerate(h.motor_last_reply_t):
        if not t - r <= cfg.motor_reply_s:
            return FaultReason.MOTOR_TIMEOUT, f"motor {i} silent for {t - r:.4f} s (limit {cfg.motor_reply_s} s)"
    if not t - h.vesc_last_reply_t <= cfg.vesc_reply_s:
        return (FaultReason.VESC_TIMEOUT,
                f"VESC silent for {t - h.vesc_last_reply_t:.4f} s (limit {cfg.vesc_reply_s} s)")
    for i, temp in enumerate(h.motor_temp_c):
        if temp > cfg.temperature_limit_c:
            return (FaultReason.OVER_TEMPERATURE,
                    f"motor {i} at {temp:.1f} C (limit {cfg.temperature_limit_c} C)")
    if h.retract_stalled:
        return FaultReason.RETRACT_STALL, f"length drive stalled at {h.tail_length:.3f} m"
    return _NO_FAULT


def motor_temperature(s: Any) -> float:
    """A motor's temperature as the health rules read it (drivers.ak60.device.MotorState or
    None): its own over-temperature flag reads as above any limit."""
    if s is None:
        return math.nan
    if s.error == ERROR_OVER_TEMPERATURE:
        return math.inf
    return math.nan if s.temperature_c is None else s.temperature_c


def is_motor_error(code: int) -> bool:
    """An error code that faults the tail (over-temperature goes through the temperature rule)."""
    return code != ERROR_NONE and code != ERROR_OVER_TEMPERATURE


def motor_fault(names: Sequence[str], states: Sequence[Any]) -> tuple[FaultReason, str]:
    """The first motor reporting an error code of its own, as a fault to latch."""
    for name, s in zip(names, states):
        if s is not None and is_motor_error(s.error):
            return FaultReason.DEVICE_ERROR, f"motor {name} reports error {s.error} ({error_name(s.error)})"
    return _NO_FAULT


def actions_for(state: State) -> Actions:
    if state.preparing:
        return _PREPARING
    if state.phase == _FLIGHT and state.plan_tail == "3dof":
        return _FLIGHT_3DOF
    if state.phase == _FAULT and state.fault_phase in AIRBORNE_PHASES:
        return _FAULT_AIRBORNE
    return _ACTIONS[state.phase]


_NO_EVENTS: tuple[Event, ...] = ()


def step(state: State, inputs: Inputs, cfg: PhaseConfig) -> tuple[State, tuple[Event, ...], Actions]:
    """One tick of the phase machine (see the module docstring for the rules and their order)."""
    new, events = _transition(state, inputs, cfg)
    return new, events, actions_for(new)


def _go(state: State, phase: Phase, t: float, kind: EventKind, detail: str = "",
        fresh: bool = False, **changes: Any) -> tuple[State, tuple[Event, ...]]:
    """Enter `phase`; fresh=True forgets the flight (release, plan, fault) on the way."""
    new = replace(State() if fresh else state, phase=phase, since=t, **changes)
    return new, (Event(t, kind, state.phase, phase, detail),)


def _fault(state: State, t: float, reason: FaultReason, detail: str) -> tuple[State, tuple[Event, ...]]:
    text = f"{reason.name}: {detail}" if detail else reason.name
    return _go(state, Phase.FAULT, t, EventKind.FAULT, text, fault=reason, fault_detail=detail,
               fault_phase=state.phase, preparing=False)


def _transition(state: State, inp: Inputs, cfg: PhaseConfig) -> tuple[State, tuple[Event, ...]]:
    t, phase = inp.t, state.phase
    if inp.command == _DISARM and phase != _IDLE:
        return _go(state, Phase.IDLE, t, EventKind.DISARMED, "operator disarm", fresh=True)
    if phase == _FAULT:
        return state, _NO_EVENTS
    if inp.fault != _NONE:
        return _fault(state, t, inp.fault, inp.fault_detail)
    if phase in ARMED_PHASES:
        reason, detail = health_fault(inp.health, t, cfg)
        if reason != _NONE:
            return _fault(state, t, reason, detail)
    if phase == _IDLE:
        return _idle(state, inp, cfg)
    if phase == _ARMED:
        return _armed(state, inp, cfg)
    if phase in AIRBORNE_PHASES:
        return _airborne(state, inp, cfg)
    return _stance(state, inp, cfg)


def _idle(state: State, inp: Inputs, cfg: PhaseConfig) -> tuple[State, tuple[Event, ...]]:
    command = inp.command
    if command == _PREPARE or command == _RELAX:
        preparing = command == _PREPARE
        return (state if state.preparing == preparing else replace(state, preparing=preparing)), _NO_EVENTS
    if command != _ARM:
        return state, _NO_EVENTS
    failing = failing_checks(inp.health, inp.t, cfg)
    if failing:
        return state, (Event(inp.t, EventKind.ARM_REFUSED, Phase.IDLE, Phase.IDLE, ", ".join(failing)),)
    return _go(state, Phase.ARMED, inp.t, EventKind.ARMED, preparing=False)


def _armed(state: State, inp: Inputs, cfg: PhaseConfig) -> tuple[State, tuple[Event, ...]]:
    if not (inp.free_fall or inp.command == _RELEASE):
        return state, _NO_EVENTS
    plan = inp.plan
    if plan is None:
        return _fault(state, inp.t, FaultReason.NO_PLAN, "released without a selected plan")
    if plan.tail not in ("2dof", "3dof"):
        return _fault(state, inp.t, FaultReason.BAD_LIBRARY, f"plan {plan.name!r} has tail {plan.tail!r}")
    t_release = inp.t if inp.release_t is None else inp.release_t
    td = plan.touchdown_time
    if not (math.isfinite(td) and td > 0.0):
        height = getattr(plan, "height", math.nan)
        if not (math.isfinite(height) and height >= 0.0):
            return _fault(state, inp.t, FaultReason.BAD_LIBRARY,
                          f"plan {plan.name!r} has neither a touchdown_time ({td}) nor a height ({height})")
        td = fall_time(height, cfg.gravity)
    how = "command" if inp.command == Command.RELEASE else "free fall"
    return _go(state, Phase.FLIGHT, inp.t, EventKind.RELEASE, f"{how}, plan {plan.name}",
               t_release=t_release, touchdown_time=td, plan_name=plan.name, plan_tail=plan.tail)


def _airborne(state: State, inp: Inputs, cfg: PhaseConfig) -> tuple[State, tuple[Event, ...]]:
    elapsed = inp.t - state.t_release
    if inp.touchdown and elapsed >= cfg.touchdown_min_flight_s:
        detail = f"after {elapsed:.3f} s" + (" (before retraction)" if state.phase == Phase.FLIGHT else "")
        return _go(state, Phase.STANCE, inp.t, EventKind.TOUCHDOWN, detail)
    if elapsed > state.touchdown_time + cfg.touchdown_timeout_s:
        return _fault(state, inp.t, FaultReason.NO_TOUCHDOWN,
                      f"no touch-down {elapsed:.3f} s after release (predicted {state.touchdown_time:.3f} s)")
    if state.phase == _FLIGHT:
        if inp.attitude_error <= cfg.retract_tolerance:
            return _go(state, Phase.RETRACT, inp.t, EventKind.RETRACT,
                       f"attitude error {math.degrees(inp.attitude_error):.2f} deg")
        remaining = state.touchdown_time - elapsed
        needed = cfg.retract_time(inp.health.tail_length) + cfg.retract_lead_s
        if remaining <= needed:
            return _go(state, Phase.RETRACT, inp.t, EventKind.RETRACT,
                       f"time: {remaining:.3f} s to touch-down, retraction needs {needed:.3f} s")
    return state, _NO_EVENTS


def _stance(state: State, inp: Inputs, cfg: PhaseConfig) -> tuple[State, tuple[Event, ...]]:
    if inp.t - state.since >= cfg.stance_time_s:
        return _go(state, Phase.IDLE, inp.t, EventKind.DISARMED, "stance done", fresh=True)
    return state, _NO_EVENTS
