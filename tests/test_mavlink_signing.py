"""MAVLink 2 signing: the vector of onboard/link/PROTOCOL.md section 4, key files, replay and
forgery, and the link's policy."""
from __future__ import annotations

import argparse
import os
import stat
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from host_tools import keygen
from host_tools.upload import UploadError, upload_library
from onboard.link.ftp import FtpError, FtpPacket, Op, parse_packet
from onboard.link.mavlink import MavlinkLink
from onboard.link.signing import (RESTART_MARGIN, KeyFileError, TimestampStore, install_signing, load_key,
                                     start_timestamp, timestamp_from_unix)
from tests.mavlink_harness import Daemon, RawGcs, library_bytes, make_cfg, run_link

VECTOR_KEY = bytes(range(32))
VECTOR_FRAME = bytes.fromhex("FD09010000 01BF000000 0000000012080004 03 493E 01 00E03CD6921F C1EEC386ECDE"
                             .replace(" ", ""))


class Sink:
    def write(self, b):
        self.b = bytes(b)


def _mav(key: bytes | None = None, ts: int = 0, link_id: int = 0, sysid: int = 1, compid: int = 191):
    m = mavlink.MAVLink(Sink(), sysid, compid)
    m.robust_parsing = True
    if key is not None:
        install_signing(m, key, ts, link_id)
    return m


def test_protocol_note_signing_vector():
    m = _mav(VECTOR_KEY, 34715520000000, link_id=1)
    m.send(m.heartbeat_encode(18, 8, 0, 0, 4, 3))
    assert m.file.b == VECTOR_FRAME
    assert timestamp_from_unix(1767225600) == 34715520000000  # 2026-01-01Z


def test_good_signature_accepted_replay_and_tampering_refused():
    rx = _mav(VECTOR_KEY, 34715520000000 - 100)
    (msg,) = rx.parse_buffer(VECTOR_FRAME)
    assert msg.get_type() == "HEARTBEAT" and msg.get_signed()
    (replay,) = rx.parse_buffer(VECTOR_FRAME)  # same timestamp again
    # heartbeats are telemetry-safe: admitted, but as unsigned
    assert replay.get_type() == "HEARTBEAT" and not replay.get_signed()
    tampered = bytearray(VECTOR_FRAME)
    tampered[-1] ^= 1
    rx2 = _mav(VECTOR_KEY, 0, )
    rx2.signing.allow_unsigned_callback = lambda mav, msg_id: False
    (bad,) = rx2.parse_buffer(bytes(tampered))
    assert bad.get_type() == "BAD_DATA" and "signature" in bad.reason


def _signed_command(ts: int, key: bytes = VECTOR_KEY) -> bytes:
    tx = _mav(key, ts, link_id=2, sysid=255, compid=190)
    tx.send(tx.command_long_encode(1, 191, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    return tx.file.b


def test_forged_future_timestamp_cannot_lock_out_the_genuine_stream():
    now = 34715520000000
    genuine = _signed_command(now + 10)
    forged = bytearray(_signed_command(now + 10 ** 9, key=bytes(32)))  # wrong key, far-future timestamp
    # pymavlink's own check records the forged timestamp before comparing the signature (if this
    # assertion starts failing, pymavlink fixed it and strict_check_signature can go):
    plain = mavlink.MAVLink(Sink(), 1, 191)
    plain.robust_parsing = True
    plain.signing.secret_key, plain.signing.timestamp = VECTOR_KEY, now
    plain.parse_buffer(bytes(forged))
    assert plain.parse_buffer(genuine)[0].get_type() == "BAD_DATA"  # the genuine command is locked out
    ours = _mav(VECTOR_KEY, now)
    assert ours.parse_buffer(bytes(forged))[0].get_type() == "BAD_DATA"
    accepted = ours.parse_buffer(genuine)[0]
    assert accepted.get_type() == "COMMAND_LONG" and accepted.get_signed()


def test_old_recording_as_new_stream_refused():
    now = 34715520000000
    old = _signed_command(now - 7_000_000)  # 70 s old
    rx = _mav(VECTOR_KEY, now)
    assert rx.parse_buffer(old)[0].get_type() == "BAD_DATA"


def test_key_file_checks(tmp_path: Path):
    good = keygen.write_key(tmp_path / "k.key")
    assert stat.S_IMODE(good.stat().st_mode) == 0o600 and len(load_key(good)) == 32
    with pytest.raises(FileExistsError):
        keygen.write_key(good)
    os.chmod(good, 0o640)
    with pytest.raises(KeyFileError, match="mode 0640"):
        load_key(good)
    keygen.write_key(good, force=True)  # --force also tightens the mode
    assert stat.S_IMODE(good.stat().st_mode) == 0o600
    short = tmp_path / "short.key"
    short.write_bytes(bytes(31))
    short.chmod(0o600)
    with pytest.raises(KeyFileError, match="31 bytes"):
        load_key(short)
    link = tmp_path / "link.key"
    link.symlink_to(good)
    with pytest.raises(KeyFileError, match="cannot open"):
        load_key(link)
    with pytest.raises(KeyFileError, match="cannot open"):
        load_key(tmp_path / "missing.key")


def test_keygen_cli(tmp_path: Path, capsys):
    parser = argparse.ArgumentParser()
    keygen.add_parser(parser.add_subparsers())
    args = parser.parse_args(["keygen", "-o", str(tmp_path / "a.key")])
    assert args.func(args) == 0 and (tmp_path / "a.key").stat().st_size == 32
    assert args.func(args) == 1 and "exists" in capsys.readouterr().err


def test_link_refuses_to_start_with_a_readable_key(tmp_path: Path):
    key = keygen.write_key(tmp_path / "k.key")
    key.chmod(0o644)
    with pytest.raises(KeyFileError, match="group/others"):
        MavlinkLink(make_cfg(tmp_path, key_file=str(key)), Daemon())


def test_timestamp_store_survives_restart_and_garbage(tmp_path: Path):
    store = TimestampStore(tmp_path / "signing_timestamp")
    assert store.load() == 0
    store.save(123_456_789_000)
    assert store.load() == 123_456_789_000
    # a Pi without RTC may boot in 1970: the persisted value still wins
    assert start_timestamp(0.0, store.load()) == 123_456_789_000 + RESTART_MARGIN
    assert start_timestamp(1767225600.0, 5) == 34715520000000
    store.path.write_text("not a number")
    assert store.load() == 0


def test_signed_client_obeyed_unsigned_refused_replay_rejected(tmp_path: Path):
    key_path = keygen.write_key(tmp_path / "k.key")
    key = load_key(key_path)
    cfg = make_cfg(tmp_path, key_file=str(key_path))
    daemon = Daemon()
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    counters: dict = {}

    def client(addr):
        out = {}
        bad = RawGcs(addr, source_system=250)  # unsigned ground station
        bad.send(bad.mav.heartbeat_encode(6, 8, 0, 0, 0))
        bad.send(bad.mav.command_long_encode(1, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0))
        bad.send(bad.mav.param_set_encode(1, 1, b"DET_TD_ACC_G", 3.0, 9))
        bad.send(bad.mav.file_transfer_protocol_encode(0, 1, 1, FtpPacket(1, 0, Op.CREATE_FILE, 6, 0, 0, 0,
                                                                          b"x.tlib").pack()))
        bad.send(bad.mav.param_request_list_encode(1, 1))
        out["unsigned"] = bad.collect(2)
        good = RawGcs(addr, key=key)
        frame = good.send(good.mav.command_long_encode(1, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0))
        out["signed"] = good.collect(3, lambda m: m.get_type() == "COMMAND_ACK")
        daemon.armed = False
        good.send_raw(frame)  # replay of the accepted frame
        out["replay"] = good.collect(1.5, lambda m: m.get_type() == "COMMAND_ACK")
        bad.close()
        good.close()
        return out

    out = run_link(cfg, daemon, client, after=lambda link: counters.update(
        link=vars(link.counters).copy(), ftp=vars(link.ftp.counters).copy(), sign=link.mav.signing.timestamp))
    unsigned = out["unsigned"]
    assert not any(m.get_type() == "COMMAND_ACK" for m in unsigned)
    ftp = [parse_packet(bytes(m.payload)) for m in unsigned if m.get_type() == "FILE_TRANSFER_PROTOCOL"]
    assert [tuple(p.data) for p in ftp] == [(FtpError.FAIL_ERRNO, 1)]  # EPERM
    params = [m for m in unsigned if m.get_type() == "PARAM_VALUE"]
    assert len(params) == 13 and all(m.get_signed() is False for m in params)  # telemetry stays readable
    assert next(m for m in params if m.param_id == "DET_TD_ACC_G").param_value == pytest.approx(2.5)
    assert all(m.get_type() != "HEARTBEAT" or m._header.incompat_flags & 1 for m in unsigned)  # we sign
    ack = [m for m in out["signed"] if m.get_type() == "COMMAND_ACK"]
    assert ack[-1].result == mavlink.MAV_RESULT_ACCEPTED
    assert not any(m.get_type() == "COMMAND_ACK" for m in out["replay"]) and not daemon.armed
    assert counters["link"]["refused_signature"] >= 3  # unsigned command + param set + the replay
    assert counters["ftp"]["refused_unsigned"] == 1
    assert TimestampStore(tmp_path / "signing_timestamp").load() == counters["sign"]  # persisted at close


def test_upload_with_and_without_the_key(tmp_path: Path):
    key_path = keygen.write_key(tmp_path / "k.key")
    cfg = make_cfg(tmp_path, key_file=str(key_path))
    lib = tmp_path / "lib.tlib"
    lib.write_bytes(library_bytes(1, 10))

    def client(addr):
        url = f"udpout:{addr[0]}:{addr[1]}"
        try:
            upload_library(lib, url, timeout=15)
            unsigned = None
        except UploadError as exc:
            unsigned = exc
        return unsigned, upload_library(lib, url, key=load_key(key_path), timeout=30)

    daemon = Daemon()
    unsigned, signed = run_link(cfg, daemon, client)
    assert isinstance(unsigned, UploadError) and "FailErrno" in str(unsigned)
    assert signed.size == lib.stat().st_size and len(daemon.activated) == 1
