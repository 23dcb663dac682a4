"""AK60-6 MIT codec: byte-exact against onboard/drivers/ak60/PROTOCOL.md section 4, saturation,
properties, cross-check."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.drivers.ak60 import codec as ak60
from onboard.drivers.ak60.codec import (ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, SET_ZERO, MitCodec, error_name,
                          float_to_uint, uint_to_float)

CFG = Path(__file__).resolve().parents[1] / "firmware_cfg"
CODEC = MitCodec(12.5, 45.0, 15.0, 500.0, 5.0, temperature_offset_c=-40.0)
SPECIAL_FRAMES = (ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, SET_ZERO)


def _uints(p, v, kp, kd, t):
    """The five saturated field codes by the firmware's own mapping: the reference the codec's
    fast packer must equal (p 16 bit; v, kp, kd, t 12 bit)."""
    return (float_to_uint(p, -CODEC.p_max, CODEC.p_max, 16),
            float_to_uint(v, -CODEC.v_max, CODEC.v_max, 12),
            float_to_uint(kp, 0.0, CODEC.kp_max, 12),
            float_to_uint(kd, 0.0, CODEC.kd_max, 12),
            float_to_uint(t, -CODEC.t_max, CODEC.t_max, 12))


def _is_special(data):
    return bytes(data) in SPECIAL_FRAMES


WORKED = [  # ak60/PROTOCOL.md section 4 (constants P +-12.5, V +-45, T +-15, Kp 0-500, Kd 0-5)
    ((0, 0, 5, 1, 0), (32767, 2047, 40, 819, 2047), "7F FF 7F F0 28 33 37 FF"),
    ((1.0, 2.0, 20, 0.5, 1.5), (35388, 2138, 163, 409, 2252), "8A 3C 85 A0 A3 19 98 CC"),
    ((-3.14159, 0, 0, 0, -2.0), (24532, 2047, 0, 0, 1774), "5F D4 7F F0 00 00 06 EE"),
]


@pytest.mark.parametrize("args, uints, hexdata", WORKED)
def test_worked_commands_byte_exact(args, uints, hexdata):
    assert _uints(*args) == uints
    assert CODEC.encode_command(*args) == bytes.fromhex(hexdata)
    assert ak60.encode_command(CODEC, *args) == bytes.fromhex(hexdata)


def test_worked_reply():
    r = CODEC.decode_reply(bytes.fromhex("01 80 00 7F F8 01 32 00"))
    assert r.motor_id == 1
    assert r.position == pytest.approx(0.00019, abs=1e-5)
    assert r.velocity == pytest.approx(-0.011, abs=1e-3)
    assert r.torque == pytest.approx(0.011, abs=1e-3)
    assert r.temperature_c == 0x32 - 40.0
    assert r.error == 0 and error_name(r.error) == "none"


def test_dlc6_reply_has_no_temperature():
    r = CODEC.decode_reply(bytes.fromhex("02 80 00 7F F8 01"))
    assert r.motor_id == 2 and r.temperature_c is None and r.error == 0


@pytest.mark.parametrize("n", [0, 1, 5, 7])
def test_wrong_length_is_not_a_reply(n):
    assert CODEC.decode_reply(bytes(n)) is None


def test_special_frames():
    assert ENTER_MOTOR_MODE.hex() == "fffffffffffffffc"
    assert EXIT_MOTOR_MODE.hex() == "fffffffffffffffd"
    assert SET_ZERO.hex() == "fffffffffffffffe"
    assert _is_special(SET_ZERO) and not _is_special(bytes(8))


def test_error_names():
    assert error_name(ak60.ERROR_OVER_TEMPERATURE) == "over-temperature"
    assert "unknown" in error_name(99) and "99" in error_name(99)


def test_out_of_range_saturates_never_wraps():
    top = _uints(1e9, 1e9, 1e9, 1e9, 14.0)
    assert top[:4] == (65535, 4095, 4095, 4095)
    assert _uints(-1e9, -1e9, -5, -5, -1e9) == (0, 0, 0, 0, 0)
    assert _uints(math.inf, -math.inf, 0, 0, 0)[:2] == (65535, 0)
    # just past the range must saturate at the extreme code, not wrap to the other end
    assert _uints(12.5001, 0, 0, 0, 0)[0] == 65535
    assert _uints(0, 0, 0, 0, -15.0001)[4] == 0


@pytest.mark.parametrize("t_code", [0xFFC, 0xFFD, 0xFFE])
def test_full_scale_command_never_becomes_a_special_frame(t_code):
    t = uint_to_float(t_code, -15, 15, 12) + 1e-6
    assert _uints(99, 99, 999, 99, t)[4] == t_code
    data = CODEC.encode_command(99, 99, 999, 99, t)
    assert not _is_special(data)
    assert data[:6] == b"\xff" * 6 and data[6] >> 4 == 0xE  # lost one kd code only


@pytest.mark.parametrize("field", range(5))
def test_nan_refused_with_field_values(field):
    args = [0.0] * 5
    args[field] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        CODEC.encode_command(*args)
    with pytest.raises(ValueError, match="NaN"):
        float_to_uint(math.nan, -1, 1, 12)


def test_bad_ranges_are_named():
    with pytest.raises(ValueError, match="v_max"):
        MitCodec(12.5, 0.0, 15, 500, 5)


def test_from_config_uses_firmware_constants():
    config = pytest.importorskip("onboard.config")
    ak = config.load_device("tail_motors", CFG / "devices" / "ak60_6.yaml")
    codec = MitCodec.from_config(ak)
    assert (codec.p_max, codec.v_max, codec.t_max) == (12.5, 45.0, 15.0)
    assert codec.temperature_offset_c == ak.temperature_offset_c
    for args, _, hexdata in WORKED:
        assert codec.encode_command(*args) == bytes.fromhex(hexdata)


finite = st.floats(allow_nan=False, allow_infinity=True, width=64)


@given(finite, finite, finite, finite, finite)
def test_encoder_equals_reference_mapping(p, v, kp, kd, t):
    """The fast packer and the reference float_to_uint agree bit for bit, and the packing is
    the layout of ak60/PROTOCOL.md section 2."""
    data = CODEC.encode_command(p, v, kp, kd, t)
    u = _uints(p, v, kp, kd, t)
    word = int.from_bytes(data, "big")
    fields = (word >> 48, (word >> 36) & 0xFFF, (word >> 24) & 0xFFF, (word >> 12) & 0xFFF,
              word & 0xFFF)
    if not _is_special((
            (u[0] << 48) | (u[1] << 36) | (u[2] << 24) | (u[3] << 12) | u[4]).to_bytes(8, "big")):
        assert fields == u


@given(finite)
def test_torque_encoder_equals_the_full_encoder(t):
    assert CODEC.encode_torque(t) == CODEC.encode_command(0.0, 0.0, 0.0, 0.0, t)


def test_torque_encoder_refuses_nan():
    with pytest.raises(ValueError, match="NaN"):
        CODEC.encode_torque(float("nan"))


@given(st.floats(-12.5, 12.5), st.floats(-45, 45), st.floats(-15, 15))
def test_round_trip_within_one_code(p, v, t):
    """Command codes decoded with the reply mapping land within one resolution step below."""
    u = _uints(p, v, 0, 0, t)
    assert -1e-12 <= p - uint_to_float(u[0], -12.5, 12.5, 16) <= 25 / 65535 + 1e-12
    assert -1e-12 <= v - uint_to_float(u[1], -45, 45, 12) <= 90 / 4095 + 1e-12
    assert -1e-12 <= t - uint_to_float(u[4], -15, 15, 12) <= 30 / 4095 + 1e-12


@given(st.binary(min_size=0, max_size=12))
def test_any_bytes_decode_inside_physical_range_or_none(data):
    r = CODEC.decode_reply(data)
    if len(data) not in (6, 8):
        assert r is None
        return
    assert -12.5 <= r.position <= 12.5
    assert -45 <= r.velocity <= 45
    assert -15 <= r.torque <= 15
    assert r.motor_id == data[0]
    if len(data) == 8:
        assert -40 <= r.temperature_c <= 215 and 0 <= r.error <= 255


# ---- independent cross-check: dfki mini-cheetah-tmotor-python-can (PyPI
# mini-cheetah-motor-driver-socketcan). Its float_to_uint is the firmware formula (ak60/PROTOCOL.md
# section 4), unlike TMotorCANControl's encoder; we compare its full command path (clip, convert,
# BitArray packing) and its reply decoder. Its socket I/O is replaced by capture functions.

def _dfki_controller():
    canmotorlib = pytest.importorskip("motor_driver.canmotorlib")
    from bitstring import BitArray

    ctl = object.__new__(canmotorlib.CanMotorController)  # no socket
    ctl.motorParams = {"P_MIN": -12.5, "P_MAX": 12.5, "V_MIN": -45.0, "V_MAX": 45.0,
                       "KP_MIN": 0.0, "KP_MAX": 500.0, "KD_MIN": 0.0, "KD_MAX": 5.0,
                       "T_MIN": -15.0, "T_MAX": 15.0, "AXIS_DIRECTION": 1}
    for name, length in (("_p_des_BitArray", 16), ("_v_des_BitArray", 12),
                         ("_kp_BitArray", 12), ("_kd_BitArray", 12),
                         ("_tau_BitArray", 12), ("_cmd_bytes", 64), ("_recv_bytes", 48)):
        setattr(ctl, name, BitArray(uint=0, length=length))
    sent: list[bytes] = []
    ctl._send_can_frame = sent.append
    ctl._recv_can_frame = lambda: (0, 6, bytes.fromhex("01 80 00 7F F8 01"))
    return ctl, sent


def test_dfki_worked_examples():
    ctl, sent = _dfki_controller()
    for args, _, hexdata in WORKED:
        ctl.send_rad_command(*args)
        assert sent[-1] == bytes.fromhex(hexdata) == CODEC.encode_command(*args)


@settings(max_examples=60, deadline=None)
@given(st.floats(-12.5, 12.5), st.floats(-45, 45), st.floats(0, 500), st.floats(0, 5),
       st.floats(-15, 15))
def test_dfki_encoder_agrees(p, v, kp, kd, t):
    ctl, sent = _dfki_controller()
    ctl.send_rad_command(p, v, kp, kd, t)
    ours = CODEC.encode_command(p, v, kp, kd, t)
    if not _is_special(sent[-1]):   # dfki would send those as special frames
        assert sent[-1] == ours


@settings(max_examples=60, deadline=None)
@given(st.binary(min_size=6, max_size=6))
def test_dfki_decoder_agrees(data):
    ctl, _ = _dfki_controller()
    raw = ctl.decode_motor_status(data)
    p, v, t = ctl.convert_raw_to_physical_rad(*raw)
    r = CODEC.decode_reply(data)
    assert (r.position, r.velocity, r.torque) == pytest.approx((p, v, t), abs=1e-12)
