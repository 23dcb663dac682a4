"""The systemd files: units verify cleanly and keep the directives the daemon needs."""
from __future__ import annotations

import configparser
import shutil
import subprocess
from pathlib import Path

import pytest

SYSTEMD = Path(__file__).resolve().parent.parent / "systemd"
analyze = shutil.which("systemd-analyze")


def _unit(path: Path) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str
    parser.read(path)
    return parser


def _verify(tmp_path: Path, unit: Path) -> str:
    """systemd-analyze verify in a scratch root that holds the unit, its binary and the system units."""
    root = tmp_path / "root"
    exe = root / "opt/tailright/venv/bin/tailrightd"
    exe.parent.mkdir(parents=True)
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    (root / "etc/systemd/system").mkdir(parents=True)
    shutil.copy(unit, root / "etc/systemd/system" / unit.name)
    shutil.copytree("/lib/systemd/system", root / "usr/lib/systemd/system", symlinks=True)
    out = subprocess.run([analyze, "verify", "--man=no", f"--root={root}", unit.name],
                         capture_output=True, text=True, timeout=60)
    return (out.stdout + out.stderr).strip()


@pytest.mark.skipif(analyze is None or not Path("/lib/systemd/system").is_dir(),
                    reason="systemd-analyze and the system unit directory are needed")
@pytest.mark.parametrize("unit", sorted(SYSTEMD.glob("*.service")), ids=lambda p: p.name)
def test_units_verify_without_warnings(tmp_path, unit):
    assert _verify(tmp_path, unit) == ""


@pytest.mark.skipif(analyze is None or not Path("/lib/systemd/system").is_dir(),
                    reason="systemd-analyze and the system unit directory are needed")
def test_verify_catches_a_bad_directive(tmp_path):
    bad = tmp_path / "bad.service"
    bad.write_text((SYSTEMD / "tailright.service").read_text().replace("Type=notify", "Type=notfy"))
    assert "notfy" in _verify(tmp_path, bad)


def test_service_keeps_what_serial_can_and_realtime_need():
    svc = _unit(SYSTEMD / "tailright.service")["Service"]
    assert svc["Type"] == "notify" and svc["WatchdogSec"] and svc["Restart"] == "on-failure"
    assert svc["User"] == "tailright" and "LimitRTPRIO" in svc and svc["LimitMEMLOCK"] == "infinity"
    for breaking in ("RestrictRealtime", "PrivateDevices", "PrivateNetwork", "CPUSchedulingPolicy"):
        assert breaking not in svc, f"{breaking} breaks serial, CAN or the control thread's FIFO"
    assert "AF_CAN" in svc["RestrictAddressFamilies"]


def test_can_is_brought_up_at_one_megabit():
    net = _unit(SYSTEMD / "80-tailright-can0.network")
    assert net["Match"]["Name"] == "can0"
    assert net["CAN"]["BitRate"] == "1M"


def test_sysusers_and_tmpfiles_create_the_service_user_and_directories():
    assert "u tailright" in (SYSTEMD / "tailright.sysusers").read_text()
    tmpfiles = (SYSTEMD / "tailright.tmpfiles").read_text()
    for d in ("/var/lib/tailright/library", "/var/log/tailright"):
        assert d in tmpfiles
