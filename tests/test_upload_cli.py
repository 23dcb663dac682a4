"""`tailright upload --to` in every form a user writes it, against the real link, and every bad
address or unreachable robot as one line with exit status 2 (bad argument) or 1 (failure);
`tailright keygen --passphrase` against MAVProxy's own key derivation."""
from __future__ import annotations

import io
import socket
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from host_tools import cli, keygen, link_address
from host_tools.link_address import ROBOT_PORT, AddressError, parse_address
from host_tools.upload import progress_bar
from onboard.link.signing import load_key
from tests.mavlink_harness import Daemon, library_bytes, make_cfg, run_link

pytestmark = pytest.mark.timeout(120)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _cli(capsys, *argv: str) -> tuple[int, str, str]:
    rc = cli.main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def _library(tmp: Path) -> Path:
    p = tmp / "lib.tlib"
    p.write_bytes(library_bytes(2, 20))
    return p


@pytest.mark.parametrize("form", ["udpout:{host}:{port}", "{host}:{port}"])
def test_upload_sends_to_the_robot(tmp_path: Path, capsys, form: str):
    lib, daemon = _library(tmp_path), Daemon()
    rc, out, err = run_link(make_cfg(tmp_path), daemon, lambda addr: _cli(
        capsys, "upload", str(lib), "--to", form.format(host=addr[0], port=addr[1])))
    assert rc == 0, err
    assert "slot0.tlib" in out and "robot: library slot0 active" in out
    assert err.count("upload 100%") == 1 and "Traceback" not in err    # not a TTY: plain lines
    assert len(daemon.activated) == 1


@pytest.mark.parametrize("scheme", ["udp", "udpin"])
def test_upload_listens_for_a_robot_that_sends_to_us(tmp_path: Path, capsys, scheme: str):
    port = _free_port()
    lib, daemon = _library(tmp_path), Daemon()
    cfg = make_cfg(tmp_path, url=f"udpout:127.0.0.1:{port}")
    rc, out, err = run_link(cfg, daemon, lambda addr: _cli(capsys, "upload", str(lib), "--to",
                                                           f"{scheme}:127.0.0.1:{port}"))
    assert rc == 0, err
    assert len(daemon.activated) == 1


def test_unreachable_robot_is_one_line_and_status_1(tmp_path: Path, capsys):
    lib = _library(tmp_path)
    port = _free_port()                       # nothing listens there
    rc, out, err = _cli(capsys, "upload", str(lib), "--to", f"127.0.0.1:{port}", "--connect-timeout", "1.5")
    assert rc == 1 and out == ""
    assert err.count("\n") == 1 and err.startswith("tailright upload: no heartbeat from a robot at "
                                                   f"udpout:127.0.0.1:{port}")
    assert f"udpin:0.0.0.0:{port}" in err


def _busy_port() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


@pytest.mark.parametrize(("to", "says"), [
    ("udp:192.0.2.10:14550", "write udpout:192.0.2.10:14550"),      # the README's old form with a robot's address
    ("udpin:192.0.2.10:14550", "not an address of this machine"),
    ("tcp:127.0.0.1:5760", "not a UDP address of the robot"),
    ("serial:/dev/ttyUSB0", "not a UDP address of the robot"),
    ("udpout:127.0.0.1", "needs HOST:PORT"),
    ("udpout:127.0.0.1:99999", "not a number in 1..65535"),
    ("127.0.0.1:0", "not a number in 1..65535"),
    ("", "no robot address"),
    ("robot:abc", "not a UDP address of the robot"),
    ("udp:127.0.0.1:{busy}", "is in use on this machine"),
])
def test_bad_address_is_one_line_and_status_2(tmp_path: Path, capsys, to: str, says: str):
    lib = _library(tmp_path)
    busy = _busy_port()
    try:
        rc, out, err = _cli(capsys, "upload", str(lib), "--to", to.format(busy=busy.getsockname()[1]))
    finally:
        busy.close()
    assert rc == 2 and out == "" and err.count("\n") == 1, err
    assert err.startswith("tailright upload: ") and says in err, err


def test_bad_key_and_missing_file_are_status_2(tmp_path: Path, capsys):
    lib = _library(tmp_path)
    loose = tmp_path / "loose.key"
    loose.write_bytes(bytes(32))
    loose.chmod(0o644)
    rc, _, err = _cli(capsys, "upload", str(lib), "--to", "127.0.0.1", "--key", str(loose))
    assert rc == 2 and "chmod 600" in err and err.count("\n") == 1
    rc, _, err = _cli(capsys, "upload", str(tmp_path / "none.tlib"), "--to", "127.0.0.1")
    assert rc == 2 and "no such file" in err


def test_bare_robot_and_port_default():
    assert parse_address("127.0.0.1").url == f"udpout:127.0.0.1:{ROBOT_PORT}"
    assert parse_address("localhost:14560").url == "udpout:localhost:14560"
    assert parse_address("udpout:127.0.0.1:14555").url == "udpout:127.0.0.1:14555"
    port = _free_port()
    assert parse_address(f"udp:127.0.0.1:{port}").url == f"udpin:127.0.0.1:{port}"


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=40))
def test_any_text_is_an_address_or_an_address_error(text: str):
    original = link_address._resolve
    link_address._resolve = lambda _text, _host: None      # no name look-ups for random text
    try:
        try:
            a = parse_address(text)
        except AddressError as exc:
            assert repr(text) in str(exc)
        else:
            assert a.mode in ("in", "out") and 1 <= a.port <= 65535 and a.host
    finally:
        link_address._resolve = original


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_is_one_bar_on_a_terminal_and_quarters_otherwise():
    tty, plain = _Tty(), io.StringIO()
    for stream in (tty, plain):
        show = progress_bar(stream)
        for i in range(701):                  # MAVFTP calls back once per acknowledged block
            show(i / 700)
        show(None)
    assert tty.getvalue().count("\n") == 1 and tty.getvalue().count("\r") == 101
    assert tty.getvalue().rstrip().endswith("100%")
    assert plain.getvalue().splitlines() == ["upload 0%", "upload 25%", "upload 50%", "upload 75%", "upload 100%"]


def test_keygen_passphrase_is_mavproxys_key(tmp_path: Path, capsys, monkeypatch):
    from MAVProxy.modules.mavproxy_signing import SigningModule
    phrase = "tail-right-2026"
    rc, out, _ = _cli(capsys, "keygen", "-o", str(tmp_path / "a.key"), "--passphrase", phrase)
    assert rc == 0 and "MAVProxy key" in out
    assert load_key(tmp_path / "a.key") == SigningModule.passphrase_to_key(None, phrase)
    monkeypatch.setattr("sys.stdin", io.StringIO(phrase + "\n"))
    rc, _, _ = _cli(capsys, "keygen", "-o", str(tmp_path / "b.key"), "--passphrase", "-")
    assert rc == 0 and load_key(tmp_path / "b.key") == load_key(tmp_path / "a.key")
    assert (tmp_path / "b.key").stat().st_mode & 0o777 == 0o600
    rc, _, err = _cli(capsys, "keygen", "-o", str(tmp_path / "c.key"), "--passphrase", "caf\u00e9")
    assert rc == 2 and "non-ASCII" in err and not (tmp_path / "c.key").exists()
    rc, _, err = _cli(capsys, "keygen", "-o", str(tmp_path / "c.key"), "--passphrase", "two words")
    assert rc == 2 and "one word" in err and not (tmp_path / "c.key").exists()
    assert keygen.passphrase_key(phrase) == load_key(tmp_path / "a.key")
