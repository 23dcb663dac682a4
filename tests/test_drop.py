"""`tailright drop` end to end, and the pieces the drop adds around the daemon.

The CLI test is the whole job: plan, upload over the daemon's MAVLink link (MAVLink FTP,
select-library, validation on the robot), lockstep drop, MCAP log with ground truth that
`tailright review` reads. Determinism: the same seed gives a byte-identical log (the in-process
logger flushes on virtual time), another seed does not.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from tests.drop_fixtures import plan_cache  # noqa: F401 - the shared fixture
from host_tools.drop import (PAPER_SCENARIOS, DropSummary, Scenario, count_false_events, run_drop,
                              target_misses)

pytestmark = pytest.mark.timeout(180)


def _cli(argv: list[str]) -> argparse.Namespace:
    from host_tools import drop_cmd
    parser = argparse.ArgumentParser(prog="tailright")
    sub = parser.add_subparsers(dest="command", required=True)
    drop_cmd.add_parser(sub)
    return parser.parse_args(argv)


def test_tailright_drop_cli_uploads_over_the_link_lands_and_writes_a_reviewable_log(tmp_path, plan_cache, capsys):
    out = tmp_path / "a1-exp"
    args = _cli(["drop", "--robot", "a1_tail", "--init-ypr", "0,30,30", "--height", "1.0",
                 "--tail-mass-scale", "1.4", "--seed", "3", "--json", "-o", str(out),
                 "--plan-cache", str(plan_cache)])
    rc = args.func(args)
    report = json.loads(capsys.readouterr().out)
    assert rc == 0, report["targets_missed"]
    td = report["touchdown"]
    assert len(td["error_ypr_deg"]) == 3 and td["tilt_deg"] <= 5.0 and abs(td["error_ypr_deg"][0]) <= 5.0
    assert 0.0 <= td["detection_latency_ms"] <= 5.0
    assert report["stands_after_1s"] is True and report["false_events"] == 0
    assert "MAVLink FTP" in report["upload"] and "active" in report["upload"]
    assert [e["kind"] for e in report["events"]] == ["ARMED", "RELEASE", "RETRACT", "TOUCHDOWN", "DISARMED"]
    assert max(report["sim_truth"]["peak_joint_torque_nm"]) <= 9.0 * 1.01  # MIT-frame quantisation through the differential
    assert report["loops"]["control"]["cycles"] > 1000 and report["counters"]["tick_errors"] == 0
    log = Path(report["log"])
    assert log == out / "flight.mcap" and log.is_file()
    truth = json.loads((out / "sim_ground_truth.json").read_text())
    assert int(truth["first_contact_t_ns"]) > int(truth["release_t_ns"]) > 0

    from host_tools import review_figures
    from host_tools.review import review
    rev = review([log], tmp_path / "review")
    assert rev["errors"] == []
    for name in review_figures.FIGURES:
        assert (tmp_path / "review" / name).stat().st_size > 0
    s = rev["logs"][0]
    assert s["complete"] is True
    lat = s["touchdown_latency"]
    assert lat["available"] and "error" not in lat
    assert lat["first_contact_s"] == pytest.approx(int(truth["first_contact_t_ns"]) * 1e-9, abs=1e-4)
    assert lat["touchdown_latency_ms"] == pytest.approx(td["detection_latency_ms"], abs=0.1)
    # One definition of the peak torques and the landing length: the drop summary and review agree.
    assert report["torques"] == s["torques"] and report["length"] == s["length"]
    assert s["torques"]["pitch"]["peak_nm"] <= s["torques"]["pitch"]["limit_nm"]


def test_same_seed_gives_a_byte_identical_log_and_another_seed_does_not(tmp_path, plan_cache):
    sc = dataclasses.replace(PAPER_SCENARIOS["a1-exp"], seed=5)
    out = tmp_path / "run"
    first = run_drop(sc, out, plan_cache=plan_cache, upload="copy")
    a = first.log_path.read_bytes()
    again = run_drop(sc, out, plan_cache=plan_cache, upload="copy")
    assert again.log_path.read_bytes() == a
    assert again.traffic_digest == first.traffic_digest
    # The drop summary prints the torque and length lines review prints for the same log.
    from host_tools import review
    text = review.format_summary(review.review([first.log_path])["logs"][0]).splitlines()
    drop_text = [line.strip() for line in first.summary.format().splitlines()]
    for prefix in ("peak tail torques", "tail length:", "retraction:"):
        (line,) = [x for x in text if x.startswith(prefix)]
        assert line in drop_text, (prefix, drop_text)
    other = run_drop(dataclasses.replace(sc, seed=6), out, plan_cache=plan_cache, upload="copy")
    assert other.log_path.read_bytes() != a
    assert first.log_counters["flushes"] > 5        # small chunks on the virtual-time timer


def test_false_events_are_the_events_that_were_not_the_real_ones():
    s = DropSummary("x", "a1_tail", (0.0, 0.0, 0.0), 1.0, "3dof", 0, 1.0, 1.0)
    s.release_t, s.first_contact_t = 1.0, 1.5
    s.events = [(0.9, "RELEASE", ""), (1.02, "RELEASE", ""), (1.2, "TOUCHDOWN", ""), (1.503, "TOUCHDOWN", "")]
    s.release_detected_t, s.touchdown_detected_t = 0.9, 1.2
    assert count_false_events(s) == 4       # the first of each kind was early: nothing counts as real
    s.events = [(1.02, "RELEASE", ""), (1.503, "TOUCHDOWN", ""), (1.6, "TOUCHDOWN", "")]
    s.release_detected_t, s.touchdown_detected_t = 1.02, 1.503
    assert count_false_events(s) == 1


def test_target_misses_name_what_was_missed():
    s = DropSummary("x", "a1_tail", (0.0, 0.0, 0.0), 1.0, "3dof", 0, 1.0, 1.0, released=True)
    s.tilt_deg, s.error_ypr_deg, s.first_contact_t, s.touchdown_detected_t = 6.0, (7.0, 0.0, 0.0), 1.0, 1.008
    misses = " | ".join(target_misses(s))
    assert "tilt 6.00" in misses and "yaw error 7.00" in misses and "latency" in misses and "standing" in misses
    assert target_misses(DropSummary("x", "a1_tail", (0, 0, 0), 1.0, "3dof", 0, 1, 1, arm_refused="nope")) \
        == ["not released: nope"]


def test_the_rig_holds_the_robot_at_one_g_and_lets_it_fall():
    from onboard.config import load_onboard
    from sim_harness.drop_rig import HoldRig
    from sim_harness.emulators import LegServos
    from sim_harness.plant import Plant

    cfg = load_onboard()
    plant = Plant(cfg.robot, "a1", "3dof")
    q0 = Scenario(init_ypr_deg=(10.0, 30.0, -20.0)).release_quat()
    plant.reset(height=1.2, quat=q0, length=0.12)
    rig, legs = HoldRig(plant), LegServos()
    start = plant.truth().body_position.copy()
    for k in range(1500):
        if 100 <= k <= 470:                        # the tail extends at 1 m/s while held
            plant.set_length_drive(0.12 + (k - 100) * 1e-3, 1.0)
        rig.actuate(plant)
        legs.actuate(plant)
        plant.step()
    held = plant.truth()
    acc = np.asarray(plant.imu_reading().specific_force)
    assert np.linalg.norm(held.body_position - start) < 2e-3
    from onboard.common import so3
    assert math.degrees(so3.geodesic_angle(held.body_quat, q0)) < 0.2
    assert np.linalg.norm(acc) == pytest.approx(9.81, abs=0.3)
    rig.release(plant.time)
    for _ in range(50):
        rig.actuate(plant)
        plant.step()
    assert np.linalg.norm(plant.imu_reading().specific_force) < 0.5       # free fall: no specific force
    assert plant.truth().body_velocity[2] < -0.4


def test_lockstep_logger_writes_the_same_bytes_for_the_same_records(tmp_path):
    from onboard.records import builders
    from onboard.records import schema as logrec
    from onboard.records.logger import read_log
    from sim_harness.drop_rig import LockstepLogger

    def write(d: Path) -> bytes:
        clock = [0.0]
        log = LockstepLogger(d, lambda: clock[0])
        log.begin_session(0, "flight", {"config": {"robot": "a1_tail"}})
        for k in range(2000):
            clock[0] = k * 0.002
            log.write(logrec.HEALTH.id, builders.health_values(int(clock[0] * 1e9), 0.0, 0.0, (0.0, 0.0), 0.0,
                                                               False, (0.0, 0.0), 0, 0, 0))
            log.step()
        log.add_metadata("sim", {"release_t_ns": "1"})
        log.step()
        log.end_session(int(clock[0] * 1e9))
        log.close()
        (path,) = log.paths
        return path.read_bytes()

    a, b = write(tmp_path / "a"), write(tmp_path / "b")
    assert a == b
    contents = read_log(next((tmp_path / "a").glob("*.mcap")))
    assert contents.complete and len(contents.messages["/health"]) == 2000
    assert contents.metadata["sim"] == {"release_t_ns": "1"}
    assert LockstepLogger(tmp_path / "c", lambda: 10.0).alive(int(10.0e9)) is False   # never stepped
