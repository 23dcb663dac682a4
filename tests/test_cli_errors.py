"""Every bad argument or failed step of `tailright` and `tailrightd` ends in one line on stderr that
names what was wrong and what is allowed, exit status 2 for a bad argument and 1 for a failure;
never a traceback, a hang, or exit 0 with an empty answer."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from host_tools import cli

pytestmark = pytest.mark.timeout(300)
REPO = Path(__file__).resolve().parents[1]


def _tailright(*argv: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        rc = cli.main(list(argv))
    except SystemExit as exc:      # argparse
        rc = int(exc.code or 0)
    out = capsys.readouterr()
    return rc, out.out, out.err


def _one_line(err: str, *needles: str) -> None:
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err


@pytest.mark.parametrize("argv, needles", [
    (("plan", "--init-ypr", "15,25,35", "--max-iter", "-5"), ("max-iter '-5'", "1..10000")),
    (("plan", "--init-ypr", "15,25,35", "--max-iter", "0"), ("max-iter '0'", "1..10000")),
    (("plan", "--init-ypr", "15,25,35", "--height", "1e9"), ("height '1e9'", "0.2..10 m")),
    (("plan", "--init-ypr", "15,25,35", "--height", "nan"), ("height 'nan'",)),
    (("plan", "--init-ypr", "15,25,35", "-o", "/nonexistent/dir/x.tlib"), ("/nonexistent/dir", "does not exist")),
    (("plan", "--init-ypr", "1,2"), ("--init-ypr '1,2'", "yaw,pitch,roll")),
    (("library", "--roll=0", "--pitch=0", "--height", "0.1,1e9", "-o", "x.tlib"), ("--height", "0.2..10 m")),
    (("library", "--roll=0", "--pitch=0", "--max-iter", "-1", "-o", "x.tlib"), ("max-iter",)),
    (("library", "--roll=0", "--pitch=0", "--jobs", "0", "-o", "x.tlib"), ("jobs '0'", "1..256")),
    (("drop", "--height", "1e9"), ("height '1e9'",)),
    (("upload", str(REPO / "README.md"), "--to", "garbage"), ("garbage", "cannot resolve")),
    (("upload", str(REPO / "README.md"), "--to", "tcp:127.0.0.1:1"), ("tcp:127.0.0.1:1", "allowed")),
])
def test_bad_arguments_exit_2_with_one_line_before_any_work(argv, needles, capsys) -> None:
    rc, out, err = _tailright(*argv, capsys=capsys)
    assert rc == 2 and out == ""
    _one_line(err, *needles)


def test_leading_minus_in_comma_lists_and_ranges_is_a_value() -> None:
    parser = cli.build_parser()
    args = parser.parse_args(cli.join_negative_values(parser, ["plan", "--init-ypr", "-25,-35,55"]))
    assert args.init_ypr == (-25.0, -35.0, 55.0)
    args = parser.parse_args(cli.join_negative_values(parser, ["library", "--roll", "-60:60:30", "--pitch", "-45",
                                                               "-o", "x.tlib"]))
    assert args.roll == (-60.0, -30.0, 0.0, 30.0, 60.0) and args.pitch == (-45.0,)
    args = parser.parse_args(cli.join_negative_values(parser, ["drop", "--init-ypr", "-5,-30,-30", "--json"]))
    assert args.init_ypr == (-5.0, -30.0, -30.0) and args.json
    args = parser.parse_args(cli.join_negative_values(parser, ["sweep", "--library", "a.tlib", "--roll", "-60:60:60"]))
    assert args.roll == "-60:60:60"


@pytest.mark.parametrize("content", [b"", os.urandom(4096), b"TLIB" + bytes(200)], ids=["empty", "random", "tlib"])
def test_review_of_a_file_that_is_not_a_log_exits_1(tmp_path: Path, content: bytes, capsys) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(content)
    for extra in ((), ("--partial",)):
        rc, out, err = _tailright("review", str(path), *extra, capsys=capsys)
        assert rc == 1 and out == ""
        _one_line(err, "x.mcap", "not an MCAP log")


def test_review_of_a_foreign_mcap_and_of_a_cut_log(tmp_path: Path, capsys) -> None:
    from mcap.writer import Writer
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone-else")
        w.finish()
    rc, out, err = _tailright("review", str(foreign), capsys=capsys)
    assert rc == 1 and out == ""
    _one_line(err, "someone-else", "not a tailright log")
    from tests.test_review import DropSpec, generate_drop
    log = generate_drop(tmp_path, DropSpec(name="ok", ground_truth=False, duration=1.0))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log.read_bytes()[:100])
    rc, out, err = _tailright("review", str(cut), capsys=capsys)
    assert rc == 1 and out == ""
    _one_line(err, "incomplete", "--partial")
    existing = tmp_path / "existing.txt"
    existing.write_text("x")
    rc, out, err = _tailright("review", str(log), "-o", str(existing), capsys=capsys)
    assert rc == 2
    _one_line(err, "existing.txt", "not a directory")


def test_upload_to_a_robot_that_does_not_answer_fails_with_one_line(tmp_path: Path, capsys) -> None:
    from tests.mavlink_harness import library_bytes
    lib = tmp_path / "a.tlib"
    lib.write_bytes(library_bytes(1, 10))
    rc, out, err = _tailright("upload", str(lib), "--to", "udpout:127.0.0.1:9", "--timeout", "3",
                              "--connect-timeout", "1", capsys=capsys)
    assert rc == 1
    _one_line(err, "127.0.0.1")


def test_plan_reference_on_all_four_cases_writes_a_library(tmp_path: Path, capsys) -> None:
    """`tailright plan --reference --json -o` on the paper's four cases: the written gains fit the
    .tlib bound (the tracking LQR's); the DDP's own, larger near the end, are reported."""
    from onboard.config import load_robot
    from onboard.plans.tlib import load_library
    cases = {"sim-a": ("a1_tail", "15,25,35", "1.85"), "sim-b": ("a1_tail", "40,40,30", "1.85"),
             "a1-exp": ("a1_tail", "0,30,30", "1.0"), "roll-50": ("test_platform", "0,0,-50", "1.85")}
    ddp_gains = {}
    for case, (robot, ypr, height) in cases.items():
        out_path = tmp_path / f"{case}.tlib"
        rc, out, err = _tailright("plan", "--robot", robot, "--init-ypr", ypr, "--height", height, "--reference",
                                  "--json", "-o", str(out_path), capsys=capsys)
        assert rc == 0 and "Traceback" not in err, (case, err)
        report = json.loads(out)
        assert report["converged"] and report["gains"] == "tracking" and report["output"] == str(out_path)
        assert len(load_library(out_path, load_robot(robot)).plans) == 1
        ddp_gains[case] = report["ddp_gain_max_abs"]
    assert ddp_gains["sim-b"] > 1e4          # why the DDP's own gains are not what the file carries
    rc, out, err = _tailright("plan", "--init-ypr", "40,40,30", "--reference", "--gains", "ddp", "--json",
                              "-o", str(tmp_path / "ddp.tlib"), capsys=capsys)
    assert rc == 1 and not (tmp_path / "ddp.tlib").exists()
    _one_line(err, "not written", "gain bound")


def _tailrightd(*argv: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "onboard", *argv], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=REPO)


def test_tailrightd_check_on_a_fifo_does_not_hang_and_rt_priority_is_range_checked(tmp_path: Path) -> None:
    fifo = tmp_path / "onboard.yaml"
    os.mkfifo(fifo)
    done = _tailrightd("--check", "--config", str(fifo))
    assert done.returncode == 78 and "a FIFO, not a regular file" in done.stderr, done.stderr
    done = _tailrightd("--check", "--rt-priority", "500")
    assert done.returncode == 2 and "--rt-priority '500'" in done.stderr and "1..99" in done.stderr
    assert "Traceback" not in done.stderr
