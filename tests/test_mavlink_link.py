"""The link over real UDP: telemetry from ticks, commands and their ACKs, hostile datagrams."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from onboard.link.commands import RELEASE, SELECT_LIBRARY, join_crc, split_crc
from onboard.link.mavlink import LinkStatus, MavlinkLink, parse_url
from tests.mavlink_harness import Daemon, RawGcs, library_bytes, make_cfg, run_link

ACK = "COMMAND_ACK"


def _command(gcs: RawGcs, command: int, *params: float, target=(1, 1)) -> Any:
    p = list(params) + [0.0] * (7 - len(params))
    return gcs.mav.command_long_encode(target[0], target[1], command, 0, *p)


def _ack_for(command: int):
    """The final COMMAND_ACK for `command` (IN_PROGRESS comes first for slow commands)."""
    return lambda m: m.get_type() == ACK and m.command == command and m.result != mavlink.MAV_RESULT_IN_PROGRESS


def _texts(msgs) -> list[str]:
    return [m.text for m in msgs if m.get_type() == "STATUSTEXT"]


def test_parse_url():
    assert parse_url("udpin:0.0.0.0:14555") == ("in", "0.0.0.0", 14555)
    assert parse_url("udp:127.0.0.1:0") == ("in", "127.0.0.1", 0)
    assert parse_url("udpout:10.0.0.2:14550") == ("out", "10.0.0.2", 14550)
    for bad in ("tcp:1.2.3.4:5", "udpout:host", "udpin::14550", "udp:h:99999"):
        with pytest.raises(ValueError, match="link.url"):
            parse_url(bad)


def test_telemetry_is_driven_by_ticks_and_encodes_our_conventions(tmp_path: Path):
    daemon = Daemon()
    half = math.sqrt(0.5)

    daemon.status = lambda: LinkStatus(phase="IDLE", quat=(half, 0.0, 0.0, half), omega=(0.1, 0.2, 0.3),
                                       tail=(0.25, -0.5, 0.4), prearm_failures=("tail_at_start_pose",),
                                       imu_ok=True, motors_ok=False, logger_ok=True)

    def client(addr):
        gcs = RawGcs(addr)
        gcs.send(gcs.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        msgs = gcs.collect(2.5)
        gcs.close()
        return msgs

    msgs = run_link(make_cfg(tmp_path), daemon, client)
    kinds = [m.get_type() for m in msgs]
    assert {"HEARTBEAT", "SYS_STATUS", "ATTITUDE_QUATERNION", "DEBUG_VECT"} <= set(kinds)
    assert 1 <= kinds.count("HEARTBEAT") <= 4  # 1 Hz
    assert kinds.count("ATTITUDE_QUATERNION") >= 10  # link.telemetry_hz = 10
    att = next(m for m in msgs if m.get_type() == "ATTITUDE_QUATERNION")
    assert (att.q1, att.q2, att.q3, att.q4) == pytest.approx((half, half, 0.0, 0.0))  # w first on the wire
    assert (att.rollspeed, att.pitchspeed, att.yawspeed) == pytest.approx((0.1, 0.2, 0.3))
    tail = next(m for m in msgs if m.get_type() == "DEBUG_VECT")
    assert tail.name == "TAIL" and (tail.x, tail.y, tail.z) == pytest.approx((0.25, -0.5, 0.4))
    sys_status = next(m for m in msgs if m.get_type() == "SYS_STATUS")
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert sys_status.onboard_control_sensors_present & prearm and not sys_status.onboard_control_sensors_health & prearm
    assert not sys_status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    hb = next(m for m in msgs if m.get_type() == "HEARTBEAT")
    assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.mavlink_version) == (1, 1, 3)
    assert hb.system_status == mavlink.MAV_STATE_STANDBY and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_no_heartbeat_without_ticks(tmp_path: Path):
    import asyncio

    async def main():
        link = MavlinkLink(make_cfg(tmp_path), Daemon())
        await link.open()
        gcs = RawGcs(link.local_address)
        gcs.send(gcs.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        await asyncio.sleep(1.5)  # the loop runs, but nobody calls tick: the daemon is "stuck"
        msgs = await asyncio.get_running_loop().run_in_executor(None, gcs.collect, 0.3)
        link.close()
        gcs.close()
        return msgs

    assert asyncio.run(main()) == []


def test_arm_refusal_names_the_failing_checks_then_arm_release_disarm(tmp_path: Path):
    daemon = Daemon()
    daemon.failing = ("library_valid", "tail_at_full_length")
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM

    def client(addr):
        gcs = RawGcs(addr)
        out = {}
        gcs.send(_command(gcs, arm, 1))
        out["refused"] = gcs.collect(3, _ack_for(arm))
        daemon.failing = ()
        gcs.send(_command(gcs, RELEASE))
        out["early_release"] = gcs.collect(3, _ack_for(RELEASE))
        gcs.send(_command(gcs, arm, 1))
        out["armed"] = gcs.collect(3, _ack_for(arm))
        out["phase"] = gcs.collect(2, lambda m: m.get_type() == "STATUSTEXT" and "phase" in m.text)
        gcs.send(_command(gcs, RELEASE))
        out["release"] = gcs.collect(3, _ack_for(RELEASE))
        gcs.send(_command(gcs, arm, 0))
        out["disarmed"] = gcs.collect(3, _ack_for(arm))
        gcs.send(_command(gcs, 12345))
        out["unknown"] = gcs.collect(3, _ack_for(12345))
        gcs.close()
        return out

    out = run_link(make_cfg(tmp_path), daemon, client)
    refused = out["refused"][-1]
    assert refused.result == mavlink.MAV_RESULT_DENIED
    assert (refused.target_system, refused.target_component) == (255, 190)
    assert "arm refused: library_valid, tail_at_full_length" in _texts(out["refused"])
    assert out["early_release"][-1].result == mavlink.MAV_RESULT_DENIED
    assert "release refused: not armed" in _texts(out["early_release"])
    assert out["armed"][-1].result == mavlink.MAV_RESULT_ACCEPTED
    assert any("phase IDLE -> ARMED" in t for t in _texts(out["phase"]))
    assert out["release"][-1].result == mavlink.MAV_RESULT_ACCEPTED and daemon.releases == 1
    assert out["disarmed"][-1].result == mavlink.MAV_RESULT_ACCEPTED and not daemon.armed
    assert out["unknown"][-1].result == mavlink.MAV_RESULT_UNSUPPORTED


def test_busy_link_rejects_temporarily_but_disarm_always_works(tmp_path: Path):
    cfg = make_cfg(tmp_path)
    data = library_bytes(8, 100)
    (Path(cfg.paths.library_dir) / "slot2.tlib").write_bytes(data)
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM

    def client(addr):
        gcs = RawGcs(addr)
        # three frames in ONE datagram: the first starts an activation, the others find the link busy
        gcs.send_raw(gcs.frame(_command(gcs, SELECT_LIBRARY, 2)) + gcs.frame(_command(gcs, SELECT_LIBRARY, 2))
                     + gcs.frame(_command(gcs, arm, 0)))
        msgs = gcs.collect(10, lambda m: m.get_type() == ACK and m.command == SELECT_LIBRARY
                           and m.result == mavlink.MAV_RESULT_ACCEPTED)
        gcs.close()
        return [(m.command, m.result) for m in msgs if m.get_type() == ACK]

    acks = run_link(cfg, Daemon(), client)
    assert acks == [(SELECT_LIBRARY, mavlink.MAV_RESULT_IN_PROGRESS),
                    (SELECT_LIBRARY, mavlink.MAV_RESULT_TEMPORARILY_REJECTED), (arm, mavlink.MAV_RESULT_ACCEPTED),
                    (SELECT_LIBRARY, mavlink.MAV_RESULT_ACCEPTED)]
    assert Path(cfg.paths.library).read_bytes() == data


def test_select_library_checks_crc_and_arming(tmp_path: Path):
    cfg = make_cfg(tmp_path)
    data = library_bytes(1, 10)
    (Path(cfg.paths.library_dir) / "slot0.tlib").write_bytes(data)
    daemon = Daemon()
    from onboard.link.ftp import mavlink_crc32
    good, bad = split_crc(mavlink_crc32(data)), split_crc(mavlink_crc32(data) ^ 1)
    assert join_crc(*good) == mavlink_crc32(data)

    def client(addr):
        gcs = RawGcs(addr)
        res = []
        for params, armed in (((0, *bad, 1), False), ((0, *good, 1), True), ((100,), False), ((0, *good, 1), False)):
            daemon.armed = armed
            gcs.send(_command(gcs, SELECT_LIBRARY, *params))
            msgs = gcs.collect(5, _ack_for(SELECT_LIBRARY))
            res.append((msgs[-1].result, _texts(msgs)))
        gcs.close()
        return res

    res = run_link(cfg, daemon, client)
    assert res[0][0] == mavlink.MAV_RESULT_DENIED and any("CRC32" in t for t in res[0][1])
    assert res[1][0] == mavlink.MAV_RESULT_DENIED and "select library refused while armed" in res[1][1]
    assert res[2][0] == mavlink.MAV_RESULT_DENIED
    assert res[3][0] == mavlink.MAV_RESULT_ACCEPTED and len(daemon.activated) == 1


def test_long_statustext_is_chunked(tmp_path: Path):
    cfg = make_cfg(tmp_path)
    (Path(cfg.paths.library_dir) / "slot1.tlib").write_bytes(b"TLIB" + bytes(100))

    def client(addr):
        gcs = RawGcs(addr)
        gcs.send(_command(gcs, SELECT_LIBRARY, 1))
        msgs = gcs.collect(5, _ack_for(SELECT_LIBRARY))
        gcs.close()
        return [m for m in msgs if m.get_type() == "STATUSTEXT"]

    texts = run_link(cfg, Daemon(), client)
    assert len(texts) >= 2 and len({m.id for m in texts}) == 1 and texts[0].id != 0
    assert [m.chunk_seq for m in texts] == list(range(len(texts)))
    assert "".join(m.text for m in texts).startswith("library refused: slot1.tlib")


def test_autopilot_version_on_request(tmp_path: Path):
    def client(addr):
        gcs = RawGcs(addr)
        gcs.send(_command(gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        msgs = gcs.collect(3, lambda m: m.get_type() == "AUTOPILOT_VERSION")
        gcs.close()
        return msgs

    msgs = run_link(make_cfg(tmp_path), Daemon(), client)
    assert msgs[-1].capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FTP


def test_garbage_and_foreign_messages_never_break_the_link(tmp_path: Path):
    cfg = make_cfg(tmp_path)
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    daemon = Daemon()
    counters = {}

    def client(addr):
        gcs = RawGcs(addr)
        good = gcs.frame(_command(gcs, arm, 1))
        rng = __import__("random").Random(1)
        for _ in range(200):
            gcs.send_raw(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
        gcs.send_raw(good[:-3])                                   # truncated
        gcs.send_raw(good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]]))  # bad CRC
        gcs.send_raw(b"\xfd" * 600)
        gcs.send_raw(b"")
        gcs.send(_command(gcs, arm, 1, target=(7, 1)))          # another system's command
        gcs.send(_command(gcs, arm, 1))
        msgs = gcs.collect(3, _ack_for(arm))
        gcs.close()
        return msgs

    msgs = run_link(cfg, daemon, client, after=lambda link: counters.update(vars(link.counters)))
    assert msgs[-1].result == mavlink.MAV_RESULT_ACCEPTED and daemon.armed
    assert sum(1 for m in msgs if m.get_type() == ACK) == 1  # the foreign command got no answer
    assert counters["bad_frames"] >= 2 and counters["not_for_us"] == 1 and counters["handler_errors"] == 0


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=400))
def test_any_datagram_is_survived(tmp_path: Path, data: bytes):
    link = MavlinkLink(make_cfg(tmp_path), Daemon())
    link._on_datagram(data, ("127.0.0.1", 9))
    link._on_datagram(b"\xfd" + data, ("127.0.0.1", 9))
    assert link.counters.handler_errors == 0
    link.close()
