"""The .tlib plan-library format: exact round trips, and every kind of bad file refused cleanly."""
from __future__ import annotations

import hashlib
import json
import os
import struct
import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onboard.plans import arrays as codecs
from onboard.plans.records import TAIL_DIMS, LibraryError, Plan, quantize_gains
from onboard.plans.tlib import ARRAY_ORDER, decode_library, encode_library, load_library, write_library
from onboard.plans.validation import GAIN_BOUND, Limits
from tests.plan_builders import A1_LIMITS, make_library, make_plan, with_plan

SMALL = make_library([make_plan("a", "2dof", n=3), make_plan("b", "3dof", (0.2, -0.3, 0.4), n=2)])
SMALL_BYTES = encode_library(SMALL, limits=A1_LIMITS)


# --- an independent reading of the layout, to craft files the encoder would never write -------

def split(data: bytes) -> tuple[dict, bytearray]:
    magic, version, reserved, header_len = struct.unpack_from("<4sHHI", data)
    header = json.loads(data[12:12 + header_len])
    start = 12 + header_len + (-(12 + header_len) % 8)
    return header, bytearray(data[start:-32])


def assemble(header: dict, payload: bytes, version: int = 2, magic: bytes = b"TLIB", raw_header: bytes | None = None,
             padding: bytes | None = None) -> bytes:
    hb = json.dumps(header).encode() if raw_header is None else raw_header
    body = struct.pack("<4sHHI", magic, version, 0, len(hb)) + hb
    body += (b"\0" * (-len(body) % 8)) if padding is None else padding
    body += bytes(payload)
    return body + hashlib.sha256(body).digest()


def set_value(data: bytes, plan: int, key: str, index: tuple[int, ...], value: float) -> bytes:
    """A file whose array element is changed (its stream re-encoded, the layout and checksum
    re-computed): the content checks must catch it."""
    header, payload = split(data)
    streams, offset = [], 0
    for i, entry in enumerate(header["plans"]):
        for k in ARRAY_ORDER:
            desc = entry["arrays"][k]
            blob = bytes(payload[desc["offset"]:desc["offset"] + desc["nbytes"]])
            if (i, k) == (plan, key):
                values = codecs.decode(desc["codec"], blob, tuple(desc["shape"]), k).copy()
                values[index] = value
                blob = codecs.encode(desc["codec"], values)
            desc.update(offset=offset, nbytes=len(blob))
            streams.append(blob)
            offset += len(blob)
    header["payload_bytes"] = offset
    return assemble(header, b"".join(streams))


def refused(data: bytes, match: str, **kwargs) -> None:
    with pytest.raises(LibraryError, match=match):
        decode_library(data, **kwargs)


# --- round trips ------------------------------------------------------------------------------

def test_round_trip_is_exact_for_both_tails():
    back = decode_library(SMALL_BYTES, limits=A1_LIMITS)
    assert back == SMALL
    assert back.plans[1].xs.shape == (3, 19) and back.plans[1].K.shape == (2, 3, 18)
    assert back.plans[0].xs.shape == (4, 17) and back.plans[0].K.shape == (3, 2, 16)
    for key in ("t", "xs", "us", "K", "length"):
        assert getattr(back.plans[0], key).tobytes() == getattr(SMALL.plans[0], key).tobytes()


def test_layout_matches_the_documented_byte_layout():
    magic, version, reserved, header_len = struct.unpack_from("<4sHHI", SMALL_BYTES)
    assert (magic, version, reserved) == (b"TLIB", 2, 0)
    header = json.loads(SMALL_BYTES[12:12 + header_len].decode("utf-8"))
    start = 12 + header_len + (-(12 + header_len) % 8)
    assert start % 8 == 0
    assert len(SMALL_BYTES) == start + header["payload_bytes"] + 32
    assert SMALL_BYTES[-32:] == hashlib.sha256(SMALL_BYTES[:-32]).digest()
    t_desc = header["plans"][0]["arrays"]["t"]
    assert t_desc == {"codec": "f8z", "shape": [4], "offset": 0, "nbytes": t_desc["nbytes"]}
    # zlib of the byte-shuffled float64s: byte k of every value together
    shuffled = zlib.decompress(SMALL_BYTES[start:start + t_desc["nbytes"]])
    t = np.frombuffer(np.frombuffer(shuffled, np.uint8).reshape(8, 4).T.tobytes(), "<f8")
    assert np.array_equal(t, SMALL.plans[0].t)
    k_desc = header["plans"][0]["arrays"]["K"]
    raw = zlib.decompress(SMALL_BYTES[start + k_desc["offset"]:start + k_desc["offset"] + k_desc["nbytes"]])
    n, nu, nd = k_desc["shape"]
    steps = np.frombuffer(raw[:8 * nu * nd], "<f8").reshape(nu, nd)
    deltas = np.frombuffer(np.frombuffer(raw[8 * nu * nd:], np.uint8).reshape(4, -1).T.tobytes(), "<i4")
    q = (np.cumsum(deltas.reshape(n, nu, nd).astype(np.int64), axis=0) + 2**31) % 2**32 - 2**31  # mod 2**32
    K = q * steps
    assert np.array_equal(K, SMALL.plans[0].K)
    assert np.all(np.log2(steps) == np.round(np.log2(steps)))       # powers of two
    assert header["robot"] == {"name": "a1_tail", "hash": SMALL.robot_hash}


def test_loaded_arrays_are_read_only():
    back = decode_library(SMALL_BYTES)
    with pytest.raises(ValueError):
        back.plans[0].us[0, 0] = 1.0
    with pytest.raises(ValueError):
        back.plans[0].init_quat[0] = 1.0


unit_quat = st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda v: np.linalg.norm(v) > 0.1).map(
    lambda v: np.array(v) / np.linalg.norm(v))


@st.composite
def random_plan(draw, name: str):
    tail = draw(st.sampled_from(["2dof", "3dof"]))
    dims = TAIL_DIMS[tail]
    n = draw(st.integers(1, 4))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    steps = rng.uniform(1e-4, 0.01, n)
    t = np.concatenate([[0.0], np.cumsum(steps)])
    xs = rng.normal(0.0, 3.0, (n + 1, dims.nx))
    quats = rng.normal(size=(n + 1, 4))
    xs[:, 3:7] = quats / np.linalg.norm(quats, axis=1, keepdims=True)
    length = rng.uniform(-5, 5, n + 1)
    if tail == "3dof":
        xs[:, 9] = length
    return Plan(
        name=name, tail=tail, init_quat=xs[0, 3:7].copy(), height=draw(st.floats(1e-3, 100)),
        t=t, xs=xs, us=rng.normal(0.0, 100.0, (n, dims.nu)),
        K=quantize_gains(rng.uniform(-GAIN_BOUND, GAIN_BOUND, (n, dims.nu, dims.ndx))), length=length,
        retract_start=float(t[-1] / 2), touchdown_time=float(t[-1] + 0.5),
        figures=draw(st.dictionaries(st.text(min_size=1, max_size=8), st.floats(allow_nan=False, allow_infinity=False),
                                     max_size=3)),
    )


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 2), min_size=1, max_size=3).flatmap(
    lambda xs: st.tuples(*[random_plan(f"plan-{i}") for i in range(len(xs))])),
    st.text(min_size=1, max_size=20), st.dictionaries(st.text(max_size=5), st.integers() | st.text(), max_size=3))
def test_round_trip_property(plans, name, meta):
    lib = replace(make_library(plans), robot_name=name, meta=meta)
    assert decode_library(encode_library(lib)) == lib


def test_write_is_atomic_and_leaves_no_temp_files(tmp_path: Path):
    path = tmp_path / "plans.tlib"
    write_library(path, SMALL, limits=A1_LIMITS)
    assert load_library(path) == SMALL
    bad = with_plan(SMALL, 0, height=-1.0)
    with pytest.raises(LibraryError, match="height"):
        write_library(path, bad)
    assert path.read_bytes() == SMALL_BYTES  # the old file is untouched
    assert sorted(os.listdir(tmp_path)) == ["plans.tlib"]
    other = make_library([make_plan("c", n=2)])
    write_library(path, other)
    assert load_library(path) == other


def test_load_names_the_file(tmp_path: Path):
    path = tmp_path / "broken.tlib"
    path.write_bytes(SMALL_BYTES[:-1])
    with pytest.raises(LibraryError, match="broken.tlib.*SHA-256"):
        load_library(path)
    with pytest.raises(LibraryError, match="missing.tlib.*cannot read"):
        load_library(tmp_path / "missing.tlib")


# --- corruption: truncation and bit flips -----------------------------------------------------

def test_every_truncated_prefix_is_refused():
    for cut in range(len(SMALL_BYTES)):
        with pytest.raises(LibraryError):
            decode_library(SMALL_BYTES[:cut])


def test_every_single_bit_flip_is_refused():
    data = encode_library(make_library([make_plan("a", "3dof", n=1)]))
    for bit in range(8 * len(data)):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(LibraryError):
            decode_library(bytes(flipped))


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 8 * len(SMALL_BYTES) - 1))
def test_bit_flip_property(bit):
    flipped = bytearray(SMALL_BYTES)
    flipped[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(LibraryError):
        decode_library(bytes(flipped))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=300))
def test_random_sealed_bytes_are_refused(junk):
    # A valid checksum over garbage must still be refused by the structure checks.
    body = SMALL_BYTES[:12] + junk
    with pytest.raises(LibraryError):
        decode_library(body + hashlib.sha256(body).digest())


def _leaves(obj, path=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _leaves(v, path + (i,))
    yield path


HEADER, PAYLOAD = split(SMALL_BYTES)
LEAF_PATHS = [p for p in _leaves(HEADER) if p]
json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=6), lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=4), c, max_size=3),
    max_leaves=6)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(LEAF_PATHS), json_values | st.sampled_from(["delete"]))
def test_any_header_change_is_refused_or_harmless(path, value):
    header = json.loads(json.dumps(HEADER))
    parent = header
    for key in path[:-1]:
        parent = parent[key]
    if value == "delete":
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    try:
        back = decode_library(assemble(header, PAYLOAD), limits=A1_LIMITS)
    except LibraryError:
        return
    # Accepted: then it must be a complete, valid library (only free-form fields can change).
    encode_library(back, limits=A1_LIMITS)


# --- hand-crafted bad files --------------------------------------------------------------------

def test_bad_magic():
    refused(assemble(HEADER, PAYLOAD, magic=b"TLIX"), "bad magic")


@pytest.mark.parametrize("version", [0, 1, 3, 65535])
def test_unsupported_version(version):
    refused(assemble(HEADER, PAYLOAD, version=version), f"format version {version} is not supported")


def test_an_older_version_says_to_rebuild():
    refused(assemble(HEADER, PAYLOAD, version=1), r"^format version 1 is not supported \(this loader reads \[2\]\) "
                                                  r"\(an older format: rebuild the library")


def test_reserved_field_and_padding_must_be_zero():
    data = bytearray(SMALL_BYTES[:-32])
    data[6] = 1
    refused(bytes(data) + hashlib.sha256(data).digest(), "reserved")
    hb = json.dumps(HEADER).encode()
    pad = -(12 + len(hb)) % 8 or 8
    if pad == 8:  # force a header length that needs padding
        hb += b" "
        pad = -(12 + len(hb)) % 8
    refused(assemble(HEADER, PAYLOAD, raw_header=hb, padding=b"\x01" * pad), "padding")


@pytest.mark.parametrize("raw,match", [
    (b"{not json", "not valid JSON"),
    (b"\xff\xfe", "not UTF-8"),
    (b"[1, 2]", "must be a JSON object"),
    (b'{"format": "tailright-plan-library", "x": NaN}', "NaN"),
    (b'{"format": "tailright-plan-library", "format": "x"}', "duplicate key"),
    (b'{"format": "tailright-plan-library", "payload_bytes": 1' + b"0" * 5000 + b"}", "not valid JSON"),
    (b'{"format": "other"}', "format"),
    (b"[" * 100000 + b"]" * 100000, "not valid JSON"),
])
def test_bad_header_json(raw, match):
    refused(assemble(HEADER, PAYLOAD, raw_header=raw), match)


def _mutated(fn) -> bytes:
    header = json.loads(json.dumps(HEADER))
    fn(header)
    return assemble(header, PAYLOAD)


@pytest.mark.parametrize("fn,match", [
    (lambda h: h["plans"][0]["arrays"]["xs"].update(nbytes=h["plans"][0]["arrays"]["xs"]["nbytes"] - 1), "damaged|inflates"),
    (lambda h: h["plans"][0]["arrays"]["xs"].update(shape=[4, 18]), "inflates"),
    (lambda h: h["plans"][0]["arrays"]["t"].update(offset=8), "offset 8 must be 0"),
    (lambda h: h["plans"][1]["arrays"]["length"].update(offset=h["payload_bytes"]), "offset"),
    (lambda h: h.update(payload_bytes=h["payload_bytes"] + 8), "payload_bytes"),
    (lambda h: h.update(payload_bytes=-8), "payload_bytes"),
    (lambda h: h["plans"][0]["arrays"]["K"].update(codec="f8z"), "codec 'f8z' is not allowed"),
    (lambda h: h["plans"][0]["arrays"]["t"].update(codec="raw"), "codec 'raw'"),
    (lambda h: h["plans"][0]["arrays"]["t"].update(shape=[5]), "inflates to"),
    (lambda h: h["plans"][0]["arrays"]["t"].update(shape=[3]), "inflates to more than"),
    (lambda h: h["plans"][0]["arrays"]["K"].update(shape=[2**20, 3, 2**10]), "bytes allowed"),
    (lambda h: h["plans"][0]["arrays"]["K"].update(shape=[3, -2, -16]), "shape"),
    (lambda h: h["plans"][0]["arrays"].pop("K"), "arrays are"),
    (lambda h: h["plans"][0].update(tail="4dof"), "tail '4dof'"),
    (lambda h: h["plans"][0].update(tail="3dof"), "xs has shape"),
    (lambda h: h["plans"][0].update(init_quat=[0, 0, 0]), "init_quat must be 4"),
    (lambda h: h["plans"][0].update(init_quat=[0, 0, 0, 2]), "norm"),
    (lambda h: h["plans"][0].update(init_quat=[1, 0, 0, 0]), "not the first state"),
    (lambda h: h["plans"][0].update(height=True), "height"),
    (lambda h: h["plans"][0].update(height=10**400), "too large"),
    (lambda h: h["plans"][0].update(retract_start=0.7), "touchdown_time"),
    (lambda h: h["plans"][0].update(retract_start=-0.1), "retract_start"),
    (lambda h: h["plans"][0].update(touchdown_time=5.0), "touchdown_time"),
    (lambda h: h["plans"][0].update(name="b"), "already used"),
    (lambda h: h["plans"][0].update(name=""), "non-empty"),
    (lambda h: h["plans"][0].update(name="a\n"), "control characters"),
    (lambda h: h["plans"][0]["figures"].update(cost="low"), "cost"),
    (lambda h: h["robot"].update(hash="xyz"), "hash"),
    (lambda h: h.update(created_utc="yesterday"), "ISO 8601"),
])
def test_header_lies_are_refused(fn, match):
    refused(_mutated(fn), match)


def test_overflowing_json_number_is_refused():
    raw = json.dumps(HEADER).replace('"height": 1.85', '"height": 1e400', 1).encode()
    assert b"1e400" in raw
    refused(assemble(HEADER, PAYLOAD, raw_header=raw), "height = inf")


def test_no_plans_is_refused():
    header = json.loads(json.dumps(HEADER))
    header.update(plans=[], payload_bytes=0)
    refused(assemble(header, b""), "no plans")


@pytest.mark.parametrize("key,index,value,match", [
    ("xs", (2, 5), float("nan"), r"xs\[2, 5\] = nan"),
    ("t", (0,), 1e-3, "start at 0"),
    ("t", (2,), 0.0, "increase strictly"),
    ("xs", (1, 3), 0.9, "quaternion"),
    ("K", (1, 0, 0), 2e4, "gain bound"),
])
def test_bad_array_content_with_a_valid_checksum(key, index, value, match):
    refused(set_value(SMALL_BYTES, 0, key, index, value), match)


@pytest.mark.parametrize("plan,key,index,value,match", [
    (0, "us", (1, 0), 9.5, r"pitch torque.*tail.torque_limit\[0\]"),
    (1, "us", (0, 1), -9.01, r"yaw torque.*tail.torque_limit\[1\]"),
    (0, "length", (0,), 0.6, "tail.length_range"),
    (1, "us", (0, 2), 2.5, "retract_speed"),
    (0, "xs", (1, 8), 1.5, "yaw_range"),
    (1, "xs", (1, 7), -1.7, "pitch_range"),
])
def test_limits_are_enforced_on_load(plan, key, index, value, match):
    data = set_value(SMALL_BYTES, plan, key, index, value)
    decode_library(data)  # structurally fine: only the robot's limits forbid it
    refused(data, match, limits=A1_LIMITS)


def test_length_rate_and_length_state_consistency_3dof():
    plan = make_plan("fast", "3dof", n=4)
    # A jump of 0.2 m in one 0.1 s step is 2 m/s * 1: allowed at exactly the limit, not above.
    length = np.array([0.49, 0.49, 0.29, 0.2, 0.2])
    xs = plan.xs.copy()
    xs[:, 9] = length
    us = plan.us.copy()
    us[:, 2] = np.diff(length) / np.diff(plan.t)
    ok = replace(plan, length=length, xs=xs, us=us)
    decode_library(encode_library(make_library([ok])), limits=A1_LIMITS)
    faster = length.copy()
    faster[2] = 0.28
    xs2 = xs.copy()
    xs2[:, 9] = faster
    bad = make_library([replace(ok, length=faster, xs=xs2)])
    with pytest.raises(LibraryError, match="dlength/dt.*retract_speed"):
        encode_library(bad, limits=A1_LIMITS)
    data = encode_library(make_library([ok]))
    refused(set_value(data, 0, "length", (2,), 0.3), "length state")


def test_encoder_refuses_what_the_loader_refuses():
    lib = with_plan(SMALL, 0, us=SMALL.plans[0].us * 2.0)
    with pytest.raises(LibraryError, match="torque_limit"):
        encode_library(lib, limits=A1_LIMITS)
    with pytest.raises(LibraryError, match="shape"):
        encode_library(with_plan(SMALL, 1, K=SMALL.plans[1].K[:, :2]))
    with pytest.raises(LibraryError, match="no plans"):
        encode_library(replace(SMALL, plans=()))
    with pytest.raises(LibraryError, match="strict JSON"):
        encode_library(replace(SMALL, meta={"x": float("nan")}))


# --- the real robot config ---------------------------------------------------------------------

def _robot():
    config = pytest.importorskip("onboard.config")
    return config.load_robot("a1_tail")


def test_limits_from_robot_config():
    robot = _robot()
    limits = Limits.from_robot(robot)
    assert limits.torque_limit == (9.0, 9.0)
    assert limits.length_range == (0.12, 0.49)
    assert limits.retract_speed == 2.0
    assert limits.yaw_range == pytest.approx((np.deg2rad(-80), np.deg2rad(80)))


def test_robot_hash_must_match():
    robot = _robot()
    good = replace(SMALL, robot_hash=robot.hash())
    data = encode_library(good, robot=robot)
    assert decode_library(data, robot=robot) == good
    refused(SMALL_BYTES, "config hash", robot=robot)
    refused(set_value(data, 0, "us", (0, 0), 9.5), "torque_limit", robot=robot)


# --- the array codecs ----------------------------------------------------------------------------

def _stream_with_steps(steps: np.ndarray, deltas: np.ndarray) -> bytes:
    shuffled = np.frombuffer(deltas.astype("<i4").tobytes(), np.uint8).reshape(-1, 4).T.tobytes()
    return zlib.compress(steps.astype("<f8").tobytes() + shuffled)


@pytest.mark.parametrize("bad", [np.inf, np.nan, 0.0, -1.0])
def test_gain_steps_must_be_finite_and_positive(bad):
    steps = np.ones((2, 3))
    steps[1, 2] = bad
    with pytest.raises(LibraryError, match="gain steps must be finite and > 0"):
        codecs.decode("q32z", _stream_with_steps(steps, np.zeros((4, 2, 3))), (4, 2, 3), "K")


def test_damaged_and_trailing_streams_are_refused():
    blob = codecs.encode("f8z", np.arange(6.0))
    with pytest.raises(LibraryError, match="damaged"):
        codecs.decode("f8z", blob[:2] + bytes([blob[2] ^ 0xFF]) + blob[3:], (6,), "t")
    with pytest.raises(LibraryError, match="inflates"):
        codecs.decode("f8z", blob + b"\0", (6,), "t")
    with pytest.raises(LibraryError, match="stream incomplete"):
        codecs.decode("f8z", blob[:-4], (6,), "t")


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 6), st.integers(1, 3), st.integers(1, 5), st.floats(1e-6, 1e4), st.integers(0, 2**32 - 1))
def test_gain_rounding_is_bounded_idempotent_and_exact_through_the_codec(n, nu, nd, scale, seed):
    K = np.random.default_rng(seed).normal(0.0, scale, (n, nu, nd))
    Q = quantize_gains(K)
    assert np.all(np.abs(Q - K) <= np.max(np.abs(K), axis=0) * 2.0**-31 * (1 + 1e-12))
    assert quantize_gains(Q) is Q
    back = codecs.decode("q32z", codecs.encode("q32z", Q), Q.shape, "K")
    assert np.array_equal(back, Q) and not back.flags.writeable


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), max_size=40))
def test_f8_streams_are_lossless(values):
    a = np.array(values, dtype=np.float64)
    back = codecs.decode("f8z", codecs.encode("f8z", a), a.shape, "x")
    assert back.tobytes() == a.tobytes()
