"""A1 low-level frames: the fact sheet's worked examples byte for byte, the SDK's CRC, clamping,
refusals, round trips, and the appendix C packer compiled and compared for random commands."""
from __future__ import annotations

import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.drivers.a1 import codec as C
from onboard.drivers.a1.crc import CrcTable, crc32_words

DATA = Path(__file__).parent / "data"
POSE = [-0.1, 0.8, -1.5, 0.1, 0.8, -1.5, -0.1, 1.0, -1.8, 0.1, 1.0, -1.8]
HIP_TAU = np.zeros(12)
HIP_TAU[[0, 6]], HIP_TAU[[3, 9]] = -0.65, 0.65
TAU_EST = [-0.65, 2, -5.5, 0.65, 2, -5.5, -0.65, 2, -5.5, 0.65, 2, -5.5]
# EX1 as printed in the fact sheet (bytes 0..323; 324..605 are zero, then the CRC)
EX1_HEAD = """
ff000000 00000000 00000a00 00000000 00000000 00800208 00000000 00000000
00000000 000a0000 00000000 00000000 80020800 00000000 00000000 00000000
0a000000 00000000 00000080 02080000 00000000 00000000 0000000a 00000000
00000000 00008002 08000000 00000000 00000000 00000a00 00000000 00000000
00800208 00000000 00000000 00000000 000a0000 00000000 00000000 80020800
00000000 00000000 00000000 0a000000 00000000 00000080 02080000 00000000
00000000 0000000a 00000000 00000000 00008002 08000000 00000000 00000000
00000a00 00000000 00000000 00800208 00000000 00000000 00000000 000a0000
00000000 00000000 80020800 00000000 00000000 00000000 0a000000 00000000
00000080 02080000 00000000 00000000 0000000a 00000000 00000000 00008002
08000000"""


def ex1() -> bytes:
    enc = C.CommandEncoder()
    enc.frame["motor"][12:] = 0          # EX1 leaves slots 12-19 all zero (mode 0)
    return enc.encode(C.MODE_SERVO, 0.0, 0.0, 0.0, 20.0, 0.5)


def ex2() -> bytes:
    return C.CommandEncoder().encode(C.MODE_SERVO, C.POS_STOP_F, C.VEL_STOP_F, 0.0, 0.0, 0.0)


def ex3() -> bytes:
    return C.CommandEncoder().encode(C.MODE_SERVO, POSE, 0.0, HIP_TAU, 60.0, 3.0)


def ex4() -> bytes:
    return C.StateEncoder().encode(q=POSE, tau_est=TAU_EST, temperature=40, quaternion=(1, 0, 0, 0),
                                   gyroscope=(0.01, -0.02, 0.005), accelerometer=(0.1, -0.05, 9.81),
                                   imu_temperature=35, foot_force=(180, 175, 210, 205),
                                   foot_force_est=(11, 12, 13, 14), tick=1_000_000)


def test_crc_check_value_and_table_match_the_sdk_routine() -> None:
    assert crc32_words([0]) == 0xC704DD7B
    assert CrcTable(1)(bytes(4)) == 0xC704DD7B


@settings(max_examples=60, deadline=None)
@given(st.binary(min_size=604, max_size=604))
def test_table_crc_equals_the_bitwise_routine(data: bytes) -> None:
    assert C.CMD_CRC(data) == crc32_words(struct.unpack("<151I", data))


@pytest.mark.parametrize("make,crc,at,motor0,m0_at", [
    (ex1, "86576 61f".replace(" ", ""), 606, "0a00000000000000000000800208" + "00" * 13, 10),
    (ex2, "2f695913", 606, "0ab9d2ff4e00007a46" + "00" * 18, 10),
    (ex3, "04e319d5", 606, "0acdccccbd000000005aff80073000" + "00" * 12, 10),
    (ex4, "1c11118c", 767, "0acdccccbd0000000000005affcdccccbd00000000000028" + "00" * 8, 63),
])
def test_worked_examples(make, crc: str, at: int, motor0: str, m0_at: int) -> None:
    frame = make()
    assert frame[at:at + 4].hex() == crc
    assert frame[m0_at:m0_at + len(motor0) // 2].hex() == motor0


def test_ex1_all_610_bytes() -> None:
    head = bytes.fromhex("".join(EX1_HEAD.split()))
    assert ex1() == head + bytes(606 - len(head)) + bytes.fromhex("8657661f")


def test_ex4_decodes_as_the_sdk_does() -> None:
    s = C.decode_state(ex4())
    assert s.tau_est[0] == -0.6484375 and s.q == pytest.approx(POSE, abs=1e-7)
    assert list(s.foot_force) == [180, 175, 210, 205] and s.tick == 1_000_000
    assert list(s.quaternion) == [1, 0, 0, 0] and s.accelerometer[2] == pytest.approx(9.81, abs=1e-6)


def test_bytes_outside_the_crc_are_not_checked() -> None:
    frame = bytearray(ex4())
    frame[765] ^= 1                     # 764..766 are not covered (the SDK agrees)
    C.decode_state(bytes(frame))
    frame[100] ^= 1
    with pytest.raises(C.FrameError) as err:
        C.decode_state(bytes(frame))
    assert err.value.kind == "crc"


@pytest.mark.parametrize("frame,kind", [
    (ex4()[:-1], "size"), (ex4() + b"\0", "size"), (b"", "size"), (bytes(771), "crc"), (ex3(), "size"),
])
def test_refused_state_frames(frame: bytes, kind: str) -> None:
    with pytest.raises(C.FrameError) as err:
        C.decode_state(frame)
    assert err.value.kind == kind


def test_wrong_level_flag_with_a_good_crc_is_refused() -> None:
    enc = C.StateEncoder()
    enc.frame["level_flag"] = 0x00      # HIGHLEVEL
    frame = enc.encode(q=POSE)
    with pytest.raises(C.FrameError, match="levelFlag 0x00") as err:
        C.decode_state(frame)
    assert err.value.kind == "level_flag"
    with pytest.raises(C.FrameError) as err:
        C.decode_cmd(bytes(610))        # the SDK's calloc'd first frames: CRC 0 is wrong
    assert err.value.kind == "crc"


def test_every_command_field_is_clamped_to_its_wire_range() -> None:
    enc = C.CommandEncoder()
    big = 1e40
    d = C.decode_cmd(enc.encode(C.MODE_SERVO, big, -big, 500.0, 1100.0, 5000.0))
    assert (d.q == C.F32_MAX).all() and (d.dq == -C.F32_MAX).all()
    assert (d.tau == C.TAU_WIRE_MAX).all() and (d.kp == C.KP_WIRE_MAX).all() and (d.kd == C.KD_WIRE_MAX).all()
    d = C.decode_cmd(enc.encode(C.MODE_BRAKE, 0.0, 0.0, -500.0, -3.0, -1.0))
    assert (d.tau == -C.TAU_WIRE_MAX).all() and (d.kp == 0).all() and (d.kd == 0).all() and (d.mode == 0).all()


def test_state_fields_are_clamped() -> None:
    s = C.decode_state(C.StateEncoder().encode(tau_est=-1e3, temperature=300, foot_force=(1e6, -1e6, 0, 1),
                                               accelerometer=(1e40, 0, 0), imu_temperature=-999))
    assert (s.tau_est == -C.TAU_WIRE_MAX).all() and (s.temperature == 127).all()
    assert list(s.foot_force) == [32767, -32768, 0, 1] and s.accelerometer[0] == C.F32_MAX


@pytest.mark.parametrize("field", range(5))
def test_non_finite_and_unknown_mode_are_refused(field: int) -> None:
    args = [0.0] * 5
    args[field] = float("nan")
    enc = C.CommandEncoder()
    with pytest.raises(ValueError, match="finite"):
        enc.encode(C.MODE_SERVO, *args)
    with pytest.raises(ValueError, match="mode"):
        enc.encode(7, 0.0, 0.0, 0.0, 0.0, 0.0)


f32s = st.floats(-1e6, 1e6, width=32)
twelve = lambda s: st.lists(s, min_size=12, max_size=12)  # noqa: E731


@settings(max_examples=80, deadline=None)
@given(twelve(f32s), twelve(f32s), twelve(st.floats(-127, 127)), twelve(st.floats(0, 1023)),
       twelve(st.floats(0, 2047)), st.sampled_from([C.MODE_SERVO, C.MODE_BRAKE]))
def test_command_round_trip(q, dq, tau, kp, kd, mode) -> None:
    d = C.decode_cmd(C.CommandEncoder().encode(mode, q, dq, tau, kp, kd))
    assert list(d.q) == q and list(d.dq) == dq and (d.mode == mode).all()
    for got, x, scale in ((d.tau, tau, 256), (d.kp, kp, 32), (d.kd, kd, 16)):
        want = np.trunc(np.float32(x) * np.float32(scale)) / scale
        assert np.array_equal(got, want)


@settings(max_examples=60, deadline=None)
@given(twelve(f32s), twelve(f32s), twelve(st.floats(-127, 127)), st.lists(f32s, min_size=13, max_size=13),
       st.lists(st.integers(-32768, 32767), min_size=4, max_size=4), st.integers(0, 2**32 - 1))
def test_state_round_trip(q, dq, tau, imu, ff, tick) -> None:
    frame = C.StateEncoder().encode(q=q, dq=dq, tau_est=tau, quaternion=imu[0:4], gyroscope=imu[4:7],
                                    accelerometer=imu[7:10], rpy=imu[10:13], foot_force=ff, tick=tick)
    s = C.decode_state(frame)
    assert list(s.q) == q and list(s.dq) == dq and list(s.foot_force) == ff and s.tick == tick
    assert list(np.concatenate([s.quaternion, s.gyroscope, s.accelerometer, s.rpy])) == imu
    assert np.array_equal(s.tau_est, np.trunc(np.float32(tau) * np.float32(256)) / 256)


# ------------------------------------------------------------- the appendix C program (gcc)
@pytest.fixture(scope="module")
def appendix(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("no gcc on this machine: the appendix C program cannot be compiled")
    out = tmp_path_factory.mktemp("a1crc")
    examples, packer = out / "a1crc", out / "a1crc_cmd"
    subprocess.run([gcc, "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(examples), str(DATA / "a1crc.c")], check=True)
    subprocess.run([gcc, "-O2", "-Wall", "-Wextra", "-I", str(DATA), "-o", str(packer),
                    str(DATA / "a1crc_cmd.c")], check=True)
    return examples, packer


def test_appendix_program_frames_equal_ours(appendix) -> None:
    examples, _ = appendix
    lines = subprocess.run([str(examples), "--hex"], check=True, capture_output=True, text=True).stdout.split("\n")
    frames = dict(line.split() for line in lines if line)
    ex1_c = bytes.fromhex(frames["EX1"])
    assert ex1_c == ex1()
    assert bytes.fromhex(frames["EX2"]) == ex2()
    assert bytes.fromhex(frames["EX3"]) == ex3()
    assert bytes.fromhex(frames["EX4"]) == ex4()


def test_random_commands_pack_like_the_appendix_program(appendix) -> None:
    _, packer = appendix
    rng = np.random.default_rng(15)
    commands, lines = [], []
    for _ in range(200):
        mode = rng.choice([C.MODE_SERVO, C.MODE_BRAKE], 12)
        cols = [rng.uniform(-5, 5, 12), rng.uniform(-30, 30, 12), rng.uniform(-127, 127, 12),
                rng.uniform(0, 1023, 12), rng.uniform(0, 2047, 12)]
        commands.append((mode, *cols))
        f32 = [np.float32(c) for c in cols]
        lines.append(" ".join(f"{int(mode[i])} " + " ".join(float(c[i]).hex() for c in f32) for i in range(12)))
    out = subprocess.run([str(packer)], input="\n".join(lines) + "\n", check=True, capture_output=True,
                         text=True).stdout.split()
    enc = C.CommandEncoder()
    assert len(out) == len(commands)
    for hexframe, (mode, *cols) in zip(out, commands):
        assert enc.encode(mode, *cols) == bytes.fromhex(hexframe)
