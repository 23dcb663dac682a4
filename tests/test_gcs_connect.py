"""The connect sequences of QGroundControl and MAVSDK, replayed request by request against the real
link over UDP: every request gets its answer (README.md, "Connect a ground station", lists them
with the source files they come from).

The frames are parsed with pymavlink's `development` dialect (it has AVAILABLE_MODES); the one
message no pymavlink dialect has, PROTOCOL_VERSION (300), is checked on the wire against its
definition in mavlink's common.xml (22-byte payload, CRC extra 217), with pymavlink's X.25 CRC.
"""
from __future__ import annotations

import socket
import struct
import time
from pathlib import Path
from typing import Any, Callable

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import development as mavlink

from onboard.core.phases import Phase
from tests.mavlink_harness import Daemon, RawGcs, make_cfg, run_link

AUTOPILOT1 = 1                # MAV_COMP_ID_AUTOPILOT1: the only component QGC and MAVSDK take for a vehicle
QGC_IGNORED_TYPES = {mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_GIMBAL,
                     mavlink.MAV_TYPE_ADSB}
REQUEST = mavlink.MAV_CMD_REQUEST_MESSAGE


class Gcs(RawGcs):
    """RawGcs that keeps raw frames too, so a message pymavlink cannot decode is still checked."""

    def __init__(self, addr: tuple[str, int]) -> None:
        super().__init__(addr)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.raw: list[bytes] = []

    def exchange(self, msg: Any | None, until: Callable[[Any], bool], seconds: float = 3.0) -> list[Any]:
        """Send `msg` (None: nothing) and read until `until(message)`; the messages read."""
        if msg is not None:
            self.send(msg)
        out: list[Any] = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data, _ = self.sock.recvfrom(65536)
            except socket.timeout:
                continue
            self.raw.append(data)
            for m in self.rx.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    out.append(m)
                    if until(m):
                        return out
        sent = msg.get_type() if msg is not None else "nothing"
        raise AssertionError(f"no answer after sending {sent} (got {[m.get_type() for m in out]})")

    def drain(self, seconds: float) -> None:
        """Keep the raw datagrams that arrive for `seconds`."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                self.raw.append(self.sock.recvfrom(65536)[0])
            except socket.timeout:
                pass

    def request(self, msg_id: int, param2: float = 0.0, expect: str = "") -> tuple[Any, list[Any]]:
        """QGC's Vehicle::requestMessage: COMMAND_LONG REQUEST_MESSAGE to MAV_COMP_ID_AUTOPILOT1 ->
        COMMAND_ACK, then (if ACCEPTED and `expect` names it) the message."""
        msgs = self.exchange(self.mav.command_long_encode(1, AUTOPILOT1, REQUEST, 0, msg_id, param2, 0, 0, 0, 0, 0),
                             lambda m: m.get_type() == "COMMAND_ACK" and m.command == REQUEST)
        ack = msgs[-1]
        if expect and ack.result == mavlink.MAV_RESULT_ACCEPTED:
            msgs += self.exchange(None, lambda m: m.get_type() == expect)
        return ack, msgs


def _protocol_version_frames(raw: list[bytes]) -> list[tuple[int, int, int]]:
    """(version, min, max) of every MAVLink 2 PROTOCOL_VERSION frame whose CRC checks."""
    out = []
    for data in raw:
        i = 0
        while i + 12 <= len(data):
            if data[i] != 0xFD:
                i += 1
                continue
            plen, incompat = data[i + 1], data[i + 2]
            msgid = int.from_bytes(data[i + 7:i + 10], "little")
            end = i + 10 + plen + 2 + (13 if incompat & 1 else 0)
            if msgid == 300:
                crc = mavutil.x25crc(data[i + 1:i + 10 + plen])
                crc.accumulate(bytes([217]))
                assert struct.unpack("<H", data[i + 10 + plen:i + 12 + plen])[0] == crc.crc, "PROTOCOL_VERSION CRC"
                payload = data[i + 10:i + 10 + plen] + bytes(22 - plen)   # MAVLink 2 trims trailing zeros
                out.append(struct.unpack("<HHH", payload[:6]))
            i = end
    return out


def test_qgroundcontrol_connect_sequence_is_answered(tmp_path: Path):
    """MultiVehicleManager::_vehicleHeartbeatInfo, then InitialConnectStateMachine's states in
    order: AUTOPILOT_VERSION, PROTOCOL_VERSION, component information, standard modes,
    parameters (PARAM_REQUEST_LIST to MAV_COMP_ID_ALL), mission, geofence, rally points."""

    def client(addr):
        gcs = Gcs(addr)
        got: dict[str, Any] = {}
        hb = gcs.exchange(gcs.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0),
                          lambda m: m.get_type() == "HEARTBEAT")[-1]
        got["heartbeat"] = (hb.get_srcComponent(), hb.type, hb.autopilot, hb.custom_mode)
        ack, msgs = gcs.request(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, expect="AUTOPILOT_VERSION")
        got["autopilot_version"] = (ack.result, msgs[-1])
        ack, _ = gcs.request(300)                                       # PROTOCOL_VERSION
        gcs.drain(0.5)                                                  # the message follows its ACK
        got["protocol_version"] = ack.result
        # ComponentInformationManager: COMPONENT_METADATA (397), then COMPONENT_INFORMATION (395)
        got["comp_metadata"] = [gcs.request(msg_id)[0].result for msg_id in (397, 395)]
        modes, index = [], 1
        while True:                                                     # StandardModes::requestMode(1..)
            ack, msgs = gcs.request(mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES, index, expect="AVAILABLE_MODES")
            modes.append(msgs[-1])
            if msgs[-1].mode_index >= msgs[-1].number_modes:
                break
            index += 1
        got["modes"] = [(m.custom_mode, m.mode_name, m.properties) for m in modes]
        params = gcs.exchange(gcs.mav.param_request_list_encode(1, 0),
                              lambda m: m.get_type() == "PARAM_VALUE" and m.param_index == m.param_count - 1)
        got["params"] = [m for m in params if m.get_type() == "PARAM_VALUE"]
        counts = {}
        for mission_type in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                             mavlink.MAV_MISSION_TYPE_RALLY):
            c = gcs.exchange(gcs.mav.mission_request_list_encode(1, AUTOPILOT1, mission_type),
                             lambda m: m.get_type() == "MISSION_COUNT")[-1]
            counts[mission_type] = (c.count, c.mission_type, c.target_system, c.target_component)
        got["missions"] = counts
        gcs.close()
        got["protocol_frames"] = _protocol_version_frames(gcs.raw)
        return got

    got = run_link(make_cfg(tmp_path), Daemon(), client)
    comp, vtype, autopilot, mode = got["heartbeat"]
    assert comp == AUTOPILOT1 and vtype not in QGC_IGNORED_TYPES and autopilot == mavlink.MAV_AUTOPILOT_GENERIC
    result, version = got["autopilot_version"]
    assert result == mavlink.MAV_RESULT_ACCEPTED and version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert got["protocol_version"] == mavlink.MAV_RESULT_ACCEPTED and got["protocol_frames"] == [(200, 100, 200)]
    assert got["comp_metadata"] == [mavlink.MAV_RESULT_UNSUPPORTED] * 2   # QGC then goes on without it
    assert got["modes"] == [(int(p), p.name, mavlink.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE) for p in Phase]
    assert len(got["params"]) == got["params"][0].param_count > 0
    assert got["missions"] == {t: (0, t, 255, 190) for t in (0, 1, 2)}


def test_mavsdk_connect_sequence_ping_timesync_and_command_int(tmp_path: Path):
    """MAVSDK's SystemImpl: AUTOPILOT_VERSION request on discovery (MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
    as the fallback), PING to all every few seconds, TIMESYNC; commands also as COMMAND_INT."""
    daemon = Daemon()

    def client(addr):
        gcs = Gcs(addr)
        got: dict[str, Any] = {}
        gcs.exchange(gcs.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0),
                     lambda m: m.get_type() == "HEARTBEAT")
        got["caps"] = gcs.exchange(gcs.mav.command_long_encode(1, 1, 520, 0, 1, 0, 0, 0, 0, 0, 0),
                                   lambda m: m.get_type() == "AUTOPILOT_VERSION")[-1].capabilities
        got["ping"] = gcs.exchange(gcs.mav.ping_encode(123456, 7, 0, 0), lambda m: m.get_type() == "PING")[-1]
        got["timesync"] = gcs.exchange(gcs.mav.timesync_encode(0, 987654321),
                                       lambda m: m.get_type() == "TIMESYNC")[-1]
        arm = gcs.mav.command_int_encode(1, 1, 0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 1, 0, 0, 0, 0, 0, 0)
        got["arm"] = gcs.exchange(arm, lambda m: m.get_type() == "COMMAND_ACK")[-1]
        gcs.close()
        return got

    got = run_link(make_cfg(tmp_path), daemon, client)
    assert got["caps"] & mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    ping = got["ping"]
    assert (ping.time_usec, ping.seq, ping.target_system, ping.target_component) == (123456, 7, 255, 190)
    assert got["timesync"].ts1 == 987654321 and got["timesync"].tc1 > 0
    assert got["arm"].command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and got["arm"].result == 0 and daemon.armed


def test_message_intervals_set_get_and_off(tmp_path: Path):
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION

    def client(addr):
        gcs = Gcs(addr)
        got: dict[str, Any] = {}

        def command(cmd: int, *p: float) -> list[Any]:
            p = p + (0.0,) * (7 - len(p))
            return gcs.exchange(gcs.mav.command_long_encode(1, 1, cmd, 0, *p),
                                lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)

        def interval(msg_id: int) -> int:
            command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, msg_id)
            return gcs.exchange(None, lambda m: m.get_type() == "MESSAGE_INTERVAL")[-1].interval_us

        got["default"] = interval(att)
        got["set"] = command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, 200000)[-1].result
        got["after_set"] = interval(att)
        got["too_fast"] = (command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, 10)[-1].result, interval(att))
        msgs = command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 100000)
        got["heartbeat"] = (msgs[-1].result, [m.text for m in msgs if m.get_type() == "STATUSTEXT"])
        msgs = command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 100000)
        got["not_a_stream"] = (msgs[-1].result, [m.text for m in msgs if m.get_type() == "STATUSTEXT"])
        command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1)
        gcs.collect(0.3)                                              # what was in flight
        got["off"] = [m.get_type() for m in gcs.collect(2.5)]
        got["restored"] = (command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0)[-1].result, interval(att))
        gcs.close()
        return got

    got = run_link(make_cfg(tmp_path), Daemon(), client)
    assert got["default"] == 100000                                   # link.telemetry_hz = 10
    assert got["set"] == mavlink.MAV_RESULT_ACCEPTED and got["after_set"] == 200000
    assert got["too_fast"] == (mavlink.MAV_RESULT_ACCEPTED, 20000)    # the telemetry loop's 50 Hz
    assert got["heartbeat"][0] == mavlink.MAV_RESULT_DENIED and "HEARTBEAT stays at 1 Hz" in got["heartbeat"][1][0]
    assert got["not_a_stream"] == (mavlink.MAV_RESULT_UNSUPPORTED, [])
    assert "HEARTBEAT" in got["off"] and "DEBUG_VECT" in got["off"] and "ATTITUDE_QUATERNION" not in got["off"]
    assert got["restored"] == (mavlink.MAV_RESULT_ACCEPTED, 100000)


@pytest.mark.parametrize("bad", [float("nan"), -5.0, 2.5])
def test_bad_available_modes_index_is_refused_with_the_range(tmp_path: Path, bad: float):
    def client(addr):
        gcs = Gcs(addr)
        ack, msgs = gcs.request(mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES, bad)
        gcs.close()
        return ack, [m.text for m in msgs if m.get_type() == "STATUSTEXT"]

    ack, texts = run_link(make_cfg(tmp_path), Daemon(), client)
    assert ack.result == mavlink.MAV_RESULT_DENIED and "allowed: 0 all, 1..6" in texts[0]
