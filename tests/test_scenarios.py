"""The paper's four simulated cases, end to end in lockstep, each with the tail 1.4x heavier in
the simulated robot than in the plan (host_tools.drop.PAPER_SCENARIOS).

Targets (the issue's): at touch-down tilt <= 5 deg and |yaw error| <= 5 deg (error against
level at the heading the robot was released at); touch-down detected within 5 ms of the
plant's first contact; no release or touch-down event that was not the real one; the A1
standing 1 s later (trunk within 15 deg of upright, no trunk-ground contact). The platform
lands on its cushion and has no legs to stand on. The library gets onto the robot by file copy
here; tests/test_drop.py covers the MAVLink upload path.
"""
from __future__ import annotations

import pytest

from host_tools.drop import PAPER_SCENARIOS, run_drop, target_misses
from tests.drop_fixtures import plan_cache  # noqa: F401 - the shared fixture

pytestmark = pytest.mark.timeout(180)


@pytest.mark.parametrize("name", ["sim-a", "sim-b", "a1-exp", "roll-50"])
def test_paper_scenario_lands_level_and_on_time(name, tmp_path, plan_cache):
    sc = PAPER_SCENARIOS[name]
    assert sc.tail_mass_scale == 1.4
    s = run_drop(sc, tmp_path / name, plan_cache=plan_cache, upload="copy").summary
    assert s.released and s.first_contact_t is not None, s.format()
    assert s.tilt_deg <= 5.0, s.format()
    assert abs(s.error_ypr_deg[0]) <= 5.0, s.format()
    assert 0.0 <= s.detection_latency_ms <= 5.0, s.format()
    assert s.false_events == 0 and s.faults == [], s.format()
    kinds = [k for _, k, _ in s.events]
    assert kinds.count("RELEASE") == 1 and kinds.count("TOUCHDOWN") == 1, s.format()
    assert s.length_at_touchdown <= 0.1225 + 0.015, s.format()    # (nearly) retracted when it lands
    if sc.plant_kind == "a1":
        assert s.stands_after_1s is True, s.format()
    else:
        assert s.stands_after_1s is None              # no legs: nothing to stand on
    assert target_misses(s) == []


def test_nose_up_drop_beyond_the_zero_pose_reach_lands_level_from_a_start_pose(tmp_path, plan_cache):
    """1 m, pitch -45 deg, tail 1.4x: from the zero pose the plan itself ends ~20 deg from level;
    the plan starts with the tail lifted, the daemon prepares the tail there, and the drop
    lands level and stands."""
    from host_tools.drop import Scenario
    sc = Scenario("nose-up-45", "a1_tail", (0.0, -45.0, 0.0), 1.0, tail_mass_scale=1.4)
    s = run_drop(sc, tmp_path / sc.name, plan_cache=plan_cache, upload="copy").summary
    armed = [d for _, k, d in s.events if k == "ARMED"]
    assert armed and "pitch +110.0" in armed[0], s.format()     # held at the plan's start pose
    assert s.tilt_deg <= 5.0 and abs(s.error_ypr_deg[0]) <= 5.0, s.format()
    assert s.stands_after_1s is True and s.false_events == 0 and s.faults == [], s.format()
