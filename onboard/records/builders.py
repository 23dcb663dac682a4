"""One builder per log channel: the record's flat field values, in the schema's field order.

The control tick hands these tuples to the sink (`LogSink.write` / `write_many`), which packs
them straight into the ring (records.schema.record_struct): no intermediate numpy record on the
tick. Each builder is the only place that knows its channel's field order, and
tests/test_records.py checks every builder field by field, by name, against the schema.
"""
from __future__ import annotations

from typing import Any, Sequence

from onboard.records.schema import (JOURNAL_NAME_BYTES, JOURNAL_TEXT_BYTES, LOOP_CODES, MAX_NDX, MAX_NU,
                                    detail_bytes)

_ZEROS = (0.0,) * 32


def imu_values(t_ns: int, sensor_timestamp: int, quat: Sequence[float], gyro: Sequence[float],
               acc: Sequence[float]) -> tuple[Any, ...]:
    """IMU: sample time, the sensor's own timestamp (u32), attitude xyzw, body rate, specific force."""
    return (t_ns, sensor_timestamp & 0xFFFFFFFF, *quat, *gyro, *acc)


def tail_state_values(t_ns: int, est: Any, vesc_current: float) -> tuple[Any, ...]:
    """TAIL_STATE from a core.estimator.Estimate and the VESC's motor current."""
    mt, temp = est.motor_torque, est.motor_temp
    return (t_ns, est.pitch, est.yaw, est.length, est.dpitch, est.dyaw, est.dlength,
            mt[0], mt[1], temp[0], temp[1], vesc_current)


def commands_values(t_ns: int, tail_mode: int, length_mode: int, pa: Any, pb: Any,
                    length_rate: float, sent: int = 0, send_failed: int = 0) -> tuple[Any, ...]:
    """COMMANDS: the modes, the two MIT set points (control.setpoints.MitSetpoint), and which
    frames the transport took and refused (app.outputs SENT_* bits)."""
    return (t_ns, tail_mode, length_mode, pa.p, pb.p, pa.v, pb.v,
            pa.kp, pb.kp, pa.kd, pb.kd, pa.t_ff, pb.t_ff, length_rate, sent, send_failed)


def control_values(t_ns: int, plan_time: float, q_ref: Sequence[float], dx: Sequence[float],
                   u_ref: Sequence[float], u: Sequence[float], tau_out: Sequence[float],
                   attitude_error: float, target_error: float, saturated: bool) -> tuple[Any, ...]:
    """CONTROL: the tracking law's internals, padded to the record's fixed sizes."""
    n, nu = len(dx), len(u)
    pad_u = _ZEROS[:MAX_NU - nu]
    return (t_ns, plan_time, *q_ref, *dx, *_ZEROS[:MAX_NDX - n], n, *u_ref, *pad_u, *u, *pad_u,
            *tau_out, attitude_error, target_error, int(saturated))


def phase_values(t_ns: int, phase: int, event: int, phase_from: int, fault: int, detail: str) -> tuple[Any, ...]:
    """PHASE: one phase-machine event (fault is the reason code for a FAULT event, else 0)."""
    return (t_ns, phase, event, phase_from, fault, detail_bytes(detail))


def health_values(t_ns: int, imu_rate: float, imu_age: float, motor_ages: Sequence[float],
                  vesc_age: float, bus_off: bool, motor_temps: Sequence[float], imu_parse_errors: int,
                  can_errors: int, log_dropped: int) -> tuple[Any, ...]:
    """HEALTH: device health as the daemon sees it (ages: seconds since the last good frame)."""
    return (t_ns, imu_rate, imu_age, motor_ages[0], motor_ages[1], vesc_age, int(bus_off),
            motor_temps[0], motor_temps[1], imu_parse_errors, can_errors, log_dropped)


def loop_stats_values(t_ns: int, loop: str, s: Any) -> tuple[Any, ...]:
    """LOOP_STATS from an app.loop_stats.LoopSummary."""
    return (t_ns, LOOP_CODES[loop], s.cycles, s.period_p50, s.period_p99, s.period_max,
            s.lateness_p50, s.lateness_p99, s.lateness_max, s.work_p50, s.work_p99, s.work_max,
            s.overruns, s.skipped)


# Python logging levels -> foxglove.LogLevel (DEBUG 1, INFO 2, WARNING 3, ERROR 4, FATAL 5)
_LEVELS = ((40, 4), (30, 3), (20, 2), (10, 1))


def journal_level(levelno: int) -> int:
    """A logging level as foxglove.LogLevel."""
    if levelno >= 50:
        return 5
    return next((fox for py, fox in _LEVELS if levelno >= py), 0)


def journal_values(t_ns: int, levelno: int, name: str, message: str) -> tuple[Any, ...]:
    """JOURNAL: one journal line (a logging record's level, logger name and formatted text)."""
    return (t_ns, journal_level(levelno), detail_bytes(name, JOURNAL_NAME_BYTES),
            detail_bytes(message, JOURNAL_TEXT_BYTES))
