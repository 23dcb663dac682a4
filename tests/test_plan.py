"""`tailright plan`: one solved plan, its .tlib round trip, flight plans, 3-DoF vs 2-DoF + retraction."""
from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from host_tools import plan as PL
from host_tools import problem as P
from onboard.common import so3
from onboard.config import load_robot
from onboard.plans.index import select_plan
from onboard.plans.tlib import load_library

SIM_A = P.REFERENCE_CASES["sim-a"]


@pytest.fixture(scope="module")
def robot():
    return load_robot("a1_tail")


@pytest.fixture(scope="module")
def models(robot):
    return PL.Models(robot)


def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="tailright")
    PL.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_reference_plan_cli_writes_a_valid_one_plan_library(tmp_path, capsys, robot):
    out = tmp_path / "sim-a.tlib"
    rc = _cli(["plan", "--robot", "a1_tail", "--init-ypr", "15,25,35", "--reference", "--json", "-o", str(out)])
    report = json.loads(capsys.readouterr().out)
    assert rc == 0
    for key in ("final_attitude_error_deg", "cost", "max_violation", "iterations", "solve_time_s"):
        assert isinstance(report[key], float), key
    assert 2.6 <= report["final_attitude_error_deg"] <= 4.6  # the benchmark's 3.6 deg optimum
    assert report["max_violation"] <= 1e-4
    lib = load_library(out, robot)
    assert lib.robot_hash == robot.hash() and lib.tool_version.startswith("tailright")
    (plan,) = lib.plans
    assert plan.tail == "2dof" and plan.xs.shape == (201, 17) and plan.K.shape == (200, 2, 16)
    assert np.any(plan.K != 0.0)
    assert plan.figures["cost"] == pytest.approx(report["cost"])
    np.testing.assert_allclose(plan.init_quat, so3.quat_from_ypr(*np.radians(SIM_A)), atol=1e-12)
    assert select_plan(lib, plan.init_quat).distance_rad < 1e-9


def test_text_report_names_the_figures(capsys):
    rc = _cli(["plan", "--init-ypr", "0,30,30", "--reference", "--max-iter", "3"])
    text = capsys.readouterr().out
    assert rc == 1  # three iterations do not converge: said, and the exit code says it too
    for word in ("final attitude error", "cost", "max violation", "iterations", "wall time"):
        assert word in text


def test_bad_arguments_are_refused(capsys):
    with pytest.raises(SystemExit):
        _cli(["plan", "--init-ypr", "15,25"])
    assert "yaw,pitch,roll" in capsys.readouterr().err
    assert _cli(["plan", "--init-ypr", "1,2,3", "--reference", "--tail", "3dof"]) == 2
    assert _cli(["plan", "--init-ypr", "1,2,3", "--robot", "no_such_robot"]) == 2
    assert _cli(["plan", "--init-ypr", "1,2,3", "--height", "0.22"]) == 2      # a1_tail's feet: 0.236 m
    assert "below the landing clearance" in capsys.readouterr().err


def test_plan_round_trips_exactly(tmp_path, robot, models):
    out = PL.solve_plan(robot, SIM_A, 1.85, "2dof", True, models=models, N=60)
    path = tmp_path / "p.tlib"
    from onboard.plans.tlib import write_library

    write_library(path, PL.one_plan_library(robot, [out.plan]), robot=robot)
    assert load_library(path, robot).plans[0] == out.plan


def test_flight_plan_2dof_is_level_and_still_at_touchdown_with_its_retraction_schedule(robot, models):
    out = PL.solve_plan(robot, SIM_A, 1.85, "2dof", models=models, robustness=True)
    plan, prob = out.plan, out.problem
    assert out.converged and out.figures["max_violation"] <= 1e-4
    assert plan.tail == "2dof" and plan.xs.shape == (plan.n_steps + 1, 17) and plan.K.shape == (plan.n_steps, 2, 16)
    assert out.figures["final_attitude_error_deg"] < 1.5
    assert out.figures["final_body_rate"] < 0.02
    assert np.linalg.norm(plan.xs[-1, 12:15]) < 0.02  # omega of the 2-DoF record, still
    assert plan.touchdown_time == pytest.approx(P.touchdown_time(robot, 1.85), abs=1e-3)
    # full length until retract_start, then down at the retract speed to the landing length
    retract_time = (robot.tail.length_range[1] - P.landing_length(robot)) / robot.tail.retract_speed
    assert plan.retract_start == pytest.approx(plan.touchdown_time - retract_time - 0.05, abs=0.003)
    before = plan.t <= plan.retract_start
    np.testing.assert_allclose(plan.length[before], robot.tail.length_range[1], atol=1e-5)
    assert plan.length[-1] == pytest.approx(P.landing_length(robot), abs=1e-4)
    rate = np.diff(plan.length) / np.diff(plan.t)
    assert rate.min() >= -robot.tail.retract_speed * (1 + 1e-3) and rate.max() <= 1e-3
    # the plan's states are those of the 3-DoF model with that length: the record drops it
    np.testing.assert_allclose(plan.xs[:, :9], out.result.xs[:, :9], atol=1e-12)
    np.testing.assert_allclose(plan.xs[:, 9:], out.result.xs[:, 10:18], atol=1e-12)
    # the tracking gains hold the plan against a 1.4x heavier tail far better than no feedback
    heavy = PL.TailModel(models.get("3dof").params.with_(tail_mass=1.4 * robot.tail.mass), "3dof")
    open_loop = PL.simulate_tracking(prob, out.result.xs, out.result.us, 0 * out.model_K, heavy)
    assert out.figures["tracking_error_1p4_tail_deg"] < 0.25 * prob.final_error_deg(open_loop)
    assert out.figures["tracking_error_1p4_tail_deg"] < 3.0


def test_3dof_plan_beats_2dof_plan_with_separate_retraction(robot, models):
    """The paper's A1 drop kept ~10 deg of error from retracting after the swing; the 3-DoF plan
    retracts as part of the plan and compensates."""
    cmp = PL.compare_retraction(robot, SIM_A, 1.85, models)
    assert cmp.error_3dof_deg < 1.5
    assert cmp.error_2dof_retract_deg > cmp.error_3dof_deg + 3.0
    assert cmp.error_2dof_plan_deg < 1.5  # the 2-DoF plan itself was fine on its own model
    assert cmp.error_2dof_scheduled_deg < 1.5  # knowing the schedule, 2-DoF compensates too


def test_3dof_plan_ends_at_landing_length_and_loads(tmp_path, robot, models):
    out = PL.solve_plan(robot, (0.0, 30.0, 30.0), 1.0, "3dof", models=models)
    plan = out.plan
    assert out.converged
    assert plan.length[-1] == pytest.approx(P.landing_length(robot), abs=2e-3)
    assert np.all(np.abs(plan.us[:, 2]) <= robot.tail.retract_speed * (1 + 1e-9))
    assert out.figures["final_attitude_error_deg"] < 3.0  # a 1 m drop: 2-DoF + retraction cannot do this
    from onboard.plans.tlib import write_library

    write_library(tmp_path / "p3.tlib", PL.one_plan_library(robot, [plan]), robot=robot)
    assert load_library(tmp_path / "p3.tlib", robot).plans[0].tail == "3dof"


# -- start poses ------------------------------------------------------------------------------
def test_start_poses_swing_the_tail_away_from_the_side_it_must_swing_to():
    up = [p for p, _ in PL.start_poses((0.0, -45.0, 10.0))]
    down = [p for p, _ in PL.start_poses((0.0, 45.0, 10.0))]
    assert up and min(up) > 0.0 and down and max(down) < 0.0
    assert {np.sign(p) for p, _ in PL.start_poses((0.0, 0.0, 60.0))} == {-1.0, 1.0}
    assert all(yaw == 0.0 for _, yaw in PL.start_poses((0.0, -45.0, 0.0)))   # no roll: no yaw
    # a mirrored roll mirrors the yaw
    assert [(p, -y) for p, y in PL.start_poses((0.0, -45.0, 30.0))] == list(PL.start_poses((0.0, -45.0, -30.0)))
    for ypr in ((0.0, -45.0, 60.0), (0.0, 45.0, -60.0), (0.0, 0.0, 60.0)):     # inside joint box and cone
        for pitch, yaw in PL.start_poses(ypr):
            assert np.deg2rad(-90.0) < pitch < np.deg2rad(120.0) and abs(yaw) < np.deg2rad(80.0)
            assert np.cos(pitch) * np.cos(yaw) > -0.5


def test_a_plan_within_reach_from_the_zero_pose_starts_there(robot, models):
    flown, zero = PL.solve_flight(robot, (0.0, 10.0, 10.0), 1.85, models=models)
    assert flown is zero and np.all(flown.plan.xs[0, 7:9] == 0.0)
    assert "zero_pose_final_error_deg" not in flown.plan.figures


def test_a_nose_up_drop_beyond_the_zero_pose_reach_starts_with_the_tail_up(robot, models):
    """1 m, pitch -45 deg: from the zero pose the plan ends ~22 deg from level (the pitch joint
    reaches its -90 deg limit); from a start pose at positive pitch it ends within 3 deg."""
    flown, zero = PL.solve_flight(robot, (0.0, -45.0, 0.0), 1.0, models=models)
    assert zero.figures["final_attitude_error_deg"] > 15.0
    assert flown is not zero and flown.converged
    assert flown.plan.xs[0, 7] > np.deg2rad(45.0) and flown.plan.xs[0, 8] == 0.0
    assert flown.figures["final_attitude_error_deg"] < 3.0
    assert flown.plan.figures["zero_pose_final_error_deg"] == zero.figures["final_attitude_error_deg"]
    # the flown plan starts at rest in that pose
    assert np.all(flown.plan.xs[0, 9:] == 0.0)
