"""The daemon's pure pieces: sd_notify protocol, real-time set-up refusals, estimator frames,
safety limits (property tests), log record packing."""
from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import uuid

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st


from onboard.common import so3
from onboard.drivers.ak60.setpoint import MitSetpoint
from onboard.core.estimator import Estimator
from onboard.drivers.lpms.packets import ImuSample
from onboard.app.rt import set_affinity, set_fifo
from onboard.core.safety import Limited, TailSafety
from onboard.app.sd_notify import SdNotifier, watchdog_interval_s
from onboard.drivers.transmission import Differential

DIFF = Differential([[0.5, 0.5], [0.5, -0.5]])
SAFETY = TailSafety(torque_limit=(9.0, 9.0), pitch_range=(math.radians(-90), math.radians(180)),
                    yaw_range=(math.radians(-80), math.radians(80)), cone_min_cos=-0.5,
                    motor_torque_limit=9.0, differential=DIFF)


# ---- sd_notify ------------------------------------------------------------------------------
def test_notify_path_socket_messages(tmp_path):
    path = tmp_path / "n.sock"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(str(path))
    server.settimeout(1.0)
    n = SdNotifier.from_environment({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "1000000"})
    assert n.enabled and n.watchdog_s == 1.0
    assert n.ready("IDLE; ready\nto arm") and n.watchdog() and n.stopping()
    got = [server.recv(256).decode() for _ in range(3)]
    assert got == ["READY=1\nSTATUS=IDLE; ready to arm", "WATCHDOG=1", "STOPPING=1"]
    n.close()
    server.close()


def test_notify_abstract_socket():
    name = f"tailright-test-{uuid.uuid4().hex}"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(b"\0" + name.encode())
    server.settimeout(1.0)
    n = SdNotifier(f"@{name}")
    assert n.status("FAULT IMU_SILENCE")
    assert server.recv(256) == b"STATUS=FAULT IMU_SILENCE"
    server.close()


def test_notify_without_socket_is_a_no_op_and_failures_are_counted(tmp_path):
    n = SdNotifier.from_environment({})
    assert not n.enabled and n.ready() is False and n.counters.sent == 0
    gone = SdNotifier(str(tmp_path / "nobody-listens"))
    assert gone.watchdog() is False and gone.counters.failed == 1


def test_watchdog_interval_respects_pid():
    assert watchdog_interval_s({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": str(os.getpid())}) == 0.5
    assert watchdog_interval_s({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": "1"}, pid=2) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "x"}) is None
    assert watchdog_interval_s({}) is None


# ---- rt -------------------------------------------------------------------------------------
def test_rt_refusals_are_reported_not_raised():
    assert not set_fifo(1000).ok and "outside" in set_fifo(1000).detail
    step = set_affinity([4096])
    assert not step.ok and "not all in the allowed set" in step.detail
    assert not set_affinity([]).ok


def test_rt_fifo_in_a_child_process():
    # In a child: as root it may succeed, which must not touch this test process.
    code = ("from onboard.app.rt import set_fifo; s = set_fifo(1); print(s.ok, s.detail)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30,
                         cwd=os.path.dirname(os.path.dirname(__file__)))
    assert out.returncode == 0
    ok, _, detail = out.stdout.strip().partition(" ")
    assert (ok == "True" and "SCHED_FIFO" in detail) or (ok == "False" and detail)


def test_flight_gc_settle_freezes_what_lives_on_and_refcounting_still_frees_it():
    # In a child: freezing is process-wide.
    code = (
        "import gc, weakref\n"
        "from onboard.app.rt import FlightGc\n"
        "class Tracker: pass\n"
        "live = [Tracker() for _ in range(1000)]\n"
        "probe = weakref.ref(live[0])\n"
        "before = gc.get_freeze_count()\n"
        "FlightGc().settle()\n"
        "frozen = gc.get_freeze_count() - before\n"
        "del live\n"
        "print(frozen >= 1000, probe() is None, gc.isenabled())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30,
                         cwd=os.path.dirname(os.path.dirname(__file__)))
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "True", "True"]


# ---- estimator ------------------------------------------------------------------------------
def _sample(quat_xyzw, gyro, acc, t=1.0):
    return ImuSample(t=t, timestamp=7, acc=acc, gyro=gyro, quat=quat_xyzw)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-180, 180), min_size=3, max_size=3),
       st.lists(st.floats(-3, 3), min_size=3, max_size=3))
def test_estimator_mount_rotation_matches_so3(rpy, gyro):
    est = Estimator(rpy, DIFF)
    q_bs = so3.quat_from_ypr(math.radians(rpy[2]), math.radians(rpy[1]), math.radians(rpy[0]))
    q_wb = so3.quat_normalize(so3.quat_from_ypr(0.3, -0.2, 0.1))
    q_ws = so3.quat_mul(q_wb, q_bs)                       # the sensor's attitude on this mount
    omega_b = np.array(gyro)
    omega_s = so3.quat_to_rot(q_bs).T @ omega_b
    assert est.update_imu(_sample(tuple(q_ws), tuple(omega_s), (0.0, 0.0, 9.8)))
    e = est.estimate
    assert so3.geodesic_angle(np.array(e.quat), q_wb) < 1e-6   # arccos resolves ~3e-8 rad
    assert np.allclose(e.omega, omega_b, atol=1e-9)


def test_estimator_rejects_incomplete_or_non_finite_samples():
    est = Estimator((0, 0, 0), DIFF)
    assert est.update_imu(_sample((0, 0, 0, 1.0), (0.1, 0, 0), (0, 0, 9.8), t=1.0))
    assert not est.update_imu(_sample((0, 0, 0, 1.0), (math.nan, 0, 0), (0, 0, 9.8), t=2.0))
    assert not est.update_imu(_sample(None, (0, 0, 0), (0, 0, 9.8), t=3.0))
    assert not est.update_imu(_sample((0, 0, 0, 1.0), (0, 0, 0), (math.inf, 0, 0), t=4.0))
    assert est.estimate.t == 1.0 and est.counters.rejected == 3


def test_estimator_tail_through_the_differential():
    from onboard.drivers.ak60.device import MotorState
    est = Estimator((0, 0, 0), DIFF)
    ra, rb = DIFF.raw_angles(0.4, -0.2)
    va, vb = DIFF.raw_velocities(1.0, 2.0)
    est.update_tail(MotorState(5.0, ra, va, 0.1, 30.0, 0), MotorState(5.1, rb, vb, 0.2, None, 0), 0.3, -0.1)
    e = est.estimate
    assert (e.pitch, e.yaw) == pytest.approx((0.4, -0.2)) and (e.dpitch, e.dyaw) == pytest.approx((1.0, 2.0))
    assert e.length == 0.3 and e.dlength == -0.1 and e.tail_t == 5.0
    assert e.motor_temp[0] == 30.0 and math.isnan(e.motor_temp[1])
    est.update_tail(None, None, None, 0.0)
    assert math.isnan(e.pitch) and math.isnan(e.length)


@settings(max_examples=100, deadline=None)
@given(st.sampled_from([(1, 1), (-1, 1), (1, -1), (-1, -1)]),
       st.lists(st.floats(-3.0, 3.0), min_size=2, max_size=2),
       st.lists(st.floats(-30.0, 30.0), min_size=4, max_size=4))
def test_estimator_tail_is_exactly_the_differentials(directions, offsets, raw):
    """The estimator's inline joint arithmetic is Differential.joint_angles / joint_velocities."""
    from onboard.drivers.ak60.device import MotorState
    diff = Differential([[0.5, 0.5], [0.5, -0.5]], directions=directions, zero_offsets=offsets)
    est = Estimator((0, 0, 0), diff)
    est.update_tail(MotorState(1.0, raw[0], raw[2], 0.0, 20, 0), MotorState(1.0, raw[1], raw[3], 0.0, 21, 0),
                    0.3, 0.0)
    e = est.estimate
    assert (e.pitch, e.yaw) == diff.joint_angles(raw[0], raw[1])
    assert (e.dpitch, e.dyaw) == diff.joint_velocities(raw[2], raw[3])
    assert e.motor_temp == (20.0, 21.0)


# ---- safety ---------------------------------------------------------------------------------
angles = st.floats(-4.0, 4.0)
torques = st.floats(-50.0, 50.0)


@settings(max_examples=300, deadline=None)
@given(angles, angles, torques, torques)
def test_joint_torque_limits_hold(pitch, yaw, tp, ty):
    op, oy, flags = SAFETY.joint_torques(pitch, yaw, tp, ty)
    assert abs(op) <= 9.0 + 1e-9 and abs(oy) <= 9.0 + 1e-9
    lo_p, hi_p = SAFETY.pitch_range
    lo_y, hi_y = SAFETY.yaw_range
    # never pushes a joint further out of its range
    assert not (pitch >= hi_p and op > 1e-12) and not (pitch <= lo_p and op < -1e-12) or flags & Limited.CONE
    assert not (yaw >= hi_y and oy > 1e-12) and not (yaw <= lo_y and oy < -1e-12) or flags & Limited.CONE
    # inside the forward cone, never deeper into it
    c = math.cos(pitch) * math.cos(yaw)
    if c <= SAFETY.cone_min_cos:
        grad = (-math.sin(pitch) * math.cos(yaw), -math.cos(pitch) * math.sin(yaw))
        assert op * grad[0] + oy * grad[1] >= -1e-9
    ma, mb, _ = SAFETY.motor_torques(op, oy)
    assert max(abs(ma), abs(mb)) <= 9.0 + 1e-9


def test_joint_torques_unknown_state_or_nan_give_zero():
    assert SAFETY.joint_torques(math.nan, 0.0, 1.0, 1.0) == (0.0, 0.0, Limited.UNKNOWN_STATE)
    assert SAFETY.joint_torques(0.0, 0.0, math.nan, 1.0) == (0.0, 0.0, Limited.NONFINITE)
    assert SAFETY.joint_torques(0.1, 0.1, 1.0, -2.0) == (1.0, -2.0, Limited.NONE)


@settings(max_examples=300, deadline=None)
@given(st.floats(-12, 12), st.floats(-40, 40), st.floats(0, 500), st.floats(0, 5), st.floats(-20, 20),
       st.floats(-12, 12), st.floats(-40, 40))
def test_mit_setpoint_torque_within_limit(p, v, kp, kd, t_ff, pos, vel):
    sp, flags = SAFETY.mit(MitSetpoint(p, v, kp, kd, t_ff), pos, vel)
    tau = sp.kp * (sp.p - pos) + sp.kd * (sp.v - vel) + sp.t_ff
    assert abs(tau) <= 9.0 + 1e-6
    if flags == Limited.NONE:
        assert sp == MitSetpoint(p, v, kp, kd, t_ff)


def test_mit_unknown_state_keeps_damping_only():
    sp, _ = SAFETY.mit(MitSetpoint(0.3, 0.0, 50.0, 1.0, 0.0), math.nan, 0.0)
    assert sp == MitSetpoint(0.0, 0.0, 0.0, 1.0, 0.0)


# ---- log record packing --------------------------------------------------------------------
