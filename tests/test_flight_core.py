"""The pure core wired as the daemon will wire it: detectors -> phases -> tracker -> log records.

A generated 500 Hz drop (held, released, the body following the plan, touch-down spike) runs
through the real components; no device, no clock but the samples' own times.
"""
from __future__ import annotations

import math

import numpy as np

from onboard.config import load_onboard
from onboard.control.setpoints import damp_setpoints
from onboard.core.safety import TailSafety
from onboard.core.detectors import ReleaseDetector, TouchdownDetector
from onboard.records.schema import CONTROL, PHASE, LogRing, set_detail, to_message
from onboard.core.phases import Command, EventKind, Health, Inputs, Phase, PhaseConfig, State, TailMode, step
from onboard.drivers.transmission import Differential
from tests.plan_builders import control_record_values, make_plan, release_tracker

G = 9.81
DT = 0.002


def test_drop_through_detectors_phases_tracker_and_log() -> None:
    cfg = load_onboard()
    pcfg = PhaseConfig.from_onboard(cfg)
    diff = Differential.from_config(cfg.differential, cfg.tail_motors)
    safety = TailSafety.from_config(cfg.robot, cfg.tail_motors, diff)
    release = ReleaseDetector.from_config(cfg.detector, G)
    touchdown = TouchdownDetector.from_config(cfg.detector, G)
    plan = make_plan(tail="2dof")
    ring = LogRing.create(capacity=4096)
    phase_rec = PHASE.new_record()
    rng = np.random.default_rng(0)

    t_release_true, t_contact = 0.5, 0.5 + 0.58
    state, tracker = State(), None
    events, tail_modes = [], set()
    q_body = tuple(plan.init_quat)
    try:
        for k in range(int(3.5 / DT)):
            t = k * DT
            falling = t_release_true <= t < t_contact
            acc = rng.normal(0.0, 0.02 * G, 3) + (0.0 if falling else (0.0, 0.0, G))
            if t_contact <= t < t_contact + 0.02:
                acc[2] += 6.0 * G
            if tracker is not None and state.phase in (Phase.FLIGHT, Phase.RETRACT):
                q_body = tuple(tracker.reference_state(t - state.t_release)[3:7])  # perfect tracking
            h = Health(imu_last_t=t, imu_rate_hz=500.0, motor_last_reply_t=(t, t), motor_temp_c=(40.0, 40.0),
                       vesc_last_reply_t=t, library_valid=True, logger_running=True, vesc_timeout_ok=True,
                       tail_pitch=0.0, tail_yaw=0.0, tail_length=0.49 if t < t_contact - 0.1 else 0.12)
            inp = dict(t=t, health=h, command=Command.ARM if k == 10 else Command.NONE)
            if state.phase == Phase.ARMED:
                ev = release.update(t, acc)
                if ev is not None:
                    tracker = release_tracker(plan, q_body)
                    touchdown.arm(ev.t_release)
                    inp.update(free_fall=True, release_t=ev.t_release, plan=plan)
            elif state.phase in (Phase.FLIGHT, Phase.RETRACT):
                inp.update(touchdown=touchdown.update(t, q_body, acc) is not None,
                           attitude_error=tracker.target_error(q_body))
            state, evs, actions = step(state, Inputs(**inp), pcfg)
            tail_modes.add(actions.tail)
            for e in evs:
                events.append((e.kind, e.phase_to))
                phase_rec["t_ns"], phase_rec["phase"], phase_rec["event"] = int(t * 1e9), e.phase_to, e.kind
                set_detail(phase_rec, e.detail)
                assert ring.put(PHASE.id, phase_rec)
            if actions.tail == TailMode.TRACK:
                s = t - state.t_release
                out = tracker.update(s, q_body, (0.0, 0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
                cmd = safety.tracking(0.0, 0.0, 0.49, out.tau_pitch, out.tau_yaw, out.length_rate)
                assert abs(cmd.tau_pitch) <= 9.0 and abs(cmd.tau_yaw) <= 9.0
                assert ring.put_values(CONTROL.id, control_record_values(
                    tracker, int(t * 1e9), s, out, cmd, tracker.target_error(q_body)))
            elif actions.tail == TailMode.DAMP:
                assert damp_setpoints(diff, cfg.phases.idle_damping)[0].kd > 0.0
        assert events == [(EventKind.ARMED, Phase.ARMED), (EventKind.RELEASE, Phase.FLIGHT),
                          (EventKind.RETRACT, Phase.RETRACT), (EventKind.TOUCHDOWN, Phase.STANCE),
                          (EventKind.DISARMED, Phase.IDLE)]
        assert tail_modes == {TailMode.DAMP, TailMode.HOLD_START, TailMode.TRACK}
        records = list(ring.drain())
        phases = [to_message(PHASE, p) for ch, p in records if ch == PHASE.id]
        assert [m["event"] for m in phases] == ["armed", "release", "retract", "touchdown", "disarmed"]
        release_msg = phases[1]
        assert "free fall" in release_msg["detail"]
        controls = [to_message(CONTROL, p) for ch, p in records if ch == CONTROL.id]
        assert len(controls) > 200
        # Released at 0.5 s: the detector dates release at the first free-fall sample.
        assert math.isclose(controls[0]["plan_time_s"], 0.018, abs_tol=2 * DT)
    finally:
        ring.close()
