"""Rotation conventions every side of Tailright shares."""
import numpy as np
from hypothesis import given, settings, strategies as st

from onboard.common import so3

angles = st.floats(-3.0, 3.0)


def test_quat_from_ypr_matches_matrix_product():
    yaw, pitch, roll = 0.3, -0.4, 1.1
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    ry = np.array([[np.cos(pitch), 0, np.sin(pitch)], [0, 1, 0], [-np.sin(pitch), 0, np.cos(pitch)]])
    rx = np.array([[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]])
    r = so3.quat_to_rot(so3.quat_from_ypr(yaw, pitch, roll))
    np.testing.assert_allclose(r, rz @ ry @ rx, atol=1e-14)


@given(angles, st.floats(-1.5, 1.5), angles)
def test_ypr_round_trip(yaw, pitch, roll):
    q = so3.quat_from_ypr(yaw, pitch, roll)
    np.testing.assert_allclose(so3.quat_to_ypr(q), [yaw, pitch, roll], atol=1e-9)


@given(st.lists(st.floats(-3, 3), min_size=3, max_size=3))
def test_exp_log_round_trip(v):
    v = np.array(v)
    if np.linalg.norm(v) >= np.pi:
        v = v / np.linalg.norm(v) * 3.0
    np.testing.assert_allclose(so3.quat_log(so3.quat_exp(v)), v, atol=1e-9)


@settings(max_examples=50)
@given(angles, st.floats(-1.5, 1.5), angles)
def test_geodesic_angle(yaw, pitch, roll):
    q = so3.quat_normalize(so3.quat_from_ypr(yaw, pitch, roll))
    assert so3.geodesic_angle(q, q) < 1e-6
    half = so3.quat_mul(q, so3.quat_exp([0.0, 0.2, 0.0]))
    assert abs(so3.geodesic_angle(q, half) - 0.2) < 1e-9


@given(angles, st.floats(-1.5, 1.5), angles)
def test_remove_heading_keeps_tilt(yaw, pitch, roll):
    q = so3.quat_from_ypr(yaw, pitch, roll)
    tilt = so3.remove_heading(q)
    np.testing.assert_allclose(so3.quat_to_ypr(tilt)[1:], [pitch, roll], atol=1e-9)
    assert abs(so3.quat_to_ypr(tilt)[0]) < 1e-9


def test_mul_composes_rotations_and_skew_is_cross():
    a, b = so3.quat_from_ypr(0.2, 0.1, -0.3), so3.quat_from_ypr(-1.0, 0.5, 0.7)
    np.testing.assert_allclose(so3.quat_to_rot(so3.quat_mul(a, b)), so3.quat_to_rot(a) @ so3.quat_to_rot(b), atol=1e-14)
    u, v = np.array([1.0, 2.0, 3.0]), np.array([-0.5, 0.1, 2.0])
    np.testing.assert_allclose(so3.skew(u) @ v, np.cross(u, v))


@given(st.lists(st.floats(-2, 2), min_size=3, max_size=3), st.lists(st.floats(-2, 2), min_size=3, max_size=3))
def test_scalar_helpers_match_the_array_functions(u, v):
    a, b = so3.quat_exp(u), so3.quat_exp(v)
    np.testing.assert_allclose(so3.qmul(tuple(a), tuple(b)), so3.quat_mul(a, b), atol=1e-14)
    np.testing.assert_allclose(so3.qexp(*u), a, atol=1e-14)
    np.testing.assert_allclose(so3.qlog(tuple(a)), so3.quat_log(a), atol=1e-12)
    np.testing.assert_allclose(so3.qconj(tuple(a)), so3.quat_conj(a), atol=0)


@given(angles, st.floats(-1.5, 1.5), angles)
def test_scalar_euler_and_matrix_match_the_array_functions(yaw, pitch, roll):
    q = so3.qfrom_ypr(yaw, pitch, roll)
    np.testing.assert_allclose(q, so3.quat_from_ypr(yaw, pitch, roll), atol=1e-15)
    np.testing.assert_allclose(np.reshape(so3.qto_rot(q), (3, 3)), so3.quat_to_rot(np.array(q)), atol=1e-15)
