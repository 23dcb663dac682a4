"""`tailright model check`: the planner's model vs MuJoCo vs physics, at the printed tolerances."""
from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
import pytest

from host_tools import model_check as mc
from host_tools.model import TailModel, planar_effectiveness
from onboard.config import load_robot


@pytest.fixture(scope="module")
def robot():
    return load_robot("a1_tail")


@pytest.fixture(scope="module")
def report(robot):
    return mc.run_checks(robot)


def _figures(report, prefix):
    found = [f for f in report.figures if f.name.startswith(prefix)]
    assert found, f"no figure starts with {prefix!r}"
    return found


def _by_scheme(report, scheme):
    return next(f for f in _figures(report, "1.") if f.details["scheme"] == scheme)


def test_host_reference_rk4_matches_mujoco_tsrbd(report):
    fig = _by_scheme(report, "rk4")
    assert fig.passed and fig.value <= 1e-6
    assert set(fig.details["cases"]) == {"[15, 25, 35]", "[40, 40, 30]", "[0, 30, 30]", "[0, 0, -50]"}


def test_host_rk4_mujoco_scheme_matches_mujoco_tsrbd(report):
    fig = _by_scheme(report, "rk4_mujoco")
    assert fig.passed and fig.value <= 1e-6


def test_momentum_stays_zero_and_shrinks_with_the_step(report):
    figs = _figures(report, "2.")
    assert len(figs) == 6
    for fig in figs:
        assert fig.passed, fig.line()
    magnitudes = [f for f in figs if not f.lower_bound]
    assert all(f.value <= 1e-6 for f in magnitudes)
    ratios = {f.name: f.value for f in figs if f.lower_bound}
    assert all(r >= 12 for name, r in ratios.items() if "host" in name)
    assert all(r >= 6 for r in ratios.values())


def test_com_follows_the_parabola(report):
    figs = _figures(report, "3.")
    assert len(figs) == 2 and all(f.passed and f.value <= 1e-6 for f in figs)


def test_planar_effectiveness(report, robot):
    figs = _figures(report, "4.")
    assert len(figs) == 2 and all(f.passed and f.value <= 1e-9 for f in figs)
    assert all(f.details["max_swing_rad"] > 0.3 for f in figs)  # a real swing, not a trivial one


def test_planar_ratio_is_the_host_formula(robot):
    at_com = dataclasses.replace(robot, tail=dataclasses.replace(robot.tail, base_position=(0.0, 0.0, 0.0)))
    assert mc.planar_ratio(at_com) == pytest.approx(planar_effectiveness(at_com), rel=1e-12)


def test_crosscheck_detects_a_model_mismatch(robot):
    """The cross-check is sensitive: 1 % more tail mass on the MuJoCo side shows far above 1e-6."""
    heavier = dataclasses.replace(robot, tail=dataclasses.replace(robot.tail, mass=robot.tail.mass * 1.01))
    us = mc.reference_torques(200, mc.DT)
    host = TailModel.from_robot(robot, "2dof", "rk4")
    x0 = host.initial_state(mc.CASES_YPR_DEG[0], mc.HEIGHT)
    xh = host.rollout(x0, us, mc.DT)[-1]
    xm = mc._mujoco_rollout_tsrbd(heavier, x0, us, mc.DT)[-1]
    assert np.max(np.abs(xh[7:9] - xm[7:9])) > 1e-4


def test_reference_inputs_respect_the_torque_box():
    assert np.max(np.abs(mc.reference_torques(200, mc.DT))) < 9.0
    tau = mc.random_torque_fn()
    assert max(np.max(np.abs(tau(t))) for t in np.linspace(0, 0.6, 301)) < 9.0
    assert max(abs(mc.retraction_speed(t)) for t in np.linspace(0, 0.3, 301)) <= 2.0


def test_figure_pass_fail_logic():
    assert mc.CheckFigure("x", 1e-7, 1e-6).passed
    assert not mc.CheckFigure("x", 2e-6, 1e-6).passed
    assert not mc.CheckFigure("x", float("nan"), 1e-6).passed
    assert mc.CheckFigure("r", 16.0, 12.0, lower_bound=True).passed
    assert not mc.CheckFigure("r", 8.0, 12.0, lower_bound=True).passed
    line = mc.CheckFigure("x", 2e-6, 1e-6, unit="rad").line()
    assert line.startswith("FAIL") and "tolerance <= 1e-06 rad" in line


def test_text_report(report):
    text = report.text()
    assert text.count("PASS") + text.count("FAIL  ") >= len(report.figures)
    assert "mass budget" in text and "MuJoCo 4" in text


def test_robot_without_legs_is_refused():
    with pytest.raises(ValueError, match="no legs"):
        mc.run_checks(load_robot("test_platform"))


def test_cli_json_and_exit_code(capsys, report):
    parser = argparse.ArgumentParser(prog="tailright")
    mc.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["model", "check", "--json", "--robot", "a1_tail"])
    code = args.func(args)
    out = json.loads(capsys.readouterr().out)
    assert out["robot"] == "a1_tail" and len(out["figures"]) == len(report.figures)
    assert code == (0 if out["passed"] else 1)
    assert out["passed"] == all(f["passed"] for f in out["figures"])
    with pytest.raises(SystemExit):
        parser.parse_args(["model"])  # the action is required


@pytest.mark.parametrize("argv", [["model", "check", "--robot", "nosuch"],
                                  ["plan", "--robot", "nosuch", "--init-ypr", "0,0,0"],
                                  ["library", "--robot", "nosuch", "--roll", "0", "--pitch", "0", "-o", "x.tlib"]])
def test_an_unknown_robot_is_a_message_and_exit_2(argv, capsys):
    from host_tools.cli import main
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"tailright {argv[0]}") and "unknown robot (allowed: a1_tail, test_platform" in err
