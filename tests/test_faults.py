"""Faults injected into the tailed-A1 drop (a1-exp: 1 m, [0, 30, 30] deg, 1.4x tail), one per test.

Each fault enters where it happens on the robot (sim_harness.faults): at the device or on the
wire. The daemon must never crash (run_drop raises if its task died), must react as the phase
machine specifies -- FAULT with the reason and the safe action, or tolerate and count -- and the
MCAP log must say why (the /phase record of the fault carries its detail).
"""
from __future__ import annotations

import dataclasses

import pytest

from onboard.records.logger import read_log
from sim_harness import faults as F
from host_tools.drop import PAPER_SCENARIOS, run_drop, target_misses
from tests.drop_fixtures import plan_cache  # noqa: F401 - the shared fixture

pytestmark = pytest.mark.timeout(180)
BASE = PAPER_SCENARIOS["a1-exp"]


def drop_with(fault, tmp_path, plan_cache, **kw):
    sc = dataclasses.replace(BASE, faults=(fault,), **kw)
    return run_drop(sc, tmp_path / "run", plan_cache=plan_cache, upload="copy")


def logged_faults(result) -> list[str]:
    log = read_log(result.log_path)
    assert log.complete, log.error
    return [m["detail"] for m in log.messages["/phase"] if m["event"] == "fault"]


def assert_airborne_fault(result, reason: str) -> None:
    s = result.summary
    assert s.released
    assert len(s.faults) == 1 and s.faults[0].startswith(reason), s.format()
    assert [k for _, k, _ in s.events] == ["ARMED", "RELEASE", "FAULT"], s.format()
    assert s.counters["tick_errors"] == 0
    (detail,) = logged_faults(result)
    assert detail.startswith(reason) and ("limit" in detail or "stalled" in detail), detail
    # the safe action: the tail damped (no tracking torques after the fault), the length held
    fault_t = next(t for t, k, _ in s.events if k == "FAULT")
    log = read_log(result.log_path)
    after = [m for m in log.messages["/commands"] if m["t_ns"] * 1e-9 > fault_t + 0.003]
    assert after and all(m["tail_mode"] == "damp" and m["length_mode"] == "stop" for m in after), after[:2]


def test_imu_dropout_mid_flight_is_an_imu_silence_fault(tmp_path, plan_cache):
    fault = F.ImuDropout(after_s=0.15, duration_s=0.1)
    r = drop_with(fault, tmp_path, plan_cache)
    assert_airborne_fault(r, "IMU_SILENCE")
    t_fault = next(t for t, k, _ in r.summary.events if k == "FAULT")
    assert 0.0 < t_fault - (fault._start) <= 0.025            # within the 20 ms silence limit (+ a tick)
    assert r.summary.counters["deadline_ticks"] >= 40         # the guard kept ticking through the gap


def test_five_percent_can_frame_loss_is_tolerated_and_counted(tmp_path, plan_cache):
    fault = F.CanFrameLoss(probability=0.05, seed=1)
    r = drop_with(fault, tmp_path, plan_cache)
    s = r.summary
    assert fault.lost_to_host > 50 and fault.lost_to_devices > 200
    assert target_misses(s) == [], s.format()                  # the drop still lands level and stands
    misses = sum(c["misses"] for name, c in r.device_counters.items() if name.startswith("motor"))
    assert misses > 20                                          # each lost command or reply is a miss
    assert s.faults == []


def test_a_motor_that_stops_answering_is_a_motor_timeout_fault(tmp_path, plan_cache):
    r = drop_with(F.MotorSilent(motor=0, after_s=0.1), tmp_path, plan_cache)
    assert_airborne_fault(r, "MOTOR_TIMEOUT")
    assert "motor 0 silent" in r.summary.faults[0]


def test_a_retraction_stall_is_a_retract_stall_fault(tmp_path, plan_cache):
    r = drop_with(F.RetractStall(force_limit_n=3.0), tmp_path, plan_cache)
    assert_airborne_fault(r, "RETRACT_STALL")
    assert r.summary.length_at_touchdown > 0.4                 # the worm held the length it stalled at


def test_corrupted_serial_bytes_are_refused_by_checksum_and_counted(tmp_path, plan_cache):
    r = drop_with(F.SerialCorruption(packet_probability=0.05), tmp_path, plan_cache)
    s = r.summary
    imu = r.device_counters["imu parser"]
    assert imu["bad_checksum"] + imu["bad_length"] + imu["bad_terminator"] > 50
    assert s.counters["deadline_ticks"] > 50                   # a refused packet is a missed sample
    assert target_misses(s) == [], s.format()


def test_a_bad_library_file_is_refused_and_arming_with_it(tmp_path, plan_cache):
    good = tmp_path / "good.tlib"
    from host_tools.drop import plan_library
    plan_library(BASE, good, plan_cache)
    data = bytearray(good.read_bytes())
    data[len(data) // 2] ^= 0xFF                               # one flipped byte in the payload
    bad = tmp_path / "bad.tlib"
    bad.write_bytes(bytes(data))
    sc = dataclasses.replace(BASE, arm_timeout_s=3.0)
    r = run_drop(sc, tmp_path / "run", library=bad, upload="copy")
    s = r.summary
    assert not s.released and "library_valid" in s.arm_refused, s.format()
    assert s.counters["library_errors"] == 1 and s.counters["tick_errors"] == 0
    assert r.log_path is None                                   # never armed: no session was opened


def test_a_library_for_another_robot_is_refused_by_the_robot_over_the_link(tmp_path, plan_cache):
    from host_tools.upload import UploadError
    from onboard.plans.tlib import write_library
    from tests.plan_builders import make_library, make_plan
    other = tmp_path / "other.tlib"
    write_library(other, make_library([make_plan("foreign", "3dof")]))   # a valid file, another robot's hash
    sc = dataclasses.replace(BASE, arm_timeout_s=3.0)
    with pytest.raises(UploadError, match="robot refused the library") as err:
        run_drop(sc, tmp_path / "run", library=other, upload="link")
    assert "hash" in str(err.value)


def log_offset_ns(log, result) -> int:
    """The log's clock minus the drop's (whatever epoch the log uses), from the FAULT event both record."""
    fault_t = next(t for t, k, _ in result.summary.events if k == "FAULT")
    logged = next(m["t_ns"] for m in log.messages["/phase"] if m["event"] == "fault")
    return logged - round(fault_t * 1e9)


def test_bus_off_in_flight_the_damping_reaches_the_motors_once_the_controller_restarts(tmp_path, plan_cache):
    """Bus-off 0.15 s after release: FAULT BUS_OFF; while the controller is off the motors hear
    nothing and their command timeout zeroes the pure-torque command (no torque); once it restarts
    (100 ms, as systemd-networkd's RestartSec) the daemon's damping set points reach both motors.
    The log's /commands says which frames the bus refused and which it took."""
    fault = F.BusOff(after_s=0.15, restart_s=0.1)
    r = drop_with(fault, tmp_path, plan_cache)
    s = r.summary
    assert s.released and s.faults and s.faults[0].startswith("BUS_OFF"), s.format()
    assert s.counters["tick_errors"] == 0
    start, restart = fault._start, fault.restarted_at
    assert restart is not None and restart - start == pytest.approx(0.1, abs=0.003)
    during = [c for t, c in fault.commands if start + 0.03 <= t < restart]
    assert during and all(c == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) for c in during), during[:3]  # timed out
    after = [c for t, c in fault.commands if restart + 0.01 <= t <= restart + 0.1]
    assert after and all(kp == 0.0 and kd > 0.0 and abs(tff) < 0.05 for c in after for kp, kd, tff in c), after[:3]
    log = read_log(r.log_path)
    cmds = [m for m in log.messages["/commands"] if start * 1e9 <= m["t_ns"] - log_offset_ns(log, r) <= (restart + 0.1) * 1e9]
    assert any(m["send_failed"] & 3 == 3 and m["sent"] & 3 == 0 for m in cmds)       # refused while bus-off
    late = [m for m in cmds if m["t_ns"] - log_offset_ns(log, r) >= (restart + 0.005) * 1e9]
    assert late and all(m["sent"] & 3 == 3 and m["send_failed"] == 0 and m["tail_mode"] == "damp" for m in late)
