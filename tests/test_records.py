"""Every log builder against the schema, field by field and by name: what the tick writes is
what the reader decodes (records.builders -> LogRing.put_values -> schema.to_message)."""
from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from onboard.app.loop_stats import LoopSummary
from onboard.drivers.ak60.setpoint import MitSetpoint
from onboard.core.phases import EventKind, FaultReason, LengthMode, Phase, TailMode
from onboard.records import builders
from onboard.records.schema import (COMMANDS, CONTROL, HEALTH, IMU, JOURNAL, JOURNAL_TEXT_BYTES, LOOP_STATS, PHASE,
                                    TAIL_STATE, LogRing, to_message)


def decoded(spec, values) -> dict:
    ring = LogRing.create(capacity=4)
    try:
        assert ring.put_values(spec.id, values)
        ((channel, payload),) = list(ring.drain())
    finally:
        ring.close()
    assert channel == spec.id
    return to_message(spec, payload)


def test_imu() -> None:
    m = decoded(IMU, builders.imu_values(5, 2**32 + 7, (0.1, 0.2, 0.3, 0.9), (1.0, 2.0, 3.0), (4.0, 5.0, 6.0)))
    assert m["t_ns"] == 5 and m["sensor_timestamp"] == 7      # the sensor's counter wraps at 32 bits
    assert m["quat_xyzw"] == [0.1, 0.2, 0.3, 0.9] and m["gyro_rad_s"] == [1.0, 2.0, 3.0]
    assert m["acc_m_s2"] == [4.0, 5.0, 6.0]


def test_tail_state() -> None:
    est = SimpleNamespace(pitch=0.1, yaw=0.2, length=0.3, dpitch=0.4, dyaw=0.5, dlength=0.6,
                          motor_torque=(0.7, 0.8), motor_temp=(40.0, 41.0))
    m = decoded(TAIL_STATE, builders.tail_state_values(9, est, 1.5))
    assert (m["t_ns"], m["pitch_rad"], m["yaw_rad"], m["length_m"]) == (9, 0.1, 0.2, 0.3)
    assert (m["pitch_rate_rad_s"], m["yaw_rate_rad_s"], m["length_rate_m_s"]) == (0.4, 0.5, 0.6)
    assert m["motor_torque_nm"] == [0.7, 0.8] and m["motor_temp_c"] == [40.0, 41.0]
    assert m["vesc_current_a"] == 1.5


def test_commands() -> None:
    pa, pb = MitSetpoint(0.1, 0.3, 1.0, 0.5, -1.5), MitSetpoint(0.2, 0.4, 2.0, 0.6, 1.5)
    m = decoded(COMMANDS, builders.commands_values(123, int(TailMode.TRACK), int(LengthMode.RETRACT), pa, pb, 0.25, 3, 4))
    assert m["t_ns"] == 123 and m["tail_mode"] == "track" and m["length_mode"] == "retract"
    assert m["motor_p_rad"] == [0.1, 0.2] and m["motor_v_rad_s"] == [0.3, 0.4]
    assert m["motor_kp"] == [1.0, 2.0] and m["motor_kd"] == [0.5, 0.6]
    assert m["motor_torque_ff_nm"] == [-1.5, 1.5] and m["length_rate_cmd_m_s"] == 0.25
    assert (m["sent"], m["send_failed"]) == (3, 4)


@pytest.mark.parametrize("ndx,nu", [(16, 2), (18, 3)])
def test_control(ndx: int, nu: int) -> None:
    dx = tuple(0.01 * k for k in range(ndx))
    u_ref, u = tuple(range(1, nu + 1)), tuple(-v for v in range(1, nu + 1))
    m = decoded(CONTROL, builders.control_values(7, 0.25, (0.0, 0.0, 0.6, 0.8), dx, u_ref, u, (1.0, 2.0, 0.5),
                                                 0.01, 0.02, True))
    assert m["t_ns"] == 7 and m["plan_time_s"] == 0.25 and m["q_ref_xyzw"] == [0.0, 0.0, 0.6, 0.8]
    assert m["n_tangent"] == ndx and m["tangent_error"][:ndx] == pytest.approx(dx)
    assert m["tangent_error"][ndx:] == [0.0] * (18 - ndx)
    assert m["tau_ref"][:nu] == list(u_ref) and m["tau_law"][:nu] == list(u)
    assert m["tau_out"] == [1.0, 2.0, 0.5]
    assert (m["attitude_error_rad"], m["target_error_rad"], m["saturated"]) == (0.01, 0.02, 1)


def test_phase() -> None:
    m = decoded(PHASE, builders.phase_values(3, int(Phase.FAULT), int(EventKind.FAULT), int(Phase.FLIGHT),
                                             int(FaultReason.BUS_OFF), "é" * 100))
    assert (m["phase"], m["event"], m["phase_from"], m["fault"]) == ("fault", "fault", "flight", "bus_off")
    assert m["detail"] == "é" * 60                # truncated to the field on a character boundary


def test_health() -> None:
    m = decoded(HEALTH, builders.health_values(4, 500.0, 0.002, (0.001, math.inf), 0.02, True, (40.0, math.inf),
                                               3, 4, 5))
    assert (m["imu_rate_hz"], m["imu_age_s"], m["vesc_reply_age_s"], m["bus_off"]) == (500.0, 0.002, 0.02, 1)
    assert m["motor_reply_age_s"][0] == 0.001 and m["motor_temp_c"][0] == 40.0
    assert (m["imu_parse_errors"], m["can_errors"], m["log_dropped"]) == (3, 4, 5)


def test_loop_stats() -> None:
    s = LoopSummary(10, 0.002, 0.0021, 0.003, 1e-5, 2e-5, 3e-5, 4e-5, 5e-5, 6e-5, 1, 2)
    m = decoded(LOOP_STATS, builders.loop_stats_values(8, "health", s))
    assert m["loop"] == "health" and m["cycles"] == 10 and m["period_p99_s"] == 0.0021
    assert (m["work_max_s"], m["overruns"], m["skipped"]) == (6e-5, 1, 2)


@pytest.mark.parametrize("levelno,level", [(10, 1), (20, 2), (25, 2), (30, 3), (40, 4), (50, 5), (5, 0)])
def test_journal(levelno: int, level: int) -> None:
    text = "motor A: no reply for 12 ms " + "é" * 200          # longer than the field, multi-byte
    m = decoded(JOURNAL, builders.journal_values(11, levelno, "tailrightd.devices", text))
    assert m["t_ns"] == 11 and m["level"] == level and m["name"] == "tailrightd.devices"
    assert text.startswith(m["message"]) and len(m["message"].encode()) <= JOURNAL_TEXT_BYTES
