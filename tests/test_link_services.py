"""onboard.link.services without a socket: any params of the link's own commands give one valid
outcome (never an exception), the stream periods stay within what the telemetry loop can do."""
from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from onboard.link.services import (ATTITUDE_ID, HEARTBEAT_ID, MODES, STREAM_IDS, LinkServices,
                                   ProtocolVersionMessage, StreamRates)

RESULTS = {mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED}
COMMANDS = [mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 519, 520]


class _Sink:
    def write(self, _b: bytes) -> None:
        pass


def _services() -> LinkServices:
    mav = mavlink.MAVLink(_Sink(), 1, 1)
    return LinkServices(mav, StreamRates(0.02, lambda: 10.0), lambda: 1.7e9)


floats = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(COMMANDS), st.tuples(*[floats] * 7))
def test_any_params_give_one_outcome_and_packable_messages(command: int, p: tuple[float, ...]):
    svc = _services()
    outcome = svc.command(command, p)
    assert outcome is not None and outcome.result in RESULTS
    if outcome.send_message is not None:
        assert outcome.result == mavlink.MAV_RESULT_ACCEPTED
        for msg in svc.messages(outcome.send_message, outcome.message_param, lambda _i: svc.autopilot_version()):
            assert msg.pack(svc.mav)              # every answer encodes
    for msg_id in STREAM_IDS:
        period = svc.streams.period(msg_id)
        assert period == math.inf or period >= 0.02 or msg_id == HEARTBEAT_ID


def test_other_commands_are_not_the_links():
    assert _services().command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,) + (0.0,) * 6) is None


def test_available_modes_are_the_phases_in_order():
    svc = _services()
    modes = [svc.available_mode(i) for i in range(1, len(MODES) + 1)]
    assert [(m.mode_index, m.number_modes, m.custom_mode) for m in modes] == [
        (i + 1, len(MODES), number) for i, (number, _name) in enumerate(MODES)]
    assert [m.mode_name for m in modes] == [name for _n, name in MODES]


def test_protocol_version_frame_matches_the_common_xml_definition():
    mav = mavlink.MAVLink(_Sink(), 1, 1)
    frame = ProtocolVersionMessage().pack(mav)
    assert frame[0] == 0xFD and int.from_bytes(frame[7:10], "little") == 300
    plen = frame[1]
    payload = frame[10:10 + plen] + bytes(22 - plen)               # MAVLink 2 trims trailing zeros
    assert payload[:6] == bytes([200, 0, 100, 0, 200, 0]) and payload[6:] == bytes(16)   # version, min, max


def test_interval_changes_apply_and_reset():
    rates = StreamRates(0.02, lambda: 10.0)
    assert rates.set_interval(ATTITUDE_ID, 500000) == "" and rates.period(ATTITUDE_ID) == 0.5
    assert rates.set_interval(ATTITUDE_ID, -1) == "" and rates.period(ATTITUDE_ID) == math.inf
    assert rates.interval_us(ATTITUDE_ID) == -1
    assert rates.set_interval(ATTITUDE_ID, 0) == "" and rates.period(ATTITUDE_ID) == 0.1
    assert "allowed" in rates.set_interval(ATTITUDE_ID, -7)
    assert "HEARTBEAT" in rates.set_interval(HEARTBEAT_ID, 1e6)
