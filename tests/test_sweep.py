"""`tailright sweep` on a small grid: a library built once, drops in worker processes with random
model errors, sensor noise and latency; a success table and the worst drops."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from host_tools.sweep import SweepSpec, format_report, run_sweep

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def library(tmp_path_factory) -> Path:
    from host_tools.library_build import build_library
    from host_tools.plan import one_plan_library
    from onboard.config import load_robot
    from onboard.plans.tlib import write_library

    robot = load_robot("a1_tail")
    results = build_library(robot, (1.0,), (0.0,), (-30.0, 30.0), tail="3dof", jobs=2).results
    plans = [r.plan for r in results if r.ok]
    assert len(plans) == 2
    path = tmp_path_factory.mktemp("lib") / "a1.tlib"
    write_library(path, one_plan_library(robot, plans, {"command": "test"}), robot=robot)
    return path


def test_draws_are_reproducible_and_inside_their_ranges():
    spec = SweepSpec(rolls=(-60.0, 60.0), pitches=(-45.0, 45.0), heights=(1.0, 1.85), seeds=3, seed=7)
    a, b = spec.scenarios(), spec.scenarios()
    assert a == b and len(a) == 2 * 2 * 2 * 3
    assert len({s.seed for s in a}) == len(a)
    for s in a:
        assert 0.7 <= s.tail_mass_scale <= 1.4 and 0.8 <= s.inertia_scale <= 1.2
        assert -180.0 <= s.init_ypr_deg[0] < 180.0 and s.sensor.latency_samples in (0, 1)
    assert SweepSpec(seed=8, seeds=3).scenarios() != SweepSpec(seed=7, seeds=3).scenarios()
    with pytest.raises(ValueError, match="seeds"):
        SweepSpec(seeds=0)


def test_small_sweep_runs_in_parallel_and_reports(tmp_path, library, capsys):
    from host_tools import drop_cmd

    parser = argparse.ArgumentParser(prog="tailright")
    drop_cmd.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["sweep", "--library", str(library), "--roll=-30,30", "--pitch", "0", "--height", "1.0",
                              "--seed", "2", "--jobs", "2", "--json", "-o", str(tmp_path / "sweep")])
    rc = args.func(args)
    report = json.loads(capsys.readouterr().out)
    assert report["drops"] == 2 and len(report["rows"]) == 2
    assert rc == (0 if report["success_rate"] >= 0.95 else 1)
    for row in report["rows"]:
        assert row["error"] == "", row
        assert row["tilt_deg"] is not None and row["stands_after_1s"] is not None
        assert Path(row["log"]).is_file()
        assert row["ok"] == (row["misses"] == [])
    assert set(report["table"]) == {"h 1 m, pitch +0"}
    assert set(report["table"]["h 1 m, pitch +0"]) == {"-30", "+30", "tail safe"}
    for row in report["rows"]:       # checked from the log: in range and out of the cone after touch-down
        assert row["tail_after_touchdown"].startswith("ok"), row
    assert report["table"]["h 1 m, pitch +0"]["tail safe"] == 1.0 == report["tail_safe_after_touchdown_rate"]
    assert report["false_touchdown_events"] == 0 and set(report["cue_within_5ms_rate"]) == {"accel", "force", "flex"}
    assert report["success_rate"] == sum(r["ok"] for r in report["rows"]) / 2
    for row in report["rows"]:       # the library's plans carry their own final error
        assert row["plan_error_deg"] is not None and row["reachable"] == (row["plan_error_deg"] <= 5.0)
    assert report["reachable_drops"] == sum(r["reachable"] for r in report["rows"])
    # the outputs to look at: every drop in the table, with its log; the figures and the page
    from host_tools.sweep_report import read_table

    lines = read_table(Path(report["table_file"]))
    assert [x["name"] for x in lines] == [r["name"] for r in report["rows"]]
    assert all(Path(x["log"]).is_file() for x in lines)
    assert report["statistics"]["drops"] == 2 and Path(report["page"]).is_file()
    assert (tmp_path / "sweep" / "success_map.png").is_file()


def test_report_text_has_the_table_and_the_worst_drops(tmp_path, library):
    spec = SweepSpec(rolls=(30.0,), pitches=(0.0,), heights=(1.0,), seeds=1, seed=3, tail="2dof")
    rep = run_sweep(spec, library, tmp_path, jobs=1, progress=None)
    assert rep.rows[0].summary["tail"] == "3dof"      # the flown plan's, not the planning default
    text = format_report(rep)
    assert "success" in text and "worst drops" in text and spec.scenarios()[0].name in text


def test_drops_beyond_the_plans_reach_are_reported_apart():
    from host_tools.sweep import SweepReport, SweepRow

    spec = SweepSpec(rolls=(0.0,), pitches=(0.0, -45.0), heights=(1.0,))
    a, b = spec.scenarios()
    summary = {"touchdown": {"tilt_deg": 1.0}}
    rows = [SweepRow(a, summary, [], plan_error_deg=0.4),
            SweepRow(b, {"touchdown": {"tilt_deg": 22.0}}, ["tilt 22.00 > 5 deg"], plan_error_deg=21.6)]
    rep = SweepReport(spec, rows)
    assert rep.success_rate == 0.5 and rep.reachable_success_rate == 1.0 and len(rep.reachable_rows) == 1
    assert rep.plan_reach() == {"h 1 m, pitch +0": 0.4, "h 1 m, pitch -45": 21.6}
    text = format_report(rep)
    assert "1 drops, success 100.0 %; beyond reach: 1 drops" in text and "plans end <= 21.6 deg" in text


def test_a_random_sweep_draws_its_points_inside_the_ranges_reproducibly():
    spec = SweepSpec(random_drops=40, seed=5, height_range=(1.0, 1.85), pitch_range=(-45.0, 45.0),
                     roll_range=(-60.0, 60.0))
    a = spec.scenarios()
    assert a == spec.scenarios() and len(a) == 40 and len({s.name for s in a}) == 40
    for s in a:
        assert 1.0 <= s.height <= 1.85 and -45.0 <= s.init_ypr_deg[1] <= 45.0 and -60.0 <= s.init_ypr_deg[2] <= 60.0
    heights = [s.height for s in a]
    assert len(set(heights)) > 30 and min(heights) < 1.3 and max(heights) > 1.55      # not the grid's
    assert SweepSpec(random_drops=40, seed=6).scenarios() != a
    with pytest.raises(ValueError, match="height_range"):
        SweepSpec(random_drops=1, height_range=(2.0, 1.0))


def test_sweep_cli_parses_random_ranges():
    from host_tools.drop_cmd import _span

    assert _span("1.2:1.6", "height", (1.0, 1.85)) == (1.2, 1.6)
    assert _span(None, "roll", (-60.0, 60.0)) == (-60.0, 60.0)
    assert _span("-30:30", "roll", (0.0, 0.0)) == (-30.0, 30.0)
