"""tailrightd end to end against in-test responders: start-up, READY, arming and its refusal."""
from __future__ import annotations

import pytest

from onboard.core.phases import EventKind, Phase
from tests.daemon_rig import run, until, with_rig

pytestmark = pytest.mark.timeout(60)


def test_startup_ready_then_arm_refused_with_names(tmp_path):
    async def body(rig):
        d = rig.daemon
        assert rig.notify.times("READY=1"), rig.notify.poll()
        assert any(m.startswith("STATUS=IDLE") or "\nSTATUS=IDLE" in m for _, m in rig.notify.poll())
        assert d.state.phase == Phase.IDLE
        await until(lambda: d.counters.sample_ticks > 20)
        # The tail hangs damped at full length? No: it is retracted at power-up and nobody
        # runs a logger, so arming must be refused, by name.
        failing = d.arm()
        assert "tail_at_full_length" in failing and "logger_running" in failing
        assert "motors_answering" not in failing and "imu_fresh_at_rate" not in failing
        await until(lambda: any(e.kind == EventKind.ARM_REFUSED for e in d.events))
        refusal = [e for e in d.events if e.kind == EventKind.ARM_REFUSED][-1]
        assert "tail_at_full_length" in refusal.detail and "logger_running" in refusal.detail
        assert d.state.phase == Phase.IDLE
        return d

    d = run(with_rig(tmp_path, body))
    assert d.counters.tick_errors == 0


def test_prepare_arm_release_touchdown_stance_idle_with_log(tmp_path):
    from onboard.records.logger import Logger, LoggerSettings, read_log

    logger = Logger(LoggerSettings(log_dir=tmp_path / "logs"))
    logger.start()

    async def body(rig):
        d = rig.daemon
        await until(lambda: d.status().failing_checks == ("tail_at_start_pose", "tail_at_full_length")
                    or d.status().failing_checks == ("tail_at_full_length",), 10.0,
                    what=lambda: d.status().failing_checks)
        await rig.prepared()
        assert d.arm() == ()
        await until(lambda: d.state.phase == Phase.ARMED)
        rig.imu.quat_wxyz = (0.9, 0.3, 0.3, 0.0)     # tilted at release
        await until(lambda: abs(d.estimator.estimate.quat[0] - 0.3 / abs(complex(0.9, 0.3 * 2 ** 0.5))) < 0.05)
        d.release()
        await until(lambda: d.state.phase == Phase.FLIGHT)
        assert d.state.plan_name == "tilted"
        await until(lambda: rig.motors[0].received and d.counters.sample_ticks > 0)
        n_torque = len(rig.motors[0].received)
        await until(lambda: len(rig.motors[0].received) > n_torque + 5)
        # Tracking: pure torque commands (kp = kd = 0) go to the motors.
        cmd = rig.motors[0].received[-1]
        word = int.from_bytes(cmd, "big")
        assert (word >> 24) & 0xFFF == 0 and (word >> 12) & 0xFFF == 0   # kp and kd codes 0
        rig.imu.quat_wxyz = (1.0, 0.0, 0.0, 0.0)
        rig.imu.acc_g = (0.0, 0.0, 4.0)                          # touch-down spike
        await until(lambda: d.state.phase == Phase.STANCE, 3.0, what=lambda: d.state)
        rig.imu.acc_g = (0.0, 0.0, 1.0)
        await until(lambda: d.state.phase == Phase.IDLE, 3.0)
        return [e.kind for e in d.events]

    try:
        kinds = run(with_rig(tmp_path, body, log_sink=logger))
    finally:
        logger.stop()
    assert kinds[-4:] == [EventKind.ARMED, EventKind.RELEASE, EventKind.TOUCHDOWN, EventKind.DISARMED] or \
        kinds[-5:] == [EventKind.ARMED, EventKind.RELEASE, EventKind.RETRACT, EventKind.TOUCHDOWN,
                       EventKind.DISARMED], kinds
    logs = sorted((tmp_path / "logs").glob("*.mcap"))
    assert len(logs) == 1
    contents = read_log(logs[0])
    assert contents.complete, contents.error
    phases = [m["event"] for m in contents.messages["/phase"]]
    assert phases[:2] == ["armed", "release"] and "touchdown" in phases
    assert len(contents.messages["/imu"]) > 10 and len(contents.messages["/control"]) > 5
    assert contents.messages["/commands"][-1]["tail_mode"] == "damp"


def test_stop_while_driving_releases_the_vesc_and_exits_motor_mode(tmp_path):
    from onboard.drivers.vesc.can_frames import CanPacket
    from onboard.drivers.ak60.codec import EXIT_MOTOR_MODE

    async def body(rig):
        assert rig.daemon.prepare() == ""   # the VESC drives the tail out
        await until(lambda: any(c == CanPacket.SET_RPM and v != 0 for c, v in rig.vesc_sim.setpoints))
        await rig.stop()
        return rig

    rig = run(with_rig(tmp_path, body))
    assert rig.vesc_sim.setpoints[-1] == (CanPacket.SET_CURRENT, 0)
    for m in rig.motors:
        assert m.received[-1] == EXIT_MOTOR_MODE


@pytest.mark.parametrize("app_timeout_ms, why", [(0, "is 0 (off)"), (5000, "longer than vesc.command_timeout_s"),
                                                 (None, "did not answer COMM_GET_APPCONF")])
def test_vesc_command_timeout_is_read_at_start_and_a_bad_one_refuses_arming_by_name(
        tmp_path, caplog, app_timeout_ms, why):
    """What stops the length drive when the Pi stops is the VESC's own App Settings timeout: the
    daemon reads it (no writes) and refuses to arm, by name, if it is off, too long or unknown."""
    import logging
    caplog.set_level(logging.INFO, logger="tailrightd")

    async def body(rig):
        d = rig.daemon
        assert d.prepare() == ""
        await until(lambda: d.status().failing_checks == ("logger_running", "vesc_timeout_set")
                    or d.status().failing_checks == ("vesc_timeout_set", "logger_running"),
                    what=lambda: d.status().failing_checks)
        return d.arm(), d.status().failing_checks

    failing, status_failing = run(with_rig(tmp_path, body, vesc_app_timeout_ms=app_timeout_ms))
    assert "vesc_timeout_set" in failing and "vesc_timeout_set" in status_failing
    lines = [r.getMessage() for r in caplog.records if "vesc_timeout_set" in r.getMessage()]
    assert lines and why in lines[0] and "VESC Tool" in lines[0]
