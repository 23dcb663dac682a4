"""LPBUS codec: byte-exact frames from onboard/drivers/lpms/PROTOCOL.md section 2, packet decoding, stream parser."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from onboard.drivers.lpms.commands import (Command, baud_parameter, decode_baud_reply, encode_frame,
                                           encode_u32, get_degrad_output, get_firmware_info,
                                           get_imu_transmit_data, get_lpbus_data_precision, get_sensor_model,
                                           get_stream_freq, get_uart_baudrate, goto_command_mode,
                                           goto_stream_mode, reply_text, reply_u32, set_degrad_output,
                                           set_imu_transmit_data, set_lpbus_data_precision, set_stream_freq,
                                           write_registers)
from onboard.drivers.lpms.lpbus import HEADER, OVERHEAD, Frame, FrameParser, LpmsError, _encode
from onboard.drivers.lpms.packets import (DEG, FIELDS, FIELD_BY_NAME, GRAVITY, REJECT_REASONS, AngleUnit,
                                          ImuSample, PacketLayout, PacketRejected, Precision, encode_packet,
                                          fields_from_mask, mask_from_fields)

# --------------------------------------------------------------------------------------------
# Worked frames (lpms/PROTOCOL.md section 2, SET_UART_BAUDRATE in both encodings)

WORKED = [
    (lambda: goto_command_mode(1), "3A 01 00 06 00 00 00 07 00 0D 0A"),
    (lambda: goto_stream_mode(1), "3A 01 00 07 00 00 00 08 00 0D 0A"),
    (lambda: set_stream_freq(1, 100), "3A 01 00 22 00 04 00 64 00 00 00 8B 00 0D 0A"),
    (lambda: set_imu_transmit_data(1, 0x3882), "3A 01 00 1E 00 04 00 82 38 00 00 DD 00 0D 0A"),
    (
        lambda: set_lpbus_data_precision(1, Precision.FIXED16),
        "3A 01 00 88 00 04 00 00 00 00 00 8D 00 0D 0A",
    ),
    (lambda: set_degrad_output(1, AngleUnit.RAD), "3A 01 00 24 00 04 00 01 00 00 00 2A 00 0D 0A"),
    (lambda: get_imu_transmit_data(1), "3A 01 00 1F 00 00 00 20 00 0D 0A"),
    (lambda: write_registers(1, save_to_flash=True), "3A 01 00 04 00 00 00 05 00 0D 0A"),
    (
        lambda: encode_u32(1, Command.SET_UART_BAUDRATE, baud_parameter(921600, "literal")),
        "3A 01 00 82 00 04 00 00 10 0E 00 A5 00 0D 0A",
    ),
    (
        lambda: encode_u32(1, Command.SET_UART_BAUDRATE, baud_parameter(921600, "index")),
        "3A 01 00 82 00 04 00 07 00 00 00 8E 00 0D 0A",
    ),
]


@pytest.mark.parametrize("make,expected", WORKED, ids=[w[1] for w in WORKED])
def test_worked_frames_byte_exact(make, expected):
    assert make() == bytes.fromhex(expected)


@pytest.mark.parametrize("make,expected", WORKED)
def test_worked_frames_parse_back(make, expected):
    raw = bytes.fromhex(expected)
    frames = FrameParser().feed(raw)
    assert len(frames) == 1
    f = frames[0]
    assert (f.sensor_id, HEADER.pack(f.sensor_id, f.command, len(f.data))) == (1, raw[1:7])
    assert f.data == raw[7:-4]


def test_generic_encoder_matches_helpers():
    assert encode_frame(1, Command.GOTO_COMMAND_MODE) == goto_command_mode(1)
    assert encode_u32(1, Command.SET_STREAM_FREQ, 100) == set_stream_freq(1, 100)


def test_lrc_is_plain_sum_without_start_byte():
    raw = encode_frame(0x1234, 0x00FF, b"\xff" * 3)
    body = raw[1:-4]
    assert struct.unpack("<H", raw[-4:-2])[0] == sum(body) & 0xFFFF


# --------------------------------------------------------------------------------------------
# Safety: factory reset and flash save


@pytest.mark.parametrize("data", [b"", b"\x00\x00\x00\x00"])
def test_encoder_refuses_restore_factory_value(data):
    with pytest.raises(LpmsError, match="RESTORE_FACTORY_VALUE"):
        encode_frame(1, 5, data)
    with pytest.raises(LpmsError, match="RESTORE_FACTORY_VALUE"):
        encode_frame(0, Command.RESTORE_FACTORY_VALUE, data)
    with pytest.raises(LpmsError):
        encode_u32(1, 5, 0)


def test_flash_save_needs_explicit_flag():
    with pytest.raises(LpmsError, match="WRITE_REGISTERS"):
        encode_frame(1, 4)
    with pytest.raises(LpmsError, match="save_to_flash"):
        write_registers(1)
    with pytest.raises(LpmsError, match="save_to_flash"):
        write_registers(1, save_to_flash=1)  # truthy is not explicit


def test_no_helper_emits_command_4_or_5():
    helpers = [
        goto_command_mode, goto_stream_mode, get_imu_transmit_data, get_stream_freq,
        get_degrad_output, get_lpbus_data_precision, get_uart_baudrate,
        get_sensor_model, get_firmware_info,
    ]
    for h in helpers:
        cmd = struct.unpack_from("<H", h(1), 3)[0]
        assert cmd not in (4, 5), h.__name__


@pytest.mark.parametrize(
    "call",
    [
        lambda: set_stream_freq(1, 200),
        lambda: baud_parameter(9600, "literal"),
        lambda: baud_parameter(115200, "hex"),
        lambda: encode_frame(70000, 6),
        lambda: encode_frame(1, 6, b"x" * 70000),
        lambda: encode_u32(1, 34, -1),
        lambda: set_imu_transmit_data(1, 1 << 2),
    ],
)
def test_bad_requests_name_the_problem(call):
    with pytest.raises(LpmsError):
        call()


# --------------------------------------------------------------------------------------------
# Masks and replies


def test_mask_0x3882_is_lps_example():
    assert fields_from_mask(0x3882) == (
        "acc_calibrated", "gyro_align_calibrated", "quaternion", "euler", "linear_acc",
    )
    assert mask_from_fields(["quaternion", "acc_calibrated", "euler", "linear_acc",
                               "gyro_align_calibrated"]) == 0x3882


def test_mask_bits_match_be1_table():
    expected = {
        "acc_raw": 0, "acc_calibrated": 1, "gyro_raw": 3, "gyro_bias_calibrated": 5,
        "gyro_align_calibrated": 7, "angular_velocity": 10, "quaternion": 11, "euler": 12,
        "linear_acc": 13, "temperature": 16,
    }
    for name, bit in expected.items():
        assert mask_from_fields([name]) == 1 << bit
        assert fields_from_mask(1 << bit) == (name,)


@pytest.mark.parametrize("bit", [2, 4, 6, 8, 9, 14, 15, 17, 31])
def test_reserved_bits_refused(bit):
    with pytest.raises(LpmsError, match=f"bits \\[{bit}\\]"):
        fields_from_mask(1 << bit | 0x2)


def test_unknown_field_name_lists_allowed():
    with pytest.raises(LpmsError, match="mag_raw.*allowed"):
        mask_from_fields(["mag_raw"])


def test_reply_decoding():
    assert reply_u32(Frame(1, 35, struct.pack("<I", 500))) == 500
    with pytest.raises(LpmsError, match="4 data bytes"):
        reply_u32(Frame(1, 35, b"\x01\x02"))
    text = b"BE2-1.1.2-20210816".ljust(24, b"\x00")
    assert reply_text(Frame(1, 21, text)) == "BE2-1.1.2-20210816"
    assert reply_text(Frame(1, 20, b"LPMS-BE1\x00\x00junk")) == "LPMS-BE1"
    with pytest.raises(LpmsError, match="at most 24"):
        reply_text(Frame(1, 20, b"x" * 25))


def test_baud_reply_encodings():
    assert decode_baud_reply(115200) == (115200, "literal")
    assert decode_baud_reply(3) == (115200, "index")
    assert decode_baud_reply(7) == (921600, "index")
    with pytest.raises(LpmsError, match="neither"):
        decode_baud_reply(9600)


# --------------------------------------------------------------------------------------------
# Data packets, constructed by hand (struct), not with encode_packet

G = GRAVITY


def _f32_packet(ts, acc_g, gyro_dps, quat_wxyz):
    return struct.pack("<I3f3f4f", ts, *acc_g, *gyro_dps, *quat_wxyz)


def test_decode_float32_degrees():
    mask = mask_from_fields(["acc_calibrated", "gyro_align_calibrated", "quaternion"])
    layout = PacketLayout(mask, Precision.FLOAT32, AngleUnit.DEG)
    assert layout.data_len == 4 + 10 * 4
    c, s = math.cos(0.25), math.sin(0.25)
    data = _f32_packet(1234, (0.0, 0.5, -1.0), (90.0, -180.0, 0.0), (c, 0.0, 0.0, s))
    smp = layout.decode(data, t=7.5)
    assert smp.t == 7.5 and smp.timestamp == 1234
    assert smp.acc == pytest.approx((0.0, 0.5 * G, -G), rel=1e-6)
    assert smp.gyro == pytest.approx((math.pi / 2, -math.pi, 0.0), rel=1e-6)
    assert smp.quat == pytest.approx((0.0, 0.0, s, c), rel=1e-6)  # (x,y,z,w)
    assert smp.euler is None and smp.temperature is None


def test_decode_float32_radians_all_fields():
    mask = mask_from_fields([f.name for f in FIELDS])
    layout = PacketLayout(mask, Precision.FLOAT32, AngleUnit.RAD)
    vals = [
        0.1, 0.2, 1.0,  # acc raw (g)
        0.0, 0.0, 1.0,  # acc cal
        0.5, 0.6, 0.7,  # gyro raw (rad/s)
        0.4, 0.5, 0.6,  # gyro bias
        0.3, 0.2, 0.1,  # gyro align
        1.0, -1.0, 2.0,  # angular velocity
        0.5, 0.5, 0.5, 0.5,  # quat w x y z
        0.1, -0.2, 3.0,  # euler rad
        0.0, 0.0, -1.0,  # linear acc g
        36.5,  # temperature
    ]
    smp = layout.decode(struct.pack("<I" + "f" * len(vals), 99, *vals))
    assert smp.acc_raw == pytest.approx((0.1 * G, 0.2 * G, G), rel=1e-6)
    assert smp.gyro_raw == pytest.approx((0.5, 0.6, 0.7), rel=1e-6)
    assert smp.gyro_bias_calibrated == pytest.approx((0.4, 0.5, 0.6), rel=1e-6)
    assert smp.gyro == pytest.approx((0.3, 0.2, 0.1), rel=1e-6)
    assert smp.angular_velocity == pytest.approx((1.0, -1.0, 2.0), rel=1e-6)
    assert smp.quat == pytest.approx((0.5, 0.5, 0.5, 0.5), rel=1e-6)
    assert smp.euler == pytest.approx((0.1, -0.2, 3.0), rel=1e-6)
    assert smp.linear_acc == pytest.approx((0.0, 0.0, -G), rel=1e-6)
    assert smp.temperature == pytest.approx(36.5, rel=1e-6)


def test_decode_fixed16_degree_divisors():
    mask = mask_from_fields(
        ["acc_calibrated", "gyro_align_calibrated", "angular_velocity", "quaternion", "euler",
         "temperature"]
    )
    layout = PacketLayout(mask, Precision.FIXED16, AngleUnit.DEG)
    assert layout.data_len == 4 + 2 * (3 + 3 + 3 + 4 + 3 + 1)
    raw = struct.pack(
        "<I3h3h3h4h3hh",
        0xFFFFFFF0,  # timestamp stays uint32 in 16-bit mode
        1000, -500, 16000,  # acc / 1000 g
        900, -18000, 5,  # gyro / 10 dps
        9000, -100, 0,  # angular velocity / 100 dps
        10000, 0, 0, 0,  # quat w,x,y,z / 10000
        9000, -4500, 18000,  # euler / 100 deg
        2550,  # temperature / 100 C
    )
    smp = layout.decode(raw)
    assert smp.timestamp == 0xFFFFFFF0
    assert smp.acc == pytest.approx((G, -0.5 * G, 16 * G))
    assert smp.gyro == pytest.approx((math.radians(90), math.radians(-1800), math.radians(0.5)))
    assert smp.angular_velocity == pytest.approx((math.radians(90), math.radians(-1), 0.0))
    assert smp.quat == pytest.approx((0.0, 0.0, 0.0, 1.0))
    assert smp.euler == pytest.approx((math.radians(90), math.radians(-45), math.radians(180)))
    assert smp.temperature == pytest.approx(25.5)


def test_decode_fixed16_radian_divisors():
    mask = mask_from_fields(["gyro_raw", "angular_velocity", "euler", "quaternion"])
    layout = PacketLayout(mask, Precision.FIXED16, AngleUnit.RAD)
    raw = struct.pack(
        "<I3h3h4h3h", 7,
        314, -100, 1,  # gyro / 100 rad/s (the BE's gyro is IG1's second gyro)
        250, 0, -250,  # angular velocity / 100 rad/s
        7071, 0, 7071, 0,  # quat w x y z / 10000
        31416, -15708, 0,  # euler / 10000 rad
    )
    smp = layout.decode(raw)
    assert smp.gyro_raw == pytest.approx((3.14, -1.0, 0.01))
    assert smp.angular_velocity == pytest.approx((2.5, 0.0, -2.5))
    assert smp.euler == pytest.approx((3.1416, -1.5708, 0.0))
    r = 1 / math.sqrt(2)
    assert smp.quat == pytest.approx((0.0, r, 0.0, r), abs=1e-9)
    assert math.isclose(sum(v * v for v in smp.quat), 1.0, rel_tol=1e-12)


@pytest.mark.parametrize(
    "vals,reason",
    [
        ((float("nan"), 0, 0, 0, 0, 0, 1, 0, 0, 0), "non_finite"),
        ((0, 0, float("inf"), 0, 0, 0, 1, 0, 0, 0), "non_finite"),
        ((0, 0, 18.0, 0, 0, 0, 1, 0, 0, 0), "range"),  # 18 g > 16 g * 1.1
        ((0, 0, 1, 2300.0, 0, 0, 1, 0, 0, 0), "range"),  # dps
        ((0, 0, 1, 0, 0, 0, 0.5, 0, 0, 0), "quat_norm"),
        ((0, 0, 1, 0, 0, 0, 0, 0, 0, 0), "quat_norm"),
    ],
)
def test_implausible_packets_rejected(vals, reason):
    mask = mask_from_fields(["acc_calibrated", "gyro_align_calibrated", "quaternion"])
    layout = PacketLayout(mask, Precision.FLOAT32, AngleUnit.DEG)
    with pytest.raises(PacketRejected) as e:
        layout.decode(struct.pack("<I10f", 1, *vals))
    assert e.value.reason == reason


def test_wrong_length_rejected():
    layout = PacketLayout(0x3882, Precision.FLOAT32, AngleUnit.DEG)
    assert layout.data_len == 4 + 4 * (3 + 3 + 4 + 3 + 3)
    good = encode_packet(layout, 1, {
        "acc_calibrated": (0, 0, 1), "gyro_align_calibrated": (0, 0, 0),
        "quaternion": (1, 0, 0, 0), "euler": (0, 0, 0), "linear_acc": (0, 0, 0),
    })
    layout.decode(good)
    for bad in (good[:-1], good + b"\x00", b""):
        with pytest.raises(PacketRejected) as e:
            layout.decode(bad)
        assert e.value.reason == "length"


def test_bandwidth_example_sizes():
    """lpms/PROTOCOL.md section 5: acc cal, gyro cal, quat, euler = 67 B (float) / 41 B (fixed) frames."""
    mask = mask_from_fields(["acc_calibrated", "gyro_align_calibrated", "quaternion", "euler"])
    assert PacketLayout(mask, Precision.FLOAT32, 1).data_len + OVERHEAD == 67
    assert PacketLayout(mask, Precision.FIXED16, 1).data_len + OVERHEAD == 41


# --------------------------------------------------------------------------------------------
# Stream parser: deterministic cases


def _accounted(p: FrameParser) -> None:
    c = p.counters
    assert c.bytes_fed == c.bytes_in_frames + c.bytes_dropped + p.buffered


def test_parser_byte_by_byte_and_garbage():
    stream = b"\x00\xff\x0d\x0a" + goto_command_mode(1) + b"zz" + set_stream_freq(1, 500)
    p = FrameParser()
    frames = [f for b in stream for f in p.feed(bytes([b]))]
    assert [f.command for f in frames] == [6, 34]
    assert frames[1].data == struct.pack("<I", 500)
    assert p.counters.garbage_bytes == 6 and p.counters.frames_ok == 2
    _accounted(p)


def test_parser_bad_checksum_then_good():
    bad = bytearray(set_stream_freq(1, 100))
    bad[8] ^= 0x01
    p = FrameParser()
    frames = p.feed(bytes(bad) + goto_stream_mode(1))
    assert [f.command for f in frames] == [7]
    assert p.counters.bad_checksum == 1
    _accounted(p)


def test_parser_truncated_frame_then_good():
    full = set_imu_transmit_data(1, 0x3882)
    p = FrameParser()
    frames = p.feed(full[:9] + goto_command_mode(1) + goto_stream_mode(1))
    assert [f.command for f in frames] == [6, 7]
    assert p.counters.resyncs >= 1
    _accounted(p)


def test_parser_real_frame_inside_corrupt_one():
    """A header announcing 20 bytes swallows a real frame; the resync must find it."""
    inner = goto_command_mode(1)
    fake = b"\x3a\x01\x00\x09\x00\x14\x00" + inner + b"\x00" * 13
    p = FrameParser()
    frames = p.feed(fake)
    assert [f.command for f in frames] == [6]
    _accounted(p)


def test_parser_absurd_length_does_not_wait():
    p = FrameParser(max_data_len=64)
    frames = p.feed(b"\x3a\x01\x00\x09\x00\xff\x7f" + goto_stream_mode(1))
    assert [f.command for f in frames] == [7]
    assert p.counters.bad_length == 1
    _accounted(p)


def test_parser_partial_frame_waits_and_reset_counts():
    raw = set_stream_freq(1, 100)
    p = FrameParser()
    assert p.feed(raw[:-1]) == []
    assert p.buffered == len(raw) - 1
    _accounted(p)
    p.reset()
    assert p.buffered == 0 and p.counters.flushed_bytes == len(raw) - 1
    _accounted(p)
    assert p.feed(raw)[0].command == 34


# --------------------------------------------------------------------------------------------
# Property tests

frames_st = st.builds(
    lambda sid, cmd, data: _encode(sid, cmd, data),
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFFFF),
    st.binary(max_size=80),
)


def _reference_parse(stream: bytes, max_len: int) -> list[tuple[int, int, bytes]]:
    """Spec of the parser: at each offset take a valid frame if one starts there, else step 1."""
    out, i = [], 0
    while i < len(stream):
        if stream[i] == 0x3A and i + 7 <= len(stream):
            sid, cmd, n = struct.unpack_from("<HHH", stream, i + 1)
            end = i + 11 + n
            if n <= max_len and end <= len(stream):
                lrc_ok = sum(stream[i + 1 : i + 7 + n]) & 0xFFFF == struct.unpack_from(
                    "<H", stream, i + 7 + n)[0]
                if lrc_ok and stream[end - 2 : end] == b"\r\n":
                    out.append((sid, cmd, stream[i + 7 : i + 7 + n]))
                    i = end
                    continue
        i += 1
    return out


def _chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    idx = sorted({c % (len(data) + 1) for c in cuts})
    bounds = [0, *idx, len(data)]
    return [data[a:b] for a, b in zip(bounds, bounds[1:])]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600), st.lists(st.integers(0, 10_000), max_size=8))
def test_any_stream_never_raises_and_counts_every_byte(stream, cuts):
    p = FrameParser(max_data_len=64)
    for chunk in _chunks(stream, cuts):
        p.feed(chunk)
        _accounted(p)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.one_of(frames_st, st.binary(max_size=30)), max_size=12),
    st.lists(st.integers(0, 10_000), max_size=8),
)
def test_parser_equals_reference_model(parts, cuts):
    stream = b"".join(parts)
    p = FrameParser(max_data_len=80)
    got = [(f.sensor_id, f.command, f.data) for c in _chunks(stream, cuts) for f in p.feed(c)]
    # Once the tail cannot hold a complete frame, both agree on everything before it.
    tail = b"\x00" * (80 + 11)
    got += [(f.sensor_id, f.command, f.data) for f in p.feed(tail)]
    assert got == _reference_parse(stream + tail, 80)
    _accounted(p)


@settings(max_examples=300, deadline=None)
@given(
    st.binary(max_size=64),
    st.integers(0, 0xFFFF),
    st.sampled_from([0, 9, 31, 35]),
    st.binary(max_size=40),
    st.lists(st.integers(0, 10_000), max_size=6),
)
def test_next_good_frame_after_arbitrary_corruption(garbage, sid, cmd, data, cuts):
    good = _encode(sid, cmd, data)
    # A frame with CR LF inside could be the end of a bogus frame that started in the garbage.
    assume(b"\r\n" not in good[:-2])
    p = FrameParser(max_data_len=64)
    stream = garbage + good + b"\x00" * (64 + 11)
    frames = [f for c in _chunks(stream, cuts) for f in p.feed(c)]
    assert frames and frames[-1] == Frame(sid, cmd, data)
    _accounted(p)


layouts_st = st.builds(
    PacketLayout,
    st.lists(st.sampled_from([f.name for f in FIELDS]), min_size=0, max_size=10).map(
        mask_from_fields),
    st.sampled_from(list(Precision)),
    st.sampled_from(list(AngleUnit)),
)


def _in_physical_range(s: ImuSample) -> bool:
    acc_lim = 17.0 * G * 1.1
    gyro_lim = math.radians(2000) * 1.1
    vecs = [(s.acc, acc_lim), (s.acc_raw, acc_lim), (s.linear_acc, acc_lim),
            (s.gyro, gyro_lim), (s.gyro_raw, gyro_lim), (s.gyro_bias_calibrated, gyro_lim),
            (s.angular_velocity, gyro_lim), (s.euler, math.pi * 1.1)]
    ok = all(v is None or all(math.isfinite(x) and abs(x) <= lim for x in v) for v, lim in vecs)
    if s.quat is not None:
        ok &= math.isclose(math.sqrt(sum(x * x for x in s.quat)), 1.0, rel_tol=1e-9)
    if s.temperature is not None:
        ok &= -60.0 <= s.temperature <= 150.0
    return ok


@settings(max_examples=400, deadline=None)
@given(layouts_st, st.data())
def test_decoded_samples_always_physical(layout, data):
    blob = data.draw(st.one_of(
        st.binary(min_size=layout.data_len, max_size=layout.data_len),
        st.binary(max_size=120),
    ))
    try:
        smp = layout.decode(blob)
    except PacketRejected as e:
        assert e.reason in REJECT_REASONS
        return
    assert _in_physical_range(smp)


finite = st.floats(-0.9, 0.9, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(layouts_st, st.integers(0, 0xFFFFFFFF), st.data())
def test_encode_decode_roundtrip(layout, ts, data):
    values = {}
    for name in layout.fields:
        spec = FIELD_BY_NAME[name]
        if spec.kind == "quat":
            q = data.draw(st.lists(finite, min_size=4, max_size=4))
            assume(sum(x * x for x in q) > 0.1)
            n = math.sqrt(sum(x * x for x in q))
            values[name] = [x / n for x in q]
        else:
            values[name] = data.draw(st.lists(finite, min_size=spec.count, max_size=spec.count))
    smp = layout.decode(encode_packet(layout, ts, values))
    assert smp.timestamp == ts
    tol = 2e-3 if layout.precision is Precision.FIXED16 else 1e-6
    if "quaternion" in values:
        w, x, y, z = values["quaternion"]
        assert smp.quat == pytest.approx((x, y, z, w), abs=tol * 2)
    if "acc_calibrated" in values:
        assert smp.acc == pytest.approx([v * G for v in values["acc_calibrated"]], abs=tol * G)
    if "gyro_align_calibrated" in values:
        scale = 1.0 if layout.unit is AngleUnit.RAD else DEG
        step = 0.01 if layout.unit is AngleUnit.RAD else 0.1 * DEG
        exp = [v * scale for v in values["gyro_align_calibrated"]]
        prec = step if layout.precision is Precision.FIXED16 else 1e-6
        assert smp.gyro == pytest.approx(exp, abs=prec)


def test_config_field_table_agrees_with_codec():
    """onboard.config validates output_fields and bandwidth with its own copy of the bit table
    (lpms/PROTOCOL.md section 4)."""
    import onboard.config as config

    assert config.LPMS_OUTPUT_FIELDS == {f.name: (f.bit, f.count) for f in FIELDS}
    cfg = config.load_device("imu", config.DEFAULT_CONFIG_DIR / "devices" / "lpms_be1.yaml")
    for precision in ("float32", "fixed16"):
        c = config.with_overrides(cfg, {"precision": precision})
        layout = PacketLayout(mask_from_fields(c.output_fields), Precision[precision.upper()], 1)
        assert c.frame_bytes == layout.data_len + OVERHEAD
        assert c.output_mask == layout.mask
