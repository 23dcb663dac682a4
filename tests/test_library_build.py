"""`tailright library`: grid parsing, wavefront warm starts, failures left out, a valid library."""
from __future__ import annotations

import argparse
import io
import json
import numpy as np
import pytest

from host_tools import library_build as LB
from onboard.config import load_robot
from onboard.plans.index import select_plan
from onboard.plans.tlib import load_library
from onboard.common import so3


def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="tailright")
    LB.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_parse_axis_ranges_and_lists():
    assert LB.parse_axis("-60:60:10", "roll") == tuple(float(v) for v in range(-60, 61, 10))
    pitch = LB.parse_axis("-45:45:7.5", "pitch")
    assert len(pitch) == 13 and pitch[0] == -45.0 and pitch[-1] == 45.0
    assert LB.parse_axis("1.0,1.85", "height") == (1.0, 1.85)
    for bad in ("1:0:1", "0:1:0", "a,b", "1,1", "nan", ""):
        with pytest.raises(argparse.ArgumentTypeError, match="--roll"):
            LB.parse_axis(bad, "roll")


def test_negative_ranges_parse_as_values():
    from host_tools.cli import build_parser, join_negative_values
    parser = build_parser()

    def parse(argv: list[str]) -> argparse.Namespace:
        return parser.parse_args(join_negative_values(parser, argv))

    args = parse(["library", "--roll", "-60:60:10", "--pitch", "-45:45:7.5", "--height", "1.0,1.85", "-o", "x.tlib"])
    assert len(args.roll) == 13 and args.pitch[0] == -45.0 and args.height == (1.0, 1.85)
    args = parse(["library", "--roll", "-10,-5", "--pitch", "-3", "-o", "x.tlib"])
    assert args.roll == (-10.0, -5.0) and args.pitch == (-3.0,)


def test_seeds_and_the_fixed_warm_start_tree():
    pts = LB.grid((1.0, 1.85), (-10.0, 0.0, 10.0, 20.0), (-20.0, 0.0, 20.0))
    by = {(p.height, p.pitch, p.roll): p for p in pts}
    assert [(s.height, s.pitch, s.roll) for s in LB.seeds(pts)] == [(1.0, 0.0, 0.0), (1.85, 0.0, 0.0)]
    parent = LB.parents(pts)
    src = {(p.height, p.pitch, p.roll): (None if parent[p.index] is None else
                                         (parent[p.index].pitch, parent[p.index].roll)) for p in pts}
    assert src[(1.0, 0.0, 0.0)] is None and src[(1.85, 0.0, 0.0)] is None
    assert src[(1.0, 10.0, 0.0)] == (0.0, 0.0) and src[(1.0, -10.0, 20.0)] == (0.0, 0.0)   # wave 1
    assert src[(1.0, 20.0, 0.0)] == (10.0, 0.0)        # straight on, one step nearer the seed
    assert src[(1.0, 20.0, 20.0)] == (10.0, 20.0)      # edge neighbour: pitch is the far axis
    assert all(parent[p.index] is None or parent[p.index].height == p.height for p in pts)
    assert all(LB.wave(parent[p.index], parent) == LB.wave(p, parent) - 1 for p in pts if parent[p.index])
    assert max(LB.wave(p, parent) for p in pts) == 2 and LB.wave(by[(1.85, 20.0, -20.0)], parent) == 2
    assert len({p.name for p in pts}) == len(pts)


def test_keys_chain_through_the_warm_start_source_and_nothing_else():
    robot = load_robot("a1_tail")
    opts = LB.ddp.SolverOptions()
    pts = LB.grid((1.0,), (0.0, 10.0, 20.0), (0.0,))
    jobs = LB._jobs(pts, robot, "3dof", opts, LB.parents(pts))
    k = {i[1]: j.key() for i, j in jobs.items()}
    assert len(set(k.values())) == 3 and jobs[(0, 2, 0)].warm_from == k[1] and jobs[(0, 1, 0)].warm_from == k[0]
    # the same point in a wider grid has the same source, so the same key (a rebuild reuses it)
    wide = LB._jobs(LB.grid((1.0, 1.85), (-10.0, 0.0, 10.0, 20.0), (0.0, 10.0)), robot, "3dof", opts,
                    LB.parents(LB.grid((1.0, 1.85), (-10.0, 0.0, 10.0, 20.0), (0.0, 10.0))))
    assert {j.key() for j in wide.values()} >= set(k.values())
    other = LB._jobs(pts, robot, "3dof", LB.ddp.SolverOptions(max_iter=99), LB.parents(pts))
    assert not {j.key() for j in other.values()} & set(k.values())


def test_progress_bar_shows_counts_and_eta():
    s = io.StringIO()
    bar = LB.Progress(4, s)
    bar.update(True)
    bar.update(False)
    bar.close()
    text = s.getvalue()
    assert "2/4 plans, 1 failed" in text and "ETA" in text and text.endswith("\n")


def test_library_command_writes_a_valid_library(tmp_path, capsys):
    out = tmp_path / "tiny.tlib"
    rc = _cli(["library", "--robot", "a1_tail", "--roll", "0,15", "--pitch", "0,10", "--height", "0.8",
               "--jobs", "2", "--plan-cache", str(tmp_path / "cache"), "-o", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "4/4 plans converged" in cap.out and "4 solved, 0 reused" in cap.out and "ETA" in cap.err
    robot = load_robot("a1_tail")
    lib = load_library(out, robot)
    assert len(lib.plans) == 4 and lib.robot_hash == robot.hash()
    assert lib.meta["grid"]["roll_deg"] == [0.0, 15.0] and lib.meta["left_out"] == []
    assert all(p.figures["converged"] == 1.0 and p.figures["max_violation"] <= 1e-4 for p in lib.plans)
    q = so3.quat_from_ypr(np.radians(70.0), np.radians(10.0), np.radians(15.0))  # any heading
    chosen = select_plan(lib, q, 0.8)
    assert chosen.plan.name == "h0.8_p+10_r+15" and chosen.distance_rad < 1e-6


def test_failing_points_are_reported_and_left_out(tmp_path, capsys):
    out = tmp_path / "mixed.tlib"
    # 0.2 m is below the landing clearance (~0.27 m): those two points cannot be planned
    rc = _cli(["library", "--roll", "0,10", "--pitch", "0", "--height", "0.6,0.2", "--tail", "2dof", "--jobs", "2",
               "--plan-cache", str(tmp_path / "cache"), "-o", str(out)])
    cap = capsys.readouterr()
    assert rc == 1
    left = [line for line in cap.err.splitlines() if line.startswith("left out")]
    assert len(left) == 2 and all("h0.2_" in line and "landing clearance" in line for line in left)
    assert "2/4 plans converged" in cap.out
    lib = load_library(out, load_robot("a1_tail"))
    assert sorted(p.name for p in lib.plans) == ["h0.6_p+0_r+0", "h0.6_p+0_r+10"]
    assert len(lib.meta["left_out"]) == 2
    json.dumps(lib.meta)  # plain JSON


def test_an_impossible_iteration_cap_leaves_everything_out(tmp_path, capsys):
    out = tmp_path / "none.tlib"
    rc = _cli(["library", "--roll", "0,30", "--pitch", "20", "--height", "0.6", "--tail", "2dof", "--jobs", "2",
               "--max-iter", "1", "--no-plan-cache", "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and not out.exists()
    assert err.count("max_iter=1") == 2 and "nothing written" in err
