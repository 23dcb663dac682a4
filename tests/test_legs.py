"""Leg postures from the robot YAML (the A1 leg link is tests/test_a1_legs.py)."""
from __future__ import annotations

import pytest

from onboard.config import load_robot
from onboard.control.leg_postures import LegPostures, full_posture
from onboard.core.phases import LegMode

LEGS = load_robot("a1_tail").legs


def test_postures_from_config() -> None:
    p = LegPostures.from_config(LEGS)
    hip, thigh, calf = LEGS.flight_posture
    assert p.flight.posture[1::3] == (thigh,) * 4 and p.flight.posture[2::3] == (calf,) * 4
    assert [abs(h) for h in p.flight.posture[0::3]] == [abs(hip)] * 4
    assert p.landing.posture[1::3] == (LEGS.landing_posture[1],) * 4
    assert (p.flight.kp, p.flight.kd) == (LEGS.flight_kp, LEGS.flight_kd)
    assert (p.landing.kp, p.landing.kd) == (LEGS.stance_kp, LEGS.stance_kd)
    assert p.for_mode(LegMode.FLIGHT) is p.flight
    assert p.for_mode(LegMode.LANDING) is p.landing
    assert p.for_mode(LegMode.PASSIVE) is None


def test_right_legs_mirror_the_hip() -> None:
    q = full_posture(LEGS, (0.1, 0.9, -1.8))
    assert [q[3 * i] for i in range(4)] == [-0.1, 0.1, -0.1, 0.1]  # FR, FL, RR, RL


@pytest.mark.parametrize("posture,key", [((0.0, 5.0, -1.8), "thigh_range"), ((0.0, 0.9, 0.0), "calf_range"),
                                          ((1.0, 0.9, -1.8), "hip_range")])
def test_posture_outside_range_names_the_key(posture, key) -> None:
    # The config loader already refuses such YAML; full_posture checks again for other callers.
    with pytest.raises(ValueError, match=key):
        full_posture(LEGS, posture)
