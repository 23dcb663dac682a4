"""The free-fall time the daemon and the planner share."""
import math

import pytest

from onboard.common.ballistics import fall_time

G = 9.81


def test_fall_time_solves_h_equals_half_g_t_squared():
    t = fall_time(1.85, G)
    assert 0.5 * G * t * t == pytest.approx(1.85, rel=1e-15)
    assert fall_time(0.0, G) == 0.0
    assert fall_time(1.0, 1.62) == pytest.approx(math.sqrt(2.0 / 1.62))
