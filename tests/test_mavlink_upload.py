"""`tailright upload` end to end against the real link: upload, CRC check, activation, refusals."""
from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import pytest

from host_tools.upload import UploadError, upload_library
from onboard.config import load_robot
from onboard.link.ftp import mavlink_crc32
from onboard.link.commands import SELECT_LIBRARY
from onboard.plans.tlib import encode_library, load_library
from tests.mavlink_harness import Daemon, connect, library_bytes, make_cfg, run_link
from tests.plan_builders import make_library, make_plan

logging.getLogger().setLevel(logging.WARNING)


def _write(tmp: Path, name: str, data: bytes) -> Path:
    p = tmp / name
    p.write_bytes(data)
    return p


def _upload(addr, path, **kw):
    try:
        return upload_library(path, f"udpout:{addr[0]}:{addr[1]}", timeout=kw.pop("timeout", 30), **kw)
    except UploadError as exc:
        return exc


def test_upload_activates_a_valid_library(tmp_path: Path):
    cfg, daemon = make_cfg(tmp_path), Daemon()
    data = library_bytes(3, 30)
    result = run_link(cfg, daemon, lambda addr: _upload(addr, _write(tmp_path, "lib.tlib", data)))
    assert not isinstance(result, Exception), result
    assert result.crc32 == mavlink_crc32(data) and result.size == len(data)
    assert "3 plans" in result.robot_message
    active = Path(cfg.paths.library)
    assert active.read_bytes() == data
    assert len(load_library(active, load_robot("a1_tail")).plans) == 3
    assert [a.crc32 for a in daemon.activated] == [mavlink_crc32(data)]


def test_upload_waits_for_the_daemons_own_checks(tmp_path: Path):
    """The answer comes once the daemon has checked and installed the library (slow here), and a
    refusal by the daemon's own checks reaches the user with its reason; the old file stays."""
    cfg, daemon = make_cfg(tmp_path), Daemon()
    daemon.check_delay_s = 2.5      # longer than the uploader's retransmission interval
    data = library_bytes(2, 20)
    result = run_link(cfg, daemon, lambda addr: _upload(addr, _write(tmp_path, "lib.tlib", data)))
    assert not isinstance(result, Exception), result
    assert [a.prepared[0] for a in daemon.activated] == ["prepared"]
    daemon.library_problem = "plan 'a0': start pose inside the forward cone"
    err = run_link(cfg, daemon, lambda addr: _upload(addr, _write(tmp_path, "lib2.tlib", library_bytes(1, 10))))
    assert isinstance(err, UploadError) and "forward cone" in str(err), err
    assert Path(cfg.paths.library).read_bytes() == data and len(daemon.activated) == 1


def test_library_for_another_robot_is_refused_and_old_one_stays(tmp_path: Path):
    cfg, daemon = make_cfg(tmp_path), Daemon()
    old = library_bytes(1, 10)
    active = Path(cfg.paths.library)
    active.write_bytes(old)
    other = encode_library(make_library([make_plan("x", n=10)]))  # valid file, wrong robot hash
    err = run_link(cfg, daemon, lambda addr: _upload(addr, _write(tmp_path, "other.tlib", other)))
    assert isinstance(err, UploadError) and "robot refused the library" in str(err) and "hash" in str(err)
    assert active.read_bytes() == old and daemon.activated == []


def test_truncated_upload_is_refused_on_select(tmp_path: Path):
    from pymavlink import mavftp, mavutil
    cfg, daemon = make_cfg(tmp_path), Daemon()
    data = library_bytes(2, 20)
    short = _write(tmp_path, "short.tlib", data[:len(data) // 2])

    def client(addr):
        conn = connect(addr)
        ftp = mavftp.MAVFTP(conn, 1, 1)
        ftp.cmd_put([str(short), "slot3.tlib"])
        assert ftp.process_ftp_reply("put", timeout=20).error_code == 0
        conn.mav.command_long_send(1, 1, SELECT_LIBRARY, 0, 3, 0, 0, 0, 0, 0, 0)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        assert ack.result == mavutil.mavlink.MAV_RESULT_IN_PROGRESS     # at once; the answer follows
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        return ack.result

    from pymavlink import mavutil as mu
    assert run_link(cfg, daemon, client) == mu.mavlink.MAV_RESULT_DENIED
    assert not Path(cfg.paths.library).exists() and daemon.activated == []


def test_upload_refused_while_armed(tmp_path: Path):
    cfg, daemon = make_cfg(tmp_path), Daemon()
    daemon.armed = True
    err = run_link(cfg, daemon, lambda addr: _upload(addr, _write(tmp_path, "lib.tlib", library_bytes(1, 10))))
    assert isinstance(err, UploadError) and "FileProtected" in str(err)
    assert list((tmp_path / "library").iterdir()) == []


def test_local_file_checked_before_upload(tmp_path: Path):
    bad = _write(tmp_path, "bad.tlib", b"TLIB" + bytes(60))
    with pytest.raises(UploadError, match="not a valid plan library"):
        upload_library(bad, "udpout:127.0.0.1:9", timeout=5)


def test_no_robot_times_out_with_a_clear_error(tmp_path: Path):
    path = _write(tmp_path, "lib.tlib", library_bytes(1, 10))
    with pytest.raises(UploadError, match="no heartbeat"):
        upload_library(path, "udpout:127.0.0.1:9", timeout=2)


def _free_udp_port() -> int:
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_default_topology_robot_sends_to_the_ground_station(tmp_path: Path):
    # onboard.yaml's link.url is udpout:<gcs>:14550; the ground station listens (`--to udp:...`)
    port = _free_udp_port()
    cfg, daemon = make_cfg(tmp_path, url=f"udpout:localhost:{port}"), Daemon()
    path = _write(tmp_path, "lib.tlib", library_bytes(1, 10))
    result = run_link(cfg, daemon, lambda addr: upload_library(path, f"udp:127.0.0.1:{port}", timeout=30))
    assert result.size == path.stat().st_size and len(daemon.activated) == 1


def test_cli_reports_errors_and_success(tmp_path: Path, capsys):
    import argparse

    from host_tools import upload
    parser = argparse.ArgumentParser()
    upload.add_parser(parser.add_subparsers())
    path = _write(tmp_path, "lib.tlib", library_bytes(1, 10))
    args = parser.parse_args(["upload", str(path), "--to", "udpout:127.0.0.1:9", "--timeout", "1.5"])
    assert args.func(args) == 1 and "no heartbeat" in capsys.readouterr().err
    cfg, daemon = make_cfg(tmp_path), Daemon()

    def client(addr):
        ok = parser.parse_args(["upload", str(path), "--to", f"udpout:{addr[0]}:{addr[1]}", "--slot", "7"])
        return ok.func(ok)

    assert run_link(cfg, daemon, client) == 0
    out = capsys.readouterr()
    assert "slot7.tlib" in out.out and "upload 100%" in out.err and "active" in out.out


def test_crc_mismatch_stops_before_activation(tmp_path: Path, monkeypatch):
    import host_tools.upload as upload_mod
    real = upload_mod.mavlink_crc32
    monkeypatch.setattr(upload_mod, "mavlink_crc32", lambda data: real(data) ^ 0x1)  # our side disagrees
    cfg, daemon = make_cfg(tmp_path), Daemon()
    err = run_link(cfg, daemon, lambda addr: _upload(addr, _write(tmp_path, "lib.tlib", library_bytes(1, 10))))
    assert isinstance(err, UploadError) and "CRC32 mismatch" in str(err)
    assert daemon.activated == [] and not Path(cfg.paths.library).exists()
