"""Differential gearbox and length-drive maths: worked numbers, inverses, power conservation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from onboard.drivers.transmission import Differential, LengthGearing

CFG = Path(__file__).resolve().parents[1] / "firmware_cfg"
G = ((0.5, 0.5), (0.5, -0.5))
val = st.floats(-50, 50, allow_nan=False)
mats = st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3)).filter(
    lambda m: abs(m[0] * m[3] - m[1] * m[2]) > 0.05)
signs = st.sampled_from((1, -1))


def test_yaml_differential_worked():
    d = Differential(G)
    assert d.joint_angles(1.0, 1.0) == (1.0, 0.0)       # same direction: pure pitch
    assert d.joint_angles(1.0, -1.0) == (0.0, 1.0)      # opposite: pure yaw
    assert d.raw_torques(1.0, 0.0) == (0.5, 0.5)
    np.testing.assert_allclose(d.inverse, [[1, 1], [1, -1]])


def test_direction_and_offset():
    d = Differential(G, directions=(-1, 1), zero_offsets=(0.3, -0.2))
    assert d.motor_from_raw(0.3, -0.2) == (0.0, 0.0)
    assert d.joint_angles(0.3, -0.2) == (0.0, 0.0)
    assert d.joint_angles(-0.7, 0.8) == pytest.approx((1.0, 0.0))
    assert d.joint_velocities(-2.0, 2.0) == pytest.approx((2.0, 0.0))


def test_bad_matrices_named():
    with pytest.raises(ValueError, match="singular"):
        Differential(((1, 1), (1, 1)))
    with pytest.raises(ValueError, match="2x2"):
        Differential(((1, 0, 0), (0, 1, 0)))
    with pytest.raises(ValueError, match="direction"):
        Differential(G, directions=(1, 2))


@given(mats, signs, signs, val, val, val, val)
def test_angle_round_trip(m, da, db, oa, ob, p, y):
    d = Differential(((m[0], m[1]), (m[2], m[3])), (da, db), (oa / 10, ob / 10))
    ra, rb = d.raw_angles(p, y)
    assert d.joint_angles(ra, rb) == pytest.approx((p, y), abs=1e-9 * (1 + abs(p) + abs(y)) * 1e3)
    assert d.raw_velocities(*d.joint_velocities(ra, rb)) == pytest.approx((ra, rb), rel=1e-9,
                                                                           abs=1e-9)


@given(mats, signs, signs, val, val, val, val)
def test_power_conservation_and_torque_inverse(m, da, db, tp, ty, wa, wb):
    d = Differential(((m[0], m[1]), (m[2], m[3])), (da, db))
    ta, tb = d.raw_torques(tp, ty)
    dp, dy = d.joint_velocities(wa, wb)
    assert ta * wa + tb * wb == pytest.approx(tp * dp + ty * dy, rel=1e-9, abs=1e-9)
    assert d.joint_torques(ta, tb) == pytest.approx((tp, ty), rel=1e-9, abs=1e-9)
    np.testing.assert_allclose(d.matrix @ d.inverse, np.eye(2), atol=1e-12)


def test_from_config():
    config = pytest.importorskip("onboard.config")
    diff = config.load_device("differential", CFG / "devices" / "differential.yaml")
    ak = config.load_device("tail_motors", CFG / "devices" / "ak60_6.yaml")
    d = Differential.from_config(diff, ak)
    np.testing.assert_allclose(d.matrix, G)
    assert d.directions == (1.0, 1.0)
    vcfg = config.load_device("vesc", CFG / "devices" / "vesc.yaml")
    lg = LengthGearing.from_config(vcfg)
    assert lg.counts_per_motor_turn == 84 and lg.sign == -1.0


# ---- length drive ------------------------------------------------------------------------
GEAR = LengthGearing(28, 10.0, 0.44, extend_positive=False)


def test_length_worked_numbers():
    assert GEAR.counts_per_motor_turn == 84                  # 3 * 28 poles (protocols 3.9)
    assert GEAR.counts(0.44) == pytest.approx(-840)          # 840 counts per worm turn
    assert GEAR.metres(-840) == pytest.approx(0.44)          # counts fall as the tail extends
    assert GEAR.metres(840) == pytest.approx(-0.44)
    # 14 pole pairs: 40000 ERPM = 2857 motor rpm = 4.76 worm rev/s = 2.10 m/s (retracting)
    assert GEAR.speed(40000) == pytest.approx(-40000 / 14 / 60 / 10 * 0.44)
    assert GEAR.erpm(-2.0) == pytest.approx(2.0 * 14 * 60 * 10 / 0.44)


def test_length_bad_config_named():
    with pytest.raises(ValueError, match="motor_poles"):
        LengthGearing(7, 10, 0.44, True)
    with pytest.raises(ValueError, match="worm_ratio"):
        LengthGearing(28, 0.0, 0.44, True)


@given(st.integers(2, 40).map(lambda k: 2 * k), st.floats(1, 100), st.floats(0.01, 2),
       st.booleans(), st.integers(-10**7, 10**7), st.floats(-1e5, 1e5))
def test_length_round_trips(poles, ratio, lpt, ext, counts, erpm):
    g = LengthGearing(poles, ratio, lpt, ext)
    assert g.counts(g.metres(counts)) == pytest.approx(counts, rel=1e-12, abs=1e-9)
    assert g.erpm(g.speed(erpm)) == pytest.approx(erpm, rel=1e-12, abs=1e-9)
    # speed is the time derivative of length: ERPM for one minute moves pole_pairs*6... counts
    counts_per_minute = erpm * 6          # 6 tacho counts per electrical revolution
    assert g.metres(counts_per_minute) / 60.0 == pytest.approx(g.speed(erpm), rel=1e-9, abs=1e-12)
    assert (g.metres(1) > 0) == ext
