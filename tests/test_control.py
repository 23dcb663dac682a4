"""Tracking law: interpolation, heading, tangent convention, saturation and mixing."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.common import so3
from onboard.control.setpoints import damp_setpoints, hold_setpoints, torque_setpoint
from onboard.control.tracker import PlanTracker, right_jacobian_inv, state_difference, state_integrate
from onboard.core.safety import SATURATION, TailSafety
from onboard.drivers.transmission import Differential
from onboard.plans.records import Plan
from tests.plan_builders import control_record_values, make_plan, release_tracker

DIFF = Differential([[0.5, 0.5], [0.5, -0.5]])
# The limiter chain the daemon runs the law's output through (wide joint ranges, no cone).
SAFETY = TailSafety((9.0, 9.0), (-math.pi, math.pi), (-math.pi, math.pi), -2.0, 9.0, DIFF, 2.0, (0.12, 0.49))


def limited(out, q_t, safety: TailSafety = SAFETY):
    length = q_t[2] if len(q_t) == 3 else 0.3
    return safety.tracking(q_t[0], q_t[1], length, out.tau_pitch, out.tau_yaw, out.length_rate)


def angle_between(a, b) -> float:
    """Rotation angle between two attitudes, precise near zero (arccos of a dot product is not)."""
    return float(np.linalg.norm(so3.quat_log(so3.quat_mul(so3.quat_conj(a), b))))


def quiet_plan(tail: str = "2dof", gain: float = 1.0) -> Plan:
    """make_plan with small torques and gains, so nothing saturates unless a test wants it."""
    p = make_plan(tail=tail)
    us = p.us.copy()
    us[:, :2] *= 0.1
    return Plan(name=p.name, tail=p.tail, init_quat=p.init_quat, height=p.height, t=p.t, xs=p.xs,
                us=us, K=p.K * (gain / 30.0), length=p.length, retract_start=p.retract_start,
                touchdown_time=p.touchdown_time, figures=p.figures)


def estimate_from_state(x: np.ndarray, nq: int):
    v = 7 + nq
    return x[3:7], x[v + 3:v + 6], x[7:7 + nq], x[v + 6:v + 6 + nq]


def analytic(t: np.ndarray):
    """A smooth reference trajectory: attitude, body rate, tail angles and rates (2-DoF)."""
    def quat(tt):
        a = so3.quat_exp(np.stack([0.0 * tt, 0.0 * tt, 0.8 * tt + 0.5 * tt**2], -1))
        b = so3.quat_exp(np.stack([1.5 * np.sin(3 * tt), 0.4 * tt**2, 0.0 * tt], -1))
        return so3.quat_mul(a, so3.quat_mul(so3.quat_from_ypr(0.2, 0.5, 0.7), b))
    q = quat(t)
    eps = 1e-6
    dq = (quat(t + eps) - quat(t - eps)) / (2 * eps)
    omega = 2.0 * so3.quat_mul(so3.quat_conj(q), dq)[..., :3]
    qt = np.stack([1.2 * np.sin(2 * t), 0.8 * np.cos(3 * t)], -1)
    dqt = np.stack([2.4 * np.cos(2 * t), -2.4 * np.sin(3 * t)], -1)
    p = np.stack([0.1 * t, 0.0 * t, 1.85 - 4.905 * t**2], -1)
    dp = np.stack([0.1 + 0.0 * t, 0.0 * t, -9.81 * t], -1)
    return p, q, qt, dp, omega, dqt


def analytic_plan(n: int, horizon: float = 0.4) -> Plan:
    t = np.linspace(0.0, horizon, n + 1)
    p, q, qt, dp, omega, dqt = analytic(t)
    xs = np.concatenate([p, q, qt, dp, omega, dqt], axis=1)
    return Plan(name="analytic", tail="2dof", init_quat=q[0], height=1.85, t=t, xs=xs,
                us=np.zeros((n, 2)), K=np.zeros((n, 2, 16)), length=np.full(n + 1, 0.49),
                retract_start=0.3, touchdown_time=0.61)


def test_reference_exact_at_knots() -> None:
    for tail in ("2dof", "3dof"):
        plan = quiet_plan(tail)
        tr = PlanTracker(plan)
        for k in (0, 1, 57, 199, 200):
            x = tr.reference_state(float(plan.t[k]))
            ref = plan.xs[k].copy()
            np.testing.assert_allclose(angle_between(x[3:7], ref[3:7]), 0.0, atol=1e-7)
            x[3:7] = ref[3:7]
            np.testing.assert_allclose(x, ref, atol=1e-9)
            _, _, lin = tr.reference(float(plan.t[k]))
            if k < plan.n_steps:
                np.testing.assert_allclose(lin[tr._nv:tr._nv + tr.nu], plan.us[k], atol=1e-12)
                np.testing.assert_allclose(lin[tr._nv + tr.nu:].reshape(tr.nu, tr.ndx), plan.K[k], atol=1e-12)


def test_inputs_and_gains_linear_between_knots() -> None:
    plan = quiet_plan()
    tr = PlanTracker(plan)
    s = float(plan.t[10] + 0.25 * (plan.t[11] - plan.t[10]))
    _, _, lin = tr.reference(s)
    np.testing.assert_allclose(lin[tr._nv:tr._nv + 2], 0.75 * plan.us[10] + 0.25 * plan.us[11], atol=1e-12)
    np.testing.assert_allclose(lin[tr._nv + 2:].reshape(2, 16), 0.75 * plan.K[10] + 0.25 * plan.K[11], atol=1e-12)


def interpolation_error(n: int) -> tuple[float, float]:
    """Max attitude (rad) and tail-angle errors of the reference between knots, vs the analytic curve."""
    plan = analytic_plan(n)
    tr = PlanTracker(plan)
    s = (plan.t[:-1] + 0.5 * np.diff(plan.t))[::max(1, n // 20)]
    _, q_true, qt_true, *_ = analytic(s)
    att, joint = 0.0, 0.0
    for si, qa, qta in zip(s, q_true, qt_true):
        x = tr.reference_state(float(si))
        att = max(att, float(angle_between(x[3:7], qa)))
        joint = max(joint, float(np.max(np.abs(x[7:9] - qta))))
    return att, joint


def test_hermite_is_fourth_order_on_so3_and_joints() -> None:
    att_a, joint_a = interpolation_error(10)
    att_b, joint_b = interpolation_error(20)
    # Cubic Hermite: error ~ h^4, so halving the step cuts it about 16 times.
    assert att_a / att_b > 12.0
    assert joint_a / joint_b > 12.0
    att_fine, joint_fine = interpolation_error(200)  # the plans' real 2 ms step
    assert att_fine < 1e-8 and joint_fine < 1e-8


def test_hermite_beats_slerp_by_orders_of_magnitude() -> None:
    n = 20
    plan = analytic_plan(n)
    k, s = 7, float(plan.t[7] + 0.5 * (plan.t[8] - plan.t[7]))
    q0, q1 = plan.xs[k, 3:7], plan.xs[k + 1, 3:7]
    slerp = so3.quat_mul(q0, so3.quat_exp(0.5 * so3.quat_log(so3.quat_mul(so3.quat_conj(q0), q1))))
    _, q_true, *_ = analytic(np.array([s]))
    x = PlanTracker(plan).reference_state(s)
    assert angle_between(x[3:7], q_true[0]) < 0.01 * angle_between(slerp, q_true[0])


def test_right_jacobian_inverse_matches_derivative_of_log() -> None:
    rng = np.random.default_rng(0)
    for _ in range(10):
        axis = rng.normal(size=3)
        phi = axis / np.linalg.norm(axis) * rng.uniform(0.0, 2.5)  # inside the log's branch (< pi)
        omega = rng.normal(size=3)
        eps = 1e-6
        q = so3.quat_exp(phi)
        phi_next = so3.quat_log(so3.quat_mul(q, so3.quat_exp(eps * omega)))
        np.testing.assert_allclose((phi_next - phi) / eps, right_jacobian_inv(phi) @ omega, atol=1e-5)
    np.testing.assert_allclose(right_jacobian_inv(np.zeros(3)), np.eye(3))


def test_zero_error_gives_feed_forward() -> None:
    for tail in ("2dof", "3dof"):
        plan = quiet_plan(tail)
        tr = PlanTracker(plan)
        for s in (0.0, 0.0123, 0.2, 0.399):
            x = tr.reference_state(s)
            out = tr.update(s, *estimate_from_state(x, tr.nq))
            np.testing.assert_allclose(tr.dx, 0.0, atol=1e-9)
            np.testing.assert_allclose(tr.u, tr.u_ref, atol=1e-7)
            assert out.tau_pitch == pytest.approx(tr.u_ref[0], abs=1e-7)
            assert out.tau_yaw == pytest.approx(tr.u_ref[1], abs=1e-7)
            assert out.attitude_error == pytest.approx(0.0, abs=1e-9)
            assert not limited(out, estimate_from_state(x, tr.nq)[2]).limited & SATURATION


def test_state_integrate_and_difference_are_inverse() -> None:
    rng = np.random.default_rng(1)
    for tail in ("2dof", "3dof"):
        plan = make_plan(tail=tail)
        for _ in range(10):
            x = plan.xs[rng.integers(0, 201)]
            d = rng.normal(size=x.size - 1) * 0.3
            np.testing.assert_allclose(state_difference(x, state_integrate(x, d)), d, atol=1e-9)


def test_error_map_matches_ddp_tangent_convention_by_finite_differences() -> None:
    """d tau / d(dx_i) along x_ref (+) eps e_i is K[:, i] for measured parts, 0 for p and dp."""
    for tail in ("2dof", "3dof"):
        plan = quiet_plan(tail)
        tr = PlanTracker(plan)
        k = 50
        s = float(plan.t[k])
        x_ref = tr.reference_state(s)
        nq = tr.nq
        measured = np.ones(tr.ndx, bool)
        measured[0:3] = False
        measured[6 + nq:9 + nq] = False
        tr.update(s, *estimate_from_state(x_ref, nq))
        u0 = tr.u.copy()
        eps = 1e-6
        jac = np.empty((tr.nu, tr.ndx))
        for i in range(tr.ndx):
            d = np.zeros(tr.ndx)
            d[i] = eps
            tr.update(s, *estimate_from_state(state_integrate(x_ref, d), nq))
            jac[:, i] = (tr.u - u0) / eps
        np.testing.assert_allclose(jac[:, measured], plan.K[k][:, measured], rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(jac[:, ~measured], 0.0, atol=1e-9)


def test_attitude_error_is_body_frame_right_perturbation() -> None:
    plan = quiet_plan()
    tr = PlanTracker(plan)
    s = 0.1
    x_ref = tr.reference_state(s)
    d = np.array([0.05, -0.03, 0.02])
    q_right = so3.quat_mul(x_ref[3:7], so3.quat_exp(d))   # R_ref Exp(d): what the DDP means
    q_left = so3.quat_mul(so3.quat_exp(d), x_ref[3:7])    # Exp(d) R_ref: a world-frame error
    _, om, qt, dqt = estimate_from_state(x_ref, 2)
    tr.update(s, q_right, om, qt, dqt)
    np.testing.assert_allclose(tr.dx[3:6], d, atol=1e-12)
    tr.update(s, q_left, om, qt, dqt)
    assert np.max(np.abs(tr.dx[3:6] - d)) > 1e-2  # the two differ at this attitude


def test_heading_rotates_reference_about_world_z() -> None:
    plan = quiet_plan()
    h = 1.1
    tr0 = PlanTracker(plan)
    tr = PlanTracker(plan, heading=h)
    rz = so3.quat_from_heading(h)
    for s in (0.0, 0.05, 0.3, 0.5):
        x0, x = tr0.reference_state(s), tr.reference_state(s)
        assert angle_between(x[3:7], so3.quat_mul(rz, x0[3:7])) < 1e-9
        np.testing.assert_allclose(x[7:], x0[7:], atol=1e-12)  # joints and body-frame rates unchanged
    # The same body motion at a rotated heading gives the same torques.
    x0 = tr0.reference_state(0.1)
    q0, om, qt, dqt = estimate_from_state(x0, 2)
    q_err = so3.quat_mul(q0, so3.quat_exp(np.array([0.02, 0.01, -0.03])))
    a = tr0.update(0.1, q_err, om, qt + 0.01, dqt)
    b = tr.update(0.1, so3.quat_mul(rz, q_err), om, qt + 0.01, dqt)
    assert a.tau_pitch == pytest.approx(b.tau_pitch, abs=1e-9) and a.tau_yaw == pytest.approx(b.tau_yaw, abs=1e-9)


def test_a_tracker_at_the_release_heading_starts_at_the_release_attitude() -> None:
    plan = quiet_plan()
    for h in (2.5, -3.0):
        q_rel = so3.quat_mul(so3.quat_from_heading(h), plan.init_quat)
        tr = release_tracker(plan, q_rel)
        assert tr.heading == pytest.approx(h)
        assert angle_between(tr.reference_state(0.0)[3:7], q_rel) < 1e-9


def test_target_error_measures_to_final_attitude() -> None:
    plan = quiet_plan()
    tr = PlanTracker(plan, heading=0.4)
    q_final = tr.reference_state(1.0)[3:7]
    assert tr.target_error(q_final) == pytest.approx(0.0, abs=1e-9)
    tilted = so3.quat_mul(q_final, so3.quat_exp(np.array([0.0, 0.1, 0.0])))
    assert tr.target_error(tilted) == pytest.approx(0.1, abs=1e-9)


def test_after_the_plan_holds_final_state_without_feed_forward() -> None:
    plan = quiet_plan()
    tr = PlanTracker(plan)
    x_end = tr.reference_state(plan.t[-1] + 0.2)
    xs_end = plan.xs[-1].copy()
    assert angle_between(x_end[3:7], xs_end[3:7]) < 1e-9
    np.testing.assert_allclose(x_end[7:], xs_end[7:], atol=1e-12)
    tr.update(plan.t[-1] + 0.2, *estimate_from_state(x_end, 2))
    np.testing.assert_allclose(tr.u, 0.0, atol=1e-9)
    np.testing.assert_allclose(tr.reference_state(-1.0), tr.reference_state(0.0))


def test_torque_saturation_and_motor_scaling() -> None:
    plan = quiet_plan(gain=3000.0)  # huge gains: any error saturates
    tr = PlanTracker(plan)
    x = tr.reference_state(0.1)
    q, om, qt, dqt = estimate_from_state(x, 2)
    out = limited(tr.update(0.1, so3.quat_mul(q, so3.quat_exp(np.array([0.3, -0.2, 0.1]))), om, qt, dqt), qt)
    assert out.limited & SATURATION
    assert abs(out.tau_pitch) <= 9.0 + 1e-12 and abs(out.tau_yaw) <= 9.0 + 1e-12
    assert max(abs(out.motor_a), abs(out.motor_b)) <= SAFETY.motor_torque_limit + 1e-12
    ma, mb = DIFF.raw_torques(out.tau_pitch, out.tau_yaw)
    assert (out.motor_a, out.motor_b) == pytest.approx((ma, mb))


def test_motor_limit_scales_both_motors_and_keeps_direction() -> None:
    diff = Differential([[1.0, 1.0], [1.0, -1.0]])  # a gearing where |tau_motor| can exceed the joint box
    plan = quiet_plan(gain=3000.0)
    tr = PlanTracker(plan)
    safety = TailSafety((9.0, 9.0), (-math.pi, math.pi), (-math.pi, math.pi), -2.0, 5.0, diff)
    x = tr.reference_state(0.1)
    q, om, qt, dqt = estimate_from_state(x, 2)
    out = limited(tr.update(0.1, q, om, qt + np.array([0.01, 0.004]), dqt), qt, safety)
    assert out.limited & SATURATION and max(abs(out.motor_a), abs(out.motor_b)) == pytest.approx(5.0)
    raw = np.clip(tr.u[:2], -9.0, 9.0)
    assert out.tau_pitch / out.tau_yaw == pytest.approx(raw[0] / raw[1])


def test_length_rate_saturates_and_stops_at_the_ends() -> None:
    base = make_plan(tail="3dof")
    K = np.zeros_like(base.K)
    K[:, 2, 17] = -1000.0  # length rate command from the length-rate error only
    plan = Plan(name="len", tail="3dof", init_quat=base.init_quat, height=base.height, t=base.t,
                xs=base.xs, us=base.us, K=K, length=base.length, retract_start=0.3, touchdown_time=0.61)
    tr = PlanTracker(plan)
    x = tr.reference_state(0.35)
    q, om, qt, dqt = estimate_from_state(x, 3)
    for dl, expected in ((0.01, -2.0), (-0.01, 2.0)):
        out = limited(tr.update(0.35, q, om, qt, dqt + np.array([0.0, 0.0, dl])), qt)
        assert out.limited & SATURATION and out.length_rate == pytest.approx(expected)
    # At the short end a command to shorten further is dropped; at the long end, to lengthen.
    for length, dl in ((0.12, 0.01), (0.49, -0.01)):
        q_t = np.array([qt[0], qt[1], length])
        out = limited(tr.update(0.35, q, om, q_t, dqt + np.array([0.0, 0.0, dl])), q_t)
        assert out.length_rate == 0.0 and out.limited & SATURATION


@settings(max_examples=100, deadline=None)
@given(st.floats(-0.1, 0.6), st.floats(-math.pi, math.pi),
       st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3))
def test_outputs_always_within_limits(s: float, heading: float, err: list[float]) -> None:
    plan = make_plan(tail="3dof")
    tr = PlanTracker(plan, heading=heading)
    x = tr.reference_state(s)
    q, om, qt, dqt = estimate_from_state(x, 3)
    out = limited(tr.update(s, so3.quat_mul(q, so3.quat_exp(np.array(err))), om + np.array(err), qt, dqt), qt)
    assert all(math.isfinite(v) for v in out[:5])
    assert abs(out.tau_pitch) <= 9.0 + 1e-9 and abs(out.tau_yaw) <= 9.0 + 1e-9
    assert abs(out.length_rate) <= 2.0 + 1e-9
    assert max(abs(out.motor_a), abs(out.motor_b)) <= 9.0 + 1e-9


def test_mit_setpoints() -> None:
    a, b = torque_setpoint(1.5), torque_setpoint(-2.0)
    assert (a.kp, a.kd, a.t_ff, b.t_ff) == (0.0, 0.0, 1.5, -2.0)
    a, b = damp_setpoints(DIFF, 0.05)
    # Joint damping d through the bevel differential: G^T d G = d / 2 on each motor.
    assert (a.kd, b.kd, a.kp, a.t_ff) == (pytest.approx(0.025), pytest.approx(0.025), 0.0, 0.0)
    a, b = hold_setpoints(DIFF, 4.0, 0.2, pitch=0.3, yaw=0.1)
    assert (a.p, b.p) == pytest.approx(DIFF.raw_angles(0.3, 0.1))
    assert DIFF.joint_angles(a.p, b.p) == pytest.approx((0.3, 0.1))
    assert a.kp == pytest.approx(2.0)


def test_inconsistent_plan_shapes_rejected() -> None:
    plan = make_plan()
    bad = Plan(name="bad", tail="2dof", init_quat=plan.init_quat, height=1.0, t=plan.t[:-1], xs=plan.xs,
               us=plan.us, K=plan.K, length=plan.length, retract_start=0.3, touchdown_time=0.6)
    with pytest.raises(ValueError, match="bad"):
        PlanTracker(bad)


def test_the_control_record_holds_the_law_internals() -> None:
    from onboard.records.schema import CONTROL, LogRing, to_message
    plan = quiet_plan("3dof")
    tr = PlanTracker(plan)
    x = tr.reference_state(0.1)
    q, om, qt, dqt = estimate_from_state(x, 3)
    out = tr.update(0.1, q, om, qt + 0.01, dqt)
    cmd = limited(out, qt + 0.01)
    ring = LogRing.create(capacity=8)
    try:
        assert ring.put_values(CONTROL.id, control_record_values(tr, 123, 0.1, out, cmd, tr.target_error(q)))
        ((_, payload),) = list(ring.drain())
    finally:
        ring.close()
    msg = to_message(CONTROL, payload)
    assert msg["t_ns"] == 123 and msg["n_tangent"] == 18
    assert msg["tangent_error"] == pytest.approx(tr.dx.tolist())
    assert msg["tau_out"] == pytest.approx([cmd.tau_pitch, cmd.tau_yaw, cmd.length_rate])
    assert msg["tau_ref"] == pytest.approx(tr.u_ref.tolist())


def reference_law(tr: PlanTracker, s: float, quat, omega, q_t, dq_t):
    """The law written plainly in numpy: x_ref(s) from the interpolated reference, the measured
    state with p and dp taken from the reference, dx = x (-) x_ref, u = u_ref(s) + K(s) dx."""
    x_ref = tr.reference_state(s)
    _, _, lin = tr.reference(s)
    nq, nu, ndx = tr.nq, tr.nu, tr.ndx
    v = 7 + nq
    x = x_ref.copy()
    x[3:7] = quat
    x[7:7 + nq] = q_t
    x[v + 3:v + 6] = omega
    x[v + 6:] = dq_t
    dx = state_difference(x_ref, x)
    u_ref = lin[tr._nv:tr._nv + nu]
    K = lin[tr._nv + nu:].reshape(nu, ndx)
    return x_ref[3:7], dx, u_ref, u_ref + K @ dx


def nonuniform(plan: Plan) -> Plan:
    t = plan.t[-1] * np.linspace(0.0, 1.0, plan.t.size) ** 1.3     # the searchsorted path
    return Plan(name="nonuniform", tail=plan.tail, init_quat=plan.init_quat, height=plan.height, t=t,
                xs=plan.xs, us=plan.us, K=plan.K, length=plan.length, retract_start=plan.retract_start,
                touchdown_time=plan.touchdown_time)


@pytest.mark.parametrize("tail", ["2dof", "3dof"])
@pytest.mark.parametrize("grid", ["uniform", "nonuniform"])
def test_law_matches_the_plain_numpy_law(tail: str, grid: str) -> None:
    """The tick's straight-line law (measured columns only, (K0, dK) folded) is the textbook
    u = u_ref + K(s) (x (-) x_ref) to rounding, everywhere: before, on and between knots, after."""
    plan = make_plan(tail=tail)
    plan = nonuniform(plan) if grid == "nonuniform" else plan
    rng = np.random.default_rng(7)
    tr = PlanTracker(plan, heading=0.7)
    nq = tr.nq
    times = [-0.1, 0.0, float(plan.t[1]), float(plan.t[57]), float(plan.t[-1]), 0.5,
             *rng.uniform(0.0, float(plan.t[-1]), 40)]
    for s in times:
        x = tr.reference_state(s)
        q = so3.quat_mul(x[3:7], so3.quat_exp(rng.normal(0.0, 0.4, 3)))
        q = -q if rng.random() < 0.3 else q          # either sign of the same attitude
        om = x[10 + nq:13 + nq] + rng.normal(0.0, 1.0, 3)
        qt = x[7:7 + nq] + rng.normal(0.0, 0.2, nq)
        dqt = x[13 + nq:] + rng.normal(0.0, 1.0, nq)
        args = (tuple(q.tolist()), tuple(om.tolist()), tuple(qt.tolist()), tuple(dqt.tolist()))
        out = tr.update(s, *args)
        q_ref, dx, u_ref, u = reference_law(tr, s, *args)
        assert angle_between(tr.q_ref, q_ref) < 1e-12
        np.testing.assert_allclose(tr.dx, dx, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(tr.u_ref, u_ref, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(tr.u, u, rtol=0.0, atol=1e-11)
        assert out.attitude_error == pytest.approx(float(np.linalg.norm(dx[3:6])), abs=1e-12)
        assert len(tr.internals()[0]) == tr.ndx


@settings(max_examples=50, deadline=None)
@given(st.floats(-math.pi, math.pi), st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3))
def test_plan_frame_error_is_the_rotated_target_error(heading: float, rot: list[float]) -> None:
    tr = PlanTracker(quiet_plan())
    rz_inv = tuple(so3.quat_conj(so3.quat_from_heading(heading)).tolist())
    quat = tuple(so3.quat_exp(np.array(rot)).tolist())
    q_plan, err = tr.plan_frame_error(rz_inv, quat)
    np.testing.assert_allclose(q_plan, so3.quat_mul(np.array(rz_inv), np.array(quat)), atol=1e-15)
    assert err == pytest.approx(tr.target_error(q_plan), abs=1e-12)


def test_park_pose_inside_the_range_and_out_of_the_cone() -> None:
    safety = TailSafety((9.0, 9.0), (math.radians(-90), math.radians(180)), (math.radians(-80), math.radians(80)),
                        -0.5, 9.0, DIFF, 2.0, (0.12, 0.49))
    m = math.radians(15.0)
    assert safety.park_pose(0.3, -0.2, m) == (0.3, -0.2)                       # already fine: where it is
    p, y = safety.park_pose(math.radians(-95.0), 0.1, m)
    assert p == pytest.approx(math.radians(-75.0)) and y == 0.1                 # 15 deg inside the stop
    p, y = safety.park_pose(math.radians(150.0), math.radians(40.0), m)         # inside the cone
    assert math.cos(p) * math.cos(y) == pytest.approx(-0.5 + math.sin(m), abs=1e-6)
    assert p / y == pytest.approx(150.0 / 40.0)                                  # moved toward the zero pose
    assert safety.park_pose(math.nan, 0.0, m) == (0.0, 0.0)
