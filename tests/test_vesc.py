"""VESC codec: byte-exact against onboard/drivers/vesc/PROTOCOL.md sections 2-5, GET_VALUES/FW_VERSION, UART stream
parser accounting and resync, multi-frame CAN buffer, pyvesc cross-check."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.drivers.vesc.can_frames import (MAX_EXTENDED_ID, CanPacket, Status1, Status4, Status5, can_id,
                                             can_set_current, can_set_current_brake, can_set_duty,
                                             can_set_pos, can_set_rpm, decode_status)
from onboard.drivers.vesc.comm import (GET_VALUES_LEN, Comm, VescValues, comm_alive, comm_forward_can,
                                       comm_fw_version, comm_get_values, comm_set_current, comm_set_duty,
                                       comm_set_pos, comm_set_rpm, encode_get_values_reply, parse_fw_version,
                                       parse_get_values)
from onboard.drivers.vesc.framing import (RX_BUFFER_SIZE, UART_MAX_PAYLOAD, CanBufferAssembler,
                                          CanBufferPacket, SendMode, UartPacketParser, crc16,
                                          encode_can_buffer, encode_packet)
from onboard.drivers.vesc.scaled import INT32_MAX, INT32_MIN

H = bytes.fromhex


def test_crc_check_value():
    assert crc16(b"123456789") == 0x31C3
    assert crc16(b"") == 0


# ---- 2 simple commands -----------------------------------------------------------------
@pytest.mark.parametrize("frame, arb, data", [
    (can_set_current(23, 51.0), 0x0117, "00 00 C7 38"),
    (can_set_rpm(10, 3000), 0x030A, "00 00 0B B8"),
    (can_set_current_brake(10, 3.0), 0x020A, "00 00 0B B8"),
])
def test_simple_commands_byte_exact(frame, arb, data):
    assert frame == (arb, H(data))


def test_simple_command_scales_and_saturation():
    assert can_set_duty(1, 0.1) == (0x0001, struct.pack(">i", 10000))
    assert can_set_pos(1, 90.0) == (0x0401, struct.pack(">i", 90_000_000))
    assert can_set_current(1, 3.3)[1] == struct.pack(">i", 3300)  # rounds, not 3299
    assert can_set_current(1, 1e12)[1] == struct.pack(">i", INT32_MAX)
    assert can_set_rpm(1, -math.inf)[1] == struct.pack(">i", INT32_MIN)
    with pytest.raises(ValueError, match="NaN"):
        can_set_current(1, math.nan)
    with pytest.raises(ValueError, match="0..255"):
        can_id(3, 256)


# ---- 3 status --------------------------------------------------------------------------
def test_status1_worked_example():
    assert decode_status(0x090A, H("00 00 0B B8 00 32 00 64")) == Status1(10, 3000.0, 5.0, 0.1)


def test_status4_5_scalings():
    s4 = decode_status(can_id(CanPacket.STATUS_4, 10),
                       struct.pack(">hhhh", 355, -12, 25, 9000))
    assert s4 == Status4(10, 35.5, -1.2, 2.5, 180.0)
    s5 = decode_status(can_id(CanPacket.STATUS_5, 7), struct.pack(">ihh", -84000, 242, 0))
    assert s5 == Status5(7, -84000, 24.2)
    s2 = decode_status(can_id(CanPacket.STATUS_2, 3), struct.pack(">ii", 12345, 10))
    assert s2.amp_hours == pytest.approx(1.2345) and s2.amp_hours_charged == pytest.approx(0.001)
    s6 = decode_status(can_id(CanPacket.STATUS_6, 3), struct.pack(">hhhh", 3300, 0, -1, 500))
    assert (s6.adc1, s6.adc3, s6.ppm) == (3.3, -0.001, 0.5)


def test_short_or_foreign_status_is_none():
    assert decode_status(0x090A, bytes(7)) is None
    assert decode_status(0x030A, bytes(8)) is None   # SET_RPM is not a status


@given(st.integers(0, MAX_EXTENDED_ID), st.binary(max_size=8))
def test_any_extended_frame_decodes_in_range_or_none(arb, data):
    s = decode_status(arb, data)
    if s is None:
        return
    assert s.vesc_id == arb & 0xFF
    for name, value in s._asdict().items():
        if isinstance(value, float):
            assert abs(value) <= 2 ** 31, name
    if isinstance(s, Status1):
        assert abs(s.current) <= 3276.8 and abs(s.duty) <= 32.768


# ---- 4 multi-frame buffer --------------------------------------------------------------
def test_get_values_request_is_one_short_frame():
    assert encode_can_buffer(comm_get_values(), 10, 0xFE) == [(0x080A, H("FE 00 04"))]


def _values(**over) -> VescValues:
    base = dict(temp_fet=35.5, temp_motor=40.1, avg_motor_current=-12.34,
                avg_input_current=3.21, avg_id=0.5, avg_iq=-12.3, duty_now=0.123, rpm=-3000.0,
                v_in=24.2, amp_hours=1.2345, amp_hours_charged=0.0012, watt_hours=29.87,
                watt_hours_charged=0.0, tachometer=-84123, tachometer_abs=99999,
                fault_code=0, pid_pos_now=123.456789, controller_id=10,
                temp_mos=(35.1, 35.2, 35.3), avg_vd=-0.123, avg_vq=11.5, status=1)
    base.update(over)
    return VescValues(**base)


def test_get_values_reply_over_can_worked_shape():
    payload = encode_get_values_reply(_values())
    assert len(payload) == GET_VALUES_LEN == 74
    frames = encode_can_buffer(payload, 0xFE, 10, SendMode.IS_REPLY)
    assert [a for a, _ in frames] == [0x05FE] * 11 + [0x07FE]
    assert [d[0] for _, d in frames[:11]] == list(range(0, 71, 7))
    crc = crc16(payload)
    assert frames[-1][1] == bytes((0x0A, 0x01, 0x00, 0x4A, crc >> 8, crc & 0xFF))
    asm = CanBufferAssembler()
    results = [asm.feed(a >> 8, d) for a, d in frames]
    assert results[:-1] == [None] * 11
    assert results[-1] == CanBufferPacket(10, 1, payload)
    assert parse_get_values(results[-1].payload) == _values()


def test_long_buffer_uses_fill_long_after_offset_252():
    payload = bytes(range(256)) + bytes(range(100))
    frames = encode_can_buffer(payload, 10, 0xFE)
    cmds = [a >> 8 for a, _ in frames]
    n_short = cmds.count(CanPacket.FILL_RX_BUFFER)
    assert n_short == 37 and frames[n_short - 1][1][0] == 252
    assert frames[n_short][1][:2] == (259).to_bytes(2, "big")
    asm = CanBufferAssembler()
    out = [asm.feed(a >> 8, d) for a, d in frames][-1]
    assert out.payload == payload and asm.counters.packets == 1


def test_buffer_crc_error_and_lost_frame_counted():
    payload = bytes(range(40))
    frames = encode_can_buffer(payload, 10, 0xFE)
    asm = CanBufferAssembler()
    bad = list(frames)
    arb, d = bad[2]
    bad[2] = (arb, d[:1] + bytes([d[1] ^ 0xFF]) + d[2:])
    assert [asm.feed(a >> 8, x) for a, x in bad][-1] is None
    assert asm.counters.crc_errors == 1
    assert [asm.feed(a >> 8, x) for a, x in frames[:1] + frames[2:]][-1] is None
    assert asm.counters.incomplete == 1
    assert [asm.feed(a >> 8, x) for a, x in frames][-1].payload == payload


def test_a_retransmitted_long_reply_fills_the_frames_its_first_attempt_lost():
    payload = bytes((i * 7) & 0xFF for i in range(420))      # an app configuration's length
    frames = encode_can_buffer(payload, 10, 0xFE)
    asm = CanBufferAssembler()
    first = [f for i, f in enumerate(frames) if i % 5 != 1]   # every fifth frame lost...
    second = [f for i, f in enumerate(frames) if i % 5 != 3]  # ... others the second time
    assert [asm.feed(a >> 8, d) for a, d in first][-1] is None and asm.counters.incomplete == 1
    assert [asm.feed(a >> 8, d) for a, d in second][-1].payload == payload
    # a different packet in between forgets what the incomplete one had delivered
    other = encode_can_buffer(bytes(range(50)), 10, 0xFE)
    assert [asm.feed(a >> 8, d) for a, d in first][-1] is None
    assert [asm.feed(a >> 8, d) for a, d in other][-1].payload == bytes(range(50))
    assert [asm.feed(a >> 8, d) for a, d in second][-1] is None and asm.counters.incomplete == 3


@settings(max_examples=80)
@given(st.binary(min_size=1, max_size=RX_BUFFER_SIZE), st.integers(0, 255),
       st.integers(0, 3))
def test_buffer_round_trip(payload, sender, mode):
    asm = CanBufferAssembler()
    out = [asm.feed(a >> 8, d) for a, d in encode_can_buffer(payload, 10, sender, mode)]
    assert out[-1] == (sender, mode, payload) and all(o is None for o in out[:-1])


@given(st.lists(st.tuples(st.integers(0, 255), st.binary(max_size=8)), max_size=40))
def test_assembler_never_raises(frames):
    asm = CanBufferAssembler()
    for cmd, data in frames:
        out = asm.feed(cmd, data)
        assert out is None or len(out.payload) <= RX_BUFFER_SIZE


# ---- 5 UART framing --------------------------------------------------------------------
UART_WORKED = [
    (comm_get_values(), "02 01 04 40 84 03"),
    (comm_fw_version(), "02 01 00 00 00 03"),
    (comm_alive(), "02 01 1E F3 FF 03"),
    (comm_set_duty(0.1), "02 05 05 00 00 27 10 AE 17 03"),
    (comm_set_current(5.0), "02 05 06 00 00 13 88 8B 25 03"),
    (comm_set_rpm(3000), "02 05 08 00 00 0B B8 F8 04 03"),
    (comm_set_pos(90.0), "02 05 09 05 5D 4A 80 7B 29 03"),
    (comm_forward_can(10, comm_set_current(2.0)), "02 07 22 0A 06 00 00 07 D0 17 78 03"),
]


@pytest.mark.parametrize("payload, hexframe", UART_WORKED)
def test_uart_worked_frames(payload, hexframe):
    assert encode_packet(payload) == H(hexframe)
    parser = UartPacketParser()
    assert parser.feed(H(hexframe)) == [payload]
    assert parser.counters.bytes_framed == len(H(hexframe))


def test_uart_long_header_and_limits():
    assert encode_packet(bytes(300))[:3] == b"\x03\x01\x2c"
    assert encode_packet(bytes(70000))[:4] == b"\x04\x01\x11\x70"
    with pytest.raises(ValueError, match="1..16777215"):
        encode_packet(b"")
    parser = UartPacketParser()
    assert parser.feed(encode_packet(bytes(300))) == [bytes(300)]
    assert parser.feed(encode_packet(bytes(600))) == []        # above PACKET_MAX_PL_LEN
    assert parser.flush() > 0
    assert parser.counters.length_errors >= 1


def test_uart_parser_counts_garbage_crc_and_truncation():
    good = encode_packet(comm_set_rpm(3000))
    bad_crc = bytearray(good)
    bad_crc[4] ^= 0x01
    parser = UartPacketParser()
    out = parser.feed(b"\xff\x55" + bytes(bad_crc) + good + good[:5])
    assert out == [comm_set_rpm(3000)]
    c = parser.counters
    assert c.crc_errors == 1 and c.packets == 1
    assert parser.pending == 5
    assert parser.flush() == 5 and c.truncated == 1 and parser.pending == 0
    assert c.bytes_in == c.bytes_framed + c.bytes_discarded + parser.pending


def test_uart_bogus_length_does_not_hold_back_the_next_frame():
    good = encode_packet(comm_get_values())
    parser = UartPacketParser()
    assert parser.feed(b"\x02\xf0" + good) == [comm_get_values()]   # claims 240 bytes
    assert parser.counters.abandoned == 1 and parser.counters.bytes_discarded == 2


def test_uart_flush_drops_a_dead_candidate():
    parser = UartPacketParser()
    # a 0x03 header claiming 0x0200 bytes, then the first half of a good frame
    good = encode_packet(comm_set_rpm(3000))
    assert parser.feed(b"\x03\x02\x00" + good[:4]) == []
    assert parser.flush() == 7 and parser.pending == 0
    assert parser.feed(good) == [comm_set_rpm(3000)]


def test_uart_byte_by_byte():
    frames = b"".join(encode_packet(p) for p, _ in UART_WORKED)
    parser = UartPacketParser()
    out = [p for b in frames for p in parser.feed(bytes([b]))]
    assert out == [p for p, _ in UART_WORKED]


@settings(max_examples=200)
@given(st.binary(max_size=80), st.lists(st.binary(min_size=1, max_size=40), max_size=4),
       st.integers(1, 17), st.booleans())
def test_uart_resyncs_after_garbage_and_accounts_every_byte(garbage, payloads, chunk, flush):
    """After arbitrary corruption the parser is back in sync by the next good frame, with or
    without the flush a silence would trigger, and the counters sum to the input."""
    parser = UartPacketParser()
    out = parser.feed(garbage)
    if flush:
        parser.flush()
    stream = b"".join(encode_packet(p) for p in payloads)
    for i in range(0, len(stream), chunk):
        out += parser.feed(stream[i:i + chunk])
    assert out[len(out) - len(payloads):] == payloads
    c = parser.counters
    assert c.bytes_in == c.bytes_framed + c.bytes_discarded + parser.pending
    if payloads:
        assert parser.pending == 0


@settings(max_examples=150)
@given(st.binary(max_size=60), st.binary(min_size=1, max_size=30))
def test_uart_good_frame_found_after_unflushed_garbage(garbage, payload):
    """Without a flush the next good frame still comes out once enough bytes follow it
    (a bogus candidate can at most delay it by its claimed length)."""
    parser = UartPacketParser()
    frame = encode_packet(payload)
    out = parser.feed(garbage + frame + bytes(600))
    assert out[-1:] == [payload] or payload in out
    c = parser.counters
    assert c.bytes_in == c.bytes_framed + c.bytes_discarded + parser.pending


@given(st.binary(max_size=300))
def test_uart_parser_never_raises(data):
    parser = UartPacketParser()
    for p in parser.feed(data):
        assert 1 <= len(p) <= UART_MAX_PAYLOAD


# ---- 6 replies -------------------------------------------------------------------------
def test_get_values_offsets():
    payload = bytearray(74)
    payload[0] = Comm.GET_VALUES
    struct.pack_into(">h", payload, 1, 355)
    struct.pack_into(">i", payload, 23, -3000)
    struct.pack_into(">h", payload, 27, 242)
    struct.pack_into(">i", payload, 45, -84000)
    payload[53] = 3
    struct.pack_into(">i", payload, 54, 90_000_000)
    payload[58] = 10
    struct.pack_into(">h", payload, 63, 401)
    struct.pack_into(">i", payload, 69, -1500)
    payload[73] = 0b11
    v = parse_get_values(bytes(payload))
    assert (v.temp_fet, v.rpm, v.v_in, v.tachometer, v.fault_code) == (35.5, -3000, 24.2,
                                                                       -84000, 3)
    assert (v.pid_pos_now, v.controller_id, v.temp_mos[2], v.avg_vq) == (90.0, 10, 40.1, -1.5)
    assert v.timeout_active and v.kill_switch_active
    assert parse_get_values(bytes(payload) + b"\x00\x07").tachometer == -84000  # newer fw


def test_get_values_errors_name_length():
    with pytest.raises(ValueError, match="73 bytes"):
        parse_get_values(bytes([4]) + bytes(72))
    with pytest.raises(ValueError, match="expected 4"):
        parse_get_values(bytes(74))


def _fw_reply() -> bytes:
    return (bytes([0, 6, 2]) + b"60\x00" + bytes(range(12)) + bytes([1, 0, 2, 1, 0, 3, 4, 5])
            + b"tail fw\x00" + (0xDEADBEEF).to_bytes(4, "big"))


def test_fw_version_full_and_by_length():
    fw = parse_fw_version(_fw_reply())
    assert (fw.major, fw.minor, fw.hw_name, fw.uuid) == (6, 2, "60", bytes(range(12)))
    assert (fw.pairing_done, fw.hw_type, fw.nrf_flags) == (1, 2, 5)
    assert (fw.fw_name, fw.hw_crc) == ("tail fw", 0xDEADBEEF)
    old = parse_fw_version(bytes([0, 3, 40]) + b"410\x00" + bytes(12) + bytes([0]))
    assert (old.major, old.minor, old.hw_name, old.pairing_done, old.test_version) == (
        3, 40, "410", 0, None)
    assert parse_fw_version(bytes([0, 2, 18])).hw_name is None
    with pytest.raises(ValueError, match="COMM_FW_VERSION"):
        parse_fw_version(bytes([4, 1, 2]))


@given(st.binary(max_size=80))
def test_reply_parsers_fail_only_with_value_error(data):
    for parse in (parse_get_values, parse_fw_version):
        try:
            parse(data)
        except ValueError:
            pass


@given(st.builds(_values, rpm=st.integers(-2**31, 2**31 - 1).map(float),
                 tachometer=st.integers(-2**31, 2**31 - 1), status=st.integers(0, 3)))
def test_get_values_round_trip(v):
    assert parse_get_values(encode_get_values_reply(v)) == v


# ---- cross-check with pyvesc (PyPI pyvesc + pythoncrc): framing, CRC and setters. Its
# GetValues layout is the old one (3.7), so replies are not compared.

def _pyvesc():
    pytest.importorskip("PyCRC.CRCCCITT")
    return pytest.importorskip("pyvesc")


def test_pyvesc_setters_and_requests_agree():
    pyvesc = _pyvesc()
    from pyvesc.messages import getters, setters
    assert pyvesc.encode(setters.SetCurrent(5000)) == encode_packet(comm_set_current(5.0))
    assert pyvesc.encode(setters.SetRPM(3000)) == encode_packet(comm_set_rpm(3000))
    assert pyvesc.encode(setters.SetDutyCycle(10000)) == encode_packet(comm_set_duty(0.1))
    assert pyvesc.encode(setters.SetPosition(90)) == encode_packet(comm_set_pos(90.0))
    assert pyvesc.encode_request(getters.GetValues) == encode_packet(comm_get_values())


@settings(max_examples=100)
@given(st.binary(min_size=1, max_size=400))
def test_pyvesc_framing_agrees(payload):
    _pyvesc()
    from pyvesc.packet import codec
    ours = encode_packet(payload)
    assert codec.frame(payload) == ours
    assert codec.unframe(ours) == (payload, len(ours))


# ---- COMM_GET_APPCONF: the command timeout (PROTOCOL.md section 7) ---------------------------
def test_appconf_timeout_fields_parse_and_float32_auto_matches_ieee_for_normal_numbers():
    import struct as _struct
    from onboard.drivers.vesc.comm import (Comm, float32_auto_decode, float32_auto_encode,
                                           parse_appconf_timeout)
    for value in (1.0, 30.0, -2.5, 0.1, 1e-3, 123456.0):
        ieee = int.from_bytes(_struct.pack(">f", value), "big")
        assert abs(float32_auto_encode(value) - ieee) <= 1            # the firmware truncates, IEEE rounds
        assert float32_auto_decode(ieee) == pytest.approx(value, rel=1e-6)
    assert float32_auto_decode(0) == 0.0 and float32_auto_encode(0.0) == 0
    payload = bytes([17]) + bytes.fromhex("9e1c3a01") + bytes([10]) + (750).to_bytes(4, "big") \
        + bytes.fromhex("40a00000") + bytes(300)       # 5.0 A brake current, then the rest of the config
    t = parse_appconf_timeout(payload)
    assert (t.signature, t.controller_id, t.timeout_ms, t.brake_current) == (0x9E1C3A01, 10, 750, 5.0)
    assert Comm.GET_APPCONF == 17
    with pytest.raises(ValueError, match="GET_APPCONF"):
        parse_appconf_timeout(payload[:10])


@given(st.binary(max_size=64))
def test_appconf_parser_never_raises_other_than_valueerror(data):
    from onboard.drivers.vesc.comm import parse_appconf_timeout
    try:
        t = parse_appconf_timeout(data)
    except ValueError:
        return
    assert 0 <= t.timeout_ms <= 0xFFFFFFFF and 0 <= t.controller_id <= 255
