"""Phase machine: every transition, every fault, the pre-arm checks by name."""
from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.config import load_onboard
from onboard.core.phases import (
    PREARM_CHECKS,
    Command,
    EventKind,
    FaultReason,
    Health,
    Inputs,
    LegMode,
    LengthMode,
    Phase,
    PhaseConfig,
    PlanInfo,
    State,
    TailMode,
    failing_checks,
    step,
)
from tests.plan_builders import make_plan

CFG = PhaseConfig.from_onboard(load_onboard())
PLAN_2 = PlanInfo(name="p2", tail="2dof", touchdown_time=0.61, height=1.85)
PLAN_3 = PlanInfo(name="p3", tail="3dof", touchdown_time=0.61, height=1.85)
CHECK_NAMES = ("imu_fresh_at_rate", "motors_answering", "vesc_answering", "vesc_timeout_set", "library_valid",
               "logger_running", "tail_at_start_pose", "tail_at_full_length")


def healthy(t: float, **changes) -> Health:
    h = Health(imu_last_t=t, imu_rate_hz=500.0, motor_last_reply_t=(t, t), motor_temp_c=(35.0, 36.0),
               vesc_last_reply_t=t, library_valid=True, logger_running=True, vesc_timeout_ok=True,
               tail_pitch=0.0, tail_yaw=0.0, tail_length=CFG.full_length)
    return h._replace(**changes)


def tick(state: State, t: float, health: Health | None = None, **kw):
    return step(state, Inputs(t=t, health=healthy(t) if health is None else health, **kw), CFG)


def armed(t: float = 1.0) -> State:
    s, ev, _ = tick(State(), t, command=Command.ARM)
    assert s.phase == Phase.ARMED and ev[0].kind == EventKind.ARMED
    return s


def flying(plan=PLAN_2, t: float = 2.0) -> State:
    s, ev, _ = tick(armed(), t, free_fall=True, release_t=t - 0.018, plan=plan)
    assert s.phase == Phase.FLIGHT
    return s


def test_config_from_yaml_in_si_units() -> None:
    assert CFG.retract_tolerance == pytest.approx(math.radians(4.0))
    assert CFG.landing_length == pytest.approx(0.1225)
    assert CFG.imu_min_rate_hz < 500.0
    assert CFG.retract_time(0.49) == pytest.approx((0.49 - 0.1225) / 2.0)
    assert CFG.retract_time(0.10) == 0.0


def test_prearm_check_names_are_the_contract() -> None:
    assert tuple(c.__name__ for c in PREARM_CHECKS) == CHECK_NAMES
    assert failing_checks(healthy(1.0), 1.0, CFG) == ()


@pytest.mark.parametrize("name,health", [
    ("imu_fresh_at_rate", dict(imu_last_t=0.9)),
    ("imu_fresh_at_rate", dict(imu_rate_hz=300.0)),
    ("motors_answering", dict(motor_last_reply_t=(1.0, 0.5))),
    ("motors_answering", dict(motor_last_reply_t=())),
    ("vesc_answering", dict(vesc_last_reply_t=0.0)),
    ("vesc_timeout_set", dict(vesc_timeout_ok=False)),
    ("library_valid", dict(library_valid=False)),
    ("logger_running", dict(logger_running=False)),
    ("tail_at_start_pose", dict(tail_pitch=0.2)),
    ("tail_at_start_pose", dict(tail_yaw=-0.2)),
    ("tail_at_start_pose", dict(tail_pitch=math.nan)),
    ("tail_at_start_pose", dict(start_pitch=1.9)),                  # the plan starts elsewhere
    ("tail_at_start_pose", dict(start_pitch=math.nan, start_yaw=math.nan)),  # no plan selectable
    ("tail_at_full_length", dict(tail_length=0.3)),
    ("tail_at_full_length", dict(tail_length=math.nan)),
])
def test_arming_refused_names_the_failing_check(name: str, health: dict) -> None:
    h = healthy(1.0, **health)
    s, ev, act = tick(State(), 1.0, health=h, command=Command.ARM)
    assert s.phase == Phase.IDLE
    assert [e.kind for e in ev] == [EventKind.ARM_REFUSED]
    assert ev[0].detail == name
    assert act.tail == TailMode.DAMP


def test_arming_refused_lists_every_failing_check() -> None:
    h = healthy(1.0, logger_running=False, tail_length=0.2, imu_last_t=-math.inf)
    _, ev, _ = tick(State(), 1.0, health=h, command=Command.ARM)
    assert ev[0].detail == "imu_fresh_at_rate, logger_running, tail_at_full_length"


def test_idle_ignores_release_and_health_faults() -> None:
    s0 = State()
    s, ev, act = tick(s0, 1.0, health=healthy(1.0, imu_last_t=0.0, bus_off=True), free_fall=True, plan=PLAN_2)
    assert s is s0 and ev == ()
    assert act.tail == TailMode.DAMP and act.length == LengthMode.STOP and act.legs == LegMode.PASSIVE


def test_a_tail_held_at_a_plans_start_pose_away_from_zero_may_arm() -> None:
    h = healthy(1.0, tail_pitch=1.93, tail_yaw=-0.01, start_pitch=1.92, start_yaw=0.0)
    assert failing_checks(h, 1.0, CFG) == ()


def test_armed_holds_the_start_pose_and_waits() -> None:
    s = armed()
    s2, ev, act = tick(s, 1.5)
    assert s2 is s and ev == ()
    assert (act.tail, act.length, act.legs) == (TailMode.HOLD_START, LengthMode.STOP, LegMode.FLIGHT)


def test_release_by_free_fall_records_release_time_and_plan() -> None:
    s, ev, act = tick(armed(), 2.0, free_fall=True, release_t=1.982, plan=PLAN_2)
    assert s.phase == Phase.FLIGHT
    assert s.t_release == 1.982 and s.plan_name == "p2" and s.touchdown_time == 0.61
    assert [e.kind for e in ev] == [EventKind.RELEASE]
    assert "free fall" in ev[0].detail and "p2" in ev[0].detail
    assert (act.tail, act.length) == (TailMode.TRACK, LengthMode.STOP)


def test_release_by_command_uses_tick_time() -> None:
    s, ev, _ = tick(armed(), 2.0, command=Command.RELEASE, plan=PLAN_2)
    assert s.phase == Phase.FLIGHT and s.t_release == 2.0 and "command" in ev[0].detail


def test_release_with_a_real_plan_object() -> None:
    plan = make_plan(tail="3dof")
    s, _, act = tick(armed(), 2.0, free_fall=True, plan=plan)
    assert s.plan_tail == "3dof" and act.length == LengthMode.FOLLOW_PLAN


@pytest.mark.parametrize("touchdown_time", [math.nan, 0.0, -1.0, math.inf])
def test_release_without_touchdown_time_uses_ballistic_fall(touchdown_time) -> None:
    plan = PlanInfo(name="x", tail="2dof", touchdown_time=touchdown_time, height=1.0)
    s, _, _ = tick(armed(), 2.0, free_fall=True, plan=plan)
    assert s.touchdown_time == pytest.approx(math.sqrt(2.0 / 9.81))


@pytest.mark.parametrize("plan,reason", [
    (None, FaultReason.NO_PLAN),
    (PlanInfo(name="bad", tail="4dof", touchdown_time=0.6), FaultReason.BAD_LIBRARY),
    (PlanInfo(name="bad", tail="2dof", touchdown_time=-1.0, height=math.nan), FaultReason.BAD_LIBRARY),
])
def test_release_with_unusable_plan_faults(plan, reason) -> None:
    s, ev, act = tick(armed(), 2.0, free_fall=True, plan=plan)
    assert s.phase == Phase.FAULT and s.fault == reason
    assert ev[0].kind == EventKind.FAULT and ev[0].detail.startswith(reason.name)
    assert act.tail == TailMode.DAMP and act.length == LengthMode.STOP


def test_retract_on_attitude_within_tolerance() -> None:
    s = flying()
    s1, ev, _ = tick(s, 2.1, attitude_error=math.radians(10.0))
    assert s1 is s and ev == ()
    s2, ev, act = tick(s, 2.11, attitude_error=math.radians(3.9))
    assert s2.phase == Phase.RETRACT and ev[0].kind == EventKind.RETRACT and "attitude" in ev[0].detail
    assert (act.tail, act.length, act.legs) == (TailMode.TRACK, LengthMode.RETRACT, LegMode.LANDING)


def test_retract_on_time_left_before_touchdown() -> None:
    s = flying()  # released at 1.982, touch-down predicted at 1.982 + 0.61
    needed = CFG.retract_time(CFG.full_length) + CFG.retract_lead_s
    t_trigger = 1.982 + 0.61 - needed
    s1, ev, _ = tick(s, t_trigger - 0.002, attitude_error=0.5)
    assert s1.phase == Phase.FLIGHT
    s2, ev, _ = tick(s, t_trigger + 1e-9, attitude_error=0.5)
    assert s2.phase == Phase.RETRACT and ev[0].detail.startswith("time")


def test_retract_time_uses_measured_length_so_3dof_finishes_the_rest() -> None:
    s = flying(PLAN_3)
    # The 3-DoF plan has already pulled the tail to 0.2 m: retraction needs far less time.
    needed = CFG.retract_time(0.2) + CFG.retract_lead_s
    t_full = 1.982 + 0.61 - CFG.retract_time(CFG.full_length) - CFG.retract_lead_s
    s1, _, act = tick(s, t_full + 0.01, health=healthy(t_full + 0.01, tail_length=0.2), attitude_error=0.5)
    assert s1.phase == Phase.FLIGHT and act.length == LengthMode.FOLLOW_PLAN
    t_short = 1.982 + 0.61 - needed
    s2, _, _ = tick(s, t_short + 1e-9, health=healthy(t_short, tail_length=0.2), attitude_error=0.5)
    assert s2.phase == Phase.RETRACT


def test_unknown_length_retracts_for_the_full_stroke() -> None:
    s = flying()
    t = 1.982 + 0.61 - CFG.retract_time(CFG.full_length) - CFG.retract_lead_s + 1e-6
    s2, _, _ = tick(s, t, health=healthy(t, tail_length=math.nan), attitude_error=0.5)
    assert s2.phase == Phase.RETRACT


def test_touchdown_ignored_before_min_flight_time() -> None:
    s = flying()  # t_release = 1.982
    s1, ev, _ = tick(s, 1.982 + CFG.touchdown_min_flight_s - 0.001, touchdown=True)
    assert s1.phase == Phase.FLIGHT and ev == ()


def test_touchdown_from_flight_and_from_retract() -> None:
    s = flying()
    s1, ev, act = tick(s, 2.3, touchdown=True)
    assert s1.phase == Phase.STANCE and "before retraction" in ev[0].detail
    assert (act.tail, act.length, act.legs) == (TailMode.DAMP, LengthMode.STOP, LegMode.LANDING)
    r, _, _ = tick(s, 2.2, attitude_error=0.0)
    assert r.phase == Phase.RETRACT
    s2, ev, _ = tick(r, 2.5, touchdown=True)
    assert s2.phase == Phase.STANCE and ev[0].kind == EventKind.TOUCHDOWN and ev[0].phase_from == Phase.RETRACT


def test_stance_returns_to_idle_disarmed_after_stance_time() -> None:
    s, _, _ = tick(flying(), 2.5, touchdown=True)
    s1, ev, _ = tick(s, 2.5 + CFG.stance_time_s - 0.01)
    assert s1.phase == Phase.STANCE and ev == ()
    s2, ev, act = tick(s, 2.5 + CFG.stance_time_s)
    assert s2 == replace(State(), since=2.5 + CFG.stance_time_s)
    assert ev[0].kind == EventKind.DISARMED and ev[0].phase_from == Phase.STANCE
    assert act.tail == TailMode.DAMP


def test_no_touchdown_long_after_prediction_faults() -> None:
    s, _, _ = tick(flying(), 2.2, attitude_error=0.0)
    t = 1.982 + 0.61 + CFG.touchdown_timeout_s + 0.001
    s1, ev, act = tick(s, t)
    assert s1.fault == FaultReason.NO_TOUCHDOWN and act.legs == LegMode.LANDING


@pytest.mark.parametrize("health,reason", [
    (dict(imu_last_t=-1.0), FaultReason.IMU_SILENCE),
    (dict(motor_last_reply_t=(10.0, 9.0)), FaultReason.MOTOR_TIMEOUT),
    (dict(vesc_last_reply_t=9.0), FaultReason.VESC_TIMEOUT),
    (dict(bus_off=True), FaultReason.BUS_OFF),
    (dict(retract_stalled=True), FaultReason.RETRACT_STALL),
    (dict(motor_temp_c=(50.0, 85.0)), FaultReason.OVER_TEMPERATURE),
])
@pytest.mark.parametrize("phase", [Phase.ARMED, Phase.FLIGHT, Phase.RETRACT, Phase.STANCE])
def test_every_health_fault_latches_from_every_armed_phase(health, reason, phase) -> None:
    t = 10.0
    state = State(phase=phase, since=9.9, t_release=9.8, touchdown_time=0.61, plan_name="p", plan_tail="2dof")
    s, ev, act = tick(state, t, health=healthy(t, **health))
    assert s.phase == Phase.FAULT and s.fault == reason and s.fault_phase == phase
    assert ev[0].kind == EventKind.FAULT and ev[0].detail.startswith(reason.name)
    assert (act.tail, act.length) == (TailMode.DAMP, LengthMode.STOP)
    expected_legs = LegMode.LANDING if phase in (Phase.FLIGHT, Phase.RETRACT) else LegMode.PASSIVE
    assert act.legs == expected_legs
    # Latched: healthy again, touch-down, arm, release: nothing leaves FAULT but DISARM.
    for kw in (dict(), dict(touchdown=True), dict(command=Command.ARM), dict(command=Command.RELEASE)):
        s_again, ev, _ = tick(s, t + 1.0, **kw)
        assert s_again is s and ev == ()
    s_idle, ev, _ = tick(s, t + 2.0, command=Command.DISARM)
    assert s_idle.phase == Phase.IDLE and s_idle.fault == FaultReason.NONE
    assert ev[0].kind == EventKind.DISARMED and ev[0].phase_from == Phase.FAULT


def test_fault_detail_names_value_and_limit() -> None:
    s, ev, _ = tick(armed(), 2.0, health=healthy(2.0, motor_temp_c=(50.0, 85.0)))
    assert ev[0].detail == "OVER_TEMPERATURE: motor 1 at 85.0 C (limit 80.0 C)"
    s, ev, _ = tick(armed(), 2.0, health=healthy(2.0, imu_last_t=1.95))
    assert "0.0500 s" in ev[0].detail and "limit 0.02 s" in ev[0].detail


@pytest.mark.parametrize("phase", list(Phase))
def test_reported_fault_latches_from_any_phase(phase) -> None:
    state = State(phase=phase, t_release=0.0, touchdown_time=0.6)
    s, ev, _ = tick(state, 0.1, fault=FaultReason.BAD_LIBRARY, fault_detail="digest mismatch")
    assert s.phase == Phase.FAULT
    if phase != Phase.FAULT:
        assert s.fault == FaultReason.BAD_LIBRARY and ev[0].detail == "BAD_LIBRARY: digest mismatch"


@pytest.mark.parametrize("phase", [Phase.ARMED, Phase.FLIGHT, Phase.RETRACT, Phase.STANCE])
def test_disarm_from_every_armed_phase(phase) -> None:
    state = State(phase=phase, t_release=0.0, touchdown_time=0.6, plan_name="p")
    s, ev, act = tick(state, 0.1, command=Command.DISARM, touchdown=True, fault=FaultReason.BAD_LIBRARY)
    assert s.phase == Phase.IDLE and s.plan_name == "" and ev[0].kind == EventKind.DISARMED
    assert act.tail == TailMode.DAMP


def test_disarm_in_idle_is_a_no_op() -> None:
    s0 = State()
    s, ev, _ = tick(s0, 1.0, command=Command.DISARM)
    assert s is s0 and ev == ()


def test_full_drop_sequence() -> None:
    kinds = []
    s = State()
    script = [
        (0.0, dict(command=Command.ARM)),
        (0.5, dict(free_fall=True, release_t=0.48, plan=PLAN_2)),
        (0.7, dict(attitude_error=0.02)),
        (1.1, dict(touchdown=True)),
        (1.1 + CFG.stance_time_s, dict()),
    ]
    for t, kw in script:
        s, ev, _ = tick(s, t, **kw)
        kinds += [(e.kind, e.phase_to) for e in ev]
    assert kinds == [(EventKind.ARMED, Phase.ARMED), (EventKind.RELEASE, Phase.FLIGHT),
                     (EventKind.RETRACT, Phase.RETRACT), (EventKind.TOUCHDOWN, Phase.STANCE),
                     (EventKind.DISARMED, Phase.IDLE)]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(
    st.sampled_from(list(Command)), st.booleans(), st.booleans(), st.floats(0.0, 1.0),
    st.sampled_from([FaultReason.NONE] * 5 + [FaultReason.DEVICE_ERROR]), st.booleans()), max_size=40))
def test_random_input_sequences_keep_invariants(seq) -> None:
    """Never crash; events always match phase changes; FAULT only leaves by DISARM."""
    s, t = State(), 0.0
    for cmd, ff, td, err, fault, sick in seq:
        t += 0.05
        h = healthy(t, imu_last_t=t - 1.0) if sick else healthy(t)
        new, ev, act = step(s, Inputs(t=t, health=h, command=cmd, free_fall=ff, touchdown=td,
                                      attitude_error=err, plan=PLAN_2, fault=fault), CFG)
        if new.phase != s.phase:
            assert len(ev) == 1 and ev[0].phase_from == s.phase and ev[0].phase_to == new.phase
        if s.phase == Phase.FAULT and new.phase != Phase.FAULT:
            assert cmd == Command.DISARM and new.phase == Phase.IDLE
        if new.phase == Phase.FAULT:
            assert act.tail == TailMode.DAMP and act.length == LengthMode.STOP
        s = new
