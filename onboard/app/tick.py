"""One control tick as three steps: read (devices -> TickInputs), decide (-> TickResult), write.

`read_inputs` takes one snapshot of everything the tick needs; `Decider.decide` turns it into one
`TickResult` (phase-machine step, the event's effects on the flight, the tracking law or the
phase's set points through the one limiter chain, the length command, the leg mode, the log
values); app.outputs writes that result to the devices and the log. Nothing is handed from one
step to the next through an attribute: what the write step needs is in the result.
The decider keeps only state that lives across ticks (phase state, the flight, detectors, the
held pose, the start pose selected for the attitude).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple, Sequence

from onboard.common.so3 import qmul
from onboard.control.setpoints import PoseHold, SetpointPair, damp_setpoints, torque_setpoint
from onboard.control.tracker import ControlOutput, PlanTracker
from onboard.core.detectors import ReleaseDetector, TouchdownDetector
from onboard.core.estimator import Estimate
from onboard.control.length import LengthController
from onboard.core.phases import (AIRBORNE_PHASES, ARMED_PHASES, Actions, Command, Event, EventKind,
                                 FaultReason, Health, Inputs, LengthMode, Phase, PhaseConfig, State, TailMode,
                                 actions_for, motor_temperature, step)
from onboard.core.safety import SATURATION, Limited, TailSafety
from onboard.drivers.vesc.setpoint import Setpoint
from onboard.drivers.vesc.telemetry import VescTelemetry
from onboard.plans.index import PlanIndex, Selection
from onboard.records import builders

if TYPE_CHECKING:
    from onboard.config import OnboardConfig

_IDLE, _ARMED, _FAULT = Phase.IDLE, Phase.ARMED, Phase.FAULT
_NO_REASON = FaultReason.NONE
_ARM, _RELEASE = Command.ARM, Command.RELEASE
_NO_FAULT = (FaultReason.NONE, "")
_TRACK, _HOLD_START = TailMode.TRACK, TailMode.HOLD_START
_STOP, _RETRACT, _FOLLOW_PLAN, _EXTEND = LengthMode.STOP, LengthMode.RETRACT, LengthMode.FOLLOW_PLAN, LengthMode.EXTEND
_EV_ARMED, _EV_RELEASE, _EV_ARM_REFUSED = EventKind.ARMED, EventKind.RELEASE, EventKind.ARM_REFUSED
_EV_DISARMED, _EV_FAULT = EventKind.DISARMED, EventKind.FAULT
# Stands in for the health facts where the phase machine does not read them (IDLE, FAULT
# without an ARM command): building them costs more than the rest of an idle tick's decisions.
_IDLE_HEALTH = Health()
_NOT_UNKNOWN_STATE = ~Limited.UNKNOWN_STATE
_NOTHING_DETECTED: tuple[bool, float | None, bool] = (False, None, False)


class TickInputs(NamedTuple):
    """Everything one tick reads, taken once at its start (times on the injected clock)."""

    now: float
    est: Estimate                    # updated with this tick's sample and motor/VESC states
    fresh: bool                      # a new IMU sample was used
    command: Command
    motor_states: tuple[Any, Any]    # drivers.ak60.device.MotorState or None
    motor_fault: tuple[FaultReason, str]  # a motor's own error code, as a fault (or none)
    vesc: VescTelemetry              # the length drive's status (changes only between ticks)
    length_stalled: bool
    bus_off: bool
    imu_rate_hz: float
    logger_ok: bool
    tick_fault: tuple[FaultReason, str]   # the previous tick raised
    vesc_timeout_ok: bool = False    # the VESC's command timeout verified (app.devices)


class TickResult(NamedTuple):
    """What the write step sends and logs; one per tick."""

    state: State
    events: tuple[Event, ...]
    actions: Actions
    setpoints: SetpointPair
    torque_only: bool                # pure torque mode: the tracking law's set points
    vesc_setpoint: Setpoint | None   # the length controller's set point (None: nothing new)
    length_rate_cmd: float           # m/s, as the COMMANDS record reports it
    control: tuple[Any, ...] | None  # the CONTROL record's values while tracking
    limited: int                     # core.safety.Limited bits
    reselect: bool                   # re-select the start pose right after the tick (prepare)


@dataclass
class Flight:
    """The plan flown since release, at the release heading."""

    tracker: PlanTracker
    rz_inv: tuple[float, float, float, float]   # world -> plan frame
    rz: tuple[float, float, float, float]       # plan frame -> world
    t_release: float


class LengthStep:
    """The phase's length action as requests to the length controller (a mode once, a planned
    rate every tick), then the controller's step, whose set point the write step sends."""

    def __init__(self, control: LengthController, retract_speed: float, full_length: float) -> None:
        self.control = control
        self.retract_speed = retract_speed
        self.full_length = full_length
        self._applied: LengthMode | None = None

    def step(self, now: float, mode: LengthMode, rate: float, tele: VescTelemetry) -> tuple[Setpoint | None, float]:
        """(the set point to send or None, the length-rate command the log reports)."""
        ctl = self.control
        if mode != self._applied:
            self._applied = mode
            if mode == _STOP:
                ctl.stop()
            elif mode == _RETRACT:
                ctl.retract(self.retract_speed)
            elif mode == _EXTEND:
                ctl.hold(self.full_length)
        if mode == _FOLLOW_PLAN:
            if math.isfinite(rate) and tele.length is not None:
                rate_cmd = rate
                ctl.follow(rate)
            else:
                rate_cmd = 0.0
                ctl.stop()
        elif mode == _STOP:
            rate_cmd = 0.0
        else:
            rate_cmd = tele.speed
        return ctl.update(now, tele), rate_cmd

    def stopped(self) -> None:
        """The drive was released outside the step (a failed tick): the controller follows."""
        self.control.stop()
        self._applied = _STOP


class Decider:
    """The decide step and the state it keeps across ticks."""

    def __init__(self, safety: TailSafety, phase_cfg: PhaseConfig, release: ReleaseDetector,
                 touchdown: TouchdownDetector, damp: SetpointPair, hold: PoseHold,
                 reselect_ticks: int, length: LengthStep) -> None:
        self.safety = safety
        self.length = length
        self.phase_cfg = phase_cfg
        self.release_detector = release
        self.touchdown_detector = touchdown
        self.damp = damp
        self.hold = hold
        self.reselect_ticks = reselect_ticks
        self.state = State()
        self.actions: Actions = actions_for(self.state)
        self.flight: Flight | None = None
        self.selection: Selection | None = None
        self.index: PlanIndex | None = None
        self.trackers: dict[int, PlanTracker] = {}
        self.drop_height: float | None = None
        # the start pose of the plan the attitude selects (pre-arm check; prepare moves there),
        # and the one held since arming (release selects among plans starting from it)
        self.start_target: tuple[float, float] = (0.0, 0.0)
        self.armed_start: tuple[float, float] | None = None
        self._prepare_ticks = 0
        self.last_arm_refusal = ""

    @classmethod
    def from_config(cls, cfg: OnboardConfig, safety: TailSafety, length_control: LengthController) -> "Decider":
        phases, hz = cfg.phases, cfg.loops.control_hz
        hold = PoseHold(safety.differential, phases.hold_gains.kp, phases.hold_gains.kd,
                        math.radians(phases.prepare_speed_dps) / hz)
        return cls(safety, PhaseConfig.from_onboard(cfg),
                   ReleaseDetector.from_config(cfg.detector, cfg.robot.gravity),
                   TouchdownDetector.from_config(cfg.detector, cfg.robot.gravity),
                   damp_setpoints(safety.differential, phases.idle_damping), hold,
                   max(1, round(phases.prepare_reselect_s * hz)),
                   LengthStep(length_control, cfg.robot.tail.retract_speed, cfg.robot.tail.length_range[1]))

    def apply_params(self, cfg: OnboardConfig) -> None:
        """Tunables set over the link (detector, phase timing, damping): from the next tick."""
        self.phase_cfg = PhaseConfig.from_onboard(cfg)
        self.release_detector = ReleaseDetector.from_config(cfg.detector, cfg.robot.gravity)
        self.touchdown_detector = TouchdownDetector.from_config(cfg.detector, cfg.robot.gravity)
        self.damp = damp_setpoints(self.safety.differential, cfg.phases.idle_damping)

    # ---------------------------------------------------------------- the step -----------
    def decide(self, inp: TickInputs) -> TickResult:
        est, now, command = inp.est, inp.now, inp.command
        phase = self.state.phase
        health = self.health(inp) if phase in ARMED_PHASES or command == _ARM else _IDLE_HEALTH
        free_fall, release_t, touchdown = self._detect(inp, phase) if inp.fresh else _NOTHING_DETECTED
        plan, fault = None, inp.tick_fault
        if fault[0] == _NO_REASON:
            fault = inp.motor_fault if phase != _FAULT else _NO_FAULT
        if phase == _ARMED and (free_fall or command == _RELEASE):
            plan, selection_fault = self._select_plan(est)
            fault = selection_fault or fault
        flight = self.flight
        if flight is not None and phase in AIRBORNE_PHASES:
            q_plan, attitude_error = flight.tracker.plan_frame_error(flight.rz_inv, est.quat)
        else:
            q_plan, attitude_error = None, math.inf
        self.state, events, actions = step(self.state, Inputs(
            now, health, command, free_fall, release_t, touchdown, attitude_error, plan, fault[0], fault[1]),
            self.phase_cfg)
        self.actions = actions
        if events:
            events = self._on_events(events)
        return self._outputs(inp, events, actions, q_plan, attitude_error)

    def _detect(self, inp: TickInputs, phase: Phase) -> tuple[bool, float | None, bool]:
        """The detectors on a fresh sample: (free fall, its release time, touch-down)."""
        est = inp.est
        if phase == _ARMED:
            ev = self.release_detector.update(est.t, est.acc)
            if ev is not None:
                return True, ev.t_release, False
        elif phase in AIRBORNE_PHASES:
            return False, None, self.touchdown_detector.update(est.t, est.quat, est.acc) is not None
        return False, None, False

    def health(self, inp: TickInputs) -> Health:
        """The device facts the phase machine and the pre-arm checks read."""
        est = inp.est
        sa, sb = inp.motor_states
        return Health(
            est.t, inp.imu_rate_hz,
            (-math.inf if sa is None else sa.t, -math.inf if sb is None else sb.t),
            (motor_temperature(sa), motor_temperature(sb)),
            inp.vesc.last_reply, inp.bus_off, inp.length_stalled, self.index is not None, inp.logger_ok,
            inp.vesc_timeout_ok, est.pitch, est.yaw, est.length, self.start_target[0], self.start_target[1])

    def _select_plan(self, est: Estimate) -> tuple[Any, tuple[FaultReason, str] | None]:
        if self.index is None:
            return None, None
        try:
            sel = self.index.select(est.quat, self.drop_height, self.armed_start)
        except ValueError as exc:
            return None, (FaultReason.BAD_LIBRARY, f"plan selection refused: {exc}")
        self.selection = sel
        return sel.plan, None

    # ---------------------------------------------------------------- events -------------
    def _on_events(self, events: Sequence[Event]) -> tuple[Event, ...]:
        """What each event changes in the flight and the detectors; the ARMED event's detail
        names the pose held."""
        out = []
        for ev in events:
            kind = ev.kind
            if kind == _EV_ARMED:
                p, y = self.start_target
                ev = ev._replace(detail=f"tail held at its start pose: pitch {math.degrees(p):+.1f}, "
                                        f"yaw {math.degrees(y):+.1f} deg")
                self.armed_start = self.start_target
                self.hold.set(self.start_target)
                self.release_detector.reset()
            elif kind == _EV_RELEASE:
                self._begin_flight()
            elif kind == _EV_ARM_REFUSED:
                self.last_arm_refusal = ev.detail
            elif kind == _EV_DISARMED:
                self.flight = self.selection = self.armed_start = self.drop_height = None
                self.release_detector.reset()
                self.touchdown_detector.reset()
            elif kind == _EV_FAULT:
                self.touchdown_detector.reset()
            out.append(ev)
        return tuple(out)

    def _begin_flight(self) -> None:
        sel = self.selection
        assert sel is not None
        tracker = self.trackers[id(sel.plan)]
        h = sel.heading_rad
        rz = (0.0, 0.0, math.sin(0.5 * h), math.cos(0.5 * h))
        self.flight = Flight(tracker, (0.0, 0.0, -rz[2], rz[3]), rz, self.state.t_release)
        self.touchdown_detector.arm(self.state.t_release)
        self.release_detector.reset()

    # ---------------------------------------------------------------- outputs ------------
    def _outputs(self, inp: TickInputs, events: tuple[Event, ...], actions: Actions,
                 q_plan: Any, attitude_error: float) -> TickResult:
        tail_mode, reselect = actions.tail, False
        if self.state.preparing:
            reselect = self._prepare_ticks % self.reselect_ticks == 0
            self._prepare_ticks += 1
            self.hold.slew_toward(self.start_target)
        flight = self.flight
        if tail_mode == _TRACK and flight is not None:
            return self._track(inp, events, actions, flight, q_plan, attitude_error)
        setpoints, limited = self._mit_limited(inp, self.hold.setpoints if tail_mode == _HOLD_START else self.damp)
        vesc_setpoint, rate_cmd = self.length.step(inp.now, actions.length, 0.0, inp.vesc)
        return TickResult(self.state, events, actions, setpoints, False, vesc_setpoint, rate_cmd, None, limited,
                          reselect)

    def _track(self, inp: TickInputs, events: tuple[Event, ...], actions: Actions, f: Flight,
               q_plan: Any, attitude_error: float) -> TickResult:
        est, now = inp.est, inp.now
        tr = f.tracker
        if q_plan is None:      # tracking outside the airborne phases (no target error this tick)
            q_plan = qmul(f.rz_inv, est.quat)
        if tr.nq == 3:
            out = tr.update(now - f.t_release, q_plan, est.omega, (est.pitch, est.yaw, est.length),
                            (est.dpitch, est.dyaw, est.dlength))
        else:
            out = tr.update(now - f.t_release, q_plan, est.omega, (est.pitch, est.yaw), (est.dpitch, est.dyaw))
        cmd = self.safety.tracking(est.pitch, est.yaw, est.length, out.tau_pitch, out.tau_yaw, out.length_rate)
        control = self._control_values(inp, f, out, cmd.tau_pitch, cmd.tau_yaw, cmd.length_rate,
                                       attitude_error, bool(cmd.limited & SATURATION))
        vesc_setpoint, rate_cmd = self.length.step(now, actions.length, cmd.length_rate, inp.vesc)
        return TickResult(self.state, events, actions, (torque_setpoint(cmd.motor_a), torque_setpoint(cmd.motor_b)),
                          True, vesc_setpoint, rate_cmd, control, cmd.limited, False)

    @staticmethod
    def _control_values(inp: TickInputs, f: Flight, out: ControlOutput, tau_p: float, tau_y: float,
                        rate: float, target_error: float, saturated: bool) -> tuple[Any, ...]:
        tr = f.tracker
        dx, u_ref, u = tr.internals()
        return builders.control_values(int(inp.now * 1e9), inp.now - f.t_release, qmul(f.rz, tr.q_ref), dx,
                                       u_ref, u, (tau_p, tau_y, rate), out.attitude_error, target_error,
                                       saturated)

    def _mit_limited(self, inp: TickInputs, sps: SetpointPair) -> tuple[SetpointPair, int]:
        sa, sb = inp.motor_states
        mit = self.safety.mit
        pa, fa = mit(sps[0], math.nan, math.nan) if sa is None else mit(sps[0], sa.position, sa.velocity)
        pb, fb = mit(sps[1], math.nan, math.nan) if sb is None else mit(sps[1], sb.position, sb.velocity)
        return (pa, pb), (fa | fb) & _NOT_UNKNOWN_STATE

    # ---------------------------------------------------------------- prepare ------------
    def begin_prepare(self, est: Estimate, moving: bool) -> None:
        """A PREPARE request (the command follows on the queue): re-select the start pose on the
        next tick, and unless the hold is already moving, move from where the tail is now rather
        than from the last hold."""
        if not moving:
            here = (est.pitch, est.yaw)
            self.hold.set(here if all(map(math.isfinite, here)) else (0.0, 0.0))
        self._prepare_ticks = 0

    def refresh_start(self, est: Estimate) -> None:
        """start_target for the attitude now: the start pose of the plan it selects (NaN, so
        tail_at_start_pose fails, when no plan can be selected)."""
        if self.index is None:
            self.start_target = (0.0, 0.0)
            return
        try:
            self.start_target = self.index.select(est.quat, self.drop_height).start
        except ValueError:
            self.start_target = (math.nan, math.nan)
