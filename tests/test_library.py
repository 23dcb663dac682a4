"""Plan selection at release: nearest tilt, heading taken out, height breaks ties."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.common import so3
from onboard.plans.index import START_MATCH_RAD, TIE_TOL_RAD, PlanIndex, select_plan
from onboard.plans.tlib import decode_library, encode_library
from tests.plan_builders import make_library, make_plan

ANGLES = np.deg2rad([-40.0, -20.0, 0.0, 20.0, 40.0])
GRID = make_library([
    make_plan(f"p{int(np.rad2deg(p))}_r{int(np.rad2deg(r))}", ypr=(0.0, p, r), n=2) for p in ANGLES for r in ANGLES
])
INDEX = PlanIndex.from_library(GRID)

unit_quats = st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda v: np.linalg.norm(v) > 0.1).map(
    lambda v: np.array(v) / np.linalg.norm(v))
angles = st.floats(-math.pi, math.pi)


def brute_force(q: np.ndarray, plans) -> np.ndarray:
    """min over headings of the geodesic angle, on a 0.02-degree heading grid, per plan."""
    hs = np.deg2rad(np.arange(-180.0, 180.0, 0.02))
    turns = so3.quat_from_heading(hs)
    return np.array([so3.geodesic_angle(so3.quat_mul(turns, p.init_quat), q).min() for p in plans])


@pytest.mark.parametrize("i", range(len(GRID.plans)))
def test_grid_point_selects_itself_at_any_heading(i):
    plan = GRID.plans[i]
    for yaw in (0.0, 1.0, -2.5, math.pi - 1e-3):
        q = so3.quat_mul(so3.quat_from_heading(yaw), plan.init_quat)
        sel = INDEX.select(q)
        assert sel.plan is plan
        assert sel.distance_rad < 1e-6
        assert sel.heading_rad == pytest.approx(yaw, abs=1e-9)


@settings(max_examples=50, deadline=None)
@given(unit_quats)
def test_choice_is_the_nearest_up_to_heading(q):
    sel = INDEX.select(q)
    distances = brute_force(q, GRID.plans)
    grid_step_error = np.deg2rad(0.02)
    assert distances.min() - grid_step_error <= sel.distance_rad <= distances.min() + TIE_TOL_RAD + 1e-9
    # The heading returned is the one that achieves the distance.
    start = so3.quat_mul(so3.quat_from_heading(sel.heading_rad), sel.plan.init_quat)
    assert float(so3.geodesic_angle(start, q)) == pytest.approx(sel.distance_rad, abs=1e-7)


@settings(max_examples=200, deadline=None)
@given(unit_quats)
def test_never_farther_than_comparing_heading_free_tilts(q):
    sel = INDEX.select(q)
    tilts = so3.remove_heading(np.array([p.init_quat for p in GRID.plans]))
    assert sel.distance_rad <= float(so3.geodesic_angle(tilts, so3.remove_heading(q)).min()) + TIE_TOL_RAD + 1e-9


@settings(max_examples=200, deadline=None)
@given(unit_quats, angles)
def test_heading_invariance_everywhere(q, yaw):
    # No exclusion near pitch +-90 deg: the orbit distance has no Euler singularity.
    turned = so3.quat_mul(so3.quat_from_heading(yaw), q)
    a, b = INDEX.select(q), INDEX.select(turned)
    assert a.distance_rad == pytest.approx(b.distance_rad, abs=1e-6)
    if a.plan is b.plan:
        gap = (b.heading_rad - a.heading_rad - yaw + math.pi) % (2 * math.pi) - math.pi
        assert abs(gap) < 1e-6
    assert -math.pi <= b.heading_rad < math.pi


def test_nose_down_release_selects_smoothly():
    # Body x axis straight down: Z-Y-X yaw is undefined here, the orbit distance is not.
    nose_down = make_library([make_plan("nose_down", ypr=(0.0, 1.45, 0.0), n=2),
                              make_plan("flat", ypr=(0.0, 0.0, 0.0), n=2)])
    for yaw in np.linspace(-3.0, 3.0, 7):
        q = so3.quat_mul(so3.quat_from_heading(yaw), so3.quat_from_ypr(0.0, np.pi / 2, 0.0))
        sel = select_plan(nose_down, q)
        assert sel.plan.name == "nose_down"
        assert sel.distance_rad == pytest.approx(np.pi / 2 - 1.45, abs=1e-9)


def test_rotated_plan_start_reproduces_the_release_attitude():
    yawed = make_library([make_plan("yawed", ypr=(0.7, 0.3, -0.2), n=2)])
    q = so3.quat_from_ypr(-2.0, 0.3, -0.2)
    sel = select_plan(yawed, q)
    assert sel.distance_rad < 1e-6
    assert sel.heading_rad == pytest.approx(-2.7, abs=1e-9)
    start = so3.quat_mul(so3.quat_from_heading(sel.heading_rad), sel.plan.init_quat)
    assert so3.geodesic_angle(start, q) < 1e-9


def test_height_breaks_ties_and_order_breaks_the_rest():
    ypr = (0.0, 0.3, 0.4)
    lib = make_library([make_plan("low", ypr=ypr, height=1.0, n=2), make_plan("high", ypr=ypr, height=2.0, n=2),
                        make_plan("other", ypr=(0.0, -0.5, 0.0), height=1.9, n=2)])
    q = so3.quat_from_ypr(0.5, 0.31, 0.4)
    assert select_plan(lib, q).plan.name == "low"
    assert select_plan(lib, q, height=1.8).plan.name == "high"
    assert select_plan(lib, q, height=1.2).plan.name == "low"
    # Height never beats attitude: the nearer tilt wins even at the other plan's exact height.
    assert select_plan(lib, q, height=1.9).plan.name == "high"


def test_selection_on_a_loaded_library():
    loaded = decode_library(encode_library(GRID))
    q = so3.quat_from_ypr(1.2, ANGLES[1], ANGLES[3])
    assert select_plan(loaded, q).plan.name == select_plan(INDEX, q).plan.name == "p-20_r20"


@pytest.mark.parametrize("q", [[0, 0, 0, 0], [0, 0, 0, 1.5], [np.nan, 0, 0, 1], [0, 0, 1], [[0, 0, 0, 1]]])
def test_bad_release_attitude_is_refused(q):
    with pytest.raises(ValueError, match="release attitude"):
        INDEX.select(np.array(q, dtype=float))


def test_bad_release_height_is_refused():
    with pytest.raises(ValueError, match="release height"):
        INDEX.select(np.array([0.0, 0.0, 0.0, 1.0]), height=float("nan"))


def test_non_unit_release_attitude_is_normalised():
    q = 1.005 * so3.quat_from_ypr(0.2, ANGLES[4], ANGLES[0])
    sel = INDEX.select(q)
    assert sel.plan.name == "p40_r-40" and sel.distance_rad < 1e-6


# -- start poses ------------------------------------------------------------------------------
UP, DOWN = (math.radians(110.0), 0.0), (math.radians(-80.0), 0.0)
STARTS = make_library([
    make_plan("nose_up_zero", ypr=(0.0, -0.7, 0.0), n=2),
    make_plan("nose_up_from_up", ypr=(0.0, -0.8, 0.0), n=2, start=UP),
    make_plan("nose_down_from_down", ypr=(0.0, 0.8, 0.0), n=2, start=DOWN),
])
STARTS_INDEX = PlanIndex.from_library(STARTS)


def test_index_reads_each_plans_start_pose_from_its_first_state():
    np.testing.assert_allclose(STARTS_INDEX.starts, [(0.0, 0.0), UP, DOWN], atol=1e-12)


def test_selection_by_attitude_alone_names_the_plans_start_pose():
    sel = STARTS_INDEX.select(so3.quat_from_ypr(0.3, -0.8, 0.0))
    assert sel.plan.name == "nose_up_from_up" and sel.start == pytest.approx(UP)


def test_release_selects_only_among_plans_starting_from_the_held_pose():
    q = so3.quat_from_ypr(0.0, -0.8, 0.0)
    # held at zero: the nearer plan starts elsewhere, so the zero-pose plan is flown
    assert STARTS_INDEX.select(q, start=(0.0, 0.0)).plan.name == "nose_up_zero"
    held = (UP[0] + 0.5 * START_MATCH_RAD, 0.0)
    assert STARTS_INDEX.select(q, start=held).plan.name == "nose_up_from_up"
    # a nose-down release while held nose-up: the only plan from that pose, far or not
    assert STARTS_INDEX.select(so3.quat_from_ypr(0.0, 0.8, 0.0), start=UP).plan.name == "nose_up_from_up"


def test_release_from_a_pose_no_plan_starts_from_is_refused_by_name():
    with pytest.raises(ValueError, match="no plan starts from the tail pose pitch 45.0 deg, yaw 0.0 deg"):
        STARTS_INDEX.select(so3.quat_from_ypr(0.0, 0.0, 0.0), start=(math.radians(45.0), 0.0))


def test_heading_wrap_never_returns_pi():
    from onboard.plans.index import _wrap

    # -pi - 1e-17 + pi is a tiny negative number, whose float % 2 pi rounds to 2 pi itself
    for angle in (-math.pi - 1e-17, -math.pi, math.pi, 3 * math.pi, -1e-300 - math.pi):
        w = _wrap(angle)
        assert -math.pi <= w < math.pi, (angle, w)
