"""Log review on logs the real logger wrote: a generated drop, a crash-truncated copy, a fault.

The generated drop runs the real detectors, phase machine, tracker, loop statistics and record
fillers at 500 Hz and writes every channel through onboard.records.logger.LoggerCore into MCAP, as the
daemon does; only the body and the devices are synthetic (the body follows the plan with a
decaying error, the tail follows its reference, the worm drive retracts at a fixed speed).
"""
from __future__ import annotations

import json
import math
import queue
import re
import shutil
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from onboard.common import so3
from onboard.config import load_onboard
from onboard.control.tracker import PlanTracker
from onboard.core.safety import TailSafety
from onboard.core.detectors import ReleaseDetector, TouchdownDetector
from onboard.config.urdf import build_urdf
from onboard.records.clock import simulated_log_clock
from onboard.records.logger import LoggerCore, LoggerSettings, read_log
from onboard.records.metadata import limits_metadata
from onboard.records.schema import (
    COMMANDS,
    CONTROL,
    HEALTH,
    IMU,
    LOOP_STATS,
    PHASE,
    SESSION,
    SESSION_END,
    SESSION_START,
    TAIL_STATE,
    LogRing,
    fill_loop_stats,
    set_detail,
)
from onboard.app.loop_stats import LoopStats
from onboard.core.phases import Command, EventKind, FaultReason, Health, Inputs, Phase, PhaseConfig, State, TailMode, step
from onboard.drivers.transmission import Differential
from tests.plan_builders import control_record_values, release_tracker, make_plan

G = 9.81
DT = 0.002


@dataclass(frozen=True)
class DropSpec:
    """What the generated drop does; times in seconds on the daemon clock."""

    name: str = "drop-gen"
    tail: str = "2dof"
    seed: int = 0
    t_release: float = 0.5
    fall_time: float = 0.58          # release to first contact
    heading: float = 0.3             # release heading (rad) the plan is rotated by
    start_offset: float = 0.03       # rad, release attitude off the plan's start
    fault_after: float | None = None  # s after release: a DEVICE_ERROR fault
    duration: float = 3.5
    ground_truth: bool = True        # write the harness's "sim" metadata


def _vec(rng: np.random.Generator, scale: float) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v) * scale


class _Drop:
    """State of one generated drop (the parts a daemon tick keeps between ticks)."""

    def __init__(self, spec: DropSpec, log_dir: Path) -> None:
        self.spec = spec
        self.cfg = load_onboard()
        self.pcfg = PhaseConfig.from_onboard(self.cfg)
        self.diff = Differential.from_config(self.cfg.differential, self.cfg.tail_motors)
        self.safety = TailSafety.from_config(self.cfg.robot, self.cfg.tail_motors, self.diff)
        self.release = ReleaseDetector.from_config(self.cfg.detector, G)
        self.touchdown = TouchdownDetector.from_config(self.cfg.detector, G)
        self.plan = make_plan(tail=spec.tail)
        self.rng = np.random.default_rng(spec.seed)
        self.ring = LogRing.create(capacity=8192)
        self.meta: queue.SimpleQueue = queue.SimpleQueue()
        self.now = 0.0
        settings = LoggerSettings(log_dir, robot_description=build_urdf(self.cfg.robot))
        log_clock = simulated_log_clock()
        self.core = LoggerCore(self.ring, settings, self.meta, clock=lambda: self.now, log_clock=lambda: log_clock)
        self.recs = {spec_.id: spec_.new_record() for spec_ in (IMU, TAIL_STATE, COMMANDS, PHASE, CONTROL,
                                                                   LOOP_STATS, HEALTH, SESSION)}
        self.loops = LoopStats(DT)
        self.state = State()
        self.tracker: PlanTracker | None = None
        q_plan0 = so3.quat_mul(so3.quat_from_heading(spec.heading), self.plan.init_quat)
        self.q_body = so3.quat_mul(q_plan0, so3.quat_exp(_vec(self.rng, spec.start_offset)))
        self.err0 = so3.quat_log(so3.quat_mul(so3.quat_conj(q_plan0), self.q_body))
        self.length = self.pcfg.full_length
        self.tail_q = np.zeros(2)
        self.session = 0

    def put(self, spec, **values) -> None:
        rec = self.recs[spec.id]
        for k, v in values.items():
            rec[k] = v
        assert self.ring.put(spec.id, rec)

    def body(self, t: float) -> np.ndarray:
        """Attitude: held until release, then the plan's reference with a decaying error."""
        if self.tracker is None or self.state.phase not in (Phase.FLIGHT, Phase.RETRACT):
            return self.q_body
        s = t - self.state.t_release
        err = self.err0 * math.exp(-s / 0.08) + self.rng.normal(0.0, 0.002, 3)
        q_ref = self.tracker.reference_state(s)[3:7]
        return so3.quat_mul(q_ref, so3.quat_exp(err))

    def accel(self, t: float) -> np.ndarray:
        sp = self.spec
        contact = sp.t_release + sp.fall_time
        falling = sp.t_release <= t < contact
        acc = self.rng.normal(0.0, 0.02 * G, 3) + (0.0 if falling else np.array([0.0, 0.0, G]))
        if contact <= t < contact + 0.02:
            acc[2] += 6.0 * G
        return acc

    def tick(self, k: int) -> None:
        t = k * DT
        self.now = t
        t_ns = round(t * 1e9)
        self.q_body = self.body(t)
        acc = self.accel(t)
        gyro = self.rng.normal(0.0, 0.01, 3)
        self.put(IMU, t_ns=t_ns, sensor_timestamp=k, quat_xyzw=self.q_body, gyro_rad_s=gyro, acc_m_s2=acc)
        self.tail(t, t_ns)
        inp = self.inputs(k, t, acc)
        self.state, events, actions = step(self.state, Inputs(**inp), self.pcfg)
        for e in events:
            set_detail(self.recs[PHASE.id], e.detail)
            self.put(PHASE, t_ns=t_ns, phase=e.phase_to, event=e.kind, phase_from=e.phase_from,
                     fault=self.state.fault if e.kind == EventKind.FAULT else FaultReason.NONE)
            self.on_event(e.kind, t_ns)
        self.control(t, t_ns, actions.tail)
        self.loops.record(t, t + self.rng.exponential(4e-5) + (1.5e-3 if k % 700 == 3 else 0.0),
                          t + 3e-4 + (2.2e-3 if k == 1203 else 0.0))
        if k % 50 == 0:
            fill_loop_stats(self.recs[LOOP_STATS.id], t_ns, "control", self.loops.summary())
            assert self.ring.put(LOOP_STATS.id, self.recs[LOOP_STATS.id])
            self.put(HEALTH, t_ns=t_ns, imu_rate_hz=500.0, imu_age_s=0.001, motor_reply_age_s=(0.002, 0.002),
                     vesc_reply_age_s=0.02, bus_off=0, motor_temp_c=(41.0, 42.0), imu_parse_errors=k // 1000,
                     can_errors=2 if t > 1.0 else 0, log_dropped=0)
        self.core.step()

    def tail(self, t: float, t_ns: int) -> None:
        if self.state.phase == Phase.RETRACT:
            self.length = max(self.pcfg.landing_length, self.length - 1.8 * DT)
        rate = -1.8 if self.state.phase == Phase.RETRACT and self.length > self.pcfg.landing_length else 0.0
        if self.tracker is not None and self.state.phase in (Phase.FLIGHT, Phase.RETRACT):
            ref = self.tracker.reference_state(t - self.state.t_release)[7:9]
            self.tail_q = ref + self.rng.normal(0.0, 0.003, 2)
        self.put(TAIL_STATE, t_ns=t_ns, pitch_rad=self.tail_q[0], yaw_rad=self.tail_q[1], length_m=self.length,
                 pitch_rate_rad_s=0.0, yaw_rate_rad_s=0.0, length_rate_m_s=rate,
                 motor_torque_nm=(0.0, 0.0), motor_temp_c=(41.0, 42.0), vesc_current_a=2.0 if rate else 0.1)

    def inputs(self, k: int, t: float, acc: np.ndarray) -> dict:
        h = Health(imu_last_t=t, imu_rate_hz=500.0, motor_last_reply_t=(t, t), motor_temp_c=(40.0, 40.0),
                   vesc_last_reply_t=t, library_valid=True, logger_running=True, vesc_timeout_ok=True,
                   tail_pitch=0.0, tail_yaw=0.0, tail_length=self.length)
        inp = dict(t=t, health=h, command=Command.ARM if k == 10 else Command.NONE)
        if k == 5:
            self.session += 1
            self.meta.put((self.session, {"config": {"robot": "a1_tail", "robot_hash": self.cfg.robot.hash()},
                                          "limits": limits_metadata(self.cfg)}))
            self.put(SESSION, t_ns=round(t * 1e9), action=SESSION_START, session=self.session, name=self.spec.name)
        if self.state.phase == Phase.ARMED:
            ev = self.release.update(t, tuple(acc))
            if ev is not None:
                self.tracker = release_tracker(self.plan, tuple(self.q_body))
                self.touchdown.arm(ev.t_release)
                inp.update(free_fall=True, release_t=ev.t_release, plan=self.plan)
        elif self.state.phase in (Phase.FLIGHT, Phase.RETRACT):
            sp = self.spec
            if sp.fault_after is not None and t >= sp.t_release + sp.fault_after:
                inp.update(fault=FaultReason.DEVICE_ERROR, fault_detail="motor A error flag 0x04 (over-current)")
            inp.update(touchdown=self.touchdown.update(t, tuple(self.q_body), tuple(acc)) is not None,
                       attitude_error=self.tracker.target_error(tuple(self.q_body)))
        return inp

    def on_event(self, kind: EventKind, t_ns: int) -> None:
        if kind == EventKind.RELEASE:
            q0 = so3.quat_mul(so3.quat_from_heading(self.tracker.heading), self.plan.init_quat)
            self.meta.put((self.session, {"plan": {
                "name": self.plan.name, "tail": self.plan.tail,
                "distance_rad": repr(float(so3.geodesic_angle(q0, self.q_body))),
                "heading_rad": repr(self.tracker.heading),
                "touchdown_time_s": repr(self.plan.touchdown_time)}}))

    def control(self, t: float, t_ns: int, mode: TailMode) -> None:
        if mode == TailMode.TRACK:
            s = t - self.state.t_release
            out = self.tracker.update(s, tuple(self.q_body), (0.0, 0.0, 0.0), tuple(self.tail_q), (0.0, 0.0))
            cmd = self.safety.tracking(self.tail_q[0], self.tail_q[1], self.length, out.tau_pitch, out.tau_yaw,
                                       out.length_rate)
            assert self.ring.put_values(CONTROL.id, control_record_values(
                self.tracker, t_ns, s, out, cmd, self.tracker.target_error(tuple(self.q_body))))
            ff = (cmd.motor_a, cmd.motor_b)
        else:
            ff = (0.0, 0.0)
        self.put(COMMANDS, t_ns=t_ns, tail_mode=mode, length_mode=0, motor_p_rad=(0.0, 0.0), motor_v_rad_s=(0.0, 0.0),
                 motor_kp=(0.0, 0.0), motor_kd=(0.0, 0.0), motor_torque_ff_nm=ff, length_rate_cmd_m_s=0.0)

    def finish(self, t: float) -> None:
        sp = self.spec
        if sp.ground_truth:
            self.meta.put((self.session, {"sim": {
                "release_t_ns": str(round(sp.t_release * 1e9)),
                "first_contact_t_ns": str(round((sp.t_release + sp.fall_time) * 1e9)),
                "scenario": "generated drop", "seed": str(sp.seed)}}))
        self.core.step()
        self.put(SESSION, t_ns=round(t * 1e9), action=SESSION_END, session=self.session, name="")
        self.core.step()
        self.core.close()
        self.ring.close()


def _detection_delay_ms() -> float:
    """The generated spike starts at contact: the detector confirms it touchdown_samples - 1 samples later."""
    cfg = load_onboard()
    return 1000.0 * (cfg.detector.touchdown_samples - 1) / cfg.imu.stream_rate_hz


def generate_drop(log_dir: Path, spec: DropSpec = DropSpec()) -> Path:
    """Write a generated drop's MCAP log with the real logger; returns its path."""
    drop = _Drop(spec, log_dir)
    n = int(spec.duration / DT)
    for k in range(n):
        drop.tick(k)
    drop.finish(n * DT)
    return drop.core.paths[0]


# -- tests ------------------------------------------------------------------------------------

from host_tools import review  # noqa: E402  (after the generator, which must not need host_tools)


@pytest.fixture(scope="module")
def drop_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return generate_drop(tmp_path_factory.mktemp("drop"))


def test_generated_log_is_complete_with_every_channel(drop_log: Path) -> None:
    log = read_log(drop_log)
    assert log.complete, log.error
    assert set(log.metadata) == {"config", "limits", "clock", "plan", "sim"}
    for topic in ("/imu", "/tail_state", "/commands", "/control", "/phase", "/loop_stats", "/health", "/session"):
        assert log.messages[topic], topic


def _imu_at(log_path: Path, t_s: float) -> list[float]:
    """The logged IMU attitude at or before t_s, read straight from the log."""
    imu = [m for m in read_log(log_path).messages["/imu"] if m["t_ns"] <= round(t_s * 1e9)]
    return imu[-1]["quat_xyzw"]


def test_summary_of_a_generated_drop(drop_log: Path) -> None:
    s = review.summarise(review.load_flight(drop_log))
    assert set(s) == set(review.SUMMARY_KEYS)
    json.dumps(s, allow_nan=False)  # plain JSON types only
    assert s["complete"] and s["incomplete_reason"] is None
    tl = s["timeline"]
    assert [e["event"] for e in tl["events"]] == ["armed", "release", "retract", "touchdown", "disarmed"]
    # The detector fires release_samples (10) samples after the fall started and dates it back.
    assert tl["release_s"] == pytest.approx(0.5 + 9 * DT)
    assert tl["release_estimated_s"] == pytest.approx(0.5, abs=1e-6)
    assert tl["release_s"] < tl["retract_s"] < tl["touchdown_s"] < tl["disarmed_s"]
    assert tl["touchdown_after_release_s"] == pytest.approx(tl["touchdown_s"] - tl["release_s"], abs=1e-3)

    # Orientation at release: the logged attitude, converted independently of review.attitude.
    x, y, z, w = _imu_at(drop_log, tl["release_s"])
    roll = math.degrees(math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)))
    tilt = math.degrees(math.acos(1 - 2 * (x * x + y * y)))
    rel = s["orientation"]["release"]
    assert rel["ypr_deg"][2] == pytest.approx(roll, abs=0.01) and rel["tilt_deg"] == pytest.approx(tilt, abs=0.01)
    assert rel["tilt_deg"] > 20.0                       # released tilted
    assert s["orientation"]["touchdown"]["tilt_deg"] < 2.0  # landed level

    meta = read_log(drop_log).metadata["plan"]
    assert s["plan"]["name"] == "p0" and s["plan"]["source"] == "log metadata 'plan'"
    assert s["plan"]["distance_deg"] == pytest.approx(math.degrees(float(meta["distance_rad"])), abs=0.01)

    tr = s["tracking"]
    assert 0.0 < tr["rms_deg"] <= tr["max_deg"] < 3.0 and tr["samples"] == len(read_log(drop_log).messages["/control"])
    for axis in ("pitch", "yaw"):
        t = s["torques"][axis]
        assert 0.0 < t["peak_nm"] <= t["limit_nm"] and t["share"] == pytest.approx(t["peak_nm"] / t["limit_nm"], abs=1e-3)

    ln = s["length"]
    assert ln["at_release_m"] == pytest.approx(0.49) and ln["at_touchdown_m"] == pytest.approx(ln["landing_length_m"], abs=0.005)
    assert ln["retract_speed_mean_m_s"] == pytest.approx(1.8, rel=0.02) and ln["retract_speed_peak_m_s"] == pytest.approx(1.8)
    assert ln["landing_length_before_touchdown"] is True

    lat = s["touchdown_latency"]
    assert lat["available"] and lat["first_contact_s"] == pytest.approx(1.08)
    assert 0.0 <= lat["touchdown_latency_ms"] <= 10.0
    assert lat["release_detection_latency_ms"] == pytest.approx(18.0, abs=0.01)
    assert lat["release_estimate_error_ms"] == pytest.approx(0.0, abs=0.01)

    ctl = s["loops"]["control"]
    assert ctl["overruns"] == 1 and ctl["skipped"] == 0
    assert ctl["lateness_p50_ms"] < ctl["lateness_p99_ms"] <= ctl["lateness_max_ms"]
    assert 1.5 <= ctl["lateness_max_ms"] < 2.0  # the injected 1.5 ms late starts
    dev = s["devices"]
    assert dev["can_errors"] == 2 and dev["bus_off"] is False and dev["log_dropped"] == 0
    assert dev["imu_gap_max_ms"] == pytest.approx(2.0, abs=0.01)
    assert s["faults"] == []

    text = review.format_summary(s)
    for placeholder in ("(?)", " - ", "heading -", "mean -"):
        assert placeholder not in text, placeholder
    assert "INCOMPLETE" not in text and "plan p0" in text and f"latency {_detection_delay_ms():.1f} ms" in text


def _cli(*argv: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    import argparse

    parser = argparse.ArgumentParser()
    review.add_parser(parser.add_subparsers())
    args = parser.parse_args(["review", *argv])
    rc = args.func(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_cli_json_is_one_object_with_every_key(drop_log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = _cli(str(drop_log), "--json", capsys=capsys)
    assert rc == 0
    obj = json.loads(out)
    assert set(obj) == {"logs", "errors", "figures"} and obj["errors"] == [] and obj["figures"] == []
    (s,) = obj["logs"]
    assert set(s) == set(review.SUMMARY_KEYS)
    assert set(s["timeline"]) >= {"armed_s", "release_s", "retract_s", "touchdown_s", "disarmed_s", "events"}
    assert set(s["touchdown_latency"]) >= {"available", "touchdown_latency_ms", "first_contact_s"}


def _cut(src: Path, dst: Path, fraction: float) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[:int(len(data) * fraction)])
    return dst


def test_truncated_log_says_incomplete_and_summarises_what_is_there(drop_log: Path, tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    full = review.summarise(review.load_flight(drop_log))
    cut = _cut(drop_log, tmp_path / "cut.mcap", 0.6)
    s = review.summarise(review.load_flight(cut))
    assert not s["complete"] and "incomplete" in s["incomplete_reason"]
    # Release and the flight before the cut are there; counts are a prefix of the full log's.
    assert s["timeline"]["release_s"] == full["timeline"]["release_s"]
    assert 0 < s["message_counts"]["/imu"] < full["message_counts"]["/imu"]
    assert s["orientation"]["release"] == full["orientation"]["release"]
    rc, out, err = _cli(str(cut), capsys=capsys)
    assert rc == 1 and out == "" and "incomplete" in err and "--partial" in err and len(err.splitlines()) == 1
    rc, out, _ = _cli(str(cut), "--partial", capsys=capsys)
    assert rc == 0 and "LOG INCOMPLETE" in out and "reviewing what was flushed" in out


def test_log_cut_before_touchdown_has_no_touchdown(drop_log: Path, tmp_path: Path) -> None:
    full = read_log(drop_log)
    for fraction in np.linspace(0.05, 0.95, 10):
        s = review.summarise(review.load_flight(_cut(drop_log, tmp_path / "c.mcap", float(fraction))))
        assert not s["complete"]
        imu = s["message_counts"].get("/imu", 0)
        assert imu <= len(full.messages["/imu"])
        if s["timeline"]["touchdown_s"] is None:
            assert s["orientation"]["touchdown"] is None
            assert s["touchdown_latency"].get("touchdown_latency_ms") is None
        review.format_summary(s)  # never raises on a partial log


def test_corrupted_chunk_is_reported_and_the_rest_summarised(drop_log: Path, tmp_path: Path) -> None:
    data = bytearray(drop_log.read_bytes())
    # Walk the records (opcode u8, length u64) to the middle of the 4th chunk's compressed bytes.
    pos, chunks = 8, []
    while pos < len(data) - 8:
        op, n = data[pos], int.from_bytes(data[pos + 1:pos + 9], "little")
        if op == 0x06:
            chunks.append((pos + 9, n))
        pos += 9 + n
    start, n = chunks[3]
    data[start + n // 2:start + n // 2 + 16] = bytes(16)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    s = review.summarise(review.load_flight(bad))
    assert not s["complete"] and "damaged" in s["incomplete_reason"]
    assert s["timeline"]["armed_s"] == pytest.approx(0.02)
    assert s["message_counts"]["/imu"] < len(read_log(drop_log).messages["/imu"])


def test_not_an_mcap_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not a log\n" * 10)
    s = review.summarise(review.load_flight(junk))
    assert not s["complete"] and s["timeline"]["release_s"] is None
    rc, _, err = _cli(str(junk), str(tmp_path / "missing.mcap"), capsys=capsys)
    assert rc == 1 and "missing.mcap: cannot read the log" in err


def test_fault_in_flight_is_reported_with_its_reason(tmp_path: Path) -> None:
    path = generate_drop(tmp_path, DropSpec(name="fault", fault_after=0.2, ground_truth=False))
    s = review.summarise(review.load_flight(path))
    (fault,) = s["faults"]
    assert fault["reason"] == "device_error" and fault["phase_from"] == "flight"
    assert "over-current" in fault["detail"]
    assert s["timeline"]["touchdown_s"] is None
    assert s["touchdown_latency"] == {"available": False, "reason": s["touchdown_latency"]["reason"]}
    assert "no ground truth" in s["touchdown_latency"]["reason"]
    assert "FAULT at" in review.format_summary(s)


def test_ground_truth_from_a_file_beside_the_log(tmp_path: Path) -> None:
    path = generate_drop(tmp_path, DropSpec(name="side", ground_truth=False, duration=1.5))
    (tmp_path / review.GROUND_TRUTH_FILE).write_text(json.dumps({"first_contact_t_ns": 1_080_000_000,
                                                                 "release_t_ns": 500_000_000, "seed": 7}))
    flight = review.load_flight(path)
    assert flight.truth_attitude is None        # no true attitude in that file
    lat = review.summarise(flight)["touchdown_latency"]
    assert lat["available"] and lat["source"].endswith(review.GROUND_TRUTH_FILE)
    assert lat["touchdown_latency_ms"] == pytest.approx(_detection_delay_ms(), abs=0.01) and lat["other"] == {"seed": 7}
    truth = {"t_ns": [500_000_000, 505_000_000], "quat_xyzw": [[0.0, 0.0, 0.0, 1.0], [0.0, 0.1, 0.0, 0.995]]}
    (tmp_path / review.GROUND_TRUTH_FILE).write_text(json.dumps({"first_contact_t_ns": 1_080_000_000, "attitude": truth}))
    flight = review.load_flight(path)
    t, q = flight.truth_attitude
    assert t.tolist() == [0.5, 0.505] and q.shape == (2, 4)
    assert "attitude" not in review.summarise(flight)["touchdown_latency"]["other"]
    (tmp_path / review.GROUND_TRUTH_FILE).write_text(json.dumps({"first_contact_t_ns": "soon"}))
    lat = review.summarise(review.load_flight(path))["touchdown_latency"]
    assert "is not an integer ns time" in lat["error"]


def test_figures_and_html_for_overlaid_logs(drop_log: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    other = generate_drop(tmp_path / "b", DropSpec(name="other", seed=3, heading=-0.5, fall_time=0.62))
    cut = _cut(drop_log, tmp_path / "cut.mcap", 0.5)
    out_dir = tmp_path / "report"
    rc, out, _ = _cli(str(drop_log), str(other), str(cut), "-o", str(out_dir), "--json", "--partial",
                      capsys=capsys)
    assert rc == 0
    obj = json.loads(out)
    assert len(obj["logs"]) == 3
    from host_tools.review_figures import FIGURES

    names = [Path(p).name for p in obj["figures"]]
    assert names == [*FIGURES, "report.html"]
    assert {"euler.png", "body_rate.png", "tail_angles.png", "tail_length.png", "tail_torques.png"} <= set(FIGURES)
    for name in FIGURES:
        data = (out_dir / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
        i = data.index(b"pHYs")     # print resolution: >= 200 dpi (pixels per metre, unit 1)
        x_ppm, _, unit = struct.unpack(">IIB", data[i + 4:i + 13])
        assert unit == 1 and x_ppm * 0.0254 >= 199.9, name
    page = (out_dir / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(FIGURES)
    assert page.count("Log incomplete") == 1 and "cut.mcap" in page


# -- the Foxglove layout ----------------------------------------------------------------------

from host_tools import review_figures  # noqa: E402

LAYOUT_FILE = Path(__file__).resolve().parents[1] / "firmware_cfg" / "foxglove" / "tailright_layout.json"


def _leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def _script_outputs(layout: dict) -> dict[str, tuple[str, set[str]]]:
    """output topic -> (input topic, fields of its Out type), parsed from each script's source."""
    out = {}
    for node in layout["userNodes"].values():
        src = node["sourceCode"]
        topic = re.search(r'export const output = "([^"]+)"', src).group(1)
        inp = re.search(r'export const inputs = \["([^"]+)"', src).group(1)
        fields = set(re.findall(r"(\w+): number", re.search(r"type Out = \{(.*)\};", src).group(1)))
        out[topic] = (inp, fields)
    return out


def test_committed_layout_is_the_generated_one() -> None:
    expected = review_figures.foxglove_layout()
    assert json.loads(LAYOUT_FILE.read_text()) == expected, \
        "firmware_cfg/foxglove/tailright_layout.json is stale: python -m host_tools.review_figures"


def test_layout_panels_and_paths_resolve_to_log_fields() -> None:
    from onboard.records.schema import JSON_CHANNELS as CHANNELS, json_schema

    layout = json.loads(LAYOUT_FILE.read_text())
    assert sorted(_leaves(layout["layout"])) == sorted(layout["configById"])
    schemas = {c.topic: json_schema(c)["properties"] for c in CHANNELS}
    scripts = _script_outputs(layout)
    assert all(inp in schemas for inp, _ in scripts.values())
    assert all(t.startswith("/studio_script/") for t in scripts)
    seen = set()
    for panel_id, cfg in layout["configById"].items():
        paths = [p["value"] for p in cfg.get("paths", [])] + ([cfg["topicPath"]] if "topicPath" in cfg else [])
        for value in paths:
            topic, _, rest = value.partition(".")
            name = re.match(r"\w*", rest).group(0)
            seen.add(topic)
            if topic in scripts:
                assert name in scripts[topic][1], f"{panel_id}: {value} not in the script's output"
            else:
                assert topic in schemas, f"{panel_id}: {value}: no such log channel"
                assert not name or name in schemas[topic], f"{panel_id}: {value}: no such field"
    assert {"/studio_script/body_euler", "/studio_script/reference", "/studio_script/tail", "/phase"} <= seen
    # No robot number in the layout: the limits come from the log's /limits (metadata "limits").
    tail = load_onboard().robot.tail
    text = LAYOUT_FILE.read_text()
    for number in (tail.torque_limit[0], tail.landing_length, tail.retract_speed):
        assert not re.search(rf"(?<![\d.]){re.escape(repr(float(number)))}(?![\d])", text), number
    for node in layout["userNodes"].values():
        assert '"/limits"' in node["sourceCode"].splitlines()[1]


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not on PATH: the layout's scripts cannot run")
def test_layout_scripts_compute_what_review_computes(drop_log: Path, tmp_path: Path) -> None:
    """Run each user script (as JS) on logged messages; compare with review's own conversions."""
    import subprocess

    layout = review_figures.foxglove_layout()
    log = read_log(drop_log)
    (limits,) = log.messages["/limits"]
    assert limits["torque_limit_pitch_nm"] == float(log.metadata["limits"]["torque_limit_pitch_nm"])
    for key, node in layout["userNodes"].items():
        js = review_figures.user_script_as_js(node["sourceCode"])
        topic = re.search(r'const inputs = \["([^"]+)"', js).group(1)
        msgs = log.messages[topic][::40]
        runner = tmp_path / f"{key}.js"
        # As Foxglove feeds a script: the session's /limits (its first message) before the data.
        runner.write_text(js + f"const msgs = {json.dumps(msgs)};\n"
                          f"script({{ topic: inputs[1], message: {json.dumps(limits)} }});\n"
                          "console.log(JSON.stringify(msgs.map((message) => script({ topic: inputs[0], message }))));\n")
        got = json.loads(subprocess.run(["node", str(runner)], capture_output=True, text=True, check=True,
                                        timeout=30).stdout)
        for m, g in zip(msgs, got):
            q = m.get("quat_xyzw", m.get("q_ref_xyzw"))
            if q is not None:
                a = review.attitude(np.array(q))
                assert [g["yaw_deg"], g["pitch_deg"], g["roll_deg"]] == pytest.approx(a["ypr_deg"], abs=0.006)
                assert g["tilt_deg"] == pytest.approx(a["tilt_deg"], abs=0.006)
            if topic == "/control":
                assert g["attitude_error_deg"] == pytest.approx(math.degrees(m["attitude_error_rad"]))
                assert g["tau_yaw_nm"] == m["tau_out"][1]
                assert g["tau_pitch_limit_nm"] == limits["torque_limit_pitch_nm"] == load_onboard().robot.tail.torque_limit[0]
            if topic == "/tail_state":
                assert g["pitch_deg"] == pytest.approx(math.degrees(m["pitch_rad"])) and g["length_m"] == m["length_m"]
                assert g["landing_length_m"] == limits["landing_length_m"]
        assert len(got) == len(msgs) > 5


# -- robustness ---------------------------------------------------------------------------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 255)), max_size=4))
def test_any_cut_or_damage_is_reviewed_never_raised(drop_log: Path, tmp_path: Path, cut: float,
                                                     flips: list[tuple[float, int]]) -> None:
    full = drop_log.read_bytes()
    data = bytearray(full[:int(len(full) * cut)])
    for where, mask in flips:
        if data:
            data[min(int(where * len(data)), len(data) - 1)] ^= mask
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(data))
    s = review.summarise(review.load_flight(path))
    json.dumps(s, allow_nan=False)
    text = review.format_summary(s)
    if len(data) < len(full) - 8:  # cut before the footer and the closing magic: never complete
        assert not s["complete"]
    if not s["complete"]:
        assert "LOG INCOMPLETE" in text


def test_malformed_messages_cost_only_their_own_values() -> None:
    arr = review._numeric([[1.0, 2.0], [3.0], None, [4.0, "x"], [5.0, 6.0]])
    assert arr.shape == (5, 2)
    np.testing.assert_array_equal(arr[0], [1.0, 2.0])
    np.testing.assert_array_equal(arr[1], [3.0, np.nan])
    assert np.isnan(arr[2]).all() and np.isnan(arr[3, 1]) and arr[3, 0] == 4.0
    np.testing.assert_array_equal(arr[4], [5.0, 6.0])
